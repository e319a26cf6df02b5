"""Equirectangular environment maps: OpenEXR input/output, the direction <-> pixel mapping, filtering.

World frame: Blender's, right-handed and z-up. An equirectangular image of shape ``(H, W, 3)`` is
stored top row first (as OpenEXR stores it) and is mapped exactly as Cycles' Environment Texture
node maps it (``direction_to_equirectangular`` in Cycles' ``kernel/geom/projection.h``)::

    u = 0.5 - atan2(y, x) / (2 pi)      column  = u * W          (u in [0, 1), left to right)
    v = 1 - acos(z) / pi                row     = (1 - v) * H    (Blender's v runs bottom to top)

so the top row looks at the zenith (+z), the centre column at +x, the column a quarter from the left
at +y and a quarter from the right at -y: the azimuth grows to the *left*, which is how the inside of
the sphere looks from its centre (not a mirror image). The mapping was verified pixel by pixel
against Cycles with a direction-coded environment (tests/test_render_cycles.py).

Pixel ``(r, c)`` covers polar angles ``[pi r / H, pi (r + 1) / H]`` and a longitude band of
``2 pi / W``; its solid angle is ``(2 pi / W) (cos theta_top - cos theta_bottom)`` steradians.

OpenEXR is imported lazily, so the mapping and filtering helpers need numpy alone.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import numpy as np

from ..artifact import write_exr as _write_exr
from ..errors import UsageError

__all__ = [
    "bundled_hdris",
    "direction_to_uv",
    "downsample",
    "pixel_directions",
    "read_exr",
    "read_exr_metadata",
    "sample_bilinear",
    "solid_angles",
    "write_exr",
]


# --------------------------------------------------------------------------------------------------
# OpenEXR input and output


def _openexr():
    try:
        import OpenEXR
    except ImportError as exc:  # pragma: no cover - OpenEXR is a declared dependency
        raise ImportError("reading and writing EXR files needs the OpenEXR package (pip install OpenEXR)") from exc
    return OpenEXR


def read_exr(path: str | os.PathLike) -> np.ndarray:
    """Read the linear RGB of an OpenEXR file as float32 ``(H, W, 3)``, top row first.

    Values are returned as stored (scene-linear radiance; for Blender renders, Linear Rec.709 in
    W sr^-1 m^-2 up to Blender's arbitrary unit scale). Accepts an interleaved ``RGB``/``RGBA`` group
    or separate ``R``, ``G``, ``B`` channels (alpha is dropped). Raises ``FileNotFoundError`` for a
    missing file and ``ValueError`` for a file that is not EXR or has no RGB channels.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such EXR file")
    with open(path, "rb") as f:
        magic = f.read(4)
    if magic != b"\x76\x2f\x31\x01":  # OpenEXR's magic number; checked first for a clear message
        raise ValueError(f"{path}: not an OpenEXR file (bad magic number {magic!r})")
    exr = _openexr()
    try:
        with exr.File(str(path)) as f:
            channels = {name: np.asarray(ch.pixels) for name, ch in f.channels().items()}
    except Exception as exc:  # OpenEXR raises bare RuntimeErrors with its own messages
        raise ValueError(f"{path}: unreadable OpenEXR file ({exc})") from exc
    for name in ("RGB", "RGBA"):
        if name in channels and channels[name].ndim == 3:
            return np.ascontiguousarray(channels[name][..., :3], dtype=np.float32)
    if all(c in channels for c in "RGB"):
        return np.stack([channels[c] for c in "RGB"], axis=-1).astype(np.float32)
    raise ValueError(f"{path}: no R, G, B channels (found {sorted(channels)}); pass an RGB EXR image")


def write_exr(
    path: str | os.PathLike,
    image: np.ndarray,
    metadata: dict | None = None,
    *,
    half: bool = False,
) -> None:
    """Write linear RGB ``image`` ``(H, W, 3)`` (top row first) to an OpenEXR file, atomically.

    Stored as float32, or as half floats with ``half=True`` (values beyond 65504 become inf).
    ``metadata`` entries become string header attributes (values converted with ``str``); ZIP
    compression (lossless). The file appears under ``path`` only once completely written.
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"image must have shape (H, W, 3), got {img.shape}")
    if not np.all(np.isfinite(img)):
        raise ValueError("image contains NaN or infinity")
    _openexr()  # its message says how to install OpenEXR
    pixels = np.ascontiguousarray(img, dtype=np.float16 if half else np.float32)
    _write_exr(path, pixels, {str(key): str(value) for key, value in (metadata or {}).items()})


def read_exr_metadata(path: str | os.PathLike) -> dict:
    """The string attributes of an EXR header (as written by :func:`write_exr`'s ``metadata``)."""
    exr = _openexr()
    with exr.File(str(path)) as f:
        return {k: v for k, v in f.header().items() if isinstance(v, str)}


def bundled_hdris() -> list[Path]:
    """The CC0 HDRIs shipped in the bpy wheel (``bpy/<version>/datafiles/studiolights/world/*.exr``).

    Found without importing bpy (via ``importlib.util.find_spec``); sorted by name; empty when the
    wheel is not installed. They are 1024 x 512 float32 equirectangular maps by Greg Zaal (Poly Haven).
    """
    try:
        spec = importlib.util.find_spec("bpy")
    except (ImportError, ValueError):
        return []
    if spec is None or not spec.submodule_search_locations:
        return []
    found = []
    for location in spec.submodule_search_locations:
        found.extend(Path(location).glob("*/datafiles/studiolights/world/*.exr"))
    return sorted(found, key=lambda p: (p.name, str(p)))


def find_hdri(name: str) -> Path:
    """The path of an HDRI: a bundled one by name (``"courtyard"`` or ``"courtyard.exr"``) or an EXR path.

    Raises :class:`~core.errors.UsageError` (a ``ValueError``) listing the bundled names when it is neither.
    """
    path = Path(name)
    if path.suffix.lower() == ".exr" and path.is_file():
        return path.resolve()
    if path.is_file():
        raise UsageError(f"HDRI {name!r} is not an OpenEXR (.exr) file: give an .exr environment map or a bundled "
                         f"name ({', '.join(p.stem for p in bundled_hdris()) or 'none'})")
    stem = path.stem if path.suffix.lower() == ".exr" else name
    for p in bundled_hdris():
        if p.stem == stem:
            return p
    bundled = ", ".join(p.stem for p in bundled_hdris()) or "none (the bpy wheel is not installed)"
    raise UsageError(f"no HDRI {name!r}: give an EXR path or a bundled name ({bundled})")


# --------------------------------------------------------------------------------------------------
# Equirectangular geometry


def _theta_edges(height: int) -> np.ndarray:
    return np.linspace(0.0, np.pi, height + 1)


def pixel_directions(height: int, width: int) -> np.ndarray:
    """World-space unit directions ``(H, W, 3)`` (z-up) at the centres of an equirectangular image's pixels."""
    theta = (np.arange(height) + 0.5) * (np.pi / height)
    u = (np.arange(width) + 0.5) / width
    phi = np.pi * (1.0 - 2.0 * u)  # inverse of u = 0.5 - phi / (2 pi)
    st = np.sin(theta)[:, None]
    z = np.repeat(np.cos(theta)[:, None], width, axis=1)
    return np.stack([st * np.cos(phi)[None, :], st * np.sin(phi)[None, :], z], axis=-1)


def solid_angles(height: int, width: int) -> np.ndarray:
    """Solid angle in steradians ``(H, W)`` of each pixel of an equirectangular image; sums to 4 pi."""
    c = np.cos(_theta_edges(height))
    per_row = (2.0 * np.pi / width) * (c[:-1] - c[1:])
    return np.repeat(per_row[:, None], width, axis=1)


def direction_to_uv(directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cycles' equirectangular ``(u, v)`` in [0, 1] of world directions ``(..., 3)`` (need not be unit).

    ``u = 0.5 - atan2(y, x) / (2 pi)``, ``v = 1 - acos(z / |d|) / pi`` (v = 1 at the zenith); the
    image column is ``u W`` and the row, counted from the top, ``(1 - v) H``.
    """
    d = np.asarray(directions, dtype=np.float64)
    norm = np.linalg.norm(d, axis=-1)
    u = 0.5 - np.arctan2(d[..., 1], d[..., 0]) / (2.0 * np.pi)
    v = 1.0 - np.arccos(np.clip(d[..., 2] / np.maximum(norm, 1e-300), -1.0, 1.0)) / np.pi
    return u, v


def sample_bilinear(image: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Bilinear lookup ``(..., 3)`` of an equirectangular ``image`` ``(H, W, 3)`` in world ``directions`` (..., 3).

    Like Cycles' "Linear" interpolation: pixel centres at ``(i + 0.5) / W``, periodic in longitude.
    At the poles the rows are clamped (Cycles wraps them, a difference confined to half a pixel row).
    """
    img = np.asarray(image)
    h, w = img.shape[:2]
    u, v = direction_to_uv(directions)
    x = u * w - 0.5
    y = np.clip((1.0 - v) * h - 0.5, 0.0, h - 1.0)
    x0 = np.floor(x)
    y0 = np.minimum(np.floor(y), h - 2) if h > 1 else np.zeros_like(y)
    fx = (x - x0)[..., None]
    fy = (y - y0)[..., None]
    x0 = x0.astype(np.intp) % w
    x1 = (x0 + 1) % w
    y0 = y0.astype(np.intp)
    y1 = np.minimum(y0 + 1, h - 1)
    top = img[y0, x0] * (1.0 - fx) + img[y0, x1] * fx
    bottom = img[y1, x0] * (1.0 - fx) + img[y1, x1] * fx
    return top * (1.0 - fy) + bottom * fy


def downsample(image: np.ndarray, factor: int) -> np.ndarray:
    """Box-filter an equirectangular image by an integer ``factor`` in both axes (float64 result).

    Each output pixel is the solid-angle-weighted mean of the ``factor x factor`` input pixels it
    covers, so ``sum(L * solid_angles)`` -- the integral of the radiance over the sphere, and thus the
    lighting of a Lambertian surface facing any direction to first order -- is preserved exactly.
    H and W must be divisible by ``factor``.
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 3:
        raise ValueError(f"image must have shape (H, W, C), got {img.shape}")
    factor = int(factor)
    h, w, ch = img.shape
    if factor < 1 or h % factor or w % factor:
        raise ValueError(f"factor must be a positive divisor of both {h} and {w}, got {factor}")
    if factor == 1:
        return img.copy()
    weight = solid_angles(h, w)[:, :1]  # (H, 1): one weight per row
    blocks = (img * weight[:, :, None]).reshape(h // factor, factor, w // factor, factor, ch).sum(axis=(1, 3))
    total = weight.reshape(h // factor, factor).sum(axis=1) * factor
    return blocks / total[:, None, None]
