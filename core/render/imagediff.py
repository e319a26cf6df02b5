"""Perceptual image differences (CIEDE2000) between linear renders, error maps and contact sheets.

Renders are linear RGB radiance (Linear Rec.709, the sRGB primaries) with no fixed white. To compare
them as a viewer would see them, both images are scaled by ONE exposure -- chosen so that the 99th
percentile of the reference's luminance over the compared pixels maps to 1 -- then clipped to
[0, 1] (the brightest highlights saturate identically in both), encoded with the sRGB transfer
function and converted to CIELab (D65) by scikit-image, which gives ``deltaE_ciede2000``. A
difference of about 1 is the threshold of a just-noticeable difference.

scikit-image and matplotlib are imported lazily (only the functions that need them do).
"""

from __future__ import annotations

import os

import numpy as np

from ..figures import figure, save_png

__all__ = [
    "ciede2000",
    "contact_sheet",
    "erode",
    "error_map_image",
    "exposure_scale",
    "linear_to_srgb",
    "summary",
]

# Rec.709 / sRGB luminance weights of linear RGB.
_LUMA = np.array([0.2126, 0.7152, 0.0722])


def _image(img, name: str) -> np.ndarray:
    a = np.asarray(img, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"{name} must have shape (H, W, 3), got {a.shape}")
    return a


def _mask(mask, shape) -> np.ndarray:
    if mask is None:
        return np.ones(shape, dtype=bool)
    m = np.asarray(mask, dtype=bool)
    if m.shape != tuple(shape):
        raise ValueError(f"mask must have shape {tuple(shape)}, got {m.shape}")
    return m


def linear_to_srgb(rgb: np.ndarray) -> np.ndarray:
    """The sRGB transfer function (IEC 61966-2-1) of linear values, clipped to [0, 1] first."""
    x = np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def exposure_scale(reference: np.ndarray, mask: np.ndarray | None = None, percentile: float = 99.0) -> float:
    """The factor that maps the ``percentile`` of ``reference``'s luminance over ``mask`` to 1.

    ``reference`` is linear RGB ``(H, W, 3)``; returns 1.0 when that percentile is not positive.
    """
    ref = _image(reference, "reference")
    m = _mask(mask, ref.shape[:2])
    if not m.any():
        return 1.0
    level = float(np.percentile(ref[m] @ _LUMA, percentile))
    return 1.0 / level if level > 0.0 else 1.0


def ciede2000(
    img_a: np.ndarray,
    img_b: np.ndarray,
    mask: np.ndarray | None = None,
    *,
    exposure: float | None = None,
) -> np.ndarray:
    """Per-pixel CIEDE2000 difference ``(H, W)`` between linear RGB images ``(H, W, 3)``.

    ``img_a`` is the reference. Both images are multiplied by ``exposure`` (default
    :func:`exposure_scale` of ``img_a`` over ``mask``), clipped to [0, 1], sRGB-encoded and converted
    to CIELab by scikit-image. Pixels outside ``mask`` (bool ``(H, W)``; None: all) are NaN, so
    that :func:`summary` and :func:`error_map_image` ignore them.
    """
    from skimage.color import deltaE_ciede2000, rgb2lab

    a = _image(img_a, "img_a")
    b = _image(img_b, "img_b")
    if a.shape != b.shape:
        raise ValueError(f"images differ in shape: {a.shape} and {b.shape}")
    m = _mask(mask, a.shape[:2])
    k = exposure_scale(a, m) if exposure is None else float(exposure)
    lab_a = rgb2lab(linear_to_srgb(a * k))
    lab_b = rgb2lab(linear_to_srgb(b * k))
    de = deltaE_ciede2000(lab_a, lab_b)
    return np.where(m, de, np.nan)


def summary(de_map: np.ndarray, mask: np.ndarray | None = None) -> dict:
    """``dict(mean, median, p95, max, n)`` of a difference map over ``mask`` and its finite pixels."""
    d = np.asarray(de_map, dtype=np.float64)
    m = _mask(mask, d.shape) & np.isfinite(d)
    v = d[m]
    if v.size == 0:
        return {"mean": float("nan"), "median": float("nan"), "p95": float("nan"), "max": float("nan"), "n": 0}
    return {
        "mean": float(v.mean()),
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
        "n": int(v.size),
    }


def erode(mask: np.ndarray, pixels: int = 1) -> np.ndarray:
    """Shrink a bool mask ``(H, W)`` by ``pixels`` (4-neighbourhood steps); image borders count as outside.

    Used to drop silhouette pixels, which are partly covered in a path-traced render.
    """
    m = np.asarray(mask, dtype=bool).copy()
    for _ in range(int(pixels)):
        p = np.pad(m, 1, constant_values=False)
        m = p[1:-1, 1:-1] & p[:-2, 1:-1] & p[2:, 1:-1] & p[1:-1, :-2] & p[1:-1, 2:]
    return m


def error_map_image(de_map: np.ndarray, vmax: float = 5.0, cmap: str = "magma") -> np.ndarray:
    """Colour-code a difference map ``(H, W)`` as a display-ready uint8 sRGB image ``(H, W, 3)``.

    0 maps to the start of the matplotlib colormap ``cmap`` and ``vmax`` (and above) to its end;
    NaN (masked-out) pixels are mid grey. uint8, so :func:`contact_sheet` shows it as it is.
    """
    from matplotlib import colormaps

    d = np.asarray(de_map, dtype=np.float64)
    rgb = colormaps[cmap](np.clip(np.nan_to_num(d, nan=0.0) / float(vmax), 0.0, 1.0))[..., :3]
    rgb[~np.isfinite(d)] = 0.5
    return np.round(rgb * 255.0).astype(np.uint8)


def contact_sheet(
    images: list[list[np.ndarray]],
    labels: list[list[str]] | list[str] | None,
    path: str | os.PathLike,
    *,
    exposure: float | None = None,
    cell_inches: float = 1.8,
    title: str | None = None,
) -> None:
    """Save a PNG grid of ``images`` (rows of ``(H, W, 3)`` arrays) with ``labels``, atomically.

    Float images are linear radiance: scaled by ``exposure`` (default :func:`exposure_scale` of the
    row's first float image, so a row compares at one exposure), clipped and sRGB-encoded. uint8
    images (such as :func:`error_map_image` output) are display-ready and shown as they are.
    ``labels``: one string per image (nested like ``images``), one per row, or None; a ``None``
    image leaves its cell empty. ``title`` goes above the grid.
    """
    rows = [list(r) for r in images]
    if not rows or not any(rows):
        raise ValueError("images must contain at least one image")
    n_cols = max(len(r) for r in rows)
    # tight_layout() ignores a suptitle, so the title gets its own band of the figure's height.
    header = 0.2 * (title.count("\n") + 1) + 0.15 if title else 0.0
    height = cell_inches * len(rows) + header
    fig = figure(cell_inches * n_cols, height, layout=None)  # laid out by tight_layout below
    axes = fig.subplots(len(rows), n_cols, squeeze=False)
    for i, row in enumerate(rows):
        floats = [im for im in row if im is not None and np.asarray(im).dtype != np.uint8]
        scale = exposure if exposure is not None else (exposure_scale(floats[0]) if floats else 1.0)
        for j in range(n_cols):
            ax = axes[i][j]
            ax.set_xticks([])
            ax.set_yticks([])
            img = row[j] if j < len(row) else None
            if img is None:
                ax.axis("off")
                continue
            if np.asarray(img).dtype == np.uint8:
                shown = np.asarray(img)
            else:
                shown = linear_to_srgb(_image(img, f"images[{i}][{j}]") * scale)
            ax.imshow(shown, interpolation="nearest")
            label = _label(labels, i, j)
            if label:
                ax.set_title(label, fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9, y=1.0 - 0.05 / height, va="top")
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - header / height))
    save_png(fig, path, dpi=100)


def _label(labels, i: int, j: int) -> str | None:
    if labels is None or i >= len(labels):
        return None
    entry = labels[i]
    if isinstance(entry, str):
        return entry if j == 0 else None
    return entry[j] if j < len(entry) else None
