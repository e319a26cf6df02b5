"""The reference of the validation: the sphere rendered with a tabulated BRDF by adaptive quadrature.

The reference quadrature
------------------------
:func:`.render.render` sums over a box-filtered environment of fixed height H, which needs
``H >~ 2 pi / alpha`` rows for a lobe of width alpha at every pixel of the environment: 512 rows (and
~70 s for a 64 x 64 sphere on two shared cores) already for the r = 0.112 lobe that most shiny MERL
materials put their highlight in, more than the bundled HDRIs have for chrome's. :func:`render_reference`
spends the rows where the BRDF needs them instead: it starts from a coarse level (32 rows) and, per
surface point, subdivides every environment pixel whose centre lies within ``cone`` pixel sizes of the
mirror direction of the view into its 2 x 2 children of the next level (box-filtered, so the sum over
a partition conserves the environment's integral exactly), down to ``finest_height`` rows. Beyond the
environment's own resolution the children keep their parent's radiance: the finer levels then refine
the quadrature of the BRDF only (a lobe narrower than one environment pixel is integrated over it
instead of being point-sampled at its centre, which would alias). The cost is at most
``H_base^2 + 3 pi cone^2`` per level BRDF evaluations per pixel -- ~4,600 at 2048 rows against ~260,000
for a uniform 512 rows -- so a 64 x 64 reference takes 2-10 s on two shared cores. Against uniform
quadratures where those converge (analytic lobes, 32 x 32, courtyard and studio HDRIs) it agrees to mean
CIEDE2000 0.003-0.08 (Lambertian, GGX roughness 0.3 and 0.112), 10-30 times faster.

The finest level is chosen per material from its bake (:func:`reference_height`): the sharpest GGX lobe
that carries at least 1 % of the bake's weight sets ``H >= pi / alpha`` (rounded up to a power of two),
capped at :data:`MAX_REFERENCE_HEIGHT` = 2048 rows (4x the bundled HDRIs' 512). The trade-off of the
cap: a lobe sharper than ~pi / 2048 rad (alpha < 0.0015, roughness < 0.04) would still be under-
resolved at its peak, biasing the reference of such a mirror-like material towards a box-filtered
highlight. No 5-component MERL reconstruction has such a lobe (chrome's sharpest significant lobe is
r = 0.05); and what remains is measured by the report's ``quadrature`` check: the bake rendered by the
same quadrature against the bake rendered by Cycles (which integrates GGX lobes exactly, up to noise).

Cost. The nodes depend on the geometry and the levels, not on the BRDF or the environment, so
:func:`render_references` builds them once per material and sums the reference and the bake (the
``quadrature`` check) on them under every HDRI at once (the HDRIs side by side in one pyramid's
channels); the bake's sum uses that its weights depend on the view only (:class:`_BakeKernel`:
weights and the view's Smith Lambda once per point, the lobes of all pairs in one broadcast, lobes of
zero weight skipped, the sum over pairs one sparse product), and the MERL lookup computes the
Rusinkiewicz angles from dot products (:class:`.render.MerlBRDF`). The images are those of one BRDF
at a time to float32 rounding (``benchmarks/bench_reference.py`` prints old and new side by side).
:func:`validate` computes the references in one process per core while Cycles renders in its subprocess,
and logs progress lines with ETAs.

Units and frames: radiance is linear Rec.709 in the environment's units; directions are world (z-up)
as in :mod:`.render`; BRDFs are ``f(wi, wo) -> (N, 3)`` in 1/sr in the local shading frame (+z normal).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse import csc_matrix

from .. import hdri
from .. import reference as render_mod
from ...brdf.analytic import _EPS_COS, ggx_lambda_of_tan2, tan2_theta
from ...bake.lobes import _TINY, Bake

#: Coarsest level of the adaptive quadrature: rows of the box-filtered environment everywhere.
BASE_HEIGHT = 32
#: Cap on the finest level (rows), see the module docstring.
MAX_REFERENCE_HEIGHT = 2048
#: Subdivide an environment pixel when its centre is within ``cone`` of its own angular sizes (pi / H)
#: of the mirror direction. GGX tails fall as theta^-4, so their relative change across a pixel of size
#: d at distance x is ~4 d / x: at x = 8 d it is 0.5, where a midpoint rule's error (second order) is small.
CONE = 8.0
#: Fraction of the bake's weight a lobe needs to set the finest level (:func:`reference_height`).
LOBE_FRACTION = 0.01


# --------------------------------------------------------------------------------------------------
# The reference: adaptive quadrature of the environment


def _frames(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # Any tangent frame works for an isotropic BRDF: z x n, or x x n near the poles (as core/render/reference.py).
    helper = np.where(np.abs(normals[:, 2:3]) < 0.9, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
    t = np.cross(helper, normals)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return t, np.cross(normals, t)


def _directions(rows: np.ndarray, cols: np.ndarray, height: int) -> np.ndarray:
    """World unit directions (N, 3) of the centres of pixels (rows, cols) of an equirectangular H x 2H image."""
    theta = (rows + 0.5) * (np.pi / height)
    phi = np.pi * (1.0 - (cols + 0.5) / height)  # u = (col + 0.5) / (2 H), phi = pi (1 - 2 u)
    st = np.sin(theta)
    return np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)], axis=1)


def _row_solid_angles(rows: np.ndarray, height: int) -> np.ndarray:
    """Solid angle (sr) of one pixel in each of ``rows`` of an equirectangular H x 2H image."""
    return (np.pi / height) * (np.cos(rows * (np.pi / height)) - np.cos((rows + 1) * (np.pi / height)))


class _Pyramid:
    """Box-filtered copies of an environment at heights base, 2 base, ... up to its own height."""

    def __init__(self, env: np.ndarray, base_height: int):
        h = env.shape[0]
        if h % base_height or (h // base_height) & (h // base_height - 1):
            raise ValueError(f"the environment's height {h} must be a power-of-two multiple of {base_height}")
        self.env_height = h
        self.levels = {}
        height = base_height
        while height <= h:
            self.levels[height] = hdri.downsample(env, h // height)
            height *= 2

    def radiance(self, rows: np.ndarray, cols: np.ndarray, height: int) -> np.ndarray:
        """Radiance (N, 3 x environments) of pixels at ``height`` rows; beyond the environment's own, its
        pixel's (nearest)."""
        if height in self.levels:
            return self.levels[height][rows, cols]
        f = height // self.env_height
        return self.levels[self.env_height][rows // f, cols // f]


def _check_levels(finest_height: int, base_height: int) -> None:
    ratio = int(finest_height) // int(base_height)
    if finest_height < base_height or ratio * base_height != finest_height or ratio & (ratio - 1):
        raise ValueError(f"finest_height must be a power-of-two multiple of base_height, got {finest_height}")


class _Level:
    """Per-row and per-column tables of one level (``height`` rows) of the equirectangular grid.

    Directions are ``(sin theta_r cos phi_c, sin theta_r sin phi_c, cos theta_r)`` at pixel centres (as
    :func:`_directions`), so a child's direction is two table gathers instead of four trigonometric calls.
    """

    def __init__(self, height: int):
        rows = np.arange(height)
        theta = (rows + 0.5) * (np.pi / height)
        phi = np.pi * (1.0 - (np.arange(2 * height) + 0.5) / height)
        self.sin_t, self.cos_t = np.sin(theta), np.cos(theta)
        self.cos_p, self.sin_p = np.cos(phi), np.sin(phi)
        self.omega = _row_solid_angles(rows, height)

    def directions(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """World unit directions (N, 3) of pixel centres (rows, cols)."""
        st = self.sin_t[rows]
        return np.stack([st * self.cos_p[cols], st * self.sin_p[cols], self.cos_t[rows]], axis=1)


def _segment_sum(p: np.ndarray, values: np.ndarray, size: int) -> np.ndarray:
    """Sums (size, ...) of the rows of ``values`` per point index ``p`` (sorted, non-decreasing)."""
    out = np.zeros((size,) + values.shape[1:])
    if p.size == 0:
        return out
    counts = np.bincount(p, minlength=size)
    has = counts > 0
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])[has]
    out[has] = np.add.reduceat(values, starts, axis=0)
    return out


class _GenericKernel:
    """Accumulates ``sum f(wi, wo) L cos_i dOmega`` for any BRDF callable ``f(wi, wo) -> (K, 3)``."""

    def __init__(self, f):
        self.f = f

    def start(self, wo_local: np.ndarray, n_envs: int = 1) -> None:
        self.wo = wo_local
        self.n_envs = n_envs
        self.acc = np.zeros((len(wo_local), 3 * n_envs))

    def add(self, p: np.ndarray, wi_local: np.ndarray, light_cos: np.ndarray) -> None:
        """Add pairs (point indices p, sorted; local wi); ``light_cos`` (K, 3 x environments): L cos_i dOmega."""
        value = np.asarray(self.f(wi_local, self.wo[p]), dtype=np.float64)
        self.acc += _segment_sum(p, np.tile(value, self.n_envs) * light_cos, len(self.wo))

    def finish(self) -> list:
        """The sums (P, 3), one per environment."""
        return [self.acc[:, 3 * e : 3 * e + 3] for e in range(self.n_envs)]


class _BakeKernel:
    """The same sum for a :class:`.bake.Bake`, using that its weights depend on the view only.

    :meth:`.bake.Bake.evaluate` is ``sum_j basis_j(wi, wo) W_j(cos_o)`` (basis: 1/pi and the GGX lobes of
    :func:`.bake.ggx_lobes`): per point the weights and Smith's Lambda of the view are computed once,
    the lobes of all pairs in one broadcast over the lobes, and ``sum_pairs basis_j L cos_i dOmega`` is
    accumulated per point and lobe before the weights are applied. Equal to the generic kernel on
    ``bake.evaluate`` to float64 rounding (tests/test_validate.py).
    """

    def __init__(self, bake: Bake):
        self.bake = bake
        # Lobes whose weights are 0 in every bin and channel add exactly 0 (the fit leaves several so).
        self.lobes = np.flatnonzero(np.asarray(bake.weights).max(axis=(0, 2)) > 0.0)  # columns, 0 = diffuse
        self.glossy = self.lobes[self.lobes > 0]
        self.a2 = np.asarray(bake.roughness, dtype=np.float64)[self.glossy - 1] ** 4  # alpha^2, alpha = r^2

    def _lambda(self, c: np.ndarray) -> np.ndarray:
        """GGX Smith Lambda (len(c), n) of each lobe, as :func:`.analytic.smith_lambda`; inf at or below the horizon."""
        lam = ggx_lambda_of_tan2(tan2_theta(c)[:, None], self.a2)
        lam[c <= 0.0] = np.inf
        return lam

    def start(self, wo_local: np.ndarray, n_envs: int = 1) -> None:
        self.wo = wo_local
        cos_o = wo_local[:, 2]
        self.cos_o = cos_o
        self.lam_o = self._lambda(cos_o)
        self.weights = self.bake.weights_at(cos_o)[:, self.lobes]  # (P, lobes, 3)
        n_points, n_lobes, _ = self.weights.shape
        self.acc = np.zeros((n_points, n_lobes, n_envs, 3))

    def add(self, p: np.ndarray, wi_local: np.ndarray, light_cos: np.ndarray) -> None:
        wo = self.wo[p]
        cos_i, cos_o = wi_local[:, 2], wo[:, 2]
        h = wi_local + wo
        cos_h = h[:, 2] / np.maximum(np.sqrt(np.einsum("ki,ki->k", h, h)), _TINY)
        valid = (cos_i > 0.0) & (cos_o > 0.0)
        basis = np.empty((len(p), len(self.lobes)))
        col = 0
        if self.lobes[0] == 0:
            basis[:, 0] = np.where(valid, 1.0 / np.pi, 0.0)
            col = 1
        if self.a2.size:
            # GGX D as analytic.microfacet_d, all lobes at once: a2 / (pi (sin^2 + cos^2 a2)^2); in place,
            # because these (pairs x lobes) arrays are most of a reference's cost.
            mu = np.clip(cos_h, _EPS_COS, 1.0)
            d = (mu * mu)[:, None] * self.a2
            d += ((1.0 - mu) * (1.0 + mu))[:, None]
            np.multiply(d, d, out=d)
            np.divide(self.a2 / np.pi, d, out=d)
            g = self._lambda(cos_i)
            g += self.lam_o[p]
            g += 1.0
            np.divide(d, g, out=d)
            scale = np.where(valid & (cos_h > 0.0), 1.0 / (4.0 * np.maximum(cos_i * cos_o, _TINY)), 0.0)
            np.multiply(d, scale[:, None], out=basis[:, col:])
        # sum_pairs basis[k, j] light_cos[k, c] per point, for all environments in one sparse product:
        # column k of the (points x lobes, pairs) matrix holds pair k's lobe values in its point's rows,
        # so no (pairs x lobes x channels) temporary is made (that product was most of a bake's cost).
        n_lobes = basis.shape[1]
        rows = (p[:, None] * n_lobes + np.arange(n_lobes)).ravel()
        spread = csc_matrix((basis.ravel(), rows, np.arange(0, basis.size + 1, n_lobes)),
                            shape=(len(self.wo) * n_lobes, len(p)))
        sums = spread @ light_cos  # (points x lobes, environments x 3)
        self.acc += sums.reshape(self.acc.shape)

    def finish(self) -> list:
        return [np.einsum("pjc,pjc->pc", self.acc[:, :, e], self.weights) for e in range(self.acc.shape[2])]


def _kernel(brdf):
    """The accumulator for ``brdf``: the lobe-separable one for a bake (or its ``evaluate``), else generic."""
    bake = brdf if isinstance(brdf, Bake) else getattr(brdf, "__self__", None)
    if isinstance(bake, Bake) and (brdf is bake or getattr(brdf, "__func__", None) is Bake.evaluate):
        return _BakeKernel(bake)
    f = brdf.evaluate if hasattr(brdf, "evaluate") else brdf
    if not callable(f):
        raise TypeError(f"brdf must be callable f(wi, wo) -> (N, 3) or have evaluate(wi, wo), got {brdf!r}")
    return _GenericKernel(f)


def _dot_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products (N,) of two (N, 3) arrays."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _outer_dots(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """All dot products (P, M) of rows of ``a`` (P, 3) with rows of ``b`` (M, 3), without BLAS.

    Elementwise, not a GEMM: OpenBLAS would spread this (P x 3) @ (3 x M) product over its threads,
    whose spinning costs more than the product on busy shared cores (see core/bake/lobes.py), and here the
    references already run one per core.
    """
    return a[:, 0:1] * b[:, 0] + a[:, 1:2] * b[:, 1] + a[:, 2:3] * b[:, 2]


def render_references(
    brdfs,
    env: np.ndarray,
    camera: render_mod.Camera | None = None,
    *,
    finest_height: int = 512,
    base_height: int = BASE_HEIGHT,
    cone: float = CONE,
    chunk_points: int = 32,
) -> list:
    """:func:`render_reference` of several BRDFs on one set of quadrature nodes; a list of Renders.

    The nodes (the adaptive subdivision around each point's mirror direction) depend on the geometry
    and the levels only, not on the BRDF or the environment, so they are built once and every BRDF is
    evaluated once on them: each result equals that BRDF's own :func:`render_reference`. ``env``: one
    environment (returns a list over ``brdfs``) or a list of them, all of one height (returns, per
    environment, a list over ``brdfs``): the BRDF values are then shared by the environments too.
    ``chunk_points`` surface points are summed at a time: with 32 the (pairs x lobes) temporaries stay
    in cache (20 % less CPU than 128, measured; each point's sum is the same whatever the chunk).
    """
    multi = isinstance(env, (list, tuple))
    envs = [np.asarray(e, dtype=np.float64) for e in (env if multi else [env])]
    for e in envs:
        if e.ndim != 3 or e.shape[2] != 3 or e.shape[1] != 2 * e.shape[0]:
            raise ValueError(f"env must be an equirectangular (H, 2H, 3) image, got shape {e.shape}")
    if len({e.shape for e in envs}) != 1:
        raise ValueError(f"environments rendered together must have one shape, got {[e.shape for e in envs]}")
    _check_levels(finest_height, base_height)
    kernels = [_kernel(b) for b in brdfs]
    camera = render_mod.Camera() if camera is None else camera
    mask, normals, directions = render_mod.trace(camera)
    backgrounds = [hdri.sample_bilinear(e, directions) for e in envs]
    # One pyramid of the environments side by side in the channels (H, 2H, 3 x environments): one
    # gather per node serves them all.
    pyramid = _Pyramid(np.concatenate(envs, axis=2), base_height)
    n_all = normals[mask]
    wo_all = -directions[mask]
    outs = [[np.zeros((len(n_all), 3)) for _ in kernels] for _ in envs]  # [environment][brdf]

    h0 = int(base_height)
    levels = {}
    height = h0
    while height <= finest_height:
        levels[height] = _Level(height)
        height *= 2
    rows0, cols0 = np.divmod(np.arange(h0 * 2 * h0), 2 * h0)
    dirs0 = levels[h0].directions(rows0, cols0)
    light0 = pyramid.radiance(rows0, cols0, h0) * levels[h0].omega[rows0][:, None]
    cos_cone0 = math.cos(min(cone * np.pi / h0, np.pi))

    for start in range(0, len(n_all), chunk_points):  # a loop over chunks of points, vectorised inside
        n = n_all[start : start + chunk_points]
        wo = wo_all[start : start + chunk_points]
        size = len(n)
        t, b = _frames(n)
        wo_local = np.stack([_dot_rows(t, wo), _dot_rows(b, wo), _dot_rows(n, wo)], axis=1)
        # The mirror direction of the view in the world frame: 2 (wo.n) n - wo.
        mirror = 2.0 * wo_local[:, 2:3] * n - wo
        for k in kernels:
            k.start(wo_local, len(envs))

        def add_leaves(p, dirs, light):
            """Add the pairs (points p, world directions dirs; radiance x solid angle (K, 3 x envs)) to every kernel."""
            wi_local = np.stack([_dot_rows(t[p], dirs), _dot_rows(b[p], dirs), _dot_rows(n[p], dirs)], axis=1)
            up = wi_local[:, 2] > 0.0
            if not up.all():
                p, wi_local, light = p[up], wi_local[up], light[up]
            if p.size:
                light_cos = light * wi_local[:, 2:3]
                for k in kernels:
                    k.add(p, wi_local, light_cos)

        # Base level: the cosines to the normal and to the mirror of every (point, pixel) pair.
        up0 = _outer_dots(n, dirs0) > 0.0
        near = _outer_dots(mirror, dirs0) > cos_cone0
        if finest_height == h0:
            near[:] = False
        leaf_p, leaf_e = np.nonzero(~near & up0)  # row-major: sorted by point
        add_leaves(leaf_p, dirs0[leaf_e], light0[leaf_e])
        p, e = np.nonzero(near)
        rows, cols = rows0[e], cols0[e]
        height = h0
        while p.size and height < finest_height:
            height *= 2
            level = levels[height]
            # The 2 x 2 children of every subdivided pixel (p stays sorted).
            p = np.repeat(p, 4)
            rows = 2 * np.repeat(rows, 4) + np.tile([0, 0, 1, 1], len(rows))
            cols = 2 * np.repeat(cols, 4) + np.tile([0, 1, 0, 1], len(cols))
            dirs = level.directions(rows, cols)
            if height < finest_height:
                near = _dot_rows(mirror[p], dirs) > math.cos(cone * np.pi / height)
                leaf = ~near
            else:
                near, leaf = None, slice(None)
            omega = level.omega[rows[leaf]][:, None]
            add_leaves(p[leaf], dirs[leaf], pyramid.radiance(rows[leaf], cols[leaf], height) * omega)
            if near is None:
                break
            p, rows, cols = p[near], rows[near], cols[near]
        for j, k in enumerate(kernels):
            for e, value in enumerate(k.finish()):
                outs[e][j][start : start + size] = value
    per_env = []
    for background, env_outs in zip(backgrounds, outs):
        renders = []
        for out in env_outs:
            image = background.copy()
            image[mask] = out
            renders.append(render_mod.Render(image.astype(np.float32), mask, normals))
        per_env.append(renders)
    return per_env if multi else per_env[0]


def render_reference(
    brdf,
    env: np.ndarray,
    camera: render_mod.Camera | None = None,
    *,
    finest_height: int = 512,
    base_height: int = BASE_HEIGHT,
    cone: float = CONE,
    chunk_points: int = 32,
) -> render_mod.Render:
    """Render the sphere of :mod:`.render` with ``brdf`` under ``env`` by adaptive quadrature.

    The scene, camera conventions, background and output are those of :func:`.render.render` (sphere
    of radius 1 at the origin, world z-up, Cycles' equirectangular mapping, pixel centres); only the
    lighting sum differs: per surface point, the environment box-filtered to ``base_height`` rows is
    subdivided around the mirror direction of the view (see the module docstring) down to
    ``finest_height`` rows (a power-of-two multiple of ``base_height``; above the environment's own
    height the radiance is constant within its pixels). ``brdf``: ``f(wi, wo) -> (N, 3)`` in 1/sr in the
    local frame, or an object with ``evaluate``. Returns a :class:`.render.Render` (float32 image).
    """
    return render_references([brdf], env, camera, finest_height=finest_height, base_height=base_height,
                             cone=cone, chunk_points=chunk_points)[0]


def reference_height(
    bake: Bake, fraction: float = LOBE_FRACTION, cap: int = MAX_REFERENCE_HEIGHT, floor: int = 64
) -> int:
    """Finest quadrature level (rows) for a material from its bake: ``pi / alpha`` of its sharpest lobe.

    The sharpest GGX lobe (alpha = roughness^2) whose weight, summed over bins and RGB, is at least
    ``fraction`` of the bake's total weight (diffuse included) sets ``H >= pi / alpha``, which puts about
    two environment pixels across the lobe's reflected half-width (~2 alpha rad). Rounded up to a power
    of two times :data:`BASE_HEIGHT`, at least ``floor`` and at most ``cap``.
    """
    w = np.asarray(bake.weights, dtype=np.float64).sum(axis=(0, 2))  # per column: diffuse, lobes
    total = w.sum()
    height = floor
    if total > 0:
        significant = np.flatnonzero(w[1:] >= fraction * total)
        if significant.size:
            alpha = float(bake.roughness[significant[0]]) ** 2
            height = max(height, int(math.ceil(np.pi / alpha)))
    h = BASE_HEIGHT
    while h < min(height, cap):
        h *= 2
    return int(min(h, cap))
