"""A reference renderer in numpy: a sphere (or a tilted plane) lit only by an equirectangular environment.

It computes, for each pixel, the radiance that Cycles computes for the scene that
``addon/render_scene.py`` builds, without noise::

    L_o(x, wo) = sum over environment pixels e of  L_env(e) f(wi_e, wo) max(cos theta_e, 0) dOmega_e

where ``wi_e`` is the direction of pixel ``e`` (:func:`core.render.hdri.pixel_directions`) and ``dOmega_e`` its
solid angle, both in the world frame, taken to the local shading frame (+z along the surface normal,
as in :mod:`core.brdf.grid` and :mod:`core.brdf.analytic`) for the BRDF ``f(wi, wo) -> (N, 3)`` in 1/sr. The object is
convex, so the environment is never occluded and there are no interreflections: one bounce is exact.

Scene and units (shared with addon/render_scene.py; see :class:`Camera` for the camera):

- World: Blender's, z-up. The sphere has radius 1 at the origin; the plane is a square of side
  ``plane_size`` through the origin whose normal is tilted ``plane_tilt`` radians from the camera
  towards +z (``n = (0, -cos t, sin t)``), for Fresnel checks at a known view angle.
- Environment: Cycles' equirectangular mapping (:mod:`core.render.hdri`), Background strength 1, so the output
  is linear Rec.709 radiance in the units of the environment image: what Cycles writes to an EXR
  with view transform "Standard", exposure 0, look None (the view transform never touches EXR data).
- Pixels outside the object show the full-resolution environment in the camera ray's direction, as
  Cycles shows the world background (film not transparent); :class:`Render` carries the object's
  mask so comparisons can be restricted to it (use an eroded mask: silhouette pixels are partly
  covered in Cycles, whose polygonal sphere also differs from the exact one there by ~1e-4).

Quadrature resolution. The sum is exact for the box-filtered environment; its error comes from the
BRDF varying within one environment pixel. A GGX lobe of width ``alpha`` reflects into a cone of
about ``2 alpha`` radians and an environment pixel spans ``pi / H``, so the quadrature height ``H``
(``lighting_height``) needs about ``H >= 2 pi / alpha``. Measured at 96 x 96 under the bundled
courtyard HDRI, mean CIEDE2000 against the finest ``H`` tried (in brackets):

=============================  =========================  =============================
lobe                           H: mean dE (finest H)      time (2 shared cores)
=============================  =========================  =============================
Lambertian                     16: 0.12 (32)              16: 0.2 s, 32: 0.6 s
GGX roughness 0.6 (a = 0.36)   16: 0.28, 32: 0.04 (64)    32: 1 s
GGX roughness 0.3 (a = 0.09)   32: 0.26, 64: 0.05 (128)   64: 5 s, 128: 25 s
GGX roughness 0.15 (a = 0.02)  128: 0.13 (256)            256: ~2 min
=============================  =========================  =============================

At these heights the renders match Cycles down to its 256-sample noise (tests/test_render_cycles.py).
Cost is about 0.2 us per (pixel, environment pixel) pair above the horizon: ``pixels x H^2``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import hdri
from ..brdf.grid import N_PHI_D, N_THETA_D, N_THETA_H, flat_index, phi_d_index, theta_d_index, theta_h_index

__all__ = ["Camera", "MerlBRDF", "Render", "merl_brdf", "render", "render_mirror", "shade", "trace"]

SHAPES = ("sphere", "plane")


@dataclass(frozen=True)
class Camera:
    """A camera at ``(0, -distance, 0)`` looking along +y at the origin, image up = +z, right = +x.

    This is Blender's camera object with location ``(0, -distance, 0)`` and rotation
    ``(pi/2, 0, 0)`` (XYZ Euler), ``sensor_fit = 'HORIZONTAL'``. ``projection`` is ``"ORTHO"`` (the
    image spans ``ortho_scale`` world units horizontally; Blender's ``ortho_scale``) or ``"PERSP"``
    (horizontal field of view ``fov`` in radians; Blender's ``angle`` with a horizontal sensor fit).
    ``width`` x ``height`` pixels, square pixels; image row 0 is the top, as in an EXR file.
    Each pixel is sampled at its centre (the Cycles scene uses a 0.01 px pixel filter to match).
    """

    width: int = 96
    height: int = 96
    projection: str = "ORTHO"
    distance: float = 4.0
    ortho_scale: float = 2.2
    fov: float = float(np.radians(34.0))

    def __post_init__(self):
        object.__setattr__(self, "projection", str(self.projection).upper())
        if self.projection not in ("ORTHO", "PERSP"):
            raise ValueError(f"projection must be 'ORTHO' or 'PERSP', got {self.projection!r}")
        if int(self.width) < 1 or int(self.height) < 1:
            raise ValueError(f"resolution must be positive, got {self.width} x {self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        if not self.distance > 1.0:
            raise ValueError(f"distance must exceed the sphere's radius 1, got {self.distance}")
        if not self.ortho_scale > 0.0 or not 0.0 < self.fov < np.pi:
            raise ValueError(f"need ortho_scale > 0 and 0 < fov < pi, got {self.ortho_scale}, {self.fov}")

    @property
    def location(self) -> np.ndarray:
        """World position (3,) of the camera."""
        return np.array([0.0, -float(self.distance), 0.0])

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Ray origins and unit directions, both ``(H, W, 3)`` in the world frame, through pixel centres."""
        w, h = self.width, self.height
        # Image-plane coordinates in units of the image width: x in (-1/2, 1/2), y scaled by the aspect.
        x = ((np.arange(w) + 0.5) / w - 0.5)[None, :]
        y = ((0.5 - (np.arange(h) + 0.5) / h) * (h / w))[:, None]
        x, y = np.broadcast_arrays(x, y)
        right, up, forward = np.eye(3)[0], np.eye(3)[2], np.eye(3)[1]
        if self.projection == "ORTHO":
            s = self.ortho_scale
            origins = self.location + s * (x[..., None] * right + y[..., None] * up)
            directions = np.broadcast_to(forward, origins.shape).copy()
        else:
            k = 2.0 * np.tan(0.5 * self.fov)
            directions = forward + k * (x[..., None] * right + y[..., None] * up)
            directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
            origins = np.broadcast_to(self.location, directions.shape).copy()
        return origins, directions


@dataclass(frozen=True)
class Render:
    """A rendered image and its geometry.

    ``image``: float32 ``(H, W, 3)`` linear RGB radiance (environment units), row 0 at the top.
    ``mask``: bool ``(H, W)``, True where the camera ray hits the object.
    ``normals``: ``(H, W, 3)`` world unit normals at the hits (0 elsewhere).
    """

    image: np.ndarray
    mask: np.ndarray
    normals: np.ndarray


def _plane_axes(tilt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normal and in-plane axes of the plane tilted ``tilt`` radians from facing the camera."""
    c, s = np.cos(tilt), np.sin(tilt)
    normal = np.array([0.0, -c, s])
    return normal, np.array([1.0, 0.0, 0.0]), np.array([0.0, s, c])


def trace(camera: Camera, shape: str = "sphere", *, plane_tilt: float = 0.0, plane_size: float = 2.0):
    """Intersect the camera rays with the object.

    Returns ``(mask (H, W) bool, normals (H, W, 3), directions (H, W, 3))``: where rays hit, the
    world unit normals there, and every ray's unit direction.
    """
    if shape not in SHAPES:
        raise ValueError(f"shape must be one of {SHAPES}, got {shape!r}")
    origins, directions = camera.rays()
    normals = np.zeros_like(directions)
    if shape == "sphere":
        # |o + t d|^2 = 1 with |d| = 1: t^2 + 2 b t + c = 0; the near root is the visible hit.
        b = np.einsum("...k,...k", origins, directions)
        c = np.einsum("...k,...k", origins, origins) - 1.0
        disc = b * b - c
        mask = disc > 0.0
        t = -b - np.sqrt(np.where(mask, disc, 0.0))
        hit = origins + t[..., None] * directions
        normals[mask] = hit[mask] / np.linalg.norm(hit[mask], axis=-1, keepdims=True)
    else:
        normal, ax, ay = _plane_axes(plane_tilt)
        denom = directions @ normal
        t = -(origins @ normal) / np.where(denom < -1e-12, denom, -1.0)
        hit = origins + t[..., None] * directions
        half = 0.5 * plane_size
        mask = (denom < -1e-12) & (np.abs(hit @ ax) <= half) & (np.abs(hit @ ay) <= half)
        normals[mask] = normal
    return mask, normals, directions


def _tangent_frames(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents and bitangents (N, 3) completing ``normals`` (N, 3) to right-handed frames.

    Any tangent works for isotropic BRDFs; z x n is used, or x x n near the poles where it vanishes.
    """
    helper = np.where(np.abs(normals[:, 2:3]) < 0.9, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
    t = np.cross(helper, normals)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return t, np.cross(normals, t)


def _evaluator(brdf):
    if hasattr(brdf, "evaluate"):
        return brdf.evaluate
    if callable(brdf):
        return brdf
    raise TypeError(f"brdf must be callable f(wi, wo) -> (N, 3) or have evaluate(wi, wo), got {brdf!r}")


class MerlBRDF:
    """A MERL table (90, 90, 180, C) as a BRDF callable ``f(wi, wo) -> (N, C)`` (1/sr), nearest cell.

    The same cells as :func:`core.brdf.grid.lookup`, with the Rusinkiewicz angles computed from dot products
    (theta_h from h_z, theta_d from wi.h, phi_d from wi's coordinates in the half vector's frame)
    instead of two rotations by trigonometric angles: about twice as fast, and equal to it except
    where a direction lies within float64 rounding of a cell edge.
    """

    def __init__(self, table: np.ndarray):
        table = np.asarray(table)
        if table.shape[:3] != (N_THETA_H, N_THETA_D, N_PHI_D):
            raise ValueError(f"a MERL table must have shape (90, 90, 180, C), got {table.shape}")
        self.table = table
        self._flat = table.reshape(N_THETA_H * N_THETA_D * N_PHI_D, -1)

    def __call__(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        wi = np.asarray(wi, dtype=np.float64)
        wo = np.asarray(wo, dtype=np.float64)
        h = wi + wo
        rho2 = h[:, 0] * h[:, 0] + h[:, 1] * h[:, 1]
        norm = np.sqrt(rho2 + h[:, 2] * h[:, 2])
        norm = np.where(norm > 0.0, norm, 1.0)
        rho = np.sqrt(rho2)
        cos_h, sin_h = h[:, 2] / norm, rho / norm
        # Azimuth of h (phi_h = 0 when h is on the normal, as arctan2(0, 0) = 0).
        safe = rho > 0.0
        ux = np.where(safe, h[:, 0] / np.where(safe, rho, 1.0), 1.0)
        uy = np.where(safe, h[:, 1] / np.where(safe, rho, 1.0), 0.0)
        x = wi[:, 0] * ux + wi[:, 1] * uy  # wi rotated by -phi_h about z
        y = wi[:, 1] * ux - wi[:, 0] * uy
        dx = x * cos_h - wi[:, 2] * sin_h  # ... then by -theta_h about y
        dz = x * sin_h + wi[:, 2] * cos_h
        theta_h = np.arccos(np.clip(cos_h, -1.0, 1.0))
        theta_d = np.arccos(np.clip(dz, -1.0, 1.0))
        phi_d = np.arctan2(y, dx)
        return self._flat[flat_index(theta_h_index(theta_h), theta_d_index(theta_d), phi_d_index(phi_d))]


def merl_brdf(table: np.ndarray) -> MerlBRDF:
    """A BRDF callable ``f(wi, wo) -> (N, 3)`` (1/sr) from a MERL table (90, 90, 180, 3), nearest cell."""
    return MerlBRDF(table)


def shade(
    brdf,
    normals: np.ndarray,
    wo: np.ndarray,
    env_dirs: np.ndarray,
    env_radiance: np.ndarray,
    env_weights: np.ndarray,
    *,
    chunk_pairs: int = 1 << 16,
) -> np.ndarray:
    """Reflected radiance (N, 3) at surface points with world ``normals`` (N, 3) seen from ``wo`` (N, 3).

    ``wo`` points from the surface to the camera. The environment is the list of directions
    ``env_dirs`` (M, 3), radiance ``env_radiance`` (M, 3) and quadrature weights ``env_weights`` (M,)
    (solid angles, sr). ``brdf`` is ``f(wi, wo) -> (K, 3)`` in 1/sr with both directions in the local
    frame (+z normal), or an object with such an ``evaluate``. Only pairs above the horizon are
    evaluated, ``chunk_pairs`` at a time (about 1 kB of memory per pair; chunks that fit the CPU caches
    are fastest).
    """
    f = _evaluator(brdf)
    normals = np.asarray(normals, dtype=np.float64)
    wo = np.asarray(wo, dtype=np.float64)
    env_dirs = np.asarray(env_dirs, dtype=np.float64)
    light = np.asarray(env_radiance, dtype=np.float64) * np.asarray(env_weights, dtype=np.float64)[:, None]
    n_points, n_env = normals.shape[0], env_dirs.shape[0]
    out = np.zeros((n_points, 3))
    if n_points == 0:
        return out
    tangents, bitangents = _tangent_frames(normals)
    wo_local = np.stack([(wo * tangents).sum(1), (wo * bitangents).sum(1), (wo * normals).sum(1)], axis=1)
    # About half of the environment is above any point's horizon: size the chunks by that.
    step = max(1, int(chunk_pairs) // max(1, n_env // 2))
    for start in range(0, n_points, step):
        sl = slice(start, min(start + step, n_points))
        size = sl.stop - sl.start
        # Dot products with every environment direction as three (P, M) matrix products (BLAS), then
        # only the pairs above both horizons are gathered, by flat index, and passed to the BRDF.
        cos = normals[sl] @ env_dirs.T
        visible = (cos > 0.0) & (wo_local[sl, 2:3] > 0.0)
        flat = np.flatnonzero(visible)
        if flat.size == 0:
            continue
        p_idx, e_idx = np.divmod(flat, n_env)
        wi_local = np.stack(
            [(tangents[sl] @ env_dirs.T).take(flat), (bitangents[sl] @ env_dirs.T).take(flat), cos.take(flat)], axis=1
        )
        value = np.asarray(f(wi_local, wo_local[sl][p_idx]), dtype=np.float64)
        contrib = value * light[e_idx] * wi_local[:, 2:3]
        # Pairs come grouped by point (row-major order), so each point's sum is one contiguous segment.
        counts = np.bincount(p_idx, minlength=size)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        has = counts > 0
        out[sl][has] = np.add.reduceat(contrib, starts[has], axis=0)
    return out


def _lighting(env: np.ndarray, lighting_height: int | None):
    """Quadrature nodes of the environment box-filtered to ``lighting_height`` rows (None: full resolution)."""
    h = env.shape[0]
    height = h if lighting_height is None else int(lighting_height)
    if height < 1 or h % height:
        raise ValueError(f"lighting_height must divide the environment's height {h}, got {lighting_height}")
    small = hdri.downsample(env, h // height)
    hs, ws = small.shape[:2]
    return (
        hdri.pixel_directions(hs, ws).reshape(-1, 3),
        small.reshape(-1, 3),
        hdri.solid_angles(hs, ws).reshape(-1),
    )


def _check_env(env) -> np.ndarray:
    env = np.asarray(env, dtype=np.float64)
    if env.ndim != 3 or env.shape[2] != 3 or env.shape[1] != 2 * env.shape[0]:
        raise ValueError(f"env must be an equirectangular (H, 2H, 3) image, got shape {env.shape}")
    return env


def render(
    brdf,
    env: np.ndarray,
    camera: Camera | None = None,
    *,
    shape: str = "sphere",
    lighting_height: int | None = 64,
    plane_tilt: float = 0.0,
    plane_size: float = 2.0,
    background: bool = True,
    chunk_pairs: int = 1 << 16,
) -> Render:
    """Render the object with BRDF ``brdf`` lit by the equirectangular environment ``env`` (H, 2H, 3).

    ``brdf``: ``f(wi, wo) -> (N, 3)`` in 1/sr in the local shading frame, or a lobe with ``evaluate``
    (e.g. :class:`core.brdf.analytic.Microfacet`); :func:`merl_brdf` wraps a MERL table. ``lighting_height``:
    rows of the box-filtered environment used for the lighting quadrature (a divisor of H; None for
    full resolution; see the module docstring for what each roughness needs). ``background``: show the
    full-resolution environment outside the object (else 0 there). Returns a :class:`Render`.
    """
    env = _check_env(env)
    camera = Camera() if camera is None else camera
    mask, normals, directions = trace(camera, shape, plane_tilt=plane_tilt, plane_size=plane_size)
    image = hdri.sample_bilinear(env, directions) if background else np.zeros(directions.shape)
    dirs, radiance, weights = _lighting(env, lighting_height)
    image[mask] = shade(brdf, normals[mask], -directions[mask], dirs, radiance, weights, chunk_pairs=chunk_pairs)
    return Render(image.astype(np.float32), mask, normals)


def render_mirror(
    env: np.ndarray,
    camera: Camera | None = None,
    *,
    shape: str = "sphere",
    color=(1.0, 1.0, 1.0),
    plane_tilt: float = 0.0,
    plane_size: float = 2.0,
    background: bool = True,
) -> Render:
    """Render a perfect mirror of reflectance ``color`` (the alpha -> 0 limit of a GGX lobe).

    Each object pixel shows ``color`` times the environment (bilinear, full resolution) in the
    reflected direction ``d - 2 (d.n) n``. This is the sharpest test of the world mapping: every
    pixel of a mirror ball probes one known direction.
    """
    env = _check_env(env)
    camera = Camera() if camera is None else camera
    mask, normals, directions = trace(camera, shape, plane_tilt=plane_tilt, plane_size=plane_size)
    image = hdri.sample_bilinear(env, directions) if background else np.zeros(directions.shape)
    d, n = directions[mask], normals[mask]
    reflected = d - 2.0 * (d * n).sum(1, keepdims=True) * n
    image[mask] = hdri.sample_bilinear(env, reflected) * np.asarray(color, dtype=np.float64)
    return Render(image.astype(np.float32), mask, normals)
