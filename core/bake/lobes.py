"""Baking a tabulated BRDF into BSDF closures that a Blender shader node tree can evaluate.

Why a bake: Cycles and EEVEE shader nodes see the view direction and the normal, never the light
direction, so a tabulated BRDF ``f(wi, wo)`` cannot be looked up inside a node tree. What a node tree
*can* do is weight BSDF closures by colours that depend on the view. The bake expresses the table as

    f(wi, wo) ~= w_0(cos_o) / pi + sum_j w_j(cos_o) g_j(wi, wo),

a Lambertian term (Blender's Diffuse BSDF, roughness 0) plus ``n`` single-scatter GGX lobes with F = 1 of
fixed roughness ``r_j`` (Blender's Glossy BSDF, distribution "GGX", roughness ``r_j``, so alpha = r_j^2),
whose RGB weights ``w(cos_o)`` are read from a small lookup texture indexed by cos(theta_o) (see
:mod:`core.bake.lut` for the file format and ``addon/nodes.py`` for the node group).

Conventions: directions are unit vectors in the local shading frame (+z normal) as in :mod:`core.brdf.grid`;
``wi`` is the direction towards the light, ``wo`` towards the viewer (Blender's Geometry "Incoming");
BRDF values are linear RGB in 1/sr; weights are dimensionless colours (a diffuse weight is an albedo).

The fit
-------
For each of ``m`` bins of cos(theta_o), uniform on [0, 1] with centres ``c_b = (b + 0.5) / m``, and each
RGB channel, the weights of bin b minimise

    sum_s hat_b(cos_o(s)) w_s (f_hat(s) - f(s))^2,    w_s = cos(theta_i) * mu(cell)

over MERL cells ``s`` with non-negative least squares, where ``hat_b`` is the linear-interpolation
weight that the texture gives bin b at that view (1 at c_b, 0 at the neighbouring centres, 1 beyond the
first and last centre): each bin is fitted to the views where it is rendered (see :class:`BakeBasis`).
``mu(cell)`` approximates the 4-D measure ``d omega_i d omega_o`` of the cell: the Rusinkiewicz change
of variables has ``d omega_i d omega_o = 4 cos(theta_d) d omega_h d omega_d``, and with isotropy (phi_h
integrates to 2 pi) a cell [th0, th1] x [td0, td1] x [pd0, pd1] has measure
``2 pi (cos th0 - cos th1) * 2 (sin^2 td1 - sin^2 td0) * (pd1 - pd0)``, integrated exactly over the
cell's extent (cells are half-open with MERL's values at their lower edges, so using the Jacobian at
the lower edge would give the specular cell theta_h = 0 no weight at all). The approximation is that
the BRDF and cos(theta_i) are constant over a cell (taken at its lower-edge angles, MERL's convention).
Summed over cells, the objective approximates ``int hat_b(cos_o) int (f_hat - f)^2 cos(theta_i)
d omega_i d omega_o``: the squared error of reflected radiance under uniform lighting, for the views
that bin b shades.

MERL stores phi_d in [0, pi) only; reciprocity gives the other half as the same cell with wi and wo
swapped. So every cell enters the fit twice: once as (wi, wo) at the view cosine cos(theta_o), weighted
by cos(theta_i), and once as (wo, wi) at the view cosine cos(theta_i), weighted by cos(theta_o). Without
the swapped copy each bin would see only half of the incident hemisphere.

Limits: the weights depend on the view only, so what varies with the light at a fixed view and is not
a GGX lobe cannot be expressed. The main case is Fresnel: F(theta_d) rises towards grazing light within
one view's lobe, which F = 1 lobes cannot follow. Weighted relative errors (:func:`bake_error`) are
~0.03 for metals, 0.05-0.2 for analytic plastics (0.13 at alpha 0.05) and ~0.19 for a sheen fabric;
on 20 neural MERL reconstructions the median is 0.18, against 0.45 for the best single Principled BSDF
(whose Fresnel, forced to 1 at grazing angles, is a worse fit to measured highlights).

Speed: :class:`BakeBasis` precomputes, once per lobe set, the lobe values at a fixed subsample of cells
and the per-bin Gram matrices, so a fit is a handful of matrix products (the right-hand sides) and a
batch of tiny NNLS problems solved together (:func:`nnls_gram`, pure numpy: Blender's Python has no
scipy). :class:`CoefficientBaker` goes from PC coefficients to a bake by reconstructing the BRDF at the
subsampled cells only (the BRDF is exp-linear in the coefficients, so the bake cannot be precomputed
per component). Only the offline baseline :func:`fit_principled` needs scipy.

Pure numpy; never imports bpy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ..brdf.analytic import microfacet_d, smith_g2
from ..brdf.grid import N_CELLS, N_PHI_D, N_THETA_D, N_THETA_H, SHAPE, merl_grid

__all__ = [
    "DEFAULT_N_THETA_O",
    "DEFAULT_ROUGHNESS",
    "DEFAULT_STRIDE",
    "Bake",
    "BakeBasis",
    "CoefficientBaker",
    "bake_error",
    "cell_measure",
    "default_basis",
    "fit",
    "fit_principled",
    "ggx_lobes",
    "lut_rgba",
    "nnls_gram",
    "principled_brdf",
    "restrict_space",
]

#: Blender roughness of the GGX lobes (alpha = roughness^2): eight lobes in a geometric progression of ratio
#: 1.5 (2.25 in alpha), from a sharp highlight (alpha 0.0025) to a broad lobe (alpha 0.72). A sweep over
#: analytic plastics, metals and a fabric gave a mean rendered error of 0.149 for the six lobes
#: (0.05, 0.1, 0.2, 0.35, 0.55, 0.8), 0.113 for these eight, 0.105 for ten and 0.100 for twelve: beyond
#: eight the error is dominated by what no set of F = 1 lobes can express (Fresnel rising with theta_d
#: at grazing light), so more closures buy little.
DEFAULT_ROUGHNESS = (0.05, 0.075, 0.112, 0.168, 0.252, 0.378, 0.567, 0.85)
#: Number of cos(theta_o) bins (texture rows).
DEFAULT_N_THETA_O = 16
#: Every ``stride``-th candidate cell (in MERL flat order) is used by the fit: about 17,000 of the PC
#: basis' 1.05 million cells. The rendered error of the bake changed by less than 0.001 between strides
#: 3 and 97 on the sweep's materials; 61 is prime, so the subsample does not alias with the 180 phi_d
#: or 90 theta_d cells of a row.
DEFAULT_STRIDE = 61

_TINY = 1e-300


# --------------------------------------------------------------------------------------------------
# Geometry of the MERL cells


def cell_measure(cells: np.ndarray) -> np.ndarray:
    """Measure ``d omega_i d omega_o`` (sr^2) of MERL cells (flat indices), integrated over each cell.

    ``2 pi (cos th0 - cos th1) * 2 (sin^2 td1 - sin^2 td0) * (pd1 - pd0)`` for the cell's angular extent
    (theta_h edges on MERL's square-root spacing, theta_d and phi_d uniform); the 2 pi is phi_h, which
    isotropy integrates out. The sum over all cells is 4 pi^2 (both directions over the whole sphere
    of (theta_h, theta_d) < pi/2, phi_d in [0, pi): half of all ordered pairs, by reciprocity).
    """
    cells = np.asarray(cells, dtype=np.int64)
    i_h, rest = np.divmod(cells, N_THETA_D * N_PHI_D)
    i_d = rest // N_PHI_D
    th_edges = (np.arange(N_THETA_H + 1) / N_THETA_H) ** 2 * (np.pi / 2)
    td_edges = np.arange(N_THETA_D + 1) / N_THETA_D * (np.pi / 2)
    m_h = np.cos(th_edges[:-1]) - np.cos(th_edges[1:])
    m_d = 2.0 * (np.sin(td_edges[1:]) ** 2 - np.sin(td_edges[:-1]) ** 2)
    return 2.0 * np.pi * m_h[i_h] * m_d[i_d] * (np.pi / N_PHI_D)


def ggx_lobes(cos_i, cos_o, cos_h, roughness) -> np.ndarray:
    """Single-scatter GGX lobes with F = 1, ``D G2 / (4 cos_i cos_o)`` in 1/sr, shape (N, len(roughness)).

    The closure of Blender's Glossy BSDF with distribution "GGX" (not the 5.0 default "Multiscatter
    GGX") and white colour: alpha = roughness^2, height-correlated Smith G2 as in Cycles. Cosines are
    to the normal (``cos_h`` of the half vector); 0 where either direction is at or below the horizon.
    """
    cos_i = np.asarray(cos_i, dtype=np.float64)
    cos_o = np.asarray(cos_o, dtype=np.float64)
    valid = (cos_i > 0.0) & (cos_o > 0.0)
    denom = 4.0 * np.maximum(cos_i * cos_o, _TINY)
    out = np.empty((cos_i.size, len(roughness)))
    for j, r in enumerate(roughness):  # a loop over the few lobes, each vectorised over all cells
        alpha = float(r) ** 2
        d = microfacet_d(cos_h, alpha, "ggx")
        g = smith_g2(cos_i, cos_o, alpha, "ggx")
        out[:, j] = np.where(valid, d * g / denom, 0.0)
    return out


def _check_roughness(roughness) -> np.ndarray:
    r = np.asarray(roughness, dtype=np.float64).reshape(-1)
    if r.size == 0 or np.any(~np.isfinite(r)) or np.any(r <= 0) or np.any(r > 1):
        raise ValueError(f"roughness must be a non-empty list of values in (0, 1], got {roughness!r}")
    if np.any(np.diff(r) <= 0):
        raise ValueError(f"roughness must be strictly increasing, got {roughness!r}")
    return r


#: OpenBLAS multithreads a GEMM once m * n * k exceeds 4 * 65536. On two busy cores its spinning
#: threads turned a 5 ms fit into a second, so the products over the samples of each interval are cut
#: into chunks of rows that keep every product below this size (2048 rows for the default 8 lobes).
_GEMM_SINGLE_THREAD = 4 * 65536


def _chunks(starts: np.ndarray, n_bins: int, columns: int) -> list[tuple[slice, int, int]]:
    """(rows, left bin, right bin) for the samples of each interval, in chunks of single-threaded GEMMs."""
    step = max(64, _GEMM_SINGLE_THREAD // (columns * 6) - 1)  # products are (columns x rows) @ (rows x 6)
    out = []
    for q in range(n_bins + 1):
        left, right = max(q - 1, 0), min(q, n_bins - 1)
        for lo in range(int(starts[q]), int(starts[q + 1]), step):
            out.append((slice(lo, min(lo + step, int(starts[q + 1]))), left, right))
    return out


def _bin_of(cos_theta: np.ndarray, n_bins: int) -> np.ndarray:
    return np.clip(np.floor(np.asarray(cos_theta) * n_bins).astype(np.intp), 0, n_bins - 1)


# --------------------------------------------------------------------------------------------------
# Non-negative least squares on Gram matrices, batched


def _solve_spd(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve the batch of symmetric positive definite systems a (B, k, k) x = b (B, k) by Gauss-Jordan.

    No pivoting is needed for SPD matrices (every Schur complement stays SPD). Written in numpy rather
    than ``np.linalg.solve`` because OpenBLAS threads even these 9 x 9 LAPACK calls: on two busy cores
    (Blender's viewport renders while sliders move) that made each solve up to 50 times slower.
    """
    n = a.shape[-1]
    m = np.concatenate([a, b[:, :, None]], axis=2)
    for j in range(n):  # a loop over the k pivots, each step vectorised over the batch
        row = m[:, j, :] / m[:, j, j : j + 1]
        m -= m[:, :, j : j + 1] * row[:, None, :]
        m[:, j, :] = row
    return m[:, :, n]


def nnls_gram(gram: np.ndarray, rhs: np.ndarray, max_iter: int | None = None) -> np.ndarray:
    """Solve ``min_x 0.5 x^T H x - r^T x`` subject to ``x >= 0`` for a batch of small problems.

    ``gram`` is (B, k, k) symmetric positive (semi-)definite (H = A^T A), ``rhs`` is (B, k) (r = A^T b);
    returns x (B, k), the same minimiser as ``scipy.optimize.nnls(A, b)``. Lawson and Hanson's active-set
    method run on every problem at once: each step adds, for each problem not yet optimal, the variable
    with the largest positive negative-gradient to its free set and solves the free subsystem (masked,
    batched Gauss-Jordan), stepping back along the segment when a free variable would go
    negative. Columns are scaled to unit diagonal first (the lobes differ by orders of magnitude), and a
    1e-10 ridge on that scale keeps singular systems (duplicate or empty columns) solvable.
    """
    gram = np.asarray(gram, dtype=np.float64)
    rhs = np.asarray(rhs, dtype=np.float64)
    if gram.ndim != 3 or gram.shape[1] != gram.shape[2] or rhs.shape != gram.shape[:2]:
        raise ValueError(f"expected gram (B, k, k) and rhs (B, k), got {gram.shape} and {rhs.shape}")
    n_problems, k = rhs.shape
    diag = np.einsum("bii->bi", gram)
    scale = np.where(diag > 0, np.sqrt(np.maximum(diag, _TINY)), 1.0)
    h = gram / scale[:, :, None] / scale[:, None, :]
    r = rhs / scale
    eye = np.eye(k, dtype=bool)
    h = h + 1e-10 * eye
    tol = 1e-12 * np.maximum(np.abs(r).max(axis=1, keepdims=True), _TINY)
    x = np.zeros_like(r)
    free = np.zeros((n_problems, k), dtype=bool)

    def solve_free(free_set):
        both = free_set[:, :, None] & free_set[:, None, :]
        a = np.where(both, h, eye)  # identity rows pin the non-free variables at 0
        return _solve_spd(a, np.where(free_set, r, 0.0))

    max_iter = 3 * k if max_iter is None else int(max_iter)
    for _ in range(max_iter):
        gradient = r - np.einsum("bij,bj->bi", h, x)  # negative gradient of the objective
        candidates = ~free & (gradient > tol)
        active = candidates.any(axis=1)
        if not active.any():
            break
        best = np.argmax(np.where(candidates, gradient, -np.inf), axis=1)
        free[np.flatnonzero(active), best[active]] = True
        for _ in range(max_iter):
            z = solve_free(free)
            bad = free & (z <= 0.0)
            step = bad.any(axis=1)
            x = np.where(step[:, None], x, z)
            if not step.any():
                break
            # Move from x towards z until the first free variable hits zero, then release it.
            ratio = np.where(bad, x / np.maximum(x - z, _TINY), np.inf)
            alpha = np.min(ratio, axis=1)[step]
            x[step] += alpha[:, None] * (z[step] - x[step])
            released = step[:, None] & free & (x <= tol)
            free &= ~released
            x[released] = 0.0
    return np.maximum(x, 0.0) / scale


# --------------------------------------------------------------------------------------------------
# The precomputed basis


class BakeBasis:
    """Lobe values, fitting weights and per-bin Gram matrices at a fixed subsample of MERL cells.

    Build once per lobe set and reuse for every fit. ``cells`` are the candidate flat MERL indices (the
    cells that are measured, e.g. ``PCSpace.cells_``; default every cell with both directions above the
    horizon); every ``stride``-th of them, in flat MERL order, is kept (MERL's flat order has phi_d
    fastest, so a stride coprime with 180 spreads over all angles). ``roughness`` lists the GGX lobes in
    Blender's convention (alpha = r^2), strictly increasing; ``n_theta_o`` bins are uniform in cos(theta_o)
    on [0, 1], with centres ``c_b = (b + 0.5) / n_theta_o``, which are also the texel centres of the
    lookup texture.

    What is fitted is what is rendered: the texture interpolates the weights linearly between bin
    centres, so the weights of bin b are fitted to the samples whose view cosine lies between c_(b-1) and
    c_(b+1), each weighted by the hat function of b at its view cosine (the linear-interpolation weight
    that b gets there; 1 beyond the first and last centres, as the texture's "Extend" does). This is a
    local (moving) least-squares fit: bins stay independent, so a fit is still a batch of tiny NNLS
    problems, yet neighbouring bins agree where the renderer blends them. Fitting each bin to its own
    samples only would let a sparsely sampled bin (at grazing angles) pick weights that blow up when
    interpolated into its neighbour's range.

    Attributes: ``cells`` (S,) kept flat indices, sorted by the interval between bin centres that holds
    their view cosine (values given in this order need no gather for orientation 0); ``roughness`` (n,); ``cos_theta_o`` (m,) bin centres; ``design`` (S, 1 + n)
    basis functions [1/pi, g_1..g_n] in 1/sr; ``gram`` (m, 1 + n, 1 + n) the hat-weighted Gram matrices;
    ``n_samples`` (m,) number of samples (cells times orientations) with a non-zero hat weight per bin.
    Orientation 0 of a cell is (wi, wo) as stored, orientation 1 its reciprocal copy (wo, wi).
    """

    def __init__(
        self,
        cells: np.ndarray | None = None,
        roughness=DEFAULT_ROUGHNESS,
        n_theta_o: int = DEFAULT_N_THETA_O,
        stride: int = DEFAULT_STRIDE,
    ):
        g = merl_grid()
        if int(n_theta_o) < 2 or int(stride) < 1:
            raise ValueError(f"n_theta_o must be >= 2 and stride >= 1, got {n_theta_o!r} and {stride!r}")
        self.roughness = _check_roughness(roughness)
        self.n_theta_o = m = int(n_theta_o)
        self.stride = int(stride)
        self.cos_theta_o = (np.arange(m) + 0.5) / m
        candidates = np.flatnonzero((g.cos_i > 0) & (g.cos_o > 0)) if cells is None else np.asarray(cells)
        candidates = np.unique(candidates.astype(np.int64))  # sorted: flat MERL order
        if candidates.size and (candidates[0] < 0 or candidates[-1] >= N_CELLS):
            raise ValueError("cells must be flat MERL indices in [0, 1458000)")
        candidates = candidates[(g.cos_i[candidates] > 0) & (g.cos_o[candidates] > 0)]
        kept = candidates[:: self.stride]
        if kept.size == 0:
            raise ValueError("no cell with both directions above the horizon to fit")
        self.cells = kept[np.argsort(self._interval(g.cos_o[kept]), kind="stable")]
        cos_i, cos_o, cos_h = g.cos_i[self.cells], g.cos_o[self.cells], g.half[self.cells, 2]
        lobes = ggx_lobes(cos_i, cos_o, cos_h, self.roughness)
        self.design = np.concatenate([np.full((len(self.cells), 1), 1.0 / np.pi), lobes], axis=1)
        measure = cell_measure(self.cells)
        k = self.n_lobes + 1
        # Per orientation: samples sorted by the interval [c_(q-1), c_q] holding their view cosine, and
        # [w_L g, w_L, w_R g, w_R] with w_L / w_R the fitting weight times the hat weight of the bin on
        # the left / right of the interval: one GEMM per interval against [f, f^2] then gives both bins'
        # right-hand sides and totals.
        self._order, self._chunks, self._blocks = [], [], []
        self.gram = np.zeros((m, k, k))
        self.n_samples = np.zeros(m, dtype=np.int64)
        for view, light in ((cos_o, cos_i), (cos_i, cos_o)):
            q = self._interval(view)
            order = np.argsort(q, kind="stable")
            starts = np.searchsorted(q[order], np.arange(m + 2))
            t = np.clip(view[order] * m - 0.5 - (q[order] - 1), 0.0, 1.0)  # hat weight of the right bin
            w = measure[order] * light[order]
            w_left, w_right = w * (1.0 - t), w * t
            design = self.design[order]
            block = np.concatenate(
                [design * w_left[:, None], w_left[:, None], design * w_right[:, None], w_right[:, None]], axis=1
            )
            chunks = _chunks(starts, m, block.shape[1])
            for sl, left, right in chunks:
                self.gram[left] += block[sl, :k].T @ design[sl]
                self.gram[right] += block[sl, k + 1 : 2 * k + 1].T @ design[sl]
                self.n_samples[left] += np.count_nonzero(w_left[sl])
                self.n_samples[right] += np.count_nonzero(w_right[sl])
            self._order.append(order)
            self._chunks.append(chunks)
            self._blocks.append(block)
        # Orientation 0 is sorted by construction of `cells`: its values need no gather.
        self._identity0 = np.array_equal(self._order[0], np.arange(len(self.cells)))

    def _interval(self, cos_view: np.ndarray) -> np.ndarray:
        """Index q in [0, m] of the interval [c_(q-1), c_q] between bin centres holding each cosine."""
        return np.clip(np.floor(cos_view * self.n_theta_o - 0.5).astype(np.intp) + 1, 0, self.n_theta_o)

    @property
    def n_cells(self) -> int:
        """Number of cells S the fit uses (each enters twice, once per orientation)."""
        return len(self.cells)

    @property
    def n_lobes(self) -> int:
        """Number of GGX lobes n (the texture has 1 + n columns)."""
        return len(self.roughness)

    @classmethod
    def for_space(cls, space, **kwargs) -> "BakeBasis":
        """A basis on the cells of a fitted :class:`core.space.pca.PCSpace` (its measured cells)."""
        return cls(cells=space.cells_, **kwargs)

    def moments(self, values: np.ndarray, mask: np.ndarray | None = None):
        """Per-bin hat-weighted sums for values (S, 3) at :attr:`cells`, in 1/sr.

        Returns ``(gram, rhs, total)``: ``gram`` (m, k, k) sum w g g^T (the precomputed one when ``mask``
        is None), ``rhs`` (m, k, 3) sum w g f, ``total`` (m, 3) sum w f^2; ``mask`` (S,) drops cells.
        """
        v = np.asarray(values, dtype=np.float64)
        m, k = self.n_theta_o, 1 + self.n_lobes
        v2 = np.concatenate([v, v * v], axis=1)  # [f, f^2], (S, 6)
        out = np.zeros((m, 2 * (k + 1), 6))
        gram = self.gram if mask is None else np.zeros((m, k, k))
        for o in range(2):
            order, block = self._order[o], self._blocks[o]
            # np.take is several times faster than fancy indexing for this gather.
            vs = v2 if (o == 0 and self._identity0) else np.take(v2, order, axis=0)
            if mask is not None:
                keep = np.take(np.asarray(mask, dtype=np.float64), order)
                block = block * keep[:, None]
                design = self.design[order]
            for sl, left, right in self._chunks[o]:  # a loop over ~50 chunks of samples, not over cells
                prod = block[sl].T @ vs[sl]
                out[left, : k + 1] += prod[: k + 1]
                out[right, k + 1 :] += prod[k + 1 :]
                if mask is not None:
                    gram[left] += block[sl, :k].T @ design[sl]
                    gram[right] += block[sl, k + 1 : 2 * k + 1].T @ design[sl]
        both = out[:, : k + 1] + out[:, k + 1 :]
        return gram, both[:, :k, :3], both[:, k, 3:]

    def values_at_cells(self, table: np.ndarray) -> np.ndarray:
        """Values (S, 3) at :attr:`cells` of a MERL table (90, 90, 180, 3) or flat (1458000, 3)."""
        t = np.asarray(table)
        if t.shape == (*SHAPE, 3):
            t = t.reshape(N_CELLS, 3)
        if t.shape != (N_CELLS, 3):
            raise ValueError(f"expected a MERL table (90, 90, 180, 3), got shape {np.shape(table)}")
        return t[self.cells]


# --------------------------------------------------------------------------------------------------
# The bake


@dataclass
class Bake:
    """A BRDF baked into a diffuse term plus GGX lobes with view-dependent RGB weights.

    ``roughness`` (n,) Blender roughness of the GGX lobes (alpha = r^2); ``cos_theta_o`` (m,) bin centres
    (cos of the view elevation), increasing; ``weights`` (m, 1 + n, 3) float32, non-negative: column 0 is
    the Diffuse BSDF colour (albedo; the lobe is colour / pi), columns 1.. the Glossy BSDF colours;
    ``relative_error`` (m,) per-bin weighted relative RMS error of the fit, sqrt(sum w (f_hat - f)^2 /
    sum w f^2) over the bin's hat-weighted samples and RGB with that bin's weights (NaN where a bin had
    no samples and was filled from its neighbour; :func:`bake_error` measures the bake as rendered); ``provenance`` free-form JSON-able metadata.
    """

    roughness: np.ndarray
    cos_theta_o: np.ndarray
    weights: np.ndarray
    relative_error: np.ndarray
    provenance: dict = field(default_factory=dict)

    def __post_init__(self):
        self.roughness = _check_roughness(self.roughness)
        self.cos_theta_o = np.asarray(self.cos_theta_o, dtype=np.float64).reshape(-1)
        self.weights = np.asarray(self.weights, dtype=np.float32)
        self.relative_error = np.asarray(self.relative_error, dtype=np.float64).reshape(-1)
        m, n = len(self.cos_theta_o), len(self.roughness)
        if self.weights.shape != (m, 1 + n, 3):
            raise ValueError(f"weights must have shape ({m}, {1 + n}, 3), got {self.weights.shape}")
        if self.relative_error.shape != (m,):
            raise ValueError(f"relative_error must have shape ({m},), got {self.relative_error.shape}")
        if m == 0 or np.any(np.diff(self.cos_theta_o) <= 0) or self.cos_theta_o[0] < 0 or self.cos_theta_o[-1] > 1:
            raise ValueError("cos_theta_o must be non-empty, strictly increasing and within [0, 1]")
        if not np.all(np.isfinite(self.weights)):
            raise ValueError("weights contain NaN or infinity")
        if np.any(self.weights < 0):
            raise ValueError("weights must be non-negative (closure colours)")

    def weights_at(self, cos_o: np.ndarray) -> np.ndarray:
        """Weights (N, 1 + n, 3) at view cosines (N,), interpolated exactly as the node group samples them.

        Linear between bin centres and constant beyond the first and last (Blender's "Linear"
        interpolation with "Extend"), for uniform bins; for any other bin layout, piecewise linear.
        """
        c = np.asarray(cos_o, dtype=np.float64).reshape(-1)
        centres = self.cos_theta_o
        if len(centres) == 1:
            return np.broadcast_to(self.weights[0], (len(c),) + self.weights.shape[1:]).astype(np.float64)
        pos = np.interp(c, centres, np.arange(len(centres)))
        i0 = np.minimum(np.floor(pos).astype(np.intp), len(centres) - 2)
        t = (pos - i0)[:, None, None]
        w = self.weights.astype(np.float64)
        return (1.0 - t) * w[i0] + t * w[i0 + 1]

    def evaluate(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """The baked BRDF (N, 3) in 1/sr at unit direction pairs (N, 3), local frame (+z normal).

        ``wo`` is the view direction (its cosine picks the weights), ``wi`` the light direction; what the
        node group renders, up to texture filtering. 0 where either direction is at or below the horizon.
        """
        wi = np.atleast_2d(np.asarray(wi, dtype=np.float64))
        wo = np.atleast_2d(np.asarray(wo, dtype=np.float64))
        h = wi + wo
        cos_h = h[:, 2] / np.maximum(np.linalg.norm(h, axis=1), _TINY)
        cos_i, cos_o = wi[:, 2], wo[:, 2]
        valid = (cos_i > 0) & (cos_o > 0)
        lobes = ggx_lobes(cos_i, cos_o, cos_h, self.roughness)
        basis = np.concatenate([np.where(valid, 1.0 / np.pi, 0.0)[:, None], lobes], axis=1)
        return np.einsum("nk,nkc->nc", basis, self.weights_at(cos_o))


def lut_rgba(bake: Bake) -> np.ndarray:
    """Texture pixels (m, 1 + n, 4) float32 of a bake, RGBA with alpha 1, bottom row first (:mod:`core.bake.lut`'s layout).

    This is the layout of Blender's ``Image.pixels`` (rows bottom-up, RGBA): pass ``.ravel()`` to
    ``image.pixels.foreach_set``. Row b is bin b of cos(theta_o); column 0 the diffuse colour, column j
    the j-th GGX lobe's colour.
    """
    m, k = bake.weights.shape[:2]
    out = np.ones((m, k, 4), dtype=np.float32)
    out[..., :3] = bake.weights
    return out


def _as_cell_values(values: np.ndarray, basis: BakeBasis) -> np.ndarray:
    v = np.asarray(values)
    if v.shape == (basis.n_cells, 3):
        return v
    return basis.values_at_cells(v)


def _as_cell_mask(measured, basis: BakeBasis) -> np.ndarray | None:
    if measured is None:
        return None
    m = np.asarray(measured, dtype=bool)
    if m.shape == (basis.n_cells,):
        out = m
    elif m.size == N_CELLS:
        out = m.reshape(-1)[basis.cells]
    else:
        raise ValueError(f"measured must have shape {SHAPE} or ({basis.n_cells},), got {m.shape}")
    return None if out.all() else out


@lru_cache(maxsize=1)
def default_basis() -> BakeBasis:
    """The default :class:`BakeBasis` (default lobes, bins and stride over every cell above the horizon), cached."""
    return BakeBasis()


def fit(table_or_cell_values: np.ndarray, basis: BakeBasis | None = None, measured=None, provenance=None) -> Bake:
    """Bake a BRDF: per cos(theta_o) bin and RGB channel, NNLS weights of [diffuse, lobe_1..lobe_n].

    ``table_or_cell_values`` is a MERL table (90, 90, 180, 3) or (1458000, 3) in 1/sr, or its values
    (S, 3) at ``basis.cells`` (what :meth:`core.space.pca.PCSpace.reconstruct_cells` gives on a restricted
    space). Only the basis cells enter the fit; ``measured`` (a MERL-shaped or (S,) bool mask) drops
    more (then the Gram matrices are recomputed: still vectorised, a few ms slower). Values must be
    finite; negative values are fitted as given. Bins without samples copy the weights of the nearest
    bin that has some. Weights are rounded to float32 (what the texture stores) before the errors are
    computed, so the reported error is the error of the texture. ``basis`` defaults to
    :func:`default_basis`.
    """
    basis = default_basis() if basis is None else basis
    values = _as_cell_values(table_or_cell_values, basis)
    if not np.all(np.isfinite(values)):
        raise ValueError("BRDF values contain NaN or infinity")
    mask = _as_cell_mask(measured, basis)
    gram, rhs, total = basis.moments(values, mask)
    m, k = gram.shape[:2]
    # One NNLS problem per (bin, channel): the Gram matrix is shared by the three channels.
    h = np.repeat(gram, 3, axis=0)
    r = rhs.transpose(0, 2, 1).reshape(m * 3, k)
    x = nnls_gram(h, r).reshape(m, 3, k).transpose(0, 2, 1).astype(np.float32)
    xd = x.astype(np.float64)
    sse = np.einsum("bjc,bjl,blc->b", xd, gram, xd) - 2.0 * np.einsum("bjc,bjc->b", xd, rhs) + total.sum(axis=1)
    denom = total.sum(axis=1)
    empty = ~(np.einsum("bii->b", gram) > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.where(denom > 0, np.sqrt(np.maximum(sse, 0.0) / np.where(denom > 0, denom, 1.0)), 0.0)
    rel[empty] = np.nan
    if empty.all():
        raise ValueError("no measured cell left to fit")
    if empty.any():  # fill from the nearest bin with data, so the texture has no holes
        full = np.flatnonzero(~empty)
        nearest = full[np.argmin(np.abs(np.arange(m)[:, None] - full[None, :]), axis=1)]
        x = x[nearest]
    prov = {"stride": basis.stride, "n_cells": basis.n_cells}
    prov.update(provenance or {})
    return Bake(basis.roughness.copy(), basis.cos_theta_o.copy(), x, rel, prov)


def bake_error(
    bake: Bake, table_or_cell_values: np.ndarray, basis: BakeBasis | None = None
) -> tuple[float, np.ndarray]:
    """Weighted relative RMS error of ``bake.evaluate`` against a table, over the basis cells, as rendered.

    Unlike :attr:`Bake.relative_error` (the fit's own residual per bin), this evaluates the bake the way
    the node group renders it (weights interpolated between bin centres) and weights each sample by
    ``mu cos(theta_i) cos(theta_o)``: the fit's weight times the projected area of the view, so views
    count as often as they cover pixels of a rendered sphere (grazing views cover few). Both orientations
    of every cell are used. Returns ``(overall, per_bin)``: sqrt(sum w |f_hat - f|^2 / sum w |f|^2) over
    all samples, and the same over the samples whose view cosine falls in each bin (m,) (NaN if none).
    ``basis`` (default :func:`default_basis`) gives the cells, not the lobes: any basis will do.
    """
    return _weighted_error(bake.evaluate, table_or_cell_values, default_basis() if basis is None else basis)


def _weighted_error(brdf, table_or_cell_values, basis: BakeBasis) -> tuple[float, np.ndarray]:
    g = merl_grid()
    values = np.asarray(_as_cell_values(table_or_cell_values, basis), dtype=np.float64)
    wi, wo = g.wi[basis.cells], g.wo[basis.cells]
    weight = cell_measure(basis.cells) * wi[:, 2] * wo[:, 2]
    m = basis.n_theta_o
    num, den = np.zeros(m), np.zeros(m)
    for light, view in ((wi, wo), (wo, wi)):
        squared_error = ((brdf(light, view) - values) ** 2).sum(axis=1)
        bins = _bin_of(view[:, 2], m)
        num += np.bincount(bins, weight * squared_error, minlength=m)
        den += np.bincount(bins, weight * (values**2).sum(axis=1), minlength=m)
    with np.errstate(invalid="ignore", divide="ignore"):
        per_bin = np.where(den > 0, np.sqrt(num / np.where(den > 0, den, 1.0)), np.nan)
    overall = float(np.sqrt(num.sum() / den.sum())) if den.sum() > 0 else float("nan")
    return overall, per_bin


# --------------------------------------------------------------------------------------------------
# From PC coefficients


def restrict_space(space, cells: np.ndarray):
    """A copy of a fitted :class:`core.space.pca.PCSpace` whose arrays hold only the given cells (flat indices).

    Its ``reconstruct_cells`` then evaluates the BRDF at those cells only, with exactly the code of the
    full space; ``cells`` must all be cells of ``space``.
    """
    from ..space.pca import PCSpace

    space._check_fitted()
    cells = np.asarray(cells, dtype=np.int64)
    order = np.argsort(space.cells_, kind="stable")
    pos = np.searchsorted(space.cells_[order], cells)
    pos = np.minimum(pos, len(order) - 1)
    rows = order[pos]
    if not np.array_equal(space.cells_[rows], cells):
        raise ValueError("some cells are not cells of the PC space")
    return PCSpace(
        n_components=space.n_components,
        eps=space.eps,
        eta=space.eta,
        cells_=space.cells_[rows],
        cos_weight_=space.cos_weight_[rows],
        median_=space.median_[rows],
        mean_=space.mean_[rows],
        components_=np.ascontiguousarray(space.components_[rows]),
        singular_values_=space.singular_values_,
        explained_variance_ratio_=space.explained_variance_ratio_,
        training_names_=space.training_names_,
        training_coefficients_=space.training_coefficients_,
        provenance_=dict(space.provenance_),
    )


class CoefficientBaker:
    """PC coefficients (K, 3) -> :class:`Bake`, for live editing.

    ``space`` is a :class:`core.space.pca.PCSpace` (for a control space, pass ``control_space.basis``).
    Holds a :class:`BakeBasis` on the space's cells (``basis_kwargs`` are passed to it) and the space
    restricted to the basis' subsampled cells, so a call reconstructs the BRDF at S cells instead of
    the space's million and fits it. ``baker(coefficients)`` returns the bake; ``baker.lut(coefficients)``
    the texture pixels (see :func:`lut_rgba`).
    """

    def __init__(self, space, basis: BakeBasis | None = None, **basis_kwargs):
        self.basis = basis if basis is not None else BakeBasis.for_space(space, **basis_kwargs)
        self.space = restrict_space(space, self.basis.cells)

    def __call__(self, coefficients: np.ndarray, provenance=None) -> Bake:
        """The bake of the BRDF with PC coefficients (K, 3)."""
        return fit(self.space.reconstruct_cells(coefficients), self.basis, provenance=provenance)

    def lut(self, coefficients: np.ndarray) -> np.ndarray:
        """Lookup-texture pixels (m, 1 + n, 4) float32 of the BRDF with PC coefficients (K, 3)."""
        return lut_rgba(self(coefficients))


# --------------------------------------------------------------------------------------------------
# Baseline: the best single Principled BSDF

_PRINCIPLED_KEYS = ("base_color", "metallic", "roughness", "specular_ior_level")


def principled_brdf(params: dict, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """An analytic approximation (N, 3), 1/sr, of Blender's Principled BSDF (reflection only, opaque).

    ``params``: ``base_color`` RGB in [0, 1], ``metallic`` in [0, 1], ``roughness`` in [0, 1]
    (alpha = roughness^2, floored at 1e-3), ``specular_ior_level`` in [0, 1] (0.5 = IOR 1.5 unchanged).
    The model is ``(1 - metallic) [d + F_s G D / (4 cos_i cos_o)] + metallic F_m G D / (4 cos_i cos_o)``,
    single-scatter GGX with height-correlated Smith G, and:

    - dielectric Fresnel F_s: Schlick with F0 = 0.08 * specular_ior_level (Blender uses the exact
      dielectric Fresnel of the IOR that the level implies; at IOR 1.5 Schlick is within ~0.01);
    - metallic Fresnel F_m: Schlick with F0 = base colour (Blender's F82-tint model with white tint);
    - diffuse d = base / pi * (1 - F_s(cos_i)) (1 - F_s(cos_o)): the energy the specular layer takes away,
      approximated by the Fresnel of a smooth layer instead of Blender's tabulated albedo of a rough one;
    - no multiple-scattering compensation (Blender's default "Multiscatter GGX" adds up to ~30% energy at
      roughness 1), no sheen, coat, subsurface or transmission.
    """
    wi = np.atleast_2d(np.asarray(wi, dtype=np.float64))
    wo = np.atleast_2d(np.asarray(wo, dtype=np.float64))
    h = wi + wo
    norm = np.maximum(np.linalg.norm(h, axis=1), _TINY)
    cos_h = h[:, 2] / norm
    cos_d = np.clip(0.5 * norm, 0.0, 1.0)  # wi . h for unit vectors
    return _principled(params, wi[:, 2], wo[:, 2], cos_h, cos_d)


def _principled(params, cos_i, cos_o, cos_h, cos_d):
    base = np.clip(np.asarray(params["base_color"], dtype=np.float64), 0.0, 1.0)
    metallic = float(np.clip(params["metallic"], 0.0, 1.0))
    alpha = max(float(np.clip(params["roughness"], 0.0, 1.0)) ** 2, 1e-3)
    f0 = 0.08 * float(np.clip(params["specular_ior_level"], 0.0, 1.0))
    valid = (cos_i > 0) & (cos_o > 0)
    spec = ggx_lobes(cos_i, cos_o, cos_h, [np.sqrt(alpha)])[:, 0]

    def schlick(c, f):
        return f + (1.0 - f) * (1.0 - np.clip(c, 0.0, 1.0)) ** 5

    f_s = schlick(cos_d, f0)
    f_m = schlick(cos_d[:, None], base[None, :])
    diffuse = np.where(valid, (1.0 - schlick(cos_i, f0)) * (1.0 - schlick(cos_o, f0)) / np.pi, 0.0)
    dielectric = diffuse[:, None] * base + (f_s * spec)[:, None]
    return (1.0 - metallic) * dielectric + metallic * f_m * spec[:, None]


def _principled_starts(target, weight, cos_i, cos_o, cos_h, cos_d, n_starts: int = 2) -> list[np.ndarray]:
    """Starting points for :func:`fit_principled` from a coarse search over roughness.

    Measured highlights are sharp, and from a rough start the optimiser sees no gradient towards them.
    For each roughness on a grid, pure dielectric (metallic 0) and pure metal (metallic 1) are fitted in
    closed form: with the diffuse attenuation frozen at F0 = 0.04 the model is linear in (base colour,
    F0) for the dielectric and in the base colour for the metal. The ``n_starts`` best become starts.
    """
    c5 = (1.0 - np.clip(cos_d, 0.0, 1.0)) ** 5
    attenuation = (1.0 - (0.04 + 0.96 * (1 - cos_i) ** 5)) * (1.0 - (0.04 + 0.96 * (1 - cos_o) ** 5)) / np.pi
    candidates = []
    for r in np.geomspace(0.03, 1.0, 16):
        spec = ggx_lobes(cos_i, cos_o, cos_h, [r])[:, 0]
        # Dielectric: f_c = base_c * attenuation + (c5 + f0 (1 - c5)) spec; unknowns base (3) and f0.
        a_base, a_f0 = attenuation, (1.0 - c5) * spec
        rhs = target - (c5 * spec)[:, None]
        gram = np.zeros((4, 4))
        vec = np.zeros(4)
        gram[:3, :3] = np.eye(3) * (weight @ (a_base * a_base))
        gram[:3, 3] = gram[3, :3] = weight @ (a_base * a_f0)
        gram[3, 3] = 3.0 * (weight @ (a_f0 * a_f0))
        vec[:3] = (weight * a_base) @ rhs
        vec[3] = (weight * a_f0) @ rhs.sum(axis=1)
        x = np.linalg.lstsq(gram, vec, rcond=None)[0]
        base, level = np.clip(x[:3], 0.0, 1.0), float(np.clip(x[3] / 0.08, 0.0, 1.0))
        candidates.append(np.r_[base, 0.0, r, level])
        # Metal: f_c = (base_c (1 - c5) + c5) spec.
        a_m = (1.0 - c5) * spec
        base_m = np.clip(((weight * a_m) @ rhs) / max(weight @ (a_m * a_m), _TINY), 0.0, 1.0)
        candidates.append(np.r_[base_m, 1.0, r, 0.5])
    costs = []
    for x in candidates:
        params = {"base_color": x[:3], "metallic": x[3], "roughness": x[4], "specular_ior_level": x[5]}
        model = _principled(params, cos_i, cos_o, cos_h, cos_d)
        costs.append(weight @ ((model - target) ** 2).sum(axis=1))
    return [candidates[i] for i in np.argsort(costs)[:n_starts]]


def fit_principled(table_or_cell_values: np.ndarray, basis: BakeBasis | None = None, max_cells: int = 20000) -> dict:
    """The best single Principled BSDF (approximated by :func:`principled_brdf`) for a BRDF: the baseline.

    Weighted least squares (scipy.optimize.least_squares, bounded, from a few starting points) on the
    basis cells with the bake's weights (both orientations; the model is reciprocal so their weights
    add up to mu (cos_i + cos_o)), thinned to at most ``max_cells`` cells by a regular stride for speed,
    started from the two best closed-form fits of a coarse roughness search (:func:`_principled_starts`).
    Returns a dict with ``base_color`` (3), ``metallic``, ``roughness``, ``specular_ior_level`` (Blender's
    socket values), ``cost`` (the weighted sum of squares) and ``relative_error`` (overall) and
    ``relative_error_per_bin`` (m,) measured exactly like :func:`bake_error` on all basis cells.
    ``basis`` defaults to :func:`default_basis`.
    """
    from scipy.optimize import least_squares

    basis = default_basis() if basis is None else basis
    g = merl_grid()
    values = np.asarray(_as_cell_values(table_or_cell_values, basis), dtype=np.float64)
    thin = np.arange(0, basis.n_cells, max(1, int(np.ceil(basis.n_cells / max_cells))))
    cells = basis.cells[thin]
    cos_i, cos_o, cos_h = g.cos_i[cells], g.cos_o[cells], g.half[cells, 2]
    cos_d = g.diff[cells, 2]
    sqrt_w = np.sqrt(cell_measure(cells) * (cos_i + cos_o))
    target = values[thin]
    scale = np.sqrt(np.sum(sqrt_w[:, None] ** 2 * target**2)) or 1.0

    def unpack(p):
        return {"base_color": p[:3], "metallic": p[3], "roughness": p[4], "specular_ior_level": p[5]}

    def residuals(p):
        model = _principled(unpack(p), cos_i, cos_o, cos_h, cos_d)
        return ((model - target) * sqrt_w[:, None]).ravel() / scale

    starts = _principled_starts(target, sqrt_w**2, cos_i, cos_o, cos_h, cos_d)
    lower = np.array([0, 0, 0, 0, 0.03, 0])
    upper = np.array([1, 1, 1, 1, 1, 1.0])
    best = None
    for x0 in starts:
        sol = least_squares(residuals, x0, bounds=(lower, upper), x_scale="jac", max_nfev=200)
        if best is None or sol.cost < best.cost:
            best = sol
    params = unpack(best.x)
    overall, per_bin = _weighted_error(lambda wi, wo: principled_brdf(params, wi, wo), values, basis)
    return {
        "base_color": [float(v) for v in params["base_color"]],
        "metallic": float(params["metallic"]),
        "roughness": float(params["roughness"]),
        "specular_ior_level": float(params["specular_ior_level"]),
        "cost": float(2.0 * best.cost * scale**2),
        "relative_error": overall,
        "relative_error_per_bin": per_bin,
    }
