#!/usr/bin/env python3
# SPDX-License-Identifier: GPL-3.0-or-later
"""The lookup node group in EEVEE against Cycles: a small frame of baked materials, and where the gap comes from.

Run with the Python that has the ``bpy`` wheel (no Blender executable needed)::

    .venv/bin/python benchmarks/bench_eevee.py SPACE.npz [--materials A B ...] [--size 48] [--samples 64]

For each material of the space's library (default: three spread over it) the BRDF is baked into the
add-on's lookup node group (:mod:`addon.nodes`, as live editing does) and the reference scene of
:mod:`addon.render_scene` (a sphere under a bundled HDRI) is rendered with Cycles and with EEVEE
(``BLENDER_EEVEE`` in Blender 5.0, ``BLENDER_EEVEE_NEXT`` in 4.2-4.5). The same two renders of a plain
Principled BSDF with the same engines separate the engines' own difference from the node group's: if a
Principled material differs between EEVEE and Cycles as much as the baked one does, the gap is EEVEE's
lighting (its world light probe: spherical-harmonic diffuse and prefiltered, split-sum glossy
reflections, no per-sample ray tracing), not the lookup texture. A second Cycles render with another
seed gives the noise floor of the comparison. Prints the mean CIEDE2000 over the sphere (silhouette
pixels dropped) of each pair, and the render times.

Headless, EEVEE needs an OpenGL (EGL) context: with a GPU driver it renders in seconds; on CPU only
through Mesa's software rasteriser, whose shader compilation can take minutes. Exit code 2 with a one-line
reason when EEVEE cannot render here.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tools"))
# The same import of the repository as the package Blender loads as the validation jobs use.
from validate_blender import _load_package  # noqa: E402


def eevee_engine(bpy) -> str | None:
    """The EEVEE identifier of this Blender: ``BLENDER_EEVEE_NEXT`` (4.2-4.5) or ``BLENDER_EEVEE`` (5.0), else None."""
    items = {e.identifier for e in bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items}
    return next((e for e in ("BLENDER_EEVEE_NEXT", "BLENDER_EEVEE") if e in items), None)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("space", type=Path, help="control space .npz (e.g. the built-in space)")
    parser.add_argument("--materials", nargs="*", help="library materials (default: three spread over it)")
    parser.add_argument("--size", type=int, default=48, help="frame width and height in pixels")
    parser.add_argument("--samples", type=int, default=64, help="EEVEE samples per pixel")
    parser.add_argument("--cycles-samples", type=int, default=512,
                        help="Cycles samples per pixel (the reference: its noise floor is printed)")
    parser.add_argument("--hdri", default="courtyard", help="bundled HDRI (stem of a file in studiolights/world)")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    parser.add_argument("--no-plain", action="store_true", help="skip the plain Diffuse / Glossy BSDF comparison")
    args = parser.parse_args(argv)

    import bpy
    import numpy as np

    _load_package()
    from perceptual_materials.addon import nodes, render_scene
    from perceptual_materials.core.render import hdri, imagediff
    from perceptual_materials.core.bake.lobes import CoefficientBaker
    from perceptual_materials.core.space.control import ControlSpace
    from perceptual_materials.core.render.reference import Camera, trace

    engine = eevee_engine(bpy)
    if engine is None:
        print(f"error: this Blender ({bpy.app.version_string}) has no EEVEE engine")
        return 2
    space = ControlSpace.load(args.space)
    names = args.materials or [space.library_names[i] for i in np.linspace(0, len(space.library_names) - 1, 3).astype(int)]
    hdris = {p.stem: p for p in hdri.bundled_hdris()}
    if args.hdri not in hdris:
        print(f"error: --hdri {args.hdri!r}: not one of the bundled {sorted(hdris)}")
        return 2
    baker = CoefficientBaker(space.basis)
    scene = render_scene.build_scene(hdris[args.hdri], resolution=args.size, samples=args.cycles_samples)
    obj = render_scene.scene_object(scene)
    mask = None
    rows = []

    def both(material):
        nonlocal mask
        render_scene.assign_material(obj, material)
        out = {}
        for label, eng in (("cycles", "CYCLES"), ("eevee", engine)):
            scene.render.engine = eng
            if eng != "CYCLES":
                eevee = scene.eevee
                eevee.taa_render_samples = args.samples
            t = time.perf_counter()
            out[label] = render_scene.render_to_array(scene)
            out[label + "_s"] = time.perf_counter() - t
        if mask is None:  # the sphere as the numpy camera sees it (the scene's camera), silhouette dropped
            mask = imagediff.erode(trace(Camera(width=args.size, height=args.size), "sphere")[0], 2)
        de = imagediff.summary(imagediff.ciede2000(out["cycles"], out["eevee"], mask), mask)["mean"]
        # Cycles against itself with another noise seed: the part of the gap that is sampling noise.
        scene.render.engine = "CYCLES"
        scene.cycles.seed = 1
        again = render_scene.render_to_array(scene)
        scene.cycles.seed = 0
        noise = imagediff.summary(imagediff.ciede2000(out["cycles"], again, mask), mask)["mean"]
        return de, noise, out["cycles_s"], out["eevee_s"]

    print(f"Blender {bpy.app.version_string}, {engine} ({args.samples} samples) vs CYCLES ({args.cycles_samples} "
          f"samples), {args.size}x{args.size}, HDRI {args.hdri}")
    for name in names:
        bake = baker(space.library_coefficients[space.library_index(name)])
        group = nodes.ensure_lut_node_group(bake, f"PM {name}")
        material = bpy.data.materials.new(f"baked {name}")
        nodes.assign_to_material(material, group)
        de, noise, tc, te = both(material)
        rows.append({"material": name, "kind": "baked", "mean_ciede2000": de, "cycles_noise": noise,
                     "cycles_s": tc, "eevee_s": te})
        print(f"baked {name:28s} mean dE2000 EEVEE vs Cycles {de:5.2f}, Cycles vs Cycles (noise) {noise:5.2f}"
              f"   (Cycles {tc:.1f} s, EEVEE {te:.1f} s)")
    plain_materials = () if args.no_plain else (("diffuse", render_scene.diffuse_material((0.5, 0.5, 0.5))),
                                                 ("glossy r=0.3", render_scene.glossy_material(0.3)))
    for label, material in plain_materials:
        de, noise, tc, te = both(material)
        rows.append({"material": label, "kind": "plain BSDF", "mean_ciede2000": de, "cycles_noise": noise,
                     "cycles_s": tc, "eevee_s": te})
        print(f"plain {label:28s} mean dE2000 EEVEE vs Cycles {de:5.2f}, Cycles vs Cycles (noise) {noise:5.2f}"
              f"   (Cycles {tc:.1f} s, EEVEE {te:.1f} s)")
    baked = [r["mean_ciede2000"] for r in rows if r["kind"] == "baked"]
    plain = [r["mean_ciede2000"] for r in rows if r["kind"] != "baked"] or [float("nan")]
    print(f"baked: mean dE {np.mean(baked):.2f} (range {min(baked):.2f}-{max(baked):.2f}); plain BSDFs: "
          f"{np.mean(plain):.2f}. Where the baked gap matches the plain one, it is EEVEE's world lighting "
          "(light-probe approximation), not the lookup texture.")
    if args.json:
        args.json.write_text(json.dumps({"blender": bpy.app.version_string, "engine": engine, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
