#!/usr/bin/env python3
# SPDX-License-Identifier: GPL-3.0-or-later
"""Start from a Principled material: how close the start is, and how long until the first slider result.

For five Principled materials (a red plastic, a rough metal, a fabric-like sheen, a coated paint and a
near-black) this runs what *Start from This Material* runs (:func:`core.edit.principled.start_from_principled`:
tabulate at the basis cells, project, move into the hull, 32 x 32 match renders) and then one slider move
(+0.2 on Glossy, or -0.2 where that would leave [0, 1]) through :func:`core.edit.state.edit` and the bake of
the result (:class:`core.bake.lobes.CoefficientBaker`), as the add-on does on the first slider change. Prints,
per material: the start's mean CIEDE2000 against the Principled render (and the projection's before the
hull), how far the hull moved it, the wall and CPU seconds of each step, and the time to the first
slider result (start + solve + bake). Blender's own overhead (reading the node, writing the texture) is
not included; it is milliseconds.

    .venv/bin/python benchmarks/bench_start.py [SPACE.npz]    # default: the built-in space (built once, cached)
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from core.bake.lobes import CoefficientBaker  # noqa: E402
from core.space.control import ControlSpace, coordinates  # noqa: E402
from core.edit.state import edit  # noqa: E402
from core.edit.principled import start_from_principled  # noqa: E402

MATERIALS = {
    "red plastic": {"base_color": [0.6, 0.03, 0.03], "roughness": 0.25},
    "rough metal": {"base_color": [0.9, 0.64, 0.54], "metallic": 1.0, "roughness": 0.6},
    "fabric-like sheen": {"base_color": [0.2, 0.25, 0.5], "roughness": 0.9, "sheen_weight": 1.0,
                          "sheen_roughness": 0.5},
    "coated paint": {"base_color": [0.05, 0.2, 0.6], "roughness": 0.5, "coat_weight": 1.0, "coat_roughness": 0.05},
    "near-black": {"base_color": [0.01, 0.01, 0.012], "roughness": 0.4},
}


def _timed(function, *args, **kwargs):
    wall, cpu = time.perf_counter(), time.process_time()
    out = function(*args, **kwargs)
    return out, time.perf_counter() - wall, time.process_time() - cpu


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("space", nargs="?", type=Path, help="control space .npz (default: the built-in space)")
    args = parser.parse_args(argv)
    if args.space is not None:
        space = ControlSpace.load(args.space)
    else:
        from core.space.build import load_or_build_default

        space = load_or_build_default(Path("out/cache"), log=lambda m: print(m, file=sys.stderr))
    print(f"space: {space.label}")
    baker, wall, _ = _timed(CoefficientBaker, space.basis)
    print(f"baker prepared once per space: {wall:.2f} s wall")
    header = (f"{'material':18s} {'dE start':>8s} {'dE proj':>8s} {'hull':>6s} {'start s':>8s} {'(cpu)':>6s} "
              f"{'solve s':>8s} {'bake s':>7s} {'first result s':>15s}")
    print(header)
    print("-" * len(header))
    for name, inputs in MATERIALS.items():
        start, t_start, c_start = _timed(start_from_principled, space, inputs)
        # The projection before the hull, rendered apart (the add-on does not): the basis' share of the gap.
        d_proj = start_from_principled(space, inputs, compare_projection=True).delta_e_projection
        values = dict(zip(space.attributes, space.attribute_values(coordinates(start.lab)).tolist(), strict=True))
        target = values["glossy"] + (0.2 if values["glossy"] <= 0.8 else -0.2)
        outcome, t_solve, _ = _timed(edit, space, start.lab, {"glossy": target})
        _, t_bake, _ = _timed(baker, space.basis.from_lab(outcome.lab))
        print(f"{name:18s} {start.delta_e:8.2f} {d_proj:8.2f} {start.hull_distance:6.3f} "
              f"{t_start:8.2f} {c_start:6.2f} {t_solve:8.3f} {t_bake:7.3f} {t_start + t_solve + t_bake:15.2f}")
        steps = ", ".join(f"{k} {v:.2f} s" for k, v in start.seconds.items())
        print(f"{'':18s} steps: {steps}" + (f"; notes: {'; '.join(start.notes)}" if start.notes else ""))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {peak:.0f} MB. dE: mean CIEDE2000 over a 32 x 32 sphere under the synthetic studio "
          "(core.edit.principled.studio_environment), start vs the Principled BRDF itself.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
