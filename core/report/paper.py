"""An analysis report of a control space: the paper's Figs. 5, 6, 7, 8 and 11 as PNGs on one HTML page.

``python -m core report --out DIR [--space SPACE.npz]`` writes ``DIR/index.html`` and the figures:

- ``fig5_cv.png``: 5-fold CV MSE per attribute for 5, 10, 15, 20, 30 centres (best beta and ridge), and
  the mean over attributes against beta (best ridge) -- :func:`core.perception.functionals.cv_mse_grid` on the rated
  stimuli's coordinates and mean opinion scores (MOS). Table 1 of the paper is drawn for reference.
- ``fig6_slices.png``: 2-D slices alpha_1 - alpha_i of the normalised functionals through the median of
  the hull's points: rubber (1-2), bright (1-2), metallic (1-3, 1-4), plastic (1-5); outside the hull greyed.
- ``fig7_mean.png``, ``fig7_agreement.png``: per-cluster box plots over the MERL stimuli of each cluster:
  the MOS per attribute, and the agreement (variance of the participants' normalised ratings, (r - 1) / 4,
  of a stimulus, after the control-image screening, before outlier removal). Clusters follow MERL's names
  (tokens split at "-", trailing digits dropped), first rule that matches wins: *paint* (paint);
  *phenolic/acrylic* (phenolic, acrylic); *fabric* (fabric, felt); *plastic* (plastic, pvc, delrin, nylon,
  polyethylene, polyurethane, teflon); *metallic* (alum, aluminium, brass, bronze, chrome, chromium, steel,
  nickel, ss440, tungsten, gold, silver, copper); everything else is *other* (woods, stones, ceramics, rubbers).
- ``fig8_correlation.png``: Pearson correlation between attributes over the rated stimuli beside the
  paper's Fig. 8 (its lower triangle as printed in the text); the Pearson r between the two over the
  entries the text states (:data:`core.upstream.published.FIG8_PEARSON`) and over the whole printed triangle.
- ``fig11_paths.png``: edit paths: a few library materials, one attribute raised in equal slider steps,
  each state solved from the start as the sliders solve it (:func:`core.edit.state.slider_path`), the path
  drawn in the alpha_1 - alpha_2 slice through the start point.

Figures that need the human-rated data (MOS, the participants' ratings, the stimuli's coordinates) are
made only when it is available; with a saved space alone the page says what is missing and why, and
Figs. 7 and 8 fall back to the functionals' values over the space's library, labelled as such.
Matplotlib is used through its object API with the Agg canvas: no pyplot state is touched.

Never imports bpy.
"""

from __future__ import annotations

import html
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..figures import figure, save_png
from ..artifact import write_text_atomic
from ..space.control import ControlSpace, coordinates
from ..edit.state import slider_path
from ..perception.functionals import DEFAULT_BETAS, DEFAULT_RIDGES, cv_mse_grid
from ..upstream.published import FIG8_PEARSON, TABLE1_MSE, fig8_agreement
from ..perception.ratings import ATTRIBUTE_LABELS

FIG5_CENTERS = (5, 10, 15, 20, 30)
FIG6_SLICES = (("rubber", 1), ("bright", 1), ("metallic", 2), ("metallic", 3), ("plastic", 4))  # (attr, axis i - 1)
FIG11_EDITS = (("red-fabric2", "metallic"), ("blue-metallic-paint2", "rough"), ("pink-plastic", "ceramic"),
               ("yellow-paint", "metallic"))
CLUSTERS = (
    ("paint", ("paint",)),
    ("phenolic/acrylic", ("phenolic", "acrylic")),
    ("fabric", ("fabric", "felt")),
    ("plastic", ("plastic", "pvc", "delrin", "nylon", "polyethylene", "polyurethane", "teflon")),
    ("metallic", ("alum", "aluminium", "brass", "bronze", "chrome", "chromium", "steel", "nickel", "ss440",
                  "tungsten", "gold", "silver", "copper")),
)
CLUSTER_NAMES = tuple(name for name, _ in CLUSTERS) + ("other",)

# Fig. 8 of the paper, the lower triangle as its text prints it (rows and columns in ATTRIBUTES order; the
# printed header drops "Sharp. of refl." but the rows' lengths place every value).
_FIG8_ROWS = """
0.20
-0.29 -0.71
-0.01 0.51 -0.44
0.08 -0.06 0.01 0.00
0.10 0.67 -0.61 0.63 0.00
-0.16 -0.66 0.68 -0.57 0.08 -0.85
0.00 0.74 -0.69 0.61 -0.02 0.67 -0.68
0.02 -0.75 0.75 -0.58 0.12 -0.68 0.73 -0.91
0.08 -0.18 0.13 -0.10 0.19 -0.06 0.09 -0.19 0.29
0.01 0.61 -0.53 0.45 -0.02 0.56 -0.52 0.74 -0.74 -0.14
-0.04 -0.76 0.79 -0.58 0.07 -0.72 0.75 -0.88 0.92 0.23 -0.71
-0.06 -0.75 0.75 -0.57 0.10 -0.68 0.73 -0.89 0.91 0.21 -0.74 0.94
0.17 -0.02 0.05 -0.10 0.14 0.00 -0.01 -0.02 0.07 0.20 0.08 0.09 0.08
"""


def paper_fig8() -> np.ndarray:
    """The paper's Fig. 8 correlation matrix (14, 14) in ATTRIBUTES order, symmetric, diagonal 1."""
    rows = [list(map(float, line.split())) for line in _FIG8_ROWS.strip().splitlines()]
    m = np.eye(len(rows) + 1)
    for i, row in enumerate(rows, start=1):
        m[i, : len(row)] = row
        m[: len(row), i] = row
    return m


def cluster_of(name: str) -> str:
    """The MERL cluster of a material name by the rules of the module docstring (``"other"`` if none)."""
    tokens = {re.sub(r"\d+$", "", t) for t in name.lower().split("-")}
    for cluster, words in CLUSTERS:
        if tokens & set(words):
            return cluster
    return "other"


# ---------------------------------------------------------------------------------------------------------
# Rating data


@dataclass
class RatingData:
    """What the human-rated figures need: MOS table, stimuli's coordinates in the space, rating variance.

    ``positions`` (n, 5) and ``variance`` (n, n_attr) may be None when they cannot be had; ``notes``
    say why.
    """

    mos: object  # a core.perception.ratings.RatingsTable
    positions: np.ndarray | None = None
    variance: np.ndarray | None = None
    notes: list = field(default_factory=list)


def rating_variance(survey_dir, stimuli, attributes) -> np.ndarray:
    """Variance (n_stimuli, n_attr) of the normalised ratings ``(r - 1) / 4`` each stimulus received.

    Surveys are read as :func:`core.perception.ratings.compute_mos` reads them (complete surveys only, entries 1..11,
    participants failing the control image dropped); no outlier is removed, so this is the spread of
    opinions the paper's agreement plots show. Stimuli are names without ``.png``.
    """
    from ..perception.ratings import (
        CONTROL_ATTRIBUTES,
        CONTROL_FAIL_RATINGS,
        CONTROL_IMAGE,
        N_RATED_ENTRIES,
        N_SURVEY_ENTRIES,
    )

    row = {s: i for i, s in enumerate(stimuli)}
    sums = np.zeros((len(stimuli), len(attributes)))
    squares = np.zeros_like(sums)
    counts = np.zeros(len(stimuli))
    for path in sorted(Path(survey_dir).glob("*.json")):
        data = json.loads(path.read_text(encoding="utf-8-sig"))
        if not isinstance(data, dict) or any(str(k) not in data for k in range(1, N_SURVEY_ENTRIES + 1)):
            continue
        entries = [(data[str(k)]["image"].strip(), data[str(k)]["answers"]) for k in range(1, N_RATED_ENTRIES + 1)]
        if any(image == CONTROL_IMAGE and any(int(a[c]) in CONTROL_FAIL_RATINGS for c in CONTROL_ATTRIBUTES)
               for image, a in entries):
            continue
        for image, answers in entries:
            i = row.get(image[:-4] if image.lower().endswith(".png") else image)
            if i is not None:
                r = (np.array([int(answers[a]) for a in attributes], dtype=float) - 1.0) / 4.0
                sums[i] += r
                squares[i] += r * r
                counts[i] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = sums / counts[:, None]
        return np.maximum(squares / counts[:, None] - mean**2, 0.0)


def load_rating_data(root, space: ControlSpace) -> RatingData:
    """MOS, coordinates in ``space`` and rating variance of the rated stimuli from a data root with serrano2016."""
    from ..upstream.layout import Upstream
    from ..upstream.published import load_published_L
    from ..perception.ratings import ATTRIBUTES, mos_from_surveys
    from ..space.build import stimulus_positions

    upstream = Upstream(root)
    mos = mos_from_surveys(upstream.surveys_dir).subset(attributes=ATTRIBUTES)
    data = RatingData(mos)
    try:
        data.positions, _ = stimulus_positions(space.basis, mos.stimuli, load_published_L(upstream.serrano_dir))
    except (KeyError, ValueError) as exc:
        data.notes.append(f"the rated stimuli have no coordinates in this space ({exc}); its basis is not the "
                          "MERL one, so Fig. 5 cannot be fitted")
    data.variance = rating_variance(upstream.surveys_dir, mos.stimuli, ATTRIBUTES)
    return data


# ---------------------------------------------------------------------------------------------------------
# Figures


def _figure(width: float, height: float):
    return figure(width, height)


def _short(attribute: str) -> str:
    return ATTRIBUTE_LABELS.get(attribute, attribute).replace("-like", "").replace("Strength of reflections",
                                                                                  "Str. refl.").replace(
        "Sharpness of reflections", "Sharp. refl.").replace("Tint of reflections", "Tint refl.")


def fig_cv(path: Path, X, Y, attributes) -> str:
    """Fig. 5: CV MSE per attribute per number of centres, and mean CV MSE against beta; returns a caption."""
    fold = len(X) - -(-len(X) // 5)
    centres = [c for c in FIG5_CENTERS if c <= fold]
    grid, mse = cv_mse_grid(X, Y, DEFAULT_BETAS, DEFAULT_RIDGES, centres, cv=5, random_state=0)
    fig = _figure(12, 4.2)
    left, right = fig.subplots(1, 2, width_ratios=(1.6, 1))
    xs = np.arange(len(attributes))
    best = mse.min(axis=(1, 2))  # (n_c, m)
    for a, n_c in enumerate(grid["n_centers"]):
        left.plot(xs, best[a], marker="o", ms=3, label=f"{n_c} centres")
        right.plot(grid["beta"], mse[a].min(axis=1).mean(axis=-1), marker="o", ms=3, label=f"{n_c} centres")
    paper = [TABLE1_MSE.get(a, np.nan) for a in attributes]
    left.plot(xs, paper, "k*", ms=7, label="paper, Table 1")
    left.set_xticks(xs, [_short(a) for a in attributes], rotation=60, ha="right")
    left.set_ylabel("5-fold CV MSE")
    left.set_title("Fit error per attribute (best beta and ridge)")
    left.legend(fontsize=8)
    right.set_xscale("log")
    right.set_xlabel("beta (1 / coordinate units^2)")
    right.set_ylabel("mean CV MSE over attributes")
    right.set_title("Fit error against beta (best ridge)")
    save_png(fig, path, dpi=110)
    mean = best.mean(axis=1)
    return ("Fig. 5: 5-fold cross-validated MSE of the RBF functionals on the rated stimuli. Mean over attributes: "
            + ", ".join(f"{n} centres {m:.4f}" for n, m in zip(grid["n_centers"], mean))
            + f"; Table 1 of the paper: {np.nanmean(paper):.4f}.")


def fig_slices(path: Path, space: ControlSpace, n: int = 64) -> str:
    """Fig. 6: alpha_1 - alpha_i slices of normalised functionals through the median hull point."""
    points = space.hull.points_
    median = np.median(points, axis=0)
    slices = [(a, i) for a, i in FIG6_SLICES if a in space.attributes and i < points.shape[1]]
    fig = _figure(3.3 * len(slices), 3.3)
    axes = np.atleast_1d(fig.subplots(1, len(slices)))
    for ax, (attribute, i) in zip(axes, slices):
        lo, hi = points.min(axis=0), points.max(axis=0)
        pad = 0.05 * (hi - lo)
        u = np.linspace(lo[0] - pad[0], hi[0] + pad[0], n)
        v = np.linspace(lo[i] - pad[i], hi[i] + pad[i], n)
        U, V = np.meshgrid(u, v)
        X = np.tile(median, (U.size, 1))
        X[:, 0], X[:, i] = U.ravel(), V.ravel()
        values = space.attribute_values(X)[:, space.attributes.index(attribute)].reshape(U.shape)
        image = ax.pcolormesh(U, V, values, cmap="viridis", vmin=0, vmax=1, shading="auto")
        ax.contour(U, V, values, levels=8, colors="w", linewidths=0.5, alpha=0.7)
        outside = ~space.hull.contains(X).reshape(U.shape)
        ax.contourf(U, V, outside.astype(float), levels=[0.5, 1.5], colors="0.6", alpha=0.55)
        ax.scatter(points[:, 0], points[:, i], s=4, c="k", alpha=0.35)
        ax.set_xlabel("alpha_1 (L / 100)")
        ax.set_ylabel(f"alpha_{i + 1} (L / 100)")
        ax.set_title(f"{ATTRIBUTE_LABELS.get(attribute, attribute)}")
    fig.colorbar(image, ax=list(axes), shrink=0.8, label="attribute (sliders' scale)")
    save_png(fig, path, dpi=110)
    return ("Fig. 6: slices of the functionals (on the sliders' [0, 1] scale) through the median of the hull's "
            "points; grey: outside the hull (the functionals extrapolate there); dots: the hull's points projected.")


def _boxes(ax, groups, attributes, title, ylim):
    ax.boxplot([g for g in groups], whis=(0, 100), widths=0.6)
    ax.set_xticks(np.arange(1, len(attributes) + 1), [_short(a) for a in attributes], rotation=70, ha="right",
                  fontsize=7)
    ax.set_ylim(*ylim)
    ax.set_title(title, fontsize=10)


def fig_clusters(path_mean: Path, path_agreement: Path | None, names, scores, variance, attributes,
                 source: str, score_label: str = "mean score") -> str:
    """Fig. 7: per-cluster box plots of scores (n, m) and, when given, rating variance (n, m) over materials.

    ``score_label`` heads the score panels: "mean score" for ratings, something else for a model's values."""
    clusters = np.array([cluster_of(n) for n in names])
    present = [c for c in CLUSTER_NAMES if np.any(clusters == c)]
    for path, values, ylim, label in ((path_mean, scores, (0, 1), score_label),
                                      (path_agreement, variance, (0, 0.25), "agreement (variance)")):
        if path is None or values is None:
            continue
        fig = _figure(13, 7)
        axes = fig.subplots(2, 3).ravel()
        for ax, cluster in zip(axes, CLUSTER_NAMES):
            rows = values[clusters == cluster]
            if len(rows) == 0:
                ax.set_axis_off()
                ax.set_title(f"{cluster}: no materials", fontsize=10)
                continue
            _boxes(ax, rows.T, attributes, f"{cluster} ({len(rows)} materials): {label}", ylim)
        fig.suptitle(f"{label} per cluster\n{source}", fontsize=11)
        save_png(fig, path, dpi=100)
    counts = ", ".join(f"{c} {int(np.sum(clusters == c))}" for c in present)
    return (f"Fig. 7: box plots (whiskers at minimum and maximum) over the materials of each cluster ({counts}); "
            f"{source}.")


def fig_correlation(path: Path, corr: np.ndarray, attributes, source: str) -> tuple[str, dict]:
    """Fig. 8: our correlation matrix beside the paper's; returns caption and the agreement numbers."""
    from ..perception.ratings import ATTRIBUTES

    paper = paper_fig8()
    if tuple(attributes) != ATTRIBUTES:
        order = [ATTRIBUTES.index(a) for a in attributes]
        paper = paper[np.ix_(order, order)]
    r_stated, pairs = fig8_agreement(corr, attributes)
    lower = np.tril_indices(len(attributes), -1)
    r_all = float(np.corrcoef(corr[lower], paper[lower])[0, 1])
    fig = _figure(13, 6)
    axes = fig.subplots(1, 2)
    labels = [_short(a) for a in attributes]
    for ax, m, title in ((axes[0], corr, f"ours ({source})"), (axes[1], paper, "paper, Fig. 8")):
        image = ax.imshow(m, cmap="RdBu_r", vmin=-1, vmax=1)
        ax.set_xticks(range(len(labels)), labels, rotation=70, ha="right", fontsize=7)
        ax.set_yticks(range(len(labels)), labels, fontsize=7)
        for i, j in zip(*lower):
            ax.text(j, i, f"{m[i, j]:.2f}", ha="center", va="center", fontsize=5.5,
                    color="w" if abs(m[i, j]) > 0.6 else "k")
        ax.set_title(title)
    fig.colorbar(image, ax=list(axes), shrink=0.7, label="Pearson r")
    save_png(fig, path, dpi=110)
    numbers = {"pearson_r_stated_entries": r_stated, "n_stated": len(pairs), "pearson_r_all_entries": r_all,
               "n_all": len(lower[0]), "pairs": {k: {"ours": o, "paper": p} for k, (o, p) in pairs.items()}}
    caption = (f"Fig. 8: Pearson correlation between attributes ({source}). Agreement with the paper: "
               f"r = {r_stated:.4f} over the {len(pairs)} entries its text states, r = {r_all:.4f} over all "
               f"{len(lower[0])} printed entries.")
    return caption, numbers


def _edit_choices(space: ControlSpace, n: int = 4) -> list[tuple[str, str]]:
    chosen = [(m, a) for m, a in FIG11_EDITS if m in space.library_names and a in space.attributes]
    if len(chosen) >= 2:
        return chosen
    attributes = [a for a in ("metallic", "glossy", "bright", "rough") if a in space.attributes]
    attributes = attributes or list(space.attributes)
    idx = np.linspace(0, len(space.library_names) - 1, n).round().astype(int)
    return [(space.library_names[i], attributes[k % len(attributes)]) for k, i in enumerate(idx)]


def fig_paths(path: Path, space: ControlSpace, steps: int = 6, n: int = 50) -> str:
    """Fig. 11: paths of single-attribute edits in the alpha_1 - alpha_2 slice through each start point."""
    choices = _edit_choices(space)
    fig = _figure(3.4 * len(choices), 3.5)
    axes = np.atleast_1d(fig.subplots(1, len(choices)))
    points = space.hull.points_
    lo, hi = points.min(axis=0), points.max(axis=0)
    notes = []
    for ax, (material, attribute) in zip(axes, choices):
        lab0 = space.basis.to_lab(space.library_coefficients[space.library_index(material)])
        x0 = coordinates(lab0)
        k = space.attributes.index(attribute)
        v0 = float(space.attribute_values(x0)[k])
        targets = np.linspace(v0, v0 + 0.8 * (1.0 - v0), steps)
        # The slider's own states: each solved from the start, as the add-on solves them.
        path_x = np.array([x0] + [coordinates(o.lab) for o in slider_path(space, lab0, attribute, targets[1:])])
        reached = space.attribute_values(path_x)[:, k]
        u = np.linspace(lo[0], hi[0], n)
        v = np.linspace(lo[1], hi[1], n)
        U, V = np.meshgrid(u, v)
        X = np.tile(x0, (U.size, 1))
        X[:, 0], X[:, 1] = U.ravel(), V.ravel()
        values = space.attribute_values(X)[:, k].reshape(U.shape)
        ax.pcolormesh(U, V, values, cmap="viridis", vmin=0, vmax=1, shading="auto")
        ax.plot(path_x[:, 0], path_x[:, 1], "w-", lw=1.5)
        ax.scatter(path_x[:, 0], path_x[:, 1], c=reached, cmap="viridis", vmin=0, vmax=1, edgecolors="w", s=36,
                   zorder=3)
        ax.scatter(path_x[:1, 0], path_x[:1, 1], marker="s", facecolors="none", edgecolors="r", s=80, zorder=4)
        ax.set_title(f"{material}\n{ATTRIBUTE_LABELS.get(attribute, attribute)} {v0:.2f} -> {reached[-1]:.2f}",
                     fontsize=9)
        ax.set_xlabel("alpha_1 (L / 100)")
        ax.set_ylabel("alpha_2 (L / 100)")
        notes.append(f"{material}: {attribute} {v0:.2f} -> {reached[-1]:.2f}")
    save_png(fig, path, dpi=110)
    return ("Fig. 11: edit paths, one attribute raised in equal slider steps, each state solved from the start as "
            "the sliders solve it "
            "(red square: start). Background: the attribute in the alpha_1 - alpha_2 slice through the start point "
            "(later points also move in alpha_3..alpha_5, so it is indicative). " + "; ".join(notes) + ".")


# ---------------------------------------------------------------------------------------------------------
# The page


@dataclass
class Report:
    """What :func:`build_report` wrote: the page, figures (file, caption), missing parts, Fig. 8 numbers."""

    index: Path
    figures: list
    missing: list
    fig8: dict | None


def build_report(out_dir, space: ControlSpace, data: RatingData | None = None, log=None) -> Report:
    """Write ``out_dir/index.html`` and the figures for ``space``; ``data`` enables the human-rated figures."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    say = log or (lambda message: None)
    figures, missing, fig8 = [], list(data.notes if data else []), None
    attributes = list(space.attributes)
    if data is None:
        missing.append("no rating data (MOS and the participants' ratings of Serrano et al. 2016): set "
                       "MATERIAL_APPEARANCE_DATA to a folder with serrano2016/ (or `python -m core fetch-data`)")

    if data is not None and data.positions is not None:
        say("Fig. 5: cross-validated fit error")
        caption = fig_cv(out / "fig5_cv.png", data.positions, data.mos.scores, data.mos.attributes)
        figures.append(("fig5_cv.png", caption))
    else:
        missing.append("Fig. 5 (fit error against centres and beta) needs the rated stimuli's MOS and their "
                       "coordinates in this space; a space stores its functionals, not the scores they were fitted to")
    say("Fig. 6: slices of the functionals")
    figures.append(("fig6_slices.png", fig_slices(out / "fig6_slices.png", space)))

    say("Fig. 7: clusters")
    if data is not None:
        merl = [i for i, s in enumerate(data.mos.stimuli) if s.endswith("_5PCs")]
        names = [data.mos.stimuli[i][: -len("_5PCs")] for i in merl]
        variance = None if data.variance is None else data.variance[merl]
        caption = fig_clusters(out / "fig7_mean.png", out / "fig7_agreement.png", names, data.mos.scores[merl],
                               variance, data.mos.attributes, "MOS of the rated MERL stimuli")
        figures.append(("fig7_mean.png", caption))
        if variance is not None:
            figures.append(("fig7_agreement.png", "Fig. 7 (right): agreement, the variance of the normalised ratings "
                                                  "per stimulus (0 = every participant agreed)."))
    else:
        # Measured materials only (the basis's training set) when the library has them: extensions have no
        # MERL names and would all land in "other".
        measured = [i for i, n in enumerate(space.library_names) if n in set(space.basis.training_names_)]
        rows = measured or list(range(len(space.library_names)))
        x = coordinates(space.basis.to_lab(space.library_coefficients[rows]))
        library = "the library materials the basis was learned from" if measured else "the library"
        caption = fig_clusters(out / "fig7_mean.png", None, [space.library_names[i] for i in rows],
                               space.attribute_values(x), None, attributes,
                               f"the functionals' values (sliders' scale) over {library} of the space "
                               f"{space.label}", score_label="functionals' value")
        figures.append(("fig7_mean.png", caption))
        missing.append("Fig. 7 agreement plots need the participants' individual ratings; the mean-score plots "
                       "show the functionals' values over the space's library instead of MOS")

    say("Fig. 8: attribute correlation")
    if data is not None:
        from ..perception.ratings import attribute_correlation

        corr, source, corr_attributes = attribute_correlation(data.mos), "MOS of the rated stimuli", data.mos.attributes
    else:
        x = space.library_coordinates
        corr = np.corrcoef(space.mos_values(x), rowvar=False)
        source = f"functionals over the library, trained on {space.score_kind} scores"
        corr_attributes = attributes
        missing.append("Fig. 8 is computed from the functionals' values over the space's library, not from MOS")
    if all(a in corr_attributes for pair in FIG8_PEARSON for a in pair):
        caption, fig8 = fig_correlation(out / "fig8_correlation.png", corr, corr_attributes, source)
        figures.append(("fig8_correlation.png", caption))
    else:
        missing.append("Fig. 8 needs all 14 attributes of the paper")

    say("Fig. 11: edit paths")
    figures.append(("fig11_paths.png", fig_paths(out / "fig11_paths.png", space)))
    index = out / "index.html"
    write_text_atomic(index, _page(space, figures, missing, fig8))
    return Report(index, figures, missing, fig8)


def _page(space: ControlSpace, figures, missing, fig8) -> str:
    e = html.escape
    parts = ["<!DOCTYPE html>", "<html><head><meta charset='utf-8'><title>Control space report</title>",
             "<style>body{font-family:sans-serif;max-width:1400px;margin:2em auto;padding:0 1em}"
             "img{max-width:100%;border:1px solid #ccc}.missing{background:#fff3cd;border:1px solid #e0c060;"
             "padding:.5em 1em}td,th{padding:2px 8px;text-align:right}</style></head><body>",
             f"<h1>Analysis of {e(space.label)}</h1>",
             f"<p>Scores: <b>{e(space.score_kind)}</b>. Attributes: {e(', '.join(space.attributes))}. "
             f"Library: {len(space.library_names)} materials; hull: {len(space.hull.vertices_)} vertices.</p>"]
    if missing:
        parts.append("<div class='missing'><h2>Missing or substituted</h2><ul>"
                     + "".join(f"<li>{e(m)}</li>" for m in missing) + "</ul></div>")
    for name, caption in figures:
        parts.append(f"<figure><img src='{e(name)}' alt='{e(name)}'><figcaption>{e(caption)}</figcaption></figure>")
    if fig8:
        parts.append("<h2>Fig. 8 entries the paper states</h2><table><tr><th>pair</th><th>ours</th><th>paper</th></tr>"
                     + "".join(f"<tr><td>{e(k)}</td><td>{v['ours']:+.3f}</td><td>{v['paper']:+.2f}</td></tr>"
                               for k, v in fig8["pairs"].items())
                     + f"</table><p>Pearson r over these {fig8['n_stated']} entries: "
                       f"<b>{fig8['pearson_r_stated_entries']:.4f}</b>; over all {fig8['n_all']} printed entries: "
                       f"<b>{fig8['pearson_r_all_entries']:.4f}</b>.</p>")
    parts.append("</body></html>")
    return "\n".join(parts)
