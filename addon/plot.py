# SPDX-License-Identifier: GPL-3.0-or-later
"""The slice plot: one attribute's functional on a 2-D slice of the control space, with the edit path.

The slice passes through the material's current point ``x`` (one coordinate per component of the
space's basis) and spans two of its coordinates (``plot_x``, ``plot_y`` on the material); the others
stay at their current values.
Each pixel shows the normalised attribute value (viridis: purple for 0 to yellow for 1);
points of the slice outside the hull of real materials are dimmed, because the solve never goes there.
The path of the last edits is drawn as a light polyline and the current point as a white dot.

The pixels are plain numpy (:func:`slice_pixels`, testable without Blender). They are shown through
a ``bpy.utils.previews`` image (``layout.template_icon``), not an Image datablock: the plot is a
view, recomputed from the material's stored state, so it must not be saved, packed or undone.
It is recomputed on a timer of its own, after the live update, so it never delays the material.
"""

from __future__ import annotations

import bpy
import bpy.utils.previews
import numpy as np

from ..core.space.control import coordinates
from . import guard, stored

#: Side of the plot in pixels.
SIZE = 64
_DELAY_S = 0.15
_MARGIN = 0.06  # of the hull's extent, on each side
#: Most path points drawn (the newest); the material keeps no more than this (stored.PATH_LENGTH).
PATH_POINTS = 64
#: Colour ramp stops (viridis: purple, blue, teal, green, yellow) as display (sRGB) values: a preview
#: image stores display bytes, with no colour management between it and the screen.
_RAMP = np.array([[0.267, 0.005, 0.329], [0.231, 0.322, 0.545], [0.129, 0.569, 0.549],
                  [0.369, 0.788, 0.384], [0.992, 0.906, 0.144]])


def ramp(values: np.ndarray) -> np.ndarray:
    """Display RGB (..., 3) of values (...) in [0, 1] (clipped) on the plot's colour ramp."""
    # NaN would become an arbitrary index below; callers paint non-finite values themselves.
    t = np.clip(np.nan_to_num(np.asarray(values, dtype=np.float64), nan=0.0), 0.0, 1.0) * (len(_RAMP) - 1)
    i = np.minimum(t.astype(np.intp), len(_RAMP) - 2)
    f = (t - i)[..., None]
    return (1.0 - f) * _RAMP[i] + f * _RAMP[i + 1]


def slice_extent(space, axes: tuple[int, int]) -> np.ndarray:
    """Plot range ``[[x0, x1], [y0, y1]]`` of the two coordinates: the hull's extent plus a margin."""
    points = space.hull.points_[:, list(axes)]
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = _MARGIN * np.maximum(hi - lo, 1e-6)
    return np.stack([lo - pad, hi + pad], axis=1)


def _to_pixels(points: np.ndarray, extent: np.ndarray, size: int) -> np.ndarray:
    """Pixel positions (n, 2) (column, row from the bottom) of slice coordinates (n, 2)."""
    return (points - extent[:, 0]) / (extent[:, 1] - extent[:, 0]) * size - 0.5


def _clip_segments(a: np.ndarray, b: np.ndarray, lo: float, hi: float):
    """Clip segments ``a[i] -> b[i]`` (n, 2) to the square [lo, hi]^2 (Liang-Barsky, vectorised).

    Returns the clipped ends (n, 2) each and a mask (n,) of the segments with a part inside.
    Segments with a non-finite end are dropped (their direction is undefined).
    """
    with np.errstate(all="ignore"):
        d = b - a
        keep = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(d), axis=1)
        t0, t1 = np.zeros(len(a)), np.ones(len(a))
        for axis in (0, 1):
            # The part inside satisfies p t <= q for both (p, q) pairs of this axis.
            for p, q in ((-d[:, axis], a[:, axis] - lo), (d[:, axis], hi - a[:, axis])):
                r = q / np.where(p == 0, 1.0, p)
                keep &= ~((p == 0) & (q < 0))  # parallel to this side and outside it
                t0 = np.where(p < 0, np.maximum(t0, r), t0)
                t1 = np.where(p > 0, np.minimum(t1, r), t1)
        keep &= t0 <= t1
        return a + t0[:, None] * d, a + t1[:, None] * d, keep


def _polyline(rgb: np.ndarray, points: np.ndarray, colour) -> None:
    """Draw the polyline through pixel positions ``points`` (n, 2) into ``rgb`` (size, size, 3).

    Each segment is clipped to the image first and then sampled at a fixed number of points (twice
    the image side), so the work is O(n x size) whatever the coordinates: a point at 2e4 costs no
    more than one inside the plot.
    """
    size = rgb.shape[0]
    if len(points) < 2:
        return
    a, b, keep = _clip_segments(points[:-1], points[1:], -1.0, float(size))
    if not keep.any():
        return
    t = np.linspace(0.0, 1.0, 2 * size + 2)[None, :, None]
    samples = np.rint(a[keep, None, :] + t * (b[keep] - a[keep])[:, None, :]).reshape(-1, 2)
    inside = np.all((samples >= 0) & (samples < size), axis=1)
    col, row = samples[inside].astype(np.intp).T
    rgb[row, col] = colour


def _disc(rgb: np.ndarray, centre, radius: float, colour) -> None:
    """Paint a disc (pixel units); nothing when the centre is not finite or the disc is off the image."""
    if not np.all(np.isfinite(centre)):
        return
    rows, cols = np.ogrid[: rgb.shape[0], : rgb.shape[1]]
    inside = (cols - centre[0]) ** 2 + (rows - centre[1]) ** 2 <= radius**2
    rgb[inside] = colour


def _inside_hull(hull, x: np.ndarray, ax: int, ay: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Mask (len(v), len(u)) of the slice points inside the hull.

    On the slice every facet ``A_f x <= b_f`` reads ``a_f u + c_f v <= d_f``, so for each row v it
    bounds u from one side: the row's inside part is one interval. That is (rows x facets) work
    instead of (pixels x facets), which matters for hulls with a thousand facets or more.
    """
    A = hull.A_
    a, c = A[:, ax], A[:, ay]
    d = hull.b_ - (A @ x - a * x[ax] - c * x[ay])
    rhs = d[None, :] - v[:, None] * c[None, :]  # (rows, facets): a_f u <= rhs
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = rhs / a
    upper = np.where(a > 1e-12, bound, np.inf).min(axis=1)
    lower = np.where(a < -1e-12, bound, -np.inf).max(axis=1)
    flat_ok = np.all(np.where(np.abs(a) <= 1e-12, rhs >= -1e-9, True), axis=1)  # facets parallel to u
    inside = (u[None, :] >= lower[:, None] - 1e-9) & (u[None, :] <= upper[:, None] + 1e-9)
    return inside & flat_ok[:, None]


def slice_pixels(space, x: np.ndarray, attribute: str, axes: tuple[int, int] = (0, 1),
                 path: np.ndarray | None = None, size: int = SIZE) -> np.ndarray:
    """RGBA display pixels (size, size, 4) float32, bottom row first, of the slice plot (module docstring).

    ``x`` (K,) is the current point (finite; ValueError otherwise), ``attribute`` a key of the space's
    functionals, ``axes`` the two coordinates spanned (horizontal, vertical), ``path`` (n, K) earlier
    points, oldest first. Far-away and non-finite path points cost no more than near ones: the path is
    clipped to the plot (at most :data:`PATH_POINTS` points), non-finite ones are skipped, and a current
    point outside the plot is not drawn.
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    ax, ay = int(axes[0]), int(axes[1])
    if ax == ay:
        raise ValueError(f"the plot needs two different axes, got {ax} twice")
    if not np.all(np.isfinite(x)):
        raise ValueError("the slice plot needs a finite current point; press Reset to start again")
    extent = slice_extent(space, (ax, ay))
    centres = (np.arange(size) + 0.5) / size
    u = extent[0, 0] + centres * (extent[0, 1] - extent[0, 0])
    v = extent[1, 0] + centres * (extent[1, 1] - extent[1, 0])
    grid = np.repeat(x[None, :], size * size, axis=0)
    grid[:, ax] = np.tile(u, size)  # row-major: row index is v (bottom first), column index u
    grid[:, ay] = np.repeat(v, size)
    i = space.attributes.index(attribute)
    with np.errstate(all="ignore"):  # far from every centre the normalised RBFs are 0 / 0
        values = space.stacked.subset([i]).evaluate(grid, jacobian=False)[0][:, 0].reshape(size, size)
    rgb = ramp(values)
    rgb[~np.isfinite(values)] = 0.5  # grey: the functional has no value there
    rgb[~_inside_hull(space.hull, x, ax, ay, u, v)] *= 0.35
    if path is not None and len(path) > 1:
        points = np.asarray(path, dtype=np.float64).reshape(len(path), -1)[-PATH_POINTS:, [ax, ay]]
        _polyline(rgb, _to_pixels(points, extent, size), 0.8)
    here = _to_pixels(x[[ax, ay]][None, :], extent, size)[0]
    _disc(rgb, here, 3.2, 0.0)
    _disc(rgb, here, 2.2, 1.0)
    out = np.ones((size, size, 4), dtype=np.float32)
    out[..., :3] = rgb
    return out


# ------------------------------------------------------------------------------------------------
# Blender side: one preview image per material, recomputed on a timer

_previews = None  # bpy.utils.previews collection, created in register()
_pending: set[str] = set()


def register() -> None:
    """Create the previews collection (idempotent)."""
    global _previews
    if _previews is None:
        _previews = bpy.utils.previews.new()


def unregister() -> None:
    """Remove the previews and the timer (idempotent)."""
    global _previews
    if bpy.app.timers.is_registered(_tick):
        bpy.app.timers.unregister(_tick)
    _pending.clear()
    if _previews is not None:
        bpy.utils.previews.remove(_previews)
        _previews = None


def clear() -> None:
    """Forget every plot (after loading another file, whose materials may reuse the names)."""
    _pending.clear()
    if _previews is not None:
        _previews.clear()


def _key(material) -> str:
    return "slice:" + material.name_full


def preview(material):
    """The material's slice-plot preview (``bpy.types.ImagePreview``), or None before the first plot."""
    if _previews is None or material is None:
        return None
    return _previews.get(_key(material))


def schedule(material) -> None:
    """Recompute the material's plot a little later (coalesces bursts of changes)."""
    if material is None:
        return
    _pending.add(material.name_full)
    if not bpy.app.timers.is_registered(_tick):
        bpy.app.timers.register(_tick, first_interval=_DELAY_S)


def _material_status(text: str, material, *_args) -> None:
    """Show a failure of ``material``'s plot on its status line (the :mod:`.guard` ``show`` hook)."""
    material.perceptual.status = f"slice plot: {text}"


@guard.guarded("the slice plot")
def _tick():
    flush()
    return None


def flush() -> int:
    """Recompute the pending plots whose spaces are loaded; returns how many were drawn.

    A plot that fails says so on its material's status line; the others are still drawn.
    """
    from . import session

    names = sorted(_pending)
    _pending.clear()
    if bpy.app.timers.is_registered(_tick):
        bpy.app.timers.unregister(_tick)
    drawn = 0
    for name in names:
        material = bpy.data.materials.get(name)
        if material is not None and _flush_one(material, session):
            drawn += 1
    if drawn:
        session.redraw()
    return drawn


@guard.guarded("the slice plot", show=_material_status, fallback=lambda: False)
def _flush_one(material, session) -> bool:
    loaded = session.cached(session.space_file(material.perceptual))
    return loaded is not None and update(material, loaded.space)


def update(material, space) -> bool:
    """Draw the material's plot now from its stored state; False when the state has no point yet."""
    if _previews is None:
        return False
    props = material.perceptual
    if not props.source:  # waiting for its start: no edit, no point to draw
        return False
    attribute = props.active_attribute
    if attribute not in space.attributes:
        attribute = space.attributes[0]
    stored.check_stored(props)  # raises StoredStateError (a ValueError) when the stored Lab is damaged
    n = space.n_components
    lab = stored.stored_lab(props, n)
    path = None
    if len(props.path) > 1:  # a script may have stored more points than the UI keeps
        path = stored.path_points(props, n)[-PATH_POINTS:]
    axes = (int(props.plot_x), int(props.plot_y))
    if max(axes) >= n:  # a space of fewer components than the axes chosen for another one
        axes = (0, 1)
    if axes[0] == axes[1]:
        axes = (axes[0], (axes[0] + 1) % n)
    pixels = slice_pixels(space, coordinates(lab), attribute, axes, path)
    key = _key(material)
    image = _previews.get(key) or _previews.new(key)
    image.image_size = (SIZE, SIZE)
    image.image_pixels_float.foreach_set(pixels.ravel())
    return True
