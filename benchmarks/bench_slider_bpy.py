"""Latency of a slider change in Blender: property set -> solve -> bake -> lookup-texture pixels.

    .venv/bin/python benchmarks/bench_slider_bpy.py [SPACE.npz] [--changes 50]

Runs in the ``bpy`` wheel: loads the repository as the add-on package, registers it, binds a material
to the control space (the built-in one when no file is given; built and cached in the temp folder the
first time, about a minute) and changes one slider at a time to a new target. Each change is timed
from the property assignment to the updated pixels read back from the image, with the debounced
update flushed explicitly (``addon.live.flush``), i.e. the work the timer does in the UI, without its
40 ms coalescing delay. Printed: p50 and p95 of the whole and of its parts (solve, bake, texture
write), and of the slice plot, which the UI redraws afterwards on its own timer.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import tempfile
import time
from pathlib import Path

import bpy
import numpy as np

REPO = Path(__file__).resolve().parents[1]


def load_addon():
    """Import the repository as the package ``perceptual_materials`` (as Blender does) and register it."""
    spec = importlib.util.spec_from_file_location("perceptual_materials", REPO / "__init__.py",
                                                  submodule_search_locations=[str(REPO)])
    package = importlib.util.module_from_spec(spec)
    sys.modules["perceptual_materials"] = package
    spec.loader.exec_module(package)
    package.register()
    from perceptual_materials import addon

    return addon


class Timed:
    """Wrap a callable and record how long each call took (seconds)."""

    def __init__(self, function):
        self.function, self.times = function, []

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.function(*args, **kwargs)
        finally:
            self.times.append(time.perf_counter() - start)


def percentiles(times) -> str:
    """p50 and p95 of durations in seconds, in milliseconds, as one line."""
    ms = 1e3 * np.asarray(times)
    return f"p50 {np.percentile(ms, 50):6.1f} ms   p95 {np.percentile(ms, 95):6.1f} ms   (n={len(ms)})"


def main() -> int:
    """Run the benchmark and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("space", nargs="?", help="control space .npz (default: the built-in space)")
    parser.add_argument("--changes", type=int, default=50)
    args = parser.parse_args()

    addon = load_addon()
    live, nodes, plot, session = addon.live, addon.nodes, addon.plot, addon.session
    if args.space:
        path = Path(args.space)
    else:
        from perceptual_materials.core.space.build import default_space_path, load_or_build_default

        folder = Path(tempfile.gettempdir()) / "perceptual-materials-bench"
        folder.mkdir(exist_ok=True)
        load_or_build_default(folder, log=lambda m: print("  " + m))
        path = default_space_path(folder)
    started = time.perf_counter()
    loaded = session.load(path)
    print(f"space: {loaded.space.label}  (loaded with its baker in {time.perf_counter() - started:.1f} s)")

    material = bpy.data.materials.new("Bench")
    live.bind_space(material, loaded, 'FILE', str(path))
    props = material.perceptual
    image = nodes.lut_image(props.node_group)

    from perceptual_materials.core.edit import state as core_state  # the add-on's EditState solves with its edit

    solve = core_state.edit = Timed(core_state.edit)
    bake = loaded.baker = Timed(loaded.baker)
    texture = live.nodes.ensure_lut_node_group = Timed(nodes.ensure_lut_node_group)

    rng = np.random.default_rng(0)
    attributes = loaded.space.attributes
    parts = {"solve": [], "bake": [], "texture write": []}
    total, plots, reached = [], [], 0
    for i in range(args.changes):
        if i % 10 == 0:  # restart now and then, so the edits stay away from the hull's corners
            names = loaded.space.library_names
            live.start_from_library(material, loaded, names[rng.integers(len(names))])
        name = attributes[rng.integers(len(attributes))]
        target = float(np.clip(getattr(props, name) + rng.choice([-1, 1]) * rng.uniform(0.05, 0.2), 0.0, 1.0))
        for timed in (solve, bake, texture):
            timed.times.clear()
        before = nodes.lut_pixels(image)
        start = time.perf_counter()
        setattr(props, name, target)
        live.flush(with_plot=False)
        after = nodes.lut_pixels(image)
        total.append(time.perf_counter() - start)
        for key, timed in zip(parts, (solve, bake, texture), strict=True):
            parts[key].append(sum(timed.times))
        reached += props.reached
        if np.array_equal(before, after):
            print(f"  warning: change {i} ({name} -> {target:.2f}) left the pixels unchanged")
        start = time.perf_counter()
        plot.flush()
        plots.append(time.perf_counter() - start)

    print(f"{args.changes} slider changes ({reached} reached their target), "
          f"{os.cpu_count()} CPUs, Blender {bpy.app.version_string}")
    print(f"  slider -> pixels : {percentiles(total)}")
    for key, times in parts.items():
        print(f"    {key:<15}: {percentiles(times)}")
    print(f"  slice plot       : {percentiles(plots)}  (on its own timer, after the material)")
    p50 = 1e3 * np.percentile(total, 50)
    print(f"target: p50 < 50 ms -> {'met' if p50 < 50 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
