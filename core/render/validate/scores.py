"""Scores of the validation: CIEDE2000 of an image against its reference, and the summary of many.

A material's score is the mean per-pixel CIEDE2000 over the sphere's mask eroded by 1 px (one exposure,
from the reference); :func:`summarise` gives the median and 90th percentile of the scores of the bake and
the baseline and their ratio, and checks them against :data:`THRESHOLDS`.
"""

from __future__ import annotations

import numpy as np

from .. import imagediff
from .. import reference as render_mod

#: Thresholds on the per-material mean CIEDE2000 of the bake: median and 90th percentile at most these,
#: and the baseline's median at least ``ratio`` times the bake's.
THRESHOLDS = {"median": 2.0, "p90": 4.0, "ratio": 2.0}


# --------------------------------------------------------------------------------------------------
# Comparison and summary


def compare(reference: render_mod.Render, image: np.ndarray, erode_px: int = 1) -> tuple[dict, np.ndarray]:
    """CIEDE2000 of ``image`` (linear RGB (H, W, 3)) against a reference render, over its eroded mask.

    One exposure, from the reference (:func:`.imagediff.exposure_scale` over the mask), for both images.
    Returns ``(stats, de_map)``: :func:`.imagediff.summary` of the map (``mean``, ``median``, ``p95``,
    ``max``, ``n``) plus ``radiance_ratio`` (mean RGB of ``image`` over the reference's, per channel),
    and the map itself (H, W), NaN off the mask.
    """
    mask = imagediff.erode(reference.mask, erode_px)
    img = np.asarray(image, dtype=np.float64)
    de = imagediff.ciede2000(reference.image, img, mask)
    stats = imagediff.summary(de, mask)
    with np.errstate(invalid="ignore", divide="ignore"):
        ref_mean = reference.image[mask].mean(0) if mask.any() else np.full(3, np.nan)
        ratio = img[mask].mean(0) / ref_mean if mask.any() else np.full(3, np.nan)
    stats["radiance_ratio"] = [float(v) for v in ratio]
    return stats, de


def _percentiles(values) -> dict:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return {"n": 0, "median": float("nan"), "p90": float("nan"), "mean": float("nan"), "max": float("nan")}
    return {
        "n": int(v.size),
        "median": float(np.median(v)),
        "p90": float(np.percentile(v, 90)),
        "mean": float(v.mean()),
        "max": float(v.max()),
    }


def summarise(bake_scores, baseline_scores, thresholds: dict | None = None) -> dict:
    """Summary of per-material mean CIEDE2000 scores of the bake and of the baseline on the same materials.

    ``bake_scores`` and ``baseline_scores`` are equal-length sequences (one score per material, or per
    material and HDRI). Returns ``{"bake": {n, median, p90, mean, max}, "baseline": {...}, "ratio":
    baseline median / bake median, "ratio_of_means": ..., "per_material_ratio_median": median of the
    per-material ratios, "thresholds": ..., "checks": {"median", "p90", "ratio"} (bools), "passed"}``.
    """
    thresholds = dict(THRESHOLDS if thresholds is None else thresholds)
    a = np.asarray(bake_scores, dtype=np.float64)
    b = np.asarray(baseline_scores, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"need two equal-length 1-D score lists, got shapes {a.shape} and {b.shape}")
    bake, base = _percentiles(a), _percentiles(b)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = base["median"] / bake["median"] if bake["median"] > 0 else float("inf")
        ratio_means = base["mean"] / bake["mean"] if bake["mean"] > 0 else float("inf")
        per = b / np.where(a > 0, a, np.nan)
    checks = {
        "median": bool(bake["median"] <= thresholds["median"]),
        "p90": bool(bake["p90"] <= thresholds["p90"]),
        "ratio": bool(ratio >= thresholds["ratio"]),
    }
    finite_per = per[np.isfinite(per)]
    return {
        "bake": bake,
        "baseline": base,
        "ratio": float(ratio),
        "ratio_of_means": float(ratio_means),
        "per_material_ratio_median": float(np.median(finite_per)) if finite_per.size else float("nan"),
        "thresholds": thresholds,
        "checks": checks,
        "passed": bool(bake["n"] > 0 and all(checks.values())),
    }
