"""The lookup texture of a baked BRDF (:class:`core.bake.lobes.Bake`): a small float32 OpenEXR image.

Layout (what the node group in ``addon/nodes.py`` samples):

- width ``1 + n``: column 0 holds the Diffuse BSDF colour (an albedo; the closure is colour / pi), column
  ``j`` (1..n) the colour of the Glossy BSDF (GGX) of the j-th roughness, in increasing roughness;
- height ``m``: one row per cos(theta_o) bin. The bins are uniform on [0, 1], so the centre of bin b,
  ``(b + 0.5) / m``, is exactly the centre of texel row b: the node group samples at
  ``(u, v) = ((j + 0.5) / (1 + n), cos(theta_o))`` with linear interpolation and "Extend", and gets the
  weights interpolated linearly between bin centres with no half-texel correction;
- in memory (:func:`lut_rgba`, Blender's ``Image.pixels`` order) row 0 is the bottom row, bin 0 (grazing
  views); in the EXR file scanline 0 is the top row, so the file stores the rows reversed and shows
  cos(theta_o) increasing upwards, as Blender displays (and reads) it;
- channels R, G, B, 32-bit float, ZIP compression (lossless).

Header attributes, all prefixed ``perceptual_materials.``: ``kind`` (``"brdf-lut"``), ``format_version``
(int), ``roughness``, ``cos_theta_o`` and ``relative_error`` (JSON lists; NaN stored as null),
``provenance`` (JSON object) and ``layout`` (a human-readable summary of the above). Writing is atomic;
reading validates everything and raises :class:`LutError` saying what is wrong.

Pure numpy (OpenEXR is imported only to read or write files, so the Blender side can use
:func:`lut_rgba` without it); never imports bpy.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from ..artifact import ArtifactError, one_line, parse_json, require_regular_file, write_exr
# The pixel layout lives beside the bake (the live path, CoefficientBaker.lut, needs it and no file);
# it is this module's API too, so the add-on and the tests import it from here.
from .lobes import Bake, lut_rgba

KIND = "brdf-lut"
FORMAT_VERSION = 1
PREFIX = "perceptual_materials."
LAYOUT = (
    "width 1 + n: column 0 diffuse albedo, columns 1..n GGX lobe colours in roughness order; "
    "height m: cos(theta_o) bins, uniform on [0, 1], increasing upwards (last scanline = bin 0)"
)

__all__ = ["FORMAT_VERSION", "KIND", "LutError", "lut_rgba", "read_lut", "write_lut"]


#: Bounds on a lookup texture: the bake writes tens of texels per side, a few kilobytes.
MAX_LUT_SIDE = 4096
MAX_LUT_FILE_BYTES = 256 << 20


class LutError(ArtifactError):
    """A file is not a valid lookup texture (wrong kind or version, bad shape, NaN, negative weights)."""


def _json_floats(values) -> str:
    return json.dumps([None if not math.isfinite(v) else float(v) for v in np.asarray(values, dtype=np.float64)])


def write_lut(path: str | os.PathLike, bake: Bake, provenance: dict | None = None) -> None:
    """Write ``bake`` as a lookup-texture EXR at ``path`` (atomically; see the module docstring).

    ``provenance`` (JSON-able) is merged over ``bake.provenance`` and stored in the header.
    """
    prov = dict(bake.provenance)
    prov.update(provenance or {})
    rgb = np.ascontiguousarray(bake.weights[::-1], dtype=np.float32)  # scanline 0 = last bin (top)
    write_exr(path, rgb, {
        PREFIX + "kind": KIND,
        PREFIX + "format_version": FORMAT_VERSION,
        PREFIX + "roughness": _json_floats(bake.roughness),
        PREFIX + "cos_theta_o": _json_floats(bake.cos_theta_o),
        PREFIX + "relative_error": _json_floats(bake.relative_error),
        PREFIX + "provenance": json.dumps(prov, sort_keys=True),
        PREFIX + "layout": LAYOUT,
    })


def _floats(header: dict, name: str, path: Path) -> np.ndarray:
    if PREFIX + name not in header:
        raise LutError(f"{path}: header attribute {PREFIX + name!r} is missing")
    text = header[PREFIX + name]
    values = parse_json(text, path, f"a JSON list in header attribute {PREFIX + name!r}", LutError) \
        if isinstance(text, str) else None
    if not isinstance(values, list) or not all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))
                                               for v in values):
        raise LutError(f"{path}: header attribute {PREFIX + name!r} is not a JSON list of numbers")
    try:
        return np.array([np.nan if v is None else float(v) for v in values], dtype=np.float64)
    except OverflowError:  # an integer beyond float range
        raise LutError(f"{path}: header attribute {PREFIX + name!r} holds a number beyond float range") from None


def _pixels(channels: dict, path: Path) -> np.ndarray:
    """(height, width, 3) float32 RGB from an OpenEXR channel dict (an "RGB" group or R, G, B)."""
    if "RGB" in channels:
        rgb = channels["RGB"].pixels
    elif all(c in channels for c in "RGB"):
        rgb = np.stack([channels[c].pixels for c in "RGB"], axis=-1)
    else:
        raise LutError(f"{path}: needs channels R, G and B, has {sorted(channels)}")
    if rgb.dtype != np.float32:
        raise LutError(f"{path}: pixels are {rgb.dtype}, a lookup texture stores 32-bit float (FLOAT)")
    return rgb


def read_lut(path: str | os.PathLike) -> Bake:
    """Read a lookup texture written by :func:`write_lut` back into a :class:`core.bake.lobes.Bake`, validating it.

    Raises :class:`LutError` (a ``ValueError``) naming the file when it is missing or not an EXR, has
    another kind or format version, lacks an attribute, has a size that does not match its roughness
    and bin lists, or holds NaN, infinite or negative weights.
    """
    import OpenEXR

    path = Path(path)
    hint = "re-bake the material to rewrite it"
    size = require_regular_file(path, "a lookup texture (.exr)", LutError).st_size
    if size > MAX_LUT_FILE_BYTES:
        raise LutError(f"{path}: is {size} bytes, more than any lookup texture ({MAX_LUT_FILE_BYTES}); {hint}")
    try:
        # The header first: the image's declared size is checked before its pixels are decompressed.
        with OpenEXR.File(str(path), header_only=True) as exr:
            window = exr.header().get("dataWindow")
        (x0, y0), (x1, y1) = window
        width, height = int(x1) - int(x0) + 1, int(y1) - int(y0) + 1
    except Exception as exc:  # OpenEXR raises RuntimeError or its own error types on unreadable files
        raise LutError(f"{path}: not a readable OpenEXR image ({one_line(exc)[:200]}); {hint}") from None
    if not (0 < width <= MAX_LUT_SIDE and 0 < height <= MAX_LUT_SIDE):
        raise LutError(f"{path}: image is {width} x {height}, not the size of a lookup texture "
                       f"(at most {MAX_LUT_SIDE} per side); {hint}")
    try:
        with OpenEXR.File(str(path)) as exr:
            # Copies: the File's header dict and pixel arrays do not outlive the context.
            header = dict(exr.header())
            rgb = np.array(_pixels(exr.channels(), path), copy=True)
    except LutError:
        raise
    except MemoryError:
        raise LutError(f"{path}: does not fit in memory; {hint}") from None
    except Exception as exc:  # OpenEXR raises RuntimeError or its own error types on unreadable files
        raise LutError(f"{path}: not a readable OpenEXR image ({one_line(exc)[:200]}); {hint}") from None
    kind = header.get(PREFIX + "kind")
    if kind != KIND:
        raise LutError(f"{path}: holds {kind!r}, not a {KIND!r} (header {PREFIX}kind); pass a lookup texture")
    version = header.get(PREFIX + "format_version")
    if version != FORMAT_VERSION:
        raise LutError(f"{path}: {KIND} format version {version!r}, this code reads version {FORMAT_VERSION}; {hint}")
    roughness = _floats(header, "roughness", path)
    cos_theta_o = _floats(header, "cos_theta_o", path)
    relative_error = _floats(header, "relative_error", path)
    text = header.get(PREFIX + "provenance", "{}")
    if not isinstance(text, str):
        raise LutError(f"{path}: header attribute {PREFIX}provenance is not a string; {hint}")
    provenance = parse_json(text, path, f"a JSON object in header attribute {PREFIX}provenance", LutError)
    if not isinstance(provenance, dict):
        raise LutError(f"{path}: header attribute {PREFIX}provenance is not a JSON object; {hint}")
    expected = (len(cos_theta_o), 1 + len(roughness))
    if rgb.shape[:2] != expected:
        raise LutError(
            f"{path}: image is {rgb.shape[1]} x {rgb.shape[0]} (width x height), but its header lists "
            f"{len(roughness)} lobes and {len(cos_theta_o)} bins, so {expected[1]} x {expected[0]}; {hint}"
        )
    if not np.all(np.isfinite(rgb)):
        raise LutError(f"{path}: weights contain NaN or infinity; {hint}")
    if np.any(rgb < 0):
        lowest = float(rgb.min())
        raise LutError(f"{path}: weights contain negative values ({lowest:g}), which no closure can have; {hint}")
    try:
        return Bake(roughness, cos_theta_o, rgb[::-1].copy(), relative_error, provenance)
    except ValueError as exc:
        raise LutError(f"{path}: {exc}; {hint}") from exc
