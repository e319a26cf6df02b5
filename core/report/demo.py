"""The headless demo: ``python -m core demo --out DIR [--seed 2016] [--quick]``.

It needs no network and no data directory. It builds a 5-component log-relative PC space
(:class:`core.space.pca.PCSpace`) from the procedural analytic library of :mod:`core.brdf.library`, then writes to
``DIR`` (created if missing; every file written atomically):

- ``summary.json``: ``{"kind": "demo-summary", "format_version": 1, ...}`` with the library, the
  explained variance, per-material CIELab coordinates of the five components, reconstruction errors
  and timings, labelled as built from analytic materials (not measured, not human-rated).
- ``explained_variance.png``, ``components.png``, ``coordinates.png``, ``reconstruction.png``.

Because the space is learned from analytic stand-ins rather than the MERL measurements, its axes and
coordinates are *not* the paper's; the demo shows the pipeline, not the published results.

Cells: the basis cells of :func:`core.space.pca.basis_cells` (both elevations below 87 degrees), thinned in
phi_d by :data:`PHI_STRIDE` (every 2nd phi_d column, i.e. 2-degree steps; :data:`QUICK_PHI_STRIDE` = 6
with ``--quick``). Isotropic analytic BRDFs vary smoothly in phi_d: with the default library the
explained-variance ratios agree with the unthinned grid to four decimals, at under half the time.
Both strides divide 90, so the phi_d = 90 degree slice that the plots show is always kept.
"""

from __future__ import annotations

import json
import platform
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from .. import __version__
from ..artifact import write_text_atomic
from ..brdf.colour import RGB_TO_XYZ
from ..brdf.grid import N_PHI_D, N_THETA_D, N_THETA_H
from ..brdf.library import FAMILIES, evaluate_at_cells, procedural_library
from ..figures import figure, save_png
from ..space.pca import MAX_ANGLE_DEG, PCSpace, basis_cells

KIND = "demo-summary"
FORMAT_VERSION = 1
N_COMPONENTS = PCSpace().n_components  # the basis's own default (the paper's five), not a second constant
PHI_STRIDE = 2
QUICK_PHI_STRIDE = 6
QUICK_PER_FAMILY = 3
SLICE_PHI_D_INDEX = 90  # phi_d = 90 degrees: the index-90 column of MERL's 1-degree phi_d steps
assert SLICE_PHI_D_INDEX % PHI_STRIDE == 0 and SLICE_PHI_D_INDEX % QUICK_PHI_STRIDE == 0

PLOTS = ("explained_variance.png", "components.png", "coordinates.png", "reconstruction.png")

DATA_LABEL = {
    "data_source": "analytic",
    "measured": False,
    "human_rated": False,
    "text": (
        "This space is built from procedurally generated ANALYTIC materials (core.brdf.library), not from "
        "measured BRDFs and not from human ratings; its axes and coordinates are not those of "
        "Serrano et al. 2016."
    ),
}

# Families whose first member is shown in the reconstruction figure: one of each broad behaviour.
_RECONSTRUCTION_FAMILIES = ("metal", "plastic", "fabric", "metallic-paint")
_LUMINANCE = RGB_TO_XYZ[1]  # Y of linear RGB, to show one number per cell


def _log(message: str) -> None:
    print(f"[demo] {message}", file=sys.stderr, flush=True)


def demo_cells(phi_stride: int = PHI_STRIDE) -> np.ndarray:
    """Flat MERL indices the demo's basis uses: the basis cells with phi_d index divisible by ``phi_stride``."""
    cells = basis_cells()
    return cells[(cells % N_PHI_D) % phi_stride == 0]


# --------------------------------------------------------------------------------------------------
# Slices and errors


def slice_image(values: np.ndarray, cells: np.ndarray, phi_index: int = SLICE_PHI_D_INDEX) -> np.ndarray:
    """A (90, 90) theta_h x theta_d image of per-cell ``values`` (N,) at the phi_d index ``phi_index``.

    Cells missing from ``cells`` (grazing configurations outside the basis) are NaN, which the plots
    leave blank.
    """
    image = np.full((N_THETA_H, N_THETA_D), np.nan)
    on_slice = cells % N_PHI_D == phi_index
    i_theta = cells[on_slice] // N_PHI_D
    image[i_theta // N_THETA_D, i_theta % N_THETA_D] = values[on_slice]
    return image


def relative_rmse(original: np.ndarray, reconstruction: np.ndarray, cos_weight: np.ndarray) -> float:
    """``||c (rec - orig)|| / ||c orig||`` over cells and channels, with c = cos_i cos_o per cell (N,).

    Values (N, 3) in 1/sr. Weighting by the cosines measures error in reflected radiance rather than
    in the BRDF, whose 1/cos growth near grazing would otherwise dominate (and is what the
    log-relative mapping itself weights by).
    """
    c = cos_weight[:, None].astype(np.float64)
    diff = c * (reconstruction.astype(np.float64) - original)
    return float(np.linalg.norm(diff) / max(np.linalg.norm(c * original), 1e-300))


# --------------------------------------------------------------------------------------------------
# Plots (matplotlib's object API on an Agg canvas: no display, no global pyplot state)


def _figure(width: float, height: float):
    return figure(width, height, dpi=110)


def _angle_axes(ax) -> None:
    """Label a (theta_h, theta_d) index image with degrees; theta_h keeps MERL's square-root spacing."""
    td_deg = np.array([0, 15, 30, 45, 60, 75, 90])
    ax.set_xticks(td_deg / 90.0 * N_THETA_D - 0.5, [f"{d}" for d in td_deg])
    th_deg = np.array([0, 1, 5, 10, 20, 40, 60, 90])
    ax.set_yticks(np.sqrt(th_deg / 90.0) * N_THETA_H - 0.5, [f"{d}" for d in th_deg])
    ax.set_xlabel("theta_d (degrees)")
    ax.set_ylabel("theta_h (degrees, sqrt spacing)")


def _imshow(ax, image, **kwargs):
    return ax.imshow(image, origin="lower", aspect="auto", interpolation="nearest",
                     extent=(-0.5, N_THETA_D - 0.5, -0.5, N_THETA_H - 0.5), **kwargs)


def plot_explained_variance(space: PCSpace, n_materials: int, path: Path) -> None:
    """Bar chart of each component's explained-variance ratio (%) with the cumulative ratio."""
    ratio = 100.0 * np.asarray(space.explained_variance_ratio_)
    k = np.arange(1, len(ratio) + 1)
    fig = _figure(6.4, 4.2)
    ax = fig.add_subplot()
    bars = ax.bar(k, ratio, color="tab:blue", label="per component")
    ax.bar_label(bars, fmt="%.1f%%", fontsize=8)
    ax.plot(k, np.cumsum(ratio), "o-", color="tab:orange", label="cumulative")
    for x, y in zip(k[1:], np.cumsum(ratio)[1:]):  # the first would print over its own bar's label
        ax.annotate(f"{y:.1f}%", (x, y), textcoords="offset points", xytext=(0, 6), ha="center", fontsize=8)
    ax.set_xticks(k, [f"PC{i}" for i in k])
    ax.set_ylim(0, 109)
    ax.set_xlabel("principal component")
    ax.set_ylabel("explained variance (% of total)")
    ax.set_title(f"Explained variance, log-relative PCA\n({n_materials} analytic materials, not measured data)",
                 fontsize=10)
    ax.legend(loc="center right")
    ax.grid(axis="y", alpha=0.3)
    save_png(fig, path)


def plot_components(space: PCSpace, path: Path) -> None:
    """Each component's loadings (log-relative units) as a theta_h x theta_d image at phi_d = 90 degrees."""
    fig = _figure(3.3 * space.n_components, 3.6)
    axes = fig.subplots(1, space.n_components, squeeze=False)[0]
    for k, ax in enumerate(axes):
        image = slice_image(space.components_[:, k].astype(np.float64), space.cells_)
        limit = float(np.nanmax(np.abs(image))) or 1.0
        im = _imshow(ax, image, cmap="RdBu_r", vmin=-limit, vmax=limit)
        fig.colorbar(im, ax=ax, shrink=0.85, label="loading (log-relative)")
        ax.set_title(f"PC{k + 1} ({100 * space.explained_variance_ratio_[k]:.1f}% of variance)", fontsize=10)
        _angle_axes(ax)
        if k:
            ax.set_ylabel("")
    fig.suptitle("Principal components at phi_d = 90 degrees (analytic library; blank: grazing, outside the basis)",
                 fontsize=11)
    save_png(fig, path)


def plot_coordinates(lab: np.ndarray, families: list[str], path: Path) -> None:
    """Scatter of the materials' L coordinates, L1 against L2..L5, coloured by family."""
    fig = _figure(10.5, 8.0)
    axes = fig.subplots(2, 2).ravel()
    colours = {f: f"C{i}" for i, f in enumerate(FAMILIES)}
    fam = np.array(families)
    for ax, k in zip(axes, range(1, lab.shape[1])):
        for f in FAMILIES:
            mask = fam == f
            if mask.any():
                ax.scatter(lab[mask, 0, 0], lab[mask, k, 0], s=22, color=colours[f], label=f,
                           edgecolors="black", linewidths=0.3)
        ax.set_xlabel("L1 (lightness of PC1 coefficients)")
        ax.set_ylabel(f"L{k + 1} (lightness of PC{k + 1} coefficients)")
        ax.set_title(f"L1 vs L{k + 1}", fontsize=10)
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right center", title="family")
    fig.suptitle(f"Material coordinates in the PC space ({len(families)} analytic materials; not the paper's axes)",
                 fontsize=11)
    save_png(fig, path)


def plot_reconstruction(samples: list[dict], cells: np.ndarray, path: Path) -> None:
    """For each sample: original vs 5-PC reconstruction, log10 luminance at phi_d = 90 degrees, shared scale."""
    fig = _figure(9.0, 3.3 * len(samples))
    axes = fig.subplots(len(samples), 2, squeeze=False)
    for row, sample in zip(axes, samples):
        images = [slice_image(np.log10(np.maximum(v @ _LUMINANCE, 1e-4)), cells)
                  for v in (sample["original"], sample["reconstruction"])]
        lo = min(np.nanmin(i) for i in images)
        hi = max(np.nanmax(i) for i in images)
        titles = ("original (analytic)", f"{N_COMPONENTS}-PC reconstruction, rel. RMSE {sample['rmse']:.3f}")
        for ax, image, what in zip(row, images, titles):
            im = _imshow(ax, image, cmap="magma", vmin=lo, vmax=hi)
            ax.set_title(f"{sample['name']}: {what}", fontsize=9)
            _angle_axes(ax)
        fig.colorbar(im, ax=list(row), shrink=0.9, label="log10 luminance (1/sr; floor 1e-4)")
    fig.suptitle("Original vs reconstruction at phi_d = 90 degrees (rel. RMSE of cosine-weighted reflectance)",
                 fontsize=11)
    save_png(fig, path)


# --------------------------------------------------------------------------------------------------
# The run


def run_demo(out: str | Path, seed: int = 2016, quick: bool = False) -> dict:
    """Build the analytic PC space, write ``summary.json`` and the PNG plots into ``out``; return the summary.

    ``quick`` uses :data:`QUICK_PER_FAMILY` materials per family and phi_d stride
    :data:`QUICK_PHI_STRIDE` (for tests; a few seconds). Progress goes to stderr.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{out} exists and is not a directory; pass a folder for --out")
    out.mkdir(parents=True, exist_ok=True)
    timings = {}
    t_start = t0 = time.perf_counter()

    library = procedural_library(seed, QUICK_PER_FAMILY if quick else None)
    stride = QUICK_PHI_STRIDE if quick else PHI_STRIDE
    cells = demo_cells(stride)
    timings["library_s"] = time.perf_counter() - t0
    _log(f"library: {len(library)} analytic materials in {len(set(m.family for m in library))} families")

    t0 = time.perf_counter()
    _log(f"evaluating them at {len(cells)} MERL cells (phi_d stride {stride})")
    values = evaluate_at_cells(library, cells)
    timings["tabulate_s"] = time.perf_counter() - t0
    _log(f"  {values.nbytes / 2**20:.0f} MiB in {timings['tabulate_s']:.1f} s")

    t0 = time.perf_counter()
    _log(f"fitting a {N_COMPONENTS}-component log-relative PCA")
    names = [m.name for m in library]
    provenance = {"source": "core.brdf.library procedural analytic materials", **DATA_LABEL, "seed": seed,
                  "phi_stride": stride}
    space = PCSpace(n_components=N_COMPONENTS).fit(values, cells, names=names, provenance=provenance)
    timings["fit_s"] = time.perf_counter() - t0
    _log(f"  explained variance {100 * space.explained_variance_ratio_.sum():.1f}% in {timings['fit_s']:.1f} s")

    t0 = time.perf_counter()
    lab = space.to_lab(space.training_coefficients_)  # (n, K, 3): L, a, b per component
    rmse = [relative_rmse(values[i], space.reconstruct_cells(space.training_coefficients_[i]), space.cos_weight_)
            for i in range(len(library))]
    timings["reconstruct_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    _log("plotting")
    families = [m.family for m in library]
    plot_explained_variance(space, len(library), out / PLOTS[0])
    plot_components(space, out / PLOTS[1])
    plot_coordinates(lab, families, out / PLOTS[2])
    picks = [families.index(f) for f in _RECONSTRUCTION_FAMILIES if f in families] or list(range(4))
    samples = [{"name": names[i], "original": values[i], "rmse": rmse[i],
                "reconstruction": space.reconstruct_cells(space.training_coefficients_[i])} for i in picks[:4]]
    plot_reconstruction(samples, cells, out / PLOTS[3])
    timings["plots_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_start

    summary = {
        "kind": KIND,
        "format_version": FORMAT_VERSION,
        **DATA_LABEL,
        "seed": seed,
        "quick": bool(quick),
        "library": {
            "size": len(library),
            "families": dict(Counter(families)),
        },
        "basis": {
            "n_components": N_COMPONENTS,
            "n_cells": int(len(cells)),
            "max_angle_deg": MAX_ANGLE_DEG,
            "phi_stride": stride,
            "explained_variance_ratio": [float(r) for r in space.explained_variance_ratio_],
            "fingerprint": space.fingerprint(),
        },
        "coordinates": "per-component CIELab of the RGB coefficient triples (PCSpace.to_lab; L not divided by 100)",
        "relative_rmse": "||c (rec - orig)|| / ||c orig|| at the basis cells, c = cos_i cos_o",
        "materials": [
            {"name": m.name, "family": m.family, "L": _floats(lab[i, :, 0]), "a": _floats(lab[i, :, 1]),
             "b": _floats(lab[i, :, 2]), "relative_rmse": round(rmse[i], 5), "params": m.params}
            for i, m in enumerate(library)
        ],
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
        "files": ["summary.json", *PLOTS],
        "software": {"core": __version__, "numpy": np.__version__, "python": platform.python_version()},
    }
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    _log(f"done in {timings['total_s']:.1f} s")
    return summary


def _floats(a) -> list[float]:
    return [round(float(x), 4) for x in a]
