"""Benchmark: the numpy reference of ``python -m core validate``, the old path beside the new one.

    python benchmarks/bench_reference.py --basis BASIS.npz [--materials 6] [--hdri studio courtyard]
    MATERIAL_APPEARANCE_DATA=../shared/upstream python benchmarks/bench_reference.py   # builds the basis (~15 s, 0.5 GB)

For each material, under the HDRIs, at the validation's resolution (64 x 64) and the material's quadrature level
(:func:`core.render.validate.reference_height`), renders what validate renders per (material, HDRI) -- the
reference (the tabulated BRDF, nearest MERL cell) and the bake by the same quadrature (the report's
``quadrature`` check) -- twice in this process:

- old: the quadrature as it was before the sweep was made lean (a frozen copy below, with
  :func:`core.brdf.grid.lookup` as the MERL BRDF), once per BRDF;
- new: :func:`core.render.validate.render_references`, both BRDFs and all HDRIs on one set of quadrature
  nodes (the BRDF values are computed once and shared by the HDRIs), as validate's workers run it.

Prints CPU seconds (``time.process_time``: this process only, so other programs on a shared machine
slow the wall clock but not these figures) of each, their ratio, and how far the images are apart (max
relative difference over the sphere and mean CIEDE2000, old vs new). No stored baselines.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.brdf import grid
from core.render import hdri
from core.render import imagediff  # noqa: E402
from core.render import reference as render_mod  # noqa: E402
from core.render import validate as v  # noqa: E402
from core.render.validate.quadrature import _directions, _frames, _Pyramid, _row_solid_angles  # noqa: E402,F401
from core.upstream.layout import NBRDF, Upstream  # noqa: E402

BASE_HEIGHT, CONE = v.BASE_HEIGHT, v.CONE


# The old path, frozen: core/render/validate.py's render_reference before the lean sweep (commit 8739afd).
def old_render_reference(
    brdf,
    env: np.ndarray,
    camera: render_mod.Camera | None = None,
    *,
    finest_height: int = 512,
    base_height: int = BASE_HEIGHT,
    cone: float = CONE,
    chunk_points: int = 256,
) -> render_mod.Render:
    """Render the sphere of :mod:`.render` with ``brdf`` under ``env`` by adaptive quadrature.

    The scene, camera conventions, background and output are those of :func:`.render.render` (sphere
    of radius 1 at the origin, world z-up, Cycles' equirectangular mapping, pixel centres); only the
    lighting sum differs: per surface point, the environment box-filtered to ``base_height`` rows is
    subdivided around the mirror direction of the view (see the module docstring) down to
    ``finest_height`` rows (a power-of-two multiple of ``base_height``; above the environment's own
    height the radiance is constant within its pixels). ``brdf``: ``f(wi, wo) -> (N, 3)`` in 1/sr in the
    local frame, or an object with ``evaluate``. Returns a :class:`.render.Render` (float32 image).
    """
    env = np.asarray(env, dtype=np.float64)
    if env.ndim != 3 or env.shape[2] != 3 or env.shape[1] != 2 * env.shape[0]:
        raise ValueError(f"env must be an equirectangular (H, 2H, 3) image, got shape {env.shape}")
    ratio = int(finest_height) // int(base_height)
    if finest_height < base_height or ratio * base_height != finest_height or ratio & (ratio - 1):
        raise ValueError(f"finest_height must be a power-of-two multiple of base_height, got {finest_height}")
    f = brdf.evaluate if hasattr(brdf, "evaluate") else brdf
    camera = render_mod.Camera() if camera is None else camera
    mask, normals, directions = render_mod.trace(camera)
    image = hdri.sample_bilinear(env, directions)
    pyramid = _Pyramid(env, base_height)
    n_all = normals[mask]
    wo_all = -directions[mask]
    out = np.zeros((len(n_all), 3))

    # The base level, shared by all points.
    h0 = int(base_height)
    rows0, cols0 = np.divmod(np.arange(h0 * 2 * h0), 2 * h0)
    dirs0 = _directions(rows0, cols0, h0)
    light0 = pyramid.radiance(rows0, cols0, h0) * _row_solid_angles(rows0, h0)[:, None]

    for start in range(0, len(n_all), chunk_points):  # a loop over chunks of points, vectorised inside
        n = n_all[start : start + chunk_points]
        wo = wo_all[start : start + chunk_points]
        size = len(n)
        t, b = _frames(n)
        frame = np.stack([t, b, n], axis=1)  # (P, 3, 3): rows are the local axes in world coordinates
        wo_local = np.einsum("pij,pj->pi", frame, wo)
        # The mirror direction of the view, in the local frame: (-x, -y, z) of wo.
        mirror_local = wo_local * np.array([-1.0, -1.0, 1.0])
        acc = np.zeros((size, 3))

        def add_leaves(p, wi_local, light):
            up = wi_local[:, 2] > 0.0
            if not up.any():
                return
            p, wi_local, light = p[up], wi_local[up], light[up]
            value = np.asarray(f(wi_local, wo_local[p]), dtype=np.float64)
            contrib = value * (light * wi_local[:, 2:3])
            for c in range(3):
                acc[:, c] += np.bincount(p, contrib[:, c], minlength=size)

        # Base level: the local coordinates of every (point, pixel) pair as three BLAS products.
        local0 = np.stack([t @ dirs0.T, b @ dirs0.T, n @ dirs0.T], axis=-1)  # (P, M0, 3)
        near = np.einsum("pmk,pk->pm", local0, mirror_local) > math.cos(min(cone * np.pi / h0, np.pi))
        if finest_height == h0:
            near[:] = False
        leaf_p, leaf_e = np.nonzero(~near & (local0[:, :, 2] > 0.0))
        add_leaves(leaf_p, local0[leaf_p, leaf_e], light0[leaf_e])
        p, e = np.nonzero(near)
        rows, cols = rows0[e], cols0[e]
        height = h0
        while p.size and height < finest_height:
            height *= 2
            # The 2 x 2 children of every subdivided pixel.
            p = np.repeat(p, 4)
            rows = 2 * np.repeat(rows, 4) + np.tile([0, 0, 1, 1], len(rows))
            cols = 2 * np.repeat(cols, 4) + np.tile([0, 1, 0, 1], len(cols))
            local = np.einsum("pij,pj->pi", frame[p], _directions(rows, cols, height))
            if height < finest_height:
                near = np.einsum("pk,pk->p", local, mirror_local[p]) > math.cos(cone * np.pi / height)
            else:
                near = np.zeros(len(p), dtype=bool)
            leaf = ~near
            light = pyramid.radiance(rows[leaf], cols[leaf], height) * _row_solid_angles(rows[leaf], height)[:, None]
            add_leaves(p[leaf], local[leaf], light)
            p, rows, cols = p[near], rows[near], cols[near]
        out[start : start + size] = acc
    image[mask] = out
    return render_mod.Render(image.astype(np.float32), mask, normals)




def _mean_de(a: render_mod.Render, b: render_mod.Render) -> float:
    mask = imagediff.erode(a.mask, 1)
    return imagediff.summary(imagediff.ciede2000(a.image, b.image, mask), mask)["mean"]


def _max_rel(a: render_mod.Render, b: render_mod.Render) -> float:
    x, y = a.image[a.mask].astype(np.float64), b.image[b.mask].astype(np.float64)
    return float(np.max(np.abs(x - y)) / max(np.max(np.abs(x)), 1e-30))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--basis", type=Path, help="a saved 5-component basis (.npz from build-basis)")
    parser.add_argument("--materials", default="6", help="N (spread over the list) or name,name,... (default 6)")
    parser.add_argument("--hdri", nargs="+", default=list(v.DEFAULT_HDRIS))
    parser.add_argument("--resolution", type=int, default=v.DEFAULT_RESOLUTION)
    parser.add_argument("--no-old", action="store_true", help="time the new path only")
    args = parser.parse_args(argv)

    from core.space.pca import PCSpace

    if args.basis is not None:
        space = PCSpace.load(args.basis)
    else:
        from core.upstream import store as data
        from core.space.basis import build_from_nbrdf

        space = build_from_nbrdf(Upstream(data.resolve_data_dir((NBRDF,))).nbrdf_dir)
    cases = v.merl_cases(space, v.select_materials(space.training_names_, args.materials))
    camera = render_mod.Camera(args.resolution, args.resolution)
    print(f"{'material':<26} {'H':>5} {'old cpu s':>10} {'new cpu s':>10} {'ratio':>6}  {'max rel diff':>12} {'dE old/new':>10}")
    total_old = total_new = 0.0
    envs = [hdri.read_exr(v.find_hdri(h)) for h in args.hdri]
    for case in cases:
        height = v.reference_height(case.bake)
        t0 = time.process_time()
        new = v.render_references([case.brdf, case.bake.evaluate], envs, camera, finest_height=height)
        new_cpu = time.process_time() - t0
        total_new += new_cpu
        if args.no_old:
            print(f"{case.name:<26} {height:5d} {'':>10} {new_cpu:10.2f}", flush=True)
            continue
        table = case.brdf.table
        diff = de = 0.0
        t0 = time.process_time()
        for env, (new_ref, new_bake) in zip(envs, new):
            old_ref = old_render_reference(lambda wi, wo: grid.lookup(table, wi, wo), env, camera,
                                           finest_height=height)
            old_bake = old_render_reference(case.bake.evaluate, env, camera, finest_height=height)
            diff = max(diff, _max_rel(old_ref, new_ref), _max_rel(old_bake, new_bake))
            de = max(de, _mean_de(old_ref, new_ref), _mean_de(old_bake, new_bake))
        old_cpu = time.process_time() - t0
        total_old += old_cpu
        print(f"{case.name:<26} {height:5d} {old_cpu:10.2f} {new_cpu:10.2f} {old_cpu / new_cpu:6.2f}  {diff:12.2e} "
              f"{de:10.2e}", flush=True)
    n = len(cases) * len(args.hdri)
    if not args.no_old:
        print(f"total over {n} (material, HDRI): old {total_old:.1f} CPU s, new {total_new:.1f} CPU s, "
              f"ratio {total_old / total_new:.2f}")
    else:
        print(f"total over {n} (material, HDRI): new {total_new:.1f} CPU s")
    print(f"(CPU seconds of this process; cpu_count {os.cpu_count()}, load average "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
