"""The report of the validation: its JSON, the contact sheets, and a few lines of text.

What is compared and how a material is scored: the package's docstring (:mod:`core.render.validate`)
and :mod:`.scores`.
"""

from __future__ import annotations

import platform
import time
from dataclasses import asdict

import numpy as np

from .. import imagediff
from .. import reference as render_mod
from .quadrature import BASE_HEIGHT, CONE, LOBE_FRACTION, MAX_REFERENCE_HEIGHT
from .scores import _percentiles, summarise

#: ``kind`` of the JSON report, and its format version (bumped when a field changes meaning).
KIND = "perceptual-materials-validation"
FORMAT_VERSION = 1


def _camera_dict(camera: render_mod.Camera) -> dict:
    return asdict(camera)


def _principled_params(params: dict) -> dict:
    return {k: (list(map(float, params[k])) if k == "base_color" else float(params[k]))
            for k in ("base_color", "metallic", "roughness", "specular_ior_level")}


def make_report(cases, results, hdri_paths, camera, renderer, render_result, timings, sheets,
                thresholds=None, extra=None) -> dict:
    """The JSON report of :func:`validate` from its per-(material, HDRI) results (see the package docstring).

    ``summary.overall`` uses each material's score averaged over the HDRIs; ``summary.per_hdri`` each
    HDRI's scores; ``summary.all_renders`` every (material, HDRI) score. The thresholds apply to
    ``overall``, whose ``passed`` is the report's ``passed``.
    """
    names = [c.name for c in cases]
    by = {(r["material"], r["hdri"]): r for r in results}
    per_material = []
    for case in cases:
        rs = [by[case.name, h] for h in hdri_paths]
        per_material.append({
            "material": case.name,
            "bake_mean": float(np.mean([r["bake"]["mean"] for r in rs])),
            "baseline_mean": float(np.mean([r["baseline"]["mean"] for r in rs])),
            "principled": _principled_params(case.principled),
            **case.info,
        })
    overall = summarise([m["bake_mean"] for m in per_material], [m["baseline_mean"] for m in per_material],
                        thresholds)
    per_hdri = {
        h: summarise([by[n, h]["bake"]["mean"] for n in names], [by[n, h]["baseline"]["mean"] for n in names],
                     thresholds)
        for h in hdri_paths
    }
    everything = summarise([r["bake"]["mean"] for r in results], [r["baseline"]["mean"] for r in results],
                           thresholds)
    noise = [r["noise"] for r in results if "noise" in r]
    quadrature = [r["quadrature"]["mean"] for r in results]
    return {
        "kind": KIND,
        "format_version": FORMAT_VERSION,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "settings": {
            "renderer": getattr(renderer, "name", type(renderer).__name__),
            "samples": getattr(renderer, "samples", None),
            "baseline_samples": getattr(renderer, "baseline_samples", None),
            "resolution": [camera.width, camera.height],
            "camera": _camera_dict(camera),
            "hdris": hdri_paths,
            "mask": "sphere, eroded by 1 px",
            "metric": "per-pixel CIEDE2000 (one exposure from the reference: 99th percentile of luminance -> 1)",
            "score": "per-material mean over the mask; 'overall' averages a material's scores over the HDRIs",
            "reference": {"base_height": BASE_HEIGHT, "cone": CONE, "max_height": MAX_REFERENCE_HEIGHT,
                          "lobe_fraction": LOBE_FRACTION},
            "python": platform.python_version(),
            **(extra or {}),
        },
        "summary": {
            "overall": overall,
            "per_hdri": per_hdri,
            "all_renders": everything,
            "noise": {
                kind: _percentiles([n[kind]["mean"] for n in noise]) for kind in ("bake", "principled")
            } if noise else None,
            "quadrature": _percentiles(quadrature),
        },
        "passed": overall["passed"],
        "materials": per_material,
        "results": results,
        "contact_sheets": sheets,
        "timings": {**timings, "renderer": (render_result or {}).get("timings")},
    }


def write_contact_sheet(rows, path, hdri_name: str, max_rows: int = 12, vmax: float = 5.0,
                        renderer: str = "Cycles", samples: tuple[int, int] | None = None) -> dict:
    """A PNG of reference | bake | baseline | bake error | baseline error for up to ``max_rows`` materials.

    ``rows``: ``(name, reference Render, bake image, baseline image, bake dE map, baseline dE map,
    bake mean, baseline mean)`` per material. With more materials than ``max_rows``, rows are picked at
    evenly spaced ranks of the bake's score (always the best and the worst), sorted by it. Each row is
    shown at the exposure its CIEDE2000 used (the reference's 99th percentile of luminance over the
    eroded mask -> 1); error maps use one scale, 0 to ``vmax`` CIEDE2000 (magma; black is also where
    both images clip to white). ``renderer`` names what rendered the bake and the baseline in the
    labels; ``samples``, (bake, baseline) samples per pixel, beside it when given (fewer samples show as
    grain). Returns ``{"path", "materials"}`` (the materials shown, top to bottom).
    """
    order = sorted(range(len(rows)), key=lambda i: rows[i][6])
    if len(order) > max_rows:
        picks = sorted({int(round(k * (len(order) - 1) / (max_rows - 1))) for k in range(max_rows)})
        order = [order[k] for k in picks]
    spp_bake, spp_base = ("", "") if samples is None else (f", {n} spp" for n in samples)
    images, labels = [], []
    for i in order:
        name, ref, bake_img, base_img, bake_de, base_de, bake_mean, base_mean = rows[i]
        k = imagediff.exposure_scale(ref.image, imagediff.erode(ref.mask, 1))
        images.append([ref.image * k, np.asarray(bake_img) * k, np.asarray(base_img) * k,
                       imagediff.error_map_image(bake_de, vmax=vmax), imagediff.error_map_image(base_de, vmax=vmax)])
        labels.append([f"{name}: reference", f"bake ({renderer}{spp_bake})", f"Principled ({renderer}{spp_base})",
                       f"bake: mean dE {bake_mean:.2f}", f"Principled: mean dE {base_mean:.2f}"])
    title = (f"{hdri_name}: reference (numpy, tabulated BRDF) | bake | Principled baseline ({renderer})\n"
             f"CIEDE2000 maps 0-{vmax:g} (magma, grey off the eroded mask); rows sorted by the bake's mean dE")
    imagediff.contact_sheet(images, labels, path, title=title, exposure=1.0)
    return {"path": str(path), "materials": [rows[i][0] for i in order]}


# --------------------------------------------------------------------------------------------------
# Text output


def format_summary(report: dict) -> str:
    """A few human-readable lines of a report's summary: thresholds, ratio, per HDRI."""
    lines = []

    def line(label, s):
        b, p = s["bake"], s["baseline"]
        checks = " ".join(f"{k}:{'ok' if v else 'FAIL'}" for k, v in s["checks"].items())
        lines.append(f"{label:<14} n={b['n']:3d}  bake median {b['median']:.2f} p90 {b['p90']:.2f}  |  Principled "
                     f"median {p['median']:.2f} p90 {p['p90']:.2f}  |  ratio {s['ratio']:.2f}  [{checks}]")

    line("overall", report["summary"]["overall"])
    for h, s in report["summary"]["per_hdri"].items():
        line(h, s)
    noise = report["summary"].get("noise")
    if noise:
        lines.append(f"seed-to-seed mean dE: bake {noise['bake']['median']:.2f}, "
                     f"Principled {noise['principled']['median']:.2f} (median over {noise['bake']['n']} renders)")
    q = report["summary"]["quadrature"]
    lines.append(f"quadrature check (numpy bake vs Cycles bake): median {q['median']:.2f}, max {q['max']:.2f}")
    lines.append("PASSED" if report["passed"] else "FAILED")
    return "\n".join(lines)
