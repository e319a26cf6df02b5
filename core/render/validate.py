"""Headless validation of the bake with Cycles: reference | bake | Principled baseline, CIEDE2000, a report.

For each material and HDRI three images of the same sphere, camera and resolution are compared:

- the **reference**: the tabulated BRDF itself (nearest MERL cell, :func:`.render.merl_brdf`) rendered in
  numpy by :func:`render_reference`, the scene of :mod:`.render` with an adaptive lighting quadrature;
- the **bake**: Cycles rendering the "PM Lookup BRDF" node group (``addon/nodes.py``) of :func:`.bake.fit`;
- the **baseline**: Cycles rendering one Principled BSDF with the parameters of :func:`.bake.fit_principled`.

Each Cycles image is compared with the reference by per-pixel CIEDE2000 (:func:`.imagediff.ciede2000`,
one exposure from the reference) over the sphere's mask eroded by 1 px (silhouette pixels are partly
covered in Cycles). A material's score is the mean over those pixels; the summary gives the median and
90th percentile of the scores of the bake and the baseline and their ratio (baseline / bake), and
checks them against :data:`THRESHOLDS`. Cycles is driven in a subprocess, by the runner
:class:`CyclesRenderer` is given (``python -m core validate`` gives it the bpy wheel's Python and
``tools/validate_blender.py``): this module never imports bpy and names no script of its own.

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

Cost. The nodes depend on the geometry and the levels, not on the BRDF, so :func:`render_references`
builds them once per (material, HDRI) and sums both the reference and the bake (the ``quadrature``
check) on them; the bake's sum uses that its weights depend on the view only (:class:`_BakeKernel`:
weights and the view's Smith Lambda once per point, the lobes of all pairs in one broadcast, lobes of
zero weight skipped), and the MERL lookup computes the Rusinkiewicz angles from dot products
(:class:`.render.MerlBRDF`). The images are those of one BRDF at a time to float32 rounding
(``benchmarks/bench_reference.py`` prints old and new side by side: 2.5 times less CPU, max
difference 0). :func:`validate` computes the references in one process per core while Cycles renders
in its subprocess, and logs progress lines with ETAs.

Units and frames: radiance is linear Rec.709 in the environment's units; directions are world (z-up)
as in :mod:`.render`; BRDFs are ``f(wi, wo) -> (N, 3)`` in 1/sr in the local shading frame (+z normal).
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import hdri
from . import imagediff
from . import reference as render_mod
from ..brdf.analytic import _EPS_COS
from ..artifact import atomic_path, write_text_atomic
from ..bake.lobes import _TINY, Bake, BakeBasis, bake_error, fit, fit_principled, principled_brdf
from ..errors import CoreError, UsageError

__all__ = [
    "DEFAULT_HDRIS",
    "DEFAULT_RESOLUTION",
    "DEFAULT_SAMPLES",
    "FORMAT_VERSION",
    "KIND",
    "MAX_REFERENCE_HEIGHT",
    "THRESHOLDS",
    "CyclesRenderer",
    "MaterialCase",
    "NumpyRenderer",
    "compare",
    "find_hdri",
    "format_summary",
    "make_report",
    "merl_cases",
    "reference_height",
    "render_reference",
    "select_materials",
    "summarise",
    "validate",
    "write_contact_sheet",
]

#: ``kind`` of the JSON report, and its format version (bumped when a field changes meaning).
KIND = "perceptual-materials-validation"
FORMAT_VERSION = 1
#: ``kind`` of the job list handed to the Blender side (``addon/validate_scene.py``).
JOBS_KIND = "perceptual-materials-validation-jobs"
JOBS_VERSION = 1

#: Two contrasting bundled HDRIs: an overcast courtyard (broad sky, soft light, moderate range) and a
#: studio (a few bright softboxes on a near-black surround: sharp, high-contrast highlights).
DEFAULT_HDRIS = ("courtyard", "studio")
DEFAULT_RESOLUTION = 64
#: Cycles samples per pixel. At 64 x 64 the seed-to-seed mean CIEDE2000 is ~0.2-0.5 at 512 spp (see the
#: report's ``noise``), well below the thresholds; the render of a bake then takes 2-5 s on two cores.
DEFAULT_SAMPLES = 512
#: Thresholds on the per-material mean CIEDE2000 of the bake: median and 90th percentile at most these,
#: and the baseline's median at least ``ratio`` times the bake's.
THRESHOLDS = {"median": 2.0, "p90": 4.0, "ratio": 2.0}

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
        """Radiance (N, 3) of pixels at ``height`` rows; beyond the environment's own, its pixel's (nearest)."""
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
        self.acc = [np.zeros((len(wo_local), 3)) for _ in range(n_envs)]

    def add(self, p: np.ndarray, wi_local: np.ndarray, light_cos: list) -> None:
        """Add pairs (point indices p, sorted; local wi); ``light_cos``: per environment, L cos_i dOmega (K, 3)."""
        value = np.asarray(self.f(wi_local, self.wo[p]), dtype=np.float64)
        for acc, lc in zip(self.acc, light_cos):
            acc += _segment_sum(p, value * lc, len(self.wo))

    def finish(self) -> list:
        """The sums (P, 3), one per environment."""
        return self.acc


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

    @staticmethod
    def _tan2(c: np.ndarray) -> np.ndarray:
        mu = np.clip(c, _EPS_COS, 1.0)
        return (1.0 - mu) * (1.0 + mu) / (mu * mu)

    def _lambda(self, c: np.ndarray) -> np.ndarray:
        """GGX Smith Lambda (len(c), n) of each lobe, as :func:`.analytic.smith_lambda`; inf at or below the horizon."""
        x = self.a2 * self._tan2(c)[:, None]
        lam = 0.5 * x / (1.0 + np.sqrt(1.0 + x))
        return np.where((c > 0.0)[:, None], lam, np.inf)

    def start(self, wo_local: np.ndarray, n_envs: int = 1) -> None:
        self.wo = wo_local
        cos_o = wo_local[:, 2]
        self.cos_o = cos_o
        self.lam_o = self._lambda(cos_o)
        self.weights = self.bake.weights_at(cos_o)[:, self.lobes]  # (P, lobes, 3)
        self.acc = [np.zeros(self.weights.shape) for _ in range(n_envs)]

    def add(self, p: np.ndarray, wi_local: np.ndarray, light_cos: list) -> None:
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
        for acc, lc in zip(self.acc, light_cos):
            acc += _segment_sum(p, basis[:, :, None] * lc[:, None, :], len(self.wo))

    def finish(self) -> list:
        return [np.einsum("pjc,pjc->pc", acc, self.weights) for acc in self.acc]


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
    chunk_points: int = 128,
) -> list:
    """:func:`render_reference` of several BRDFs on one set of quadrature nodes; a list of Renders.

    The nodes (the adaptive subdivision around each point's mirror direction) depend on the geometry
    and the levels only, not on the BRDF or the environment, so they are built once and every BRDF is
    evaluated once on them: each result equals that BRDF's own :func:`render_reference`. ``env``: one
    environment (returns a list over ``brdfs``) or a list of them, all of one height (returns, per
    environment, a list over ``brdfs``): the BRDF values are then shared by the environments too.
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
    pyramids = [_Pyramid(e, base_height) for e in envs]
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
    light0 = [pyr.radiance(rows0, cols0, h0) * levels[h0].omega[rows0][:, None] for pyr in pyramids]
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

        def add_leaves(p, dirs, lights):
            """Add the pairs (points p, world directions dirs; radiance x solid angle per env) to every kernel."""
            wi_local = np.stack([_dot_rows(t[p], dirs), _dot_rows(b[p], dirs), _dot_rows(n[p], dirs)], axis=1)
            up = wi_local[:, 2] > 0.0
            if not up.all():
                p, wi_local, lights = p[up], wi_local[up], [light[up] for light in lights]
            if p.size:
                light_cos = [light * wi_local[:, 2:3] for light in lights]
                for k in kernels:
                    k.add(p, wi_local, light_cos)

        # Base level: the cosines to the normal and to the mirror of every (point, pixel) pair.
        up0 = _outer_dots(n, dirs0) > 0.0
        near = _outer_dots(mirror, dirs0) > cos_cone0
        if finest_height == h0:
            near[:] = False
        leaf_p, leaf_e = np.nonzero(~near & up0)  # row-major: sorted by point
        add_leaves(leaf_p, dirs0[leaf_e], [light[leaf_e] for light in light0])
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
            lights = [pyr.radiance(rows[leaf], cols[leaf], height) * omega for pyr in pyramids]
            add_leaves(p[leaf], dirs[leaf], lights)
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
    chunk_points: int = 128,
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


# --------------------------------------------------------------------------------------------------
# Materials


@dataclass
class MaterialCase:
    """One material to validate: its reference BRDF, its bake and its Principled baseline.

    ``brdf``: the reference ``f(wi, wo) -> (N, 3)`` in 1/sr (local frame), e.g. :func:`.render.merl_brdf`
    of a table; ``bake``: its :class:`.bake.Bake`; ``principled``: :func:`.bake.fit_principled`'s dict
    (``base_color``, ``metallic``, ``roughness``, ``specular_ior_level`` are what Blender gets);
    ``info``: JSON-able extras for the report (e.g. the bake's relative error).
    """

    name: str
    brdf: Callable
    bake: Bake
    principled: dict
    info: dict = field(default_factory=dict)


def select_materials(names, spec: str | int | None = "all") -> list[str]:
    """The materials ``spec`` selects from ``names`` (in ``names``' order).

    ``"all"`` (or None): all; an integer N (or its string): N materials spread evenly over the list
    (indices ``round(k (len - 1) / (N - 1))``, so 1 gives the first, 2 the first and last); otherwise a
    comma-separated list of names, each of which must be in ``names`` (``ValueError`` naming the unknown).
    """
    names = list(names)
    if spec is None or str(spec).strip().lower() == "all":
        return names
    text = str(spec).strip()
    if text.isdigit():
        count = int(text)
        if count < 1:
            raise ValueError("--materials N needs N >= 1")
        if count >= len(names):
            return names
        if count == 1:
            return names[:1]
        picks = sorted({int(round(k * (len(names) - 1) / (count - 1))) for k in range(count)})
        return [names[i] for i in picks]
    wanted = [w.strip() for w in text.split(",") if w.strip()]
    unknown = [w for w in wanted if w not in names]
    if unknown:
        raise ValueError(f"unknown material(s) {', '.join(unknown)}; known: {', '.join(names)}")
    return wanted


def merl_cases(space, names=None, log=None) -> list[MaterialCase]:
    """Cases for training materials of a PC space, as the survey showed them: 5-component reconstructions.

    For each name (default: all of ``space.training_names_``) the table is
    ``space.reconstruct(space.training_coefficients_[i])`` (1/sr; cells outside the basis are 0, as in
    the survey's renders); the bake and the baseline are fitted on the space's cells
    (:meth:`.bake.BakeBasis.for_space`). The reference is the table itself, nearest cell.
    """
    names = list(space.training_names_) if names is None else list(names)
    basis = BakeBasis.for_space(space)
    cases = []
    for k, name in enumerate(names):
        i = list(space.training_names_).index(name)
        table, _ = space.reconstruct(space.training_coefficients_[i])
        start = time.perf_counter()
        bake = fit(table, basis, provenance={"material": name, "source": "5-component reconstruction"})
        principled = fit_principled(table, basis)
        bake_rel, _ = bake_error(bake, table, basis)
        info = {
            "index": i,
            "bake_relative_error": float(bake_rel),
            "principled_relative_error": float(principled["relative_error"]),
            "fit_seconds": round(time.perf_counter() - start, 2),
        }
        cases.append(MaterialCase(name, render_mod.merl_brdf(table), bake, principled, info))
        if log:
            log(f"[{k + 1}/{len(names)}] fitted {name}: relative error bake {bake_rel:.3f}, "
                f"Principled {principled['relative_error']:.3f}")
    return cases


def find_hdri(name: str) -> Path:
    """The path of an HDRI: a bundled one by name (``"courtyard"`` or ``"courtyard.exr"``) or an EXR path.

    Raises ``ValueError`` listing the bundled names when it is neither.
    """
    path = Path(name)
    if path.suffix.lower() == ".exr" and path.is_file():
        return path.resolve()
    stem = path.stem if path.suffix.lower() == ".exr" else name
    for p in hdri.bundled_hdris():
        if p.stem == stem:
            return p
    bundled = ", ".join(p.stem for p in hdri.bundled_hdris()) or "none (the bpy wheel is not installed)"
    raise ValueError(f"no HDRI {name!r}: give an EXR path or a bundled name ({bundled})")


# --------------------------------------------------------------------------------------------------
# Renderers of the bake and the baseline


def _camera_dict(camera: render_mod.Camera) -> dict:
    return asdict(camera)


class RenderError(CoreError, RuntimeError):
    """Rendering the bake or the baseline failed (Blender missing or crashed, a timeout, a bad result)."""


class _CyclesRun:
    """A Cycles subprocess rendering a job list, read by a thread so the caller can work meanwhile.

    :meth:`result` waits for it and returns the Blender side's result dict, or raises
    :class:`RenderError` (one line; Blender's output goes to ``blender.log`` beside the jobs file).
    """

    def __init__(self, renderer: "CyclesRenderer", manifest: dict, jobs_path: Path, log=None):
        self.renderer = renderer
        self.log = log
        self.jobs_path = Path(jobs_path)
        self.log_path = self.jobs_path.with_name("blender.log")
        self.result_data = None
        self.error = None
        self.cpu_seconds = None
        self.total = len(manifest.get("jobs", []))
        self.root = tempfile.TemporaryDirectory(prefix="pm-validate-blender-")
        env = dict(os.environ)
        for var, sub in (("BLENDER_USER_RESOURCES", "resources"), ("BLENDER_USER_CONFIG", "config"),
                         ("BLENDER_USER_SCRIPTS", "scripts"), ("BLENDER_USER_EXTENSIONS", "extensions"),
                         ("BLENDER_USER_DATAFILES", "datafiles"), ("XDG_CACHE_HOME", "cache")):
            env[var] = str(Path(self.root.name) / sub)
            Path(env[var]).mkdir(parents=True, exist_ok=True)
        self.proc = subprocess.Popen(
            [*renderer.runner, str(self.jobs_path)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, env=env, cwd=self.root.name,
        )
        self.fired = threading.Event()
        # A timer, not a check per line: a hung Blender prints nothing.
        self.timer = threading.Timer(renderer.timeout, self._stop)
        self.timer.start()
        self.thread = threading.Thread(target=self._read, name="cycles-reader", daemon=True)
        self.thread.start()

    def _stop(self):
        self.fired.set()
        self.proc.kill()

    def _read(self):
        proc, log = self.proc, self.log
        try:
            with atomic_path(self.log_path) as tmp, open(tmp, "w", encoding="utf-8") as blender_log:
                for line in proc.stdout:  # Blender's own messages interleave: they go to the log
                    if line.startswith(RESULT_MARKER):
                        try:
                            data = json.loads(line[len(RESULT_MARKER):])
                        except (ValueError, RecursionError):
                            data = None
                        self.result_data = data if isinstance(data, dict) else {"error": "a malformed result line"}
                    elif line.startswith(PROGRESS_MARKER):
                        if log:
                            log(line[len(PROGRESS_MARKER):].rstrip())
                    else:
                        blender_log.write(line)
                if hasattr(os, "wait4"):  # the subprocess's own CPU time, for the report
                    _, status, usage = os.wait4(proc.pid, 0)
                    proc.returncode = os.waitstatus_to_exitcode(status)
                    self.cpu_seconds = round(usage.ru_utime + usage.ru_stime, 1)
                else:
                    proc.wait()
        except Exception as exc:  # reported by result(), in the caller's thread
            self.error = exc
        finally:
            self.timer.cancel()
            if proc.poll() is None:
                proc.kill()
                proc.wait()

    def result(self) -> dict:
        """Wait for the subprocess; its result dict (``timings``, ``n_renders``, ``blender``, ``cpu_seconds``)."""
        self.thread.join()
        self.root.cleanup()
        if self.fired.is_set():
            raise RenderError(f"Cycles rendering was stopped after {self.renderer.timeout:.0f} s (timeout); "
                              f"Blender's output is in {self.log_path}")
        if self.error is not None:
            raise RenderError(f"reading the Cycles subprocess failed: {self.error}")
        result = self.result_data
        if not isinstance(result, dict) or result.get("error"):
            detail = str((result or {}).get("error") or "no result line").strip().splitlines() or ["?"]
            script = Path(self.renderer.runner[-1]).name  # the Blender side's script, by the last argument
            raise RenderError(f"{script} failed (exit code {self.proc.returncode}): {detail[-1]}; "
                              f"Blender's output is in {self.log_path}")
        return dict(result, cpu_seconds=self.cpu_seconds)


class CyclesRenderer:
    """Renders jobs with Cycles by running the Blender-side ``runner`` in a subprocess.

    ``runner``: the command that renders a job list, as a sequence of arguments to which the jobs file's
    path is appended: a Python that has the bpy wheel and the script it runs (``python -m core validate``
    gives ``(sys.executable, "<repository>/tools/validate_blender.py")``). The runner prints progress and
    result lines prefixed :data:`PROGRESS_MARKER` and :data:`RESULT_MARKER`. ``samples`` per pixel (no
    adaptive sampling, no denoising), ``threads`` (0: all cores), ``timeout`` in seconds for the whole
    subprocess. :meth:`start` writes the job list (see :func:`validate`) to ``jobs_path`` and runs
    ``runner JOBS.json`` in the background (it writes one 32-bit float EXR per job); calling the renderer
    waits for the result. Blender's user folders are redirected to a temporary folder, so no user
    preference or add-on changes what is rendered.
    """

    name = "cycles"

    def __init__(self, samples: int = DEFAULT_SAMPLES, threads: int = 0, timeout: float = 6 * 3600, log=None, *,
                 runner: Sequence[str | os.PathLike]):
        self.samples = int(samples)
        self.threads = int(threads)
        self.timeout = float(timeout)
        self.log = log
        self.runner = tuple(os.fspath(part) for part in runner)
        if not self.runner:
            raise UsageError("CyclesRenderer needs a runner: the bpy Python and the script that renders a job list")

    def start(self, manifest: dict, jobs_path: Path, log=None) -> _CyclesRun:
        """Write the jobs file and start rendering; returns a handle whose ``result()`` waits.

        ``log``: where the Blender side's progress lines go (default: the renderer's ``log``).
        """
        manifest = dict(manifest, samples=self.samples, threads=self.threads)
        write_text_atomic(jobs_path, json.dumps(manifest, indent=1))
        return _CyclesRun(self, manifest, jobs_path, log if log is not None else self.log)

    def __call__(self, manifest: dict, jobs_path: Path) -> dict:
        """Render every job of ``manifest`` (written to ``jobs_path``); return the Blender side's result."""
        return self.start(manifest, jobs_path).result()


#: How the contact sheets name the renderers.
RENDERER_LABELS = {"cycles": "Cycles", "numpy": "numpy stand-in"}
#: Line prefixes of the Blender side's output (the runner's; see :class:`CyclesRenderer`).
RESULT_MARKER = "@@VALIDATE_RESULT@@ "
PROGRESS_MARKER = "@@VALIDATE_PROGRESS@@ "


class NumpyRenderer:
    """A noise-free stand-in for Cycles: renders the bake and the Principled model with :func:`render_reference`.

    What Cycles would render if it integrated exactly: :meth:`.bake.Bake.evaluate` (the node group's
    BRDF) and :func:`.bake.principled_brdf` (the baseline's model, an approximation of Blender's
    Principled BSDF). For tests and dry runs of the pipeline without bpy; it validates nothing about
    Blender. Each job is rendered at its ``height`` (the reference's quadrature level; default 512).
    """

    name = "numpy"

    def __init__(self, cases: list[MaterialCase]):
        self.cases = {c.name: c for c in cases}

    def __call__(self, manifest: dict, jobs_path: Path) -> dict:
        """Render every job of ``manifest`` to its EXR; ``jobs_path`` is written for the record."""
        write_text_atomic(jobs_path, json.dumps(manifest, indent=1))
        camera = render_mod.Camera(**manifest["camera"])
        envs = {name: hdri.read_exr(path) for name, path in manifest["hdris"].items()}
        start = time.perf_counter()
        for job in manifest["jobs"]:
            case = self.cases[job["material"]]
            if job["kind"] == "bake":
                brdf = case.bake.evaluate
            else:
                params = job["params"]
                brdf = lambda wi, wo, p=params: principled_brdf(p, wi, wo)  # noqa: E731
            img = render_reference(brdf, envs[job["hdri"]], camera, finest_height=int(job.get("height", 512)))
            hdri.write_exr(job["out"], img.image)
        return {"renderer": "numpy", "timings": {"total": time.perf_counter() - start}}


# --------------------------------------------------------------------------------------------------
# The pipeline


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)


def _principled_params(params: dict) -> dict:
    return {k: (list(map(float, params[k])) if k == "base_color" else float(params[k]))
            for k in ("base_color", "metallic", "roughness", "specular_ior_level")}


def validate(
    cases: list[MaterialCase],
    hdris,
    out_dir: str | os.PathLike,
    *,
    resolution: int = DEFAULT_RESOLUTION,
    renderer,
    noise_materials: int = 2,
    sheet_rows: int = 12,
    thresholds: dict | None = None,
    log: Callable[[str], None] | None = None,
    extra: dict | None = None,
    reuse_renders: bool = False,
    reference_workers: int = 0,
) -> dict:
    """Render, compare and report: the bake and the Principled baseline of every case against its reference.

    ``hdris``: names or paths (:func:`find_hdri`). In ``out_dir``: ``luts/<material>.exr`` (the bakes'
    lookup textures, :func:`.lut.write_lut`), ``params/<material>.json`` (the baseline's parameters),
    ``reference/<hdri>/<material>.exr`` (numpy), ``renders/<hdri>/<material>.<bake|principled>.s<seed>.exr``
    (by ``renderer``: a :class:`CyclesRenderer` given its runner, or :class:`NumpyRenderer`), ``jobs.json``
    (every job), ``render_jobs.json`` (the jobs rendered by this run), ``contact_sheet_<hdri>.png`` and
    ``report.json`` (versioned: ``kind`` :data:`KIND`, ``format_version`` :data:`FORMAT_VERSION`). The
    camera is :class:`.render.Camera` at ``resolution`` x ``resolution`` for all three images.

    Every material is also checked for what is not the bake's fault: ``quadrature`` is the bake's numpy
    render (same quadrature as the reference) against its Cycles render, and for ``noise_materials``
    materials (spread over the list) a second seed of both Cycles renders gives the seed-to-seed
    difference (``noise``). Returns the report (a dict, as written).

    ``reuse_renders``: keep the renders of an earlier run in ``out_dir`` whose job is unchanged (same
    camera, HDRI file, renderer sample count, kind, seed and material, and the same Principled
    parameters or a lookup texture whose weights equal the new bake's), and render only the others:
    for re-running the references and comparisons without Cycles; a damaged ``jobs.json`` there stops
    the run before anything is written (:func:`read_jobs`).

    Parallel work: a renderer with ``start`` (:class:`CyclesRenderer`) renders in its subprocess while
    the references are computed here, in ``reference_workers`` processes (0: one per CPU core; the
    ``fork`` start method, else in this process). Progress lines with ETAs go to ``log``. Settings out
    of range (:func:`check_settings`) and an unwritable ``out_dir`` fail before any work.
    """
    from ..bake.lut import LutError, read_lut, write_lut

    log = _locked(log or (lambda message: None))
    check_settings(resolution=resolution, noise_materials=noise_materials,
                   samples=getattr(renderer, "samples", None), threads=getattr(renderer, "threads", None),
                   reference_workers=reference_workers)
    out = Path(out_dir).resolve()  # the renderer runs in another process, from another folder
    hdri_paths = {}
    for h in hdris:
        path = find_hdri(h)
        hdri_paths[path.stem] = str(path)
    # Read back before anything is written, so a damaged file stops the run with nothing changed.
    previous = read_jobs(out / "jobs.json") if reuse_renders and (out / "jobs.json").is_file() else None
    check_output_folder(out)
    for sub in ("luts", "params", "reference", "renders"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    camera = render_mod.Camera(int(resolution), int(resolution))
    timings = {}
    start_all = time.perf_counter()

    # 1. Lookup textures, baseline parameters and per-material quadrature levels.
    heights, lut_paths, same_bake = {}, {}, {}
    for case in cases:
        lut_paths[case.name] = out / "luts" / f"{_safe(case.name)}.exr"
        if reuse_renders and lut_paths[case.name].is_file():
            try:
                old = read_lut(lut_paths[case.name])
                same_bake[case.name] = (old.weights.shape == case.bake.weights.shape
                                        and np.array_equal(old.weights, case.bake.weights)
                                        and np.array_equal(old.roughness, case.bake.roughness))
            except LutError:
                same_bake[case.name] = False
        write_lut(lut_paths[case.name], case.bake)
        write_text_atomic(out / "params" / f"{_safe(case.name)}.json", json.dumps(_principled_params(case.principled)))
        heights[case.name] = reference_height(case.bake)

    # 2. Cycles (or the stand-in) renders the bake and the baseline.
    noisy = set(select_materials([c.name for c in cases], str(noise_materials))) if noise_materials > 0 else set()
    jobs = []
    for h in hdri_paths:
        (out / "renders" / h).mkdir(parents=True, exist_ok=True)
        for case in cases:
            for seed in (0, 1) if case.name in noisy else (0,):
                for kind in ("bake", "principled"):
                    job = {
                        "id": f"{h}/{case.name}/{kind}/s{seed}",
                        "hdri": h,
                        "material": case.name,
                        "kind": kind,
                        "seed": seed,
                        "out": str(out / "renders" / h / f"{_safe(case.name)}.{kind}.s{seed}.exr"),
                        "height": heights[case.name],  # the reference's quadrature level (NumpyRenderer)
                    }
                    if kind == "bake":
                        job["lut"] = str(lut_paths[case.name])
                    else:
                        job["params"] = _principled_params(case.principled)
                    jobs.append(job)
    manifest = {
        "kind": JOBS_KIND,
        "format_version": JOBS_VERSION,
        "camera": _camera_dict(camera),
        "hdris": hdri_paths,
        "samples": getattr(renderer, "samples", None),
        "jobs": jobs,
    }
    pending = [j for j in jobs if not _reusable(j, manifest, previous, same_bake)]
    write_text_atomic(out / "jobs.json", json.dumps(manifest, indent=1))  # every job, rendered now or reused
    progress = _Progress(log)
    start = time.perf_counter()
    run = None
    render_result = {}
    if pending:
        log(f"rendering {len(pending)} images with {getattr(renderer, 'name', 'a renderer')}"
            + (f" ({len(jobs) - len(pending)} reused)" if len(pending) < len(jobs) else ""))
        if hasattr(renderer, "start"):  # in the background, while the references are computed here
            run = renderer.start(dict(manifest, jobs=pending), out / "render_jobs.json",
                                 log=progress.relay("renders", len(pending)))
        else:
            render_result = renderer(dict(manifest, jobs=pending), out / "render_jobs.json")
            timings["render_seconds"] = round(time.perf_counter() - start, 1)
    else:
        log(f"reusing all {len(jobs)} renders")

    # 3. References (numpy): the tabulated BRDF and the bake on one set of nodes, one process per core.
    ref_start = time.perf_counter()
    envs = {h: hdri.read_exr(path) for h, path in hdri_paths.items()}
    # HDRIs of one size share the BRDF values: one task per material and group of such HDRIs.
    groups = {}
    for h, e in envs.items():
        groups.setdefault(e.shape, []).append(h)
    tasks = [(tuple(g), i) for g in groups.values() for i in range(len(cases))]
    mask, normals, _ = render_mod.trace(camera)
    refs, reference_cpu = {}, 0.0
    cost = {c.name: _reference_cost(heights[c.name]) for c in cases}
    progress.begin("references", len(tasks), sum(cost[cases[i].name] for _, i in tasks))
    for (group, i), images, cpu in _reference_results(cases, envs, camera, heights, tasks, reference_workers):
        name = cases[i].name
        for h, pair in zip(group, images):
            refs[h, name] = tuple(render_mod.Render(img, mask, normals) for img in pair)
            (out / "reference" / h).mkdir(parents=True, exist_ok=True)
            hdri.write_exr(out / "reference" / h / f"{_safe(name)}.exr", pair[0])
        reference_cpu += cpu
        progress.step("references", f"{name} under {', '.join(group)} (H {heights[name]}, {cpu:.1f} CPU s)",
                      weight=cost[name])
    timings["reference_seconds"] = round(time.perf_counter() - ref_start, 1)
    timings["reference_cpu_seconds"] = round(reference_cpu, 1)
    timings["reference_workers"] = _workers(reference_workers, len(tasks))
    if run is not None:
        if progress.remaining("renders"):
            log("references done; waiting for the renders")
        render_result = run.result()
        timings["render_seconds"] = round(time.perf_counter() - start, 1)
        timings["render_cpu_seconds"] = render_result.get("cpu_seconds")
    timings.setdefault("render_seconds", 0.0)
    timings["renders"] = len(pending)
    timings["reused_renders"] = len(jobs) - len(pending)

    # 4. Comparisons.
    start = time.perf_counter()
    results, sheets = [], {}
    for h in hdri_paths:
        rows = []
        for case in cases:
            ref, baked_numpy = refs[h, case.name]
            images = {
                (kind, seed): hdri.read_exr(out / "renders" / h / f"{_safe(case.name)}.{kind}.s{seed}.exr")
                for kind in ("bake", "principled")
                for seed in ((0, 1) if case.name in noisy else (0,))
            }
            bake_stats, bake_de = compare(ref, images["bake", 0])
            base_stats, base_de = compare(ref, images["principled", 0])
            quad_stats, _ = compare(baked_numpy, images["bake", 0])
            entry = {
                "material": case.name,
                "hdri": h,
                "reference_height": heights[case.name],
                "bake": bake_stats,
                "baseline": base_stats,
                "quadrature": {k: quad_stats[k] for k in ("mean", "p95", "max", "radiance_ratio")},
            }
            if case.name in noisy:
                noise = {}
                for kind in ("bake", "principled"):
                    eroded = imagediff.erode(ref.mask, 1)
                    de = imagediff.ciede2000(images[kind, 0], images[kind, 1], eroded)
                    noise[kind] = {k: v for k, v in imagediff.summary(de, eroded).items() if k in ("mean", "p95", "max")}
                entry["noise"] = noise
            results.append(entry)
            rows.append((case.name, ref, images["bake", 0], images["principled", 0], bake_de, base_de,
                         bake_stats["mean"], base_stats["mean"]))
            log(f"{h:>10} {case.name:<28} dE bake {bake_stats['mean']:5.2f}  Principled {base_stats['mean']:5.2f}"
                f"  (quadrature {quad_stats['mean']:.2f}, H {heights[case.name]})")
        sheets[h] = write_contact_sheet(rows, out / f"contact_sheet_{_safe(h)}.png", h, max_rows=sheet_rows,
                                        renderer=RENDERER_LABELS.get(getattr(renderer, "name", ""), "renderer"))
    timings["compare_seconds"] = round(time.perf_counter() - start, 1)
    timings["total_seconds"] = round(time.perf_counter() - start_all, 1)

    report = make_report(cases, results, hdri_paths, camera, renderer, render_result, timings, sheets,
                         thresholds=thresholds, extra=extra)
    write_text_atomic(out / "report.json", json.dumps(report, indent=1, allow_nan=True))
    return report


# --------------------------------------------------------------------------------------------------
# The pipeline's helpers: settings, files read back, parallel references, progress


#: Largest image side validate accepts: references cost ~pixels x 5,000 BRDF evaluations (a 512 x 512
#: sweep would take days), and Cycles' time grows the same way.
MAX_RESOLUTION = 1024
MAX_SAMPLES = 1 << 16
#: Largest jobs file read back (``--reuse-renders``); the full sweep's is ~0.3 MB.
MAX_JOBS_BYTES = 64 << 20


def check_settings(*, resolution=DEFAULT_RESOLUTION, noise_materials=0, samples=None, threads=None,
                   reference_workers=None) -> None:
    """Refuse out-of-range settings in one line (:class:`.errors.UsageError`) before any work starts."""

    def need(name, value, lo, hi):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= int(value) <= hi:
            raise UsageError(f"{name} must be an integer from {lo} to {hi}, got {value!r}")

    need("--resolution", resolution, 1, MAX_RESOLUTION)
    need("--noise-materials", noise_materials, 0, 10_000)
    if samples is not None:
        need("--samples", samples, 1, MAX_SAMPLES)
    if threads is not None:
        need("--threads", threads, 0, 1024)
    if reference_workers is not None:
        need("--reference-workers", reference_workers, 0, 1024)


def check_output_folder(out: Path) -> None:
    """Create ``out`` if needed and check that a file can be written there; one-line :class:`.errors.CoreError`.

    Run before any long step, so an unwritable folder fails at once rather than after the renders.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CoreError(f"--out {out} exists and is not a folder; give a folder path")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test.", suffix=".tmp", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise CoreError(f"cannot write to the output folder {out}: {exc.strerror or exc}; "
                        "give a writable --out") from None


def read_jobs(path: Path) -> dict:
    """An earlier run's jobs file (:data:`JOBS_KIND`), checked; :class:`.errors.CoreError` in one line.

    Checked: a regular file of at most :data:`MAX_JOBS_BYTES`, JSON (any nesting depth is caught), the
    kind and version, and the structure :func:`_reusable` reads (``camera``, ``hdris`` objects and
    ``jobs`` a list of objects).
    """
    path = Path(path)
    fix = "delete it or run without --reuse-renders"
    if not path.is_file():
        raise CoreError(f"{path} is not a regular file; {fix}")
    size = path.stat().st_size
    if size > MAX_JOBS_BYTES:
        raise CoreError(f"{path} is {size} bytes, more than a jobs file's {MAX_JOBS_BYTES}; {fix}")
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise CoreError(f"{path} is not valid JSON ({str(exc).splitlines()[0]}); {fix}") from None
    except RecursionError:
        raise CoreError(f"{path} is nested too deeply to be a jobs file; {fix}") from None
    if not isinstance(data, dict) or data.get("kind") != JOBS_KIND:
        raise CoreError(f"{path} is not a {JOBS_KIND} file; {fix}")
    if data.get("format_version") != JOBS_VERSION:
        raise CoreError(f"{path} has format version {data.get('format_version')!r}, not {JOBS_VERSION}; {fix}")
    if not (isinstance(data.get("camera"), dict) and isinstance(data.get("hdris"), dict)
            and isinstance(data.get("jobs"), list) and all(isinstance(j, dict) for j in data["jobs"])):
        raise CoreError(f"{path} lacks the camera, hdris or jobs of a jobs file (wrong structure); {fix}")
    return data


def _locked(log: Callable[[str], None]) -> Callable[[str], None]:
    """``log`` made safe to call from the Cycles reader thread and the main thread at once."""
    lock = threading.Lock()

    def locked(message: str) -> None:
        with lock:
            log(message)

    return locked


def _clock(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}" if seconds >= 3600 \
        else f"{seconds // 60}:{seconds % 60:02d}"


class _Progress:
    """Progress lines with an ETA per stream (renders, references) and for the whole, on ``log`` (stderr).

    Each stream's ETA is its elapsed time over the work done times the work left, work being the items
    or, where given, their estimated costs (``weight``); the streams run at once, so the whole finishes
    with the slowest: ``all`` is the largest stream ETA.
    """

    def __init__(self, log):
        self.log = log
        self.streams = {}
        self.lock = threading.Lock()

    def begin(self, name: str, total: int, total_weight: float | None = None) -> None:
        with self.lock:
            # start, items done, items, work done, work
            self.streams.setdefault(name, [time.perf_counter(), 0, int(total), 0.0,
                                           float(total if total_weight is None else total_weight)])

    def remaining(self, name: str) -> int:
        s = self.streams.get(name)
        return 0 if s is None else s[2] - s[1]

    def _eta(self, s) -> float:
        start, _, _, work_done, work = s
        return (time.perf_counter() - start) / work_done * max(work - work_done, 0.0) if work_done else float("inf")

    def step(self, name: str, message: str, done: int | None = None, weight: float = 1.0) -> None:
        with self.lock:
            s = self.streams[name]
            before = s[1]
            s[1] = s[1] + 1 if done is None else int(done)
            s[3] += weight * (s[1] - before)
            etas = [self._eta(v) for v in self.streams.values() if v[1] < v[2]]
            overall = max(etas) if etas else 0.0
            line = (f"{name} [{s[1]}/{s[2]}] {message}; elapsed {_clock(time.perf_counter() - s[0])}, "
                    f"ETA {_clock(self._eta(s)) if s[1] else '?'}"
                    f" (all: {_clock(overall) if np.isfinite(overall) else '?'})")
        self.log(line)

    def relay(self, name: str, total: int):
        """A log callback for the renderer: its ``[k/n] ...`` lines become progress steps of ``name``."""
        self.begin(name, total)

        def relay(message: str) -> None:
            head, _, rest = message.partition("] ")
            if head.startswith("[") and "/" in head and head[1:].split("/")[0].isdigit():
                self.step(name, rest, done=int(head[1:].split("/")[0]))
            else:
                self.log(message)

        return relay


def _reference_cost(height: int) -> float:
    """Relative cost of a reference at ``height`` rows, for the ETA: each level adds ~0.5 of the base's.

    Measured (64 x 64, two shared cores): ~7.5 CPU s at 64 rows, ~17 at 256, ~30 at 2048.
    """
    return 1.0 + 0.5 * max(math.log2(max(int(height), 64) / 64), 0.0)


def _workers(requested: int | None, n_tasks: int) -> int:
    """Reference processes: ``requested``, or one per CPU core for 0/None; never more than the tasks."""
    n = int(requested) if requested else (os.cpu_count() or 1)
    return max(1, min(n, n_tasks))


#: What the forked reference workers inherit (set just before the pool starts, cleared after).
_WORKER_STATE: dict = {}


def _reference_task(task):
    """One material's references under a group of HDRIs of one size.

    Returns ``(task, images, CPU seconds of this process)``: per HDRI of the group, the (reference, bake)
    float32 images.
    """
    s = _WORKER_STATE
    group, i = task
    case = s["cases"][i]
    t0 = time.process_time()
    per_env = render_references([case.brdf, case.bake.evaluate], [s["envs"][h] for h in group], s["camera"],
                                finest_height=s["heights"][case.name])
    return task, tuple(tuple(r.image for r in renders) for renders in per_env), time.process_time() - t0


def _reference_results(cases, envs, camera, heights, tasks, workers):
    """Yield ``((hdris, case index), per HDRI (reference image, bake image), CPU seconds)`` for every task.

    With more than one worker and the ``fork`` start method (Linux), in a process pool whose workers
    inherit the cases (MERL tables are not re-sent); otherwise in this process. The results do not
    depend on the order or the process (each image is computed alone, by the same code).
    """
    import multiprocessing

    _WORKER_STATE.update(cases=cases, envs=envs, camera=camera, heights=heights)
    try:
        n = _workers(workers, len(tasks))
        if n > 1 and "fork" in multiprocessing.get_all_start_methods():
            # The largest levels first, so that no long task starts last.
            order = sorted(tasks, key=lambda t: -heights[cases[t[1]].name])
            with multiprocessing.get_context("fork").Pool(n) as pool:
                yield from pool.imap_unordered(_reference_task, order)
        else:
            for task in tasks:
                yield _reference_task(task)
    finally:
        _WORKER_STATE.clear()


def _reusable(job: dict, manifest: dict, previous: dict | None, same_bake: dict) -> bool:
    """Whether an earlier run's render of ``job`` (see :func:`validate`'s ``reuse_renders``) can stand."""
    if not previous or not Path(job["out"]).is_file():
        return False
    if previous.get("camera") != manifest["camera"] or previous.get("samples") != manifest["samples"]:
        return False
    if (previous.get("hdris") or {}).get(job["hdri"]) != manifest["hdris"][job["hdri"]]:
        return False
    before = next((j for j in previous.get("jobs", []) if j.get("out") == job["out"]), None)
    if before is None or any(before.get(k) != job.get(k) for k in ("kind", "seed", "material", "hdri", "params")):
        return False
    return job["kind"] != "bake" or bool(same_bake.get(job["material"]))


def make_report(cases, results, hdri_paths, camera, renderer, render_result, timings, sheets,
                thresholds=None, extra=None) -> dict:
    """The JSON report of :func:`validate` from its per-(material, HDRI) results (see the module docstring).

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
                        renderer: str = "Cycles") -> dict:
    """A PNG of reference | bake | baseline | bake error | baseline error for up to ``max_rows`` materials.

    ``rows``: ``(name, reference Render, bake image, baseline image, bake dE map, baseline dE map,
    bake mean, baseline mean)`` per material. With more materials than ``max_rows``, rows are picked at
    evenly spaced ranks of the bake's score (always the best and the worst), sorted by it. Each row is
    shown at the exposure its CIEDE2000 used (the reference's 99th percentile of luminance over the
    eroded mask -> 1); error maps use one scale, 0 to ``vmax`` CIEDE2000 (magma; black is also where
    both images clip to white). ``renderer`` names what rendered the bake and the baseline in the
    labels. Returns ``{"path", "materials"}`` (the materials shown, top to bottom).
    """
    order = sorted(range(len(rows)), key=lambda i: rows[i][6])
    if len(order) > max_rows:
        picks = sorted({int(round(k * (len(order) - 1) / (max_rows - 1))) for k in range(max_rows)})
        order = [order[k] for k in picks]
    images, labels = [], []
    for i in order:
        name, ref, bake_img, base_img, bake_de, base_de, bake_mean, base_mean = rows[i]
        k = imagediff.exposure_scale(ref.image, imagediff.erode(ref.mask, 1))
        images.append([ref.image * k, np.asarray(bake_img) * k, np.asarray(base_img) * k,
                       imagediff.error_map_image(bake_de, vmax=vmax), imagediff.error_map_image(base_de, vmax=vmax)])
        labels.append([f"{name}: reference", f"bake ({renderer})", f"Principled ({renderer})",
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
