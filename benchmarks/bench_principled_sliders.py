"""Do the Principled panel's sliders move evenly and give one set of parameters per value? Its solve beside one solve.

    python benchmarks/bench_principled_sliders.py FUNCTIONALS.npz [--steps 8] [--every 1] [--cycles 100]

``FUNCTIONALS.npz`` is written by ``python -m core analytic-functionals``; the starts are the Principled fits
of its training materials (``params``), every ``--every``-th.

1. Even steps, as ``benchmarks/bench_uniformity.py`` measures the PC space's sliders: per start and
   attribute, the slider from the start's value to 0.9 and, separately, to 0.1 in ``--steps`` equal steps,
   each state solved from the start (:meth:`core.edit.analytic.ParameterSpace.edit`). Per path: the
   largest step over the median one, steps measured in the model's features (each in [0, 1]). Paths
   shorter than 0.05 on the slider scale are skipped. Once by the panel's solve (by continuation,
   :func:`core.space.inverse.solve_continued`) and once by one :func:`core.space.inverse.solve`.
2. One state per value: from three starts, a slider moved between 0.3 and 0.8 ``--cycles`` times, each move
   solved from the start (now) and, by one solve, from the last result (as the panel did before it kept
   its start): the largest parameter change between the first and the last visit of 0.3.
3. Wall time per slider edit of part 1, both solves.

The functionals' recipe is the file's: for the panel's figures before its functionals were fitted by
the sliders' recipe, pass a file written by ``analytic-functionals`` of an earlier version (eeee522).
"""

from __future__ import annotations

import argparse
import sys
import time
from contextlib import contextmanager, nullcontext
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.edit import analytic  # noqa: E402
from core.space import inverse  # noqa: E402
from bench_uniformity import ENDS, MIN_PATH, step_ratio  # noqa: E402

CYCLE_STARTS = ({"base_color": [0.6, 0.1, 0.1], "metallic": 0.0, "roughness": 0.4, "specular": 0.5},
                {"base_color": [0.2, 0.4, 0.7], "metallic": 0.3, "roughness": 0.7, "specular": 0.5},
                {"base_color": [0.8, 0.8, 0.8], "metallic": 1.0, "roughness": 0.2, "specular": 0.5})
CYCLE_ATTRIBUTES = ("metallic", "glossy", "rough")


@contextmanager
def one_solve():
    """:meth:`ParameterSpace.edit` with one :func:`core.space.inverse.solve`, as the panel solved before."""
    continued = analytic.solve_continued
    analytic.solve_continued = inverse.solve
    try:
        yield
    finally:
        analytic.solve_continued = continued


def paths(space: analytic.ParameterSpace, starts: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Step ratios (paths,), whether each reached its end, and seconds per edit, over every start/attribute/end."""
    ratios, reached, edits, began = [], [], 0, time.perf_counter()
    for p in starts:
        values0 = space.attributes(p)
        for attribute in space.attribute_names:
            v0 = float(np.clip(values0[attribute], 0.0, 1.0))
            for end in ENDS:
                if abs(end - v0) < MIN_PATH:
                    continue
                states = [p] + [space.edit(p, {attribute: float(v)}) for v in np.linspace(v0, end, n + 1)[1:]]
                edits += n
                features = np.vstack([space.model.features(s) for s in states])
                ratios.append(step_ratio(features)[0])
                reached.append(abs(space.attributes(states[-1])[attribute] - end) < 0.02)
    return np.array(ratios), np.array(reached), (time.perf_counter() - began) / max(edits, 1)


def cycle_drift(space: analytic.ParameterSpace, start: dict, attribute: str, cycles: int, chained: bool) -> float:
    """Largest parameter change between the first and the last state at 0.3 over ``cycles`` moves 0.3 <-> 0.8."""
    params, first = start, None
    for _ in range(cycles):
        for value in (0.8, 0.3):
            params = space.edit(params if chained else start, {attribute: value})
        if first is None:
            first = space.model.from_dict(params)
    return float(np.max(np.abs(space.model.from_dict(params) - first)))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("functionals", help="parameter-space functionals .npz (python -m core analytic-functionals)")
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--every", type=int, default=1, help="only every N-th training material (1: all)")
    parser.add_argument("--cycles", type=int, default=100)
    args = parser.parse_args(argv)

    space = analytic.PrincipledSpace.load(args.functionals)
    starts = space.params[:: max(1, args.every)]
    provenance = space.provenance or {}
    recipe = provenance.get("functionals", "the authors' (no recipe recorded)")
    print(f"Principled functionals of {provenance.get('source', 'unknown source')}, fitted by recipe {recipe}: "
          f"{len(starts)} starts, {args.steps} steps per path; drift over {args.cycles} cycles 0.3 <-> 0.8 "
          "(largest parameter change between the first and the last visit of 0.3)", flush=True)
    modes = (("the panel now: by continuation, every move from the start", nullcontext(), False),
             ("the panel before: one solve, every move from the last result", one_solve(), True))
    for label, context, chained in modes:
        with context:
            ratios, reached, seconds = paths(space, starts, args.steps)
            drift = [cycle_drift(space, s, a, args.cycles, chained) for a in CYCLE_ATTRIBUTES for s in CYCLE_STARTS]
        print(f"  {label}:\n    {len(ratios)} paths, largest / median <= 2 on {100 * np.mean(ratios <= 2):.1f}%, "
              f"median {np.median(ratios):.2f}, p90 {np.percentile(ratios, 90):.2f}; end reached on "
              f"{100 * np.mean(reached):.1f}%; {1e3 * seconds:.2f} ms per edit\n    drift: max {max(drift):.4f}, "
              f"median {np.median(drift):.4f} over {len(drift)} start/attribute pairs", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
