"""Benchmark: from new PC coefficients to updated lookup-texture pixels, and how good the bake is.

    python benchmarks/bench_bake.py [--repeat 30] [--stride 61] [--quality N]
    MATERIAL_APPEARANCE_DATA=../shared/upstream python benchmarks/bench_bake.py   # the real basis (~15 s)

Without upstream data the PC space is a small synthetic one, fitted on analytic materials at all of the
basis cells (so reconstruction costs what it costs on the real basis). Prints, as medians over
``--repeat`` runs measured in this process: ``PCSpace.reconstruct_cells`` on the whole basis (the
reference), the live path ``CoefficientBaker.lut`` (reconstruct at the subsampled cells, fit, texture
pixels) and its parts, and their ratio. ``--quality N`` also bakes N materials (neural MERL
reconstructions with data, analytic ones without) and prints the bake's weighted relative error next to
the best single Principled BSDF's. No stored baselines.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.brdf import analytic
from core.upstream import store as data  # noqa: E402
from core.bake.lobes import (  # noqa: E402
    DEFAULT_STRIDE,
    BakeBasis,
    CoefficientBaker,
    bake_error,
    fit,
    fit_principled,
)
from core.brdf.grid import merl_grid  # noqa: E402
from core.bake.lut import lut_rgba  # noqa: E402
from core.space.pca import PCSpace, basis_cells  # noqa: E402
from core.upstream.layout import NBRDF, Upstream  # noqa: E402


def _median_ms(fn, repeat: int) -> float:
    fn()  # warm caches
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def _analytic_materials(seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    out = {}
    for i in range(6):
        out[f"plastic-{i}"] = analytic.plastic(rng.uniform(0.05, 0.8, 3), float(rng.uniform(0.003, 0.3)))
    for i, metal in enumerate(("gold", "silver", "copper", "aluminium")):
        alpha = float(rng.uniform(0.005, 0.3))
        out[f"{metal}-{i}"] = analytic.Microfacet("ggx", alpha, analytic.Conductor.metal(metal))
    for i in range(3):
        colour = rng.uniform(0.05, 0.7, 3)
        out[f"fabric-{i}"] = analytic.Lambertian(colour) + analytic.Sheen(colour, float(rng.uniform(0.3, 0.9)))
    return out


def synthetic_space() -> PCSpace:
    """A 5-component PC space fitted on analytic materials at every basis cell (~10 s)."""
    g = merl_grid()
    cells = basis_cells()
    values = np.stack([m.evaluate(g.wi[cells], g.wo[cells]) for m in _analytic_materials().values()])
    return PCSpace(n_components=5).fit(values.astype(np.float32), cells, names=list(_analytic_materials()))


def _blas_threads() -> str:
    try:
        from threadpoolctl import threadpool_info

        return ", ".join(f"{i['internal_api']} {i['num_threads']} threads" for i in threadpool_info()) or "unknown"
    except ImportError:
        return "unknown (threadpoolctl not installed)"


def _quality(n: int, stride: int) -> None:
    g = merl_grid()
    basis = BakeBasis(cells=basis_cells(), stride=stride)
    if os.environ.get(data.ENV_VAR):
        from core.brdf import neural as nbrdf

        folder = Upstream(data.resolve_data_dir((NBRDF,))).nbrdf_dir
        files = nbrdf.list_materials(folder)
        files = [files[i] for i in np.linspace(0, len(files) - 1, min(n, len(files))).astype(int)]
        items = [
            (f.stem, np.maximum(nbrdf.load(f).evaluate_half_diff(g.half[basis.cells], g.diff[basis.cells]), 0.0))
            for f in files
        ]
        source = "neural MERL reconstructions"
    else:
        materials = list(_analytic_materials().items())[:n]
        items = [(k, m.evaluate(g.wi[basis.cells], g.wo[basis.cells])) for k, m in materials]
        source = "analytic materials"
    print(f"\nweighted relative error (mu cos_i cos_o, as rendered), {source}, {basis.n_cells} cells:")
    print(f"  {'material':28s} {'bake':>7s} {'principled':>11s}")
    rows = []
    for name, values in items:
        values = np.asarray(values, dtype=np.float64)
        bake_err, _ = bake_error(fit(values, basis), values, basis)
        principled = fit_principled(values, basis)["relative_error"]
        rows.append((bake_err, principled))
        print(f"  {name:28s} {bake_err:7.3f} {principled:11.3f}")
    rows = np.array(rows)
    print(f"  {'median':28s} {np.median(rows[:, 0]):7.3f} {np.median(rows[:, 1]):11.3f}")
    print(f"  bake better on {int(np.sum(rows[:, 0] < rows[:, 1]))} of {len(rows)}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=30)
    parser.add_argument("--stride", type=int, default=DEFAULT_STRIDE)
    parser.add_argument(
        "--quality", type=int, default=0, metavar="N", help="also compare bake and Principled on N materials"
    )
    args = parser.parse_args()

    start = time.perf_counter()
    if os.environ.get(data.ENV_VAR):
        from core.space.basis import build_from_nbrdf

        space = build_from_nbrdf(Upstream(data.resolve_data_dir((NBRDF,))).nbrdf_dir)
        label = "real basis (100 neural MERL reconstructions)"
    else:
        space = synthetic_space()
        label = "synthetic basis (analytic materials)"
    t_space = time.perf_counter() - start
    start = time.perf_counter()
    baker = CoefficientBaker(space, stride=args.stride)
    t_basis = time.perf_counter() - start

    coefficients = space.training_coefficients_
    state = {"i": 0}

    def next_coefficients():
        # A slider drags the material between training materials: new coefficients every call.
        state["i"] += 1
        a, b = coefficients[state["i"] % len(coefficients)], coefficients[(state["i"] + 1) % len(coefficients)]
        t = (state["i"] % 7) / 7.0
        return (1 - t) * a + t * b

    c0 = next_coefficients()
    values = baker.space.reconstruct_cells(c0)
    bake = baker(c0)
    t_full = _median_ms(lambda: space.reconstruct_cells(next_coefficients()), args.repeat)
    t_live = _median_ms(lambda: baker.lut(next_coefficients()), args.repeat)
    t_sub = _median_ms(lambda: baker.space.reconstruct_cells(next_coefficients()), args.repeat)
    t_fit = _median_ms(lambda: fit(values, baker.basis), args.repeat)
    t_lut = _median_ms(lambda: lut_rgba(bake), args.repeat)

    basis = baker.basis
    print(f"{label}: {len(space.cells_)} cells, built in {t_space:.1f} s; BLAS: {_blas_threads()}")
    print(f"bake basis: {basis.n_lobes} GGX lobes {tuple(float(r) for r in basis.roughness)}, {basis.n_theta_o} bins, "
          f"stride {basis.stride} -> {basis.n_cells} cells, built in {t_basis:.2f} s")
    print(f"reconstruct_cells, whole basis (reference)  {t_full:8.2f} ms")
    print(f"coefficients -> LUT pixels (live path)      {t_live:8.2f} ms   ratio {t_live / t_full:5.2f} x reference")
    print(f"  reconstruct at the subsampled cells       {t_sub:8.2f} ms")
    print(f"  fit (moments + batched NNLS + errors)     {t_fit:8.2f} ms")
    print(f"  texture pixels                            {t_lut:8.3f} ms")
    # The subsample's price in accuracy: the same material baked from a 20x denser sample.
    dense = BakeBasis(cells=space.cells_, stride=3, roughness=basis.roughness, n_theta_o=basis.n_theta_o)
    table = np.zeros((1458000, 3), dtype=np.float32)
    table[space.cells_] = space.reconstruct_cells(c0)
    err_sub = bake_error(bake, table, dense)[0]
    err_dense = bake_error(fit(table, dense), table, dense)[0]
    print(f"rendered error on {dense.n_cells} cells: bake from the subsample {err_sub:.4f}, "
          f"from all of them {err_dense:.4f}")
    if args.quality:
        _quality(args.quality, args.stride)
    return 0


if __name__ == "__main__":
    sys.exit(main())
