"""The log-relative principal-component space of measured BRDFs (Nielsen et al. 2015; Serrano et al. 2016).

Each colour channel of each training BRDF is one observation. A reflectance value ``rho`` (1/sr) at a
grid cell is mapped to ``log((rho * c + eps) / (m + eps))`` with ``c = cos(theta_i) cos(theta_o)`` and
``m`` the per-cell median of ``rho * c`` over the training observations; PCA of the mapped, centred rows
gives the basis. Components are stored *scaled* (unit eigenvectors times the singular values of the
centred data), so coefficients of training materials have comparable magnitudes across components.
Projection uses Nielsen's regularised pseudo-inverse, weights ``s / (s^2 + eta)``.

Coefficients of one BRDF have shape ``(n_components, 3)``: one (R, G, B) triple per component.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..brdf import colour
from ..artifact import ArtifactError, load_npz, save_npz
from ..brdf.grid import N_CELLS, SHAPE, Grid, cell_angles, merl_grid

KIND = "pc-space"
FORMAT_VERSION = 1
EPS = 1e-3
ETA = 40.0
MAX_ANGLE_DEG = 87.0

# Orientation of each principal axis relative to the deterministic rule in `_orient` (positive loading
# sum), chosen once so that our L coordinates agree with the coordinates Serrano et al. published
# (NOTES.md section 5: the colour transform is not odd-symmetric, so a sign cannot be undone later).
# `python -m core agreement` re-derives them by searching all 2^5 choices; a test checks they match.
PAPER_AXIS_SIGNS = (-1, -1, -1, -1, 1)


def _cos_weight_of(cells: np.ndarray) -> np.ndarray:
    """cos(theta_i) cos(theta_o) (float64) at the flat MERL indices ``cells``, without building the grid.

    With phi_h = 0 (grid.half_diff_to_io) the elevations' cosines are ``cos(td) cos(th) -+ sin(td) cos(pd)
    sin(th)``, so their product is ``a^2 - b^2`` of per-index tables: equal to the grid's ``cos_product``
    up to rounding (a few 1e-16), and fast enough to check every load (~30 ms for a million cells).
    """
    th, td, pd = cell_angles()
    i_h, i_d, i_p = np.unravel_index(np.asarray(cells, dtype=np.int64), SHAPE)
    a = np.cos(td)[i_d] * np.cos(th)[i_h]
    b = np.sin(td)[i_d] * np.cos(pd)[i_p] * np.sin(th)[i_h]
    return (a - b) * (a + b)


def _check_ranges(space: "PCSpace", fail) -> None:
    """Values a fitted basis must have: the weights its cells imply, non-negative medians, ordered spectra."""
    # cos_weight_ is the float32 cast of the grid's weights; 1e-6 relative covers that rounding and a
    # last-bit difference of cos/sin between libm builds, and is far below any edit worth making.
    if not np.allclose(space.cos_weight_, _cos_weight_of(space.cells_), rtol=1e-6, atol=1e-9):
        raise fail("array 'cos_weight' is not cos(theta_i) cos(theta_o) of its cells")
    if np.any(space.cos_weight_ <= 0):
        raise fail("array 'cos_weight' must be positive (cells below the horizon are not basis cells)")
    if np.any(space.median_ < 0):
        raise fail("array 'median' must be non-negative (a median of reflectance times cosine)")
    s, ratio = space.singular_values_, space.explained_variance_ratio_
    if np.any(s < 0) or np.any(np.diff(s) > 1e-9 * max(float(s.max()), 1.0)):
        raise fail("array 'singular_values' must be non-negative and in decreasing order")
    # 1e-9 allows the rounding of a float64 sum of ratios; a real ratio cannot exceed 1 at all.
    if np.any(ratio < 0) or np.any(ratio > 1) or ratio.sum() > 1 + 1e-9:
        raise fail("array 'explained_variance_ratio' must lie in [0, 1] and sum to at most 1")


def basis_cells(grid: Grid | None = None, max_angle_deg: float = MAX_ANGLE_DEG) -> np.ndarray:
    """Flat MERL indices of the cells the basis uses: incident and outgoing elevation below ``max_angle_deg``.

    Excluding grazing configurations keeps the basis to cells that were measured and that the neural
    reconstructions fit well; the threshold was tuned by agreement with the published coordinates.
    """
    g = grid or merl_grid()
    limit = np.cos(np.radians(max_angle_deg))
    return np.flatnonzero((g.cos_i > limit) & (g.cos_o > limit))


def _gram(rows: np.ndarray, chunk: int = 1 << 16) -> np.ndarray:
    # The (3n x 3n) Gram matrix replaces an SVD of the (3n x N) matrix, N being about a million;
    # accumulated in float64 over column chunks so memory stays at one float32 copy of the data.
    gram = np.zeros((len(rows), len(rows)))
    for start in range(0, rows.shape[1], chunk):
        block = rows[:, start : start + chunk].astype(np.float64)
        gram += block @ block.T
    return gram


def _orient(components: np.ndarray) -> np.ndarray:
    # SVD/eigensolvers return each axis with an arbitrary sign; fix it by the sign of the loading sum.
    return np.where(components.sum(axis=0) < 0, -1.0, 1.0)


@dataclass
class PCSpace:
    """A fitted log-relative PCA basis over a subset of MERL cells.

    Use :meth:`fit` to learn it, :meth:`project` / :meth:`reconstruct` to move between BRDF tables
    (1/sr) and coefficients, :meth:`to_lab` / :meth:`from_lab` for the paper's colour transform,
    :meth:`save` / :meth:`load` for the versioned ``.npz`` artefact.
    """

    n_components: int = 5
    eps: float = EPS
    eta: float = ETA
    cells_: np.ndarray = field(default=None, repr=False)  # (N,) flat MERL indices
    cos_weight_: np.ndarray = field(default=None, repr=False)  # (N,) cos_i * cos_o
    median_: np.ndarray = field(default=None, repr=False)  # (N,) per-cell median of rho * c
    mean_: np.ndarray = field(default=None, repr=False)  # (N,) mean mapped observation
    components_: np.ndarray = field(default=None, repr=False)  # (N, K) scaled eigenvectors Q
    singular_values_: np.ndarray = field(default=None, repr=False)  # (K,)
    explained_variance_ratio_: np.ndarray = field(default=None, repr=False)  # (K,)
    training_names_: tuple = ()
    training_coefficients_: np.ndarray = field(default=None, repr=False)  # (n, K, 3)
    provenance_: dict = field(default_factory=dict)

    # -- learning -------------------------------------------------------------------------------
    def fit(self, brdfs: np.ndarray, cells: np.ndarray, names=(), provenance=None) -> "PCSpace":
        """Learn the basis from ``brdfs`` (n, N, 3), reflectance in 1/sr at the MERL cells ``cells`` (N,).

        Negative values (noise of fitted reconstructions around zero) are taken by magnitude.
        Deterministic: the same inputs give the same basis, axis signs included.
        """
        brdfs = np.asarray(brdfs)
        cells = np.asarray(cells, dtype=np.int64)
        if brdfs.ndim != 3 or brdfs.shape[1:] != (len(cells), 3):
            raise ValueError(f"brdfs must have shape (n_materials, {len(cells)}, 3), got {brdfs.shape}")
        if not np.all(np.isfinite(brdfs)):
            raise ValueError("brdfs contains NaN or infinity")
        n = len(brdfs)
        if 3 * n <= self.n_components:
            raise ValueError(f"need more than {self.n_components} observations, got {3 * n} from {n} BRDFs")
        self.cells_ = cells
        self.cos_weight_ = merl_grid().cos_product[cells].astype(np.float32)
        weighted = np.abs(brdfs).transpose(0, 2, 1).reshape(3 * n, -1).astype(np.float32)
        weighted *= self.cos_weight_
        self.median_ = np.median(weighted, axis=0).astype(np.float32)
        mapped = self._map_weighted(weighted)
        self.mean_ = mapped.mean(axis=0, dtype=np.float64).astype(np.float32)
        mapped -= self.mean_
        eigval, eigvec = np.linalg.eigh(_gram(mapped))
        order = np.argsort(eigval)[::-1][: self.n_components]
        s = np.sqrt(np.maximum(eigval[order], 0.0))
        components = (mapped.T @ eigvec[:, order].astype(np.float32)).astype(np.float64)  # V * s, (N, K)
        paper_signs = np.ones(self.n_components)
        paper_signs[: len(PAPER_AXIS_SIGNS)] = PAPER_AXIS_SIGNS[: self.n_components]
        components *= _orient(components) * paper_signs
        self.components_ = components.astype(np.float32)
        self.singular_values_ = s
        self.explained_variance_ratio_ = eigval[order] / eigval.sum()
        self.training_names_ = tuple(names)
        self.training_coefficients_ = self._project_mapped(mapped.reshape(n, 3, -1)).astype(np.float64)
        self.provenance_ = dict(provenance or {})
        return self

    # -- mapping --------------------------------------------------------------------------------
    def _map_weighted(self, weighted: np.ndarray) -> np.ndarray:
        return np.log((weighted + self.eps) / (self.median_ + self.eps))

    def _project_mapped(self, centred: np.ndarray) -> np.ndarray:
        # centred: (..., 3, N) mapped minus mean -> (..., K, 3)
        weights = 1.0 / (self.singular_values_**2 + self.eta)
        coeffs = centred.astype(np.float32) @ self.components_  # (..., 3, K)
        return np.swapaxes(coeffs.astype(np.float64) * weights, -1, -2)

    def project_partial(self, brdf: np.ndarray, rows: slice, overwrite: bool = False) -> np.ndarray:
        """Unweighted projection sums (..., 3, K), float64, of BRDF values (..., m, 3) at the basis cells ``rows``.

        ``rows`` is a slice of ``cells_`` (a chunk of cells); summing the results over chunks that
        cover every cell and passing the total to :meth:`finish_projection` gives :meth:`project`
        without holding all cells of a batch of BRDFs at once. The mapping is float32 as in
        :meth:`project` and done in place on a float32 ``brdf`` when ``overwrite`` is true; the
        chunks' sums are float64.
        """
        brdf = np.asarray(brdf)
        if overwrite and brdf.dtype == np.float32:
            x = np.abs(brdf, out=brdf)
        else:
            x = np.abs(brdf).astype(np.float32, copy=False)
        # The per-cell factors are repeated for the three channels and applied to the values taken as
        # rows of 3 m (a copy only if x is not contiguous): the same float32 operations, in loops along
        # the whole row instead of along each cell's three channels, which took 3-4 times as long.
        shape = x.shape
        flat = x.reshape(*shape[:-2], 3 * shape[-2])
        flat *= np.repeat(self.cos_weight_[rows], 3)
        flat += np.float32(self.eps)
        flat /= np.repeat(self.median_[rows] + np.float32(self.eps), 3)
        np.log(flat, out=flat)
        flat -= np.repeat(self.mean_[rows], 3)
        return np.swapaxes(np.matmul(self.components_[rows].T, flat.reshape(shape)), -1, -2).astype(np.float64)

    def finish_projection(self, sums: np.ndarray) -> np.ndarray:
        """Coefficients (..., K, 3) from the summed :meth:`project_partial` output (..., 3, K)."""
        return np.swapaxes(sums * (1.0 / (self.singular_values_**2 + self.eta)), -1, -2)

    def _check_fitted(self):
        if self.components_ is None:
            raise RuntimeError("this PCSpace is not fitted: call fit() or PCSpace.load() first")

    def cell_values(self, table: np.ndarray) -> np.ndarray:
        """Values (..., N, 3) of full MERL tables (..., 90, 90, 180, 3) or flat (..., 1458000, 3) at the basis cells."""
        table = np.asarray(table)
        if table.shape[-4:] == (*SHAPE, 3):
            table = table.reshape(*table.shape[:-4], N_CELLS, 3)
        if table.shape[-2:] != (N_CELLS, 3):
            raise ValueError(f"expected MERL tables of shape (..., 90, 90, 180, 3), got {table.shape}")
        return table[..., self.cells_, :]

    def project(self, brdf: np.ndarray, known: np.ndarray | None = None) -> np.ndarray:
        """Coefficients (..., K, 3) of BRDFs given as values (..., N, 3) at the basis cells, in 1/sr.

        ``known`` (N,) bool marks the cells that were measured; the others are left out of the
        least-squares fit (Nielsen's reconstruction from partial data) instead of being read as zero.
        Pass full MERL tables through :meth:`cell_values` first.
        """
        self._check_fitted()
        brdf = np.asarray(brdf)
        if brdf.shape[-2:] != (len(self.cells_), 3):
            raise ValueError(f"brdf must have shape (..., {len(self.cells_)}, 3), got {brdf.shape}")
        weighted = np.abs(np.swapaxes(brdf, -1, -2)).astype(np.float32) * self.cos_weight_
        centred = self._map_weighted(weighted) - self.mean_
        if known is None or np.all(known):
            return self._project_mapped(centred)
        known = np.asarray(known, dtype=bool)
        if known.shape != (len(self.cells_),):
            raise ValueError(f"known must have shape ({len(self.cells_)},), got {known.shape}")
        if known.sum() < 10 * self.n_components:
            raise ValueError(f"only {int(known.sum())} basis cells are measured; too few to project")
        q = self.components_[known].astype(np.float64)
        normal = q.T @ q + self.eta * np.eye(self.n_components)
        rhs = centred[..., known].astype(np.float64) @ q  # (..., 3, K)
        return np.linalg.solve(normal, np.swapaxes(rhs, -1, -2))

    def reconstruct_cells(self, coefficients: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """BRDF values (N, 3) in 1/sr at the basis cells from coefficients (K, 3); float32, never negative.

        ``rows`` (indices into ``cells_``, or a slice) reconstructs only those cells, e.g. for a
        statistic or a bake that reads a subsample.
        """
        self._check_fitted()
        coefficients = np.asarray(coefficients, dtype=np.float32)
        if coefficients.shape != (self.n_components, 3):
            raise ValueError(f"coefficients must have shape ({self.n_components}, 3), got {coefficients.shape}")
        take = slice(None) if rows is None else rows
        median, cos_weight = self.median_[take], self.cos_weight_[take]
        mapped = self.components_[take] @ coefficients
        mapped += self.mean_[take, None]
        # Far outside the training data exp() would overflow float32; e^60 is already absurdly bright.
        np.minimum(mapped, 60.0, out=mapped)
        np.exp(mapped, out=mapped)
        mapped *= (median + self.eps)[:, None]
        mapped -= self.eps
        # Grazing cells have tiny weights; Nielsen clips c at 0.01 so noise is not amplified there.
        mapped /= np.maximum(cos_weight, 0.01)[:, None]
        return np.maximum(mapped, 0.0, out=mapped)

    def scale_reflectance(self, coefficients: np.ndarray, factor, stride: int = 1) -> np.ndarray:
        """Coefficients (K, 3) of the BRDF of ``coefficients`` (K, 3) with its reflectance times ``factor``.

        ``factor``: one number, or one per colour channel (3,) (R, G, B), which scales each channel's
        reflectance separately (the colour controls of :mod:`core.edit.state` use that to hold chromaticity).

        Multiplying the BRDF at every angle is what lightening or darkening a paint does: the finish
        stays, the reflected light scales. The log-relative mapping is not linear in the BRDF, so the
        scaled reconstruction is mapped again and the change projected; the change is taken against
        the unscaled reconstruction, so ``factor`` 1 returns ``coefficients`` exactly and the result
        moves smoothly with ``factor``. ``stride`` > 1 sums the projection over every ``stride``-th
        cell only (the change varies smoothly over the cells), which live editing uses.
        """
        self._check_fitted()
        factor = np.asarray(factor, dtype=np.float64)
        if factor.shape not in ((), (3,)) or not np.all(np.isfinite(factor) & (factor > 0)) or int(stride) < 1:
            raise ValueError(f"factor must be a positive number (or 3, one per channel) and stride >= 1, "
                             f"got {factor}, {stride}")
        coefficients = np.asarray(coefficients, dtype=np.float64)
        rows = slice(None, None, int(stride))  # a view: no copies of the basis on the live path
        # rho * cos as the mapping saw it: undo reconstruct_cells' division by the clipped cosine.
        weighted = self.reconstruct_cells(coefficients, rows) * np.maximum(self.cos_weight_[rows], 0.01)[:, None]
        change = np.log((factor * weighted + self.eps) / (weighted + self.eps))  # (n, 3) in mapped units
        weights = 1.0 / (self.singular_values_**2 + self.eta)
        return coefficients + (self.components_[rows].T @ change).astype(np.float64) * (int(stride) * weights[:, None])

    def rows_of(self, cells: np.ndarray) -> np.ndarray:
        """Indices into ``cells_`` of the flat MERL indices ``cells``; raises if any is not a basis cell."""
        cells = np.asarray(cells, dtype=np.int64)
        rows = np.searchsorted(self.cells_, cells)
        rows = np.minimum(rows, len(self.cells_) - 1)
        if not np.array_equal(self.cells_[rows], cells):
            raise ValueError(f"{int(np.sum(self.cells_[rows] != cells))} of the cells are not in this basis")
        return rows

    def reconstruct(self, coefficients: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Full MERL table (90, 90, 180, 3), 1/sr, and its ``measured`` mask (90, 90, 180) from (K, 3) coefficients.

        Cells outside the basis are 0 and marked unmeasured, as the MERL format does for missing data.
        """
        table = np.zeros((N_CELLS, 3), dtype=np.float32)
        table[self.cells_] = self.reconstruct_cells(coefficients)
        measured = np.zeros(N_CELLS, dtype=bool)
        measured[self.cells_] = True
        return table.reshape(*SHAPE, 3), measured.reshape(SHAPE)

    # -- colour ---------------------------------------------------------------------------------
    @staticmethod
    def to_lab(coefficients: np.ndarray) -> np.ndarray:
        """The paper's per-component CIELab (..., K, 3) of RGB coefficient triples (..., K, 3); L not divided by 100."""
        return colour.rgb_to_lab(coefficients)

    @staticmethod
    def from_lab(lab: np.ndarray) -> np.ndarray:
        """RGB coefficient triples (..., K, 3) of per-component CIELab (..., K, 3); exact inverse of :meth:`to_lab`."""
        return colour.lab_to_rgb(lab)

    # -- persistence ----------------------------------------------------------------------------
    _SCHEMA = {  # attribute name (without the trailing underscore): (dtype kinds, ndim)
        "cells": ("iu", 1),
        "cos_weight": ("f", 1),
        "median": ("f", 1),
        "mean": ("f", 1),
        "components": ("f", 2),
        "singular_values": ("f", 1),
        "explained_variance_ratio": ("f", 1),
        "training_coefficients": ("f", 3),
    }

    def fingerprint(self) -> str:
        """SHA-256 of everything a loaded basis computes with: identifies a basis independently of file names.

        Covers ``n_components``, ``eps``, ``eta`` and every array of :attr:`_SCHEMA` (name, dtype, shape
        and bytes, little-endian), so an edited parameter or array is caught on load. Version 2: version 1
        (before 2026-12) hashed only cells, median, mean and components; files with such a fingerprint
        are refused with a message asking for a rebuild.
        """
        self._check_fitted()
        h = hashlib.sha256(b"pc-space fingerprint v2\0")
        h.update(np.array([self.n_components], dtype="<i8").tobytes())
        h.update(np.array([self.eps, self.eta], dtype="<f8").tobytes())
        for name in self._SCHEMA:
            a = np.asarray(getattr(self, name + "_"))
            a = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))
            h.update(f"{name}:{a.dtype.str}:{a.shape}\0".encode())
            h.update(a.tobytes())
        return h.hexdigest()

    def _legacy_fingerprint(self) -> str:
        # Version 1 (cells, median, mean, components only); recognised on load to ask for a rebuild.
        h = hashlib.sha256()
        for a in (self.cells_, self.median_, self.mean_, self.components_):
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()

    def to_parts(self) -> tuple[dict, dict]:
        """The basis as a JSON-able ``meta`` dict and a dict of plain arrays (for versioned archives)."""
        self._check_fitted()
        meta = {
            "n_components": self.n_components,
            "eps": self.eps,
            "eta": self.eta,
            "training_names": list(self.training_names_),
            "provenance": self.provenance_,
            "fingerprint": self.fingerprint(),
        }
        arrays = {name: getattr(self, name + "_") for name in self._SCHEMA}
        return meta, arrays

    @classmethod
    def from_parts(cls, meta: dict, arrays: dict, source: str = "basis") -> "PCSpace":
        """Rebuild a basis from :meth:`to_parts` output, checking every field, every array and the fingerprint.

        Raises :class:`ArtifactError` mentioning ``source`` (a file name) when anything is missing, of the
        wrong type, shape or range, inconsistent with the rest, or not what the fingerprint records.
        """
        def fail(problem):
            return ArtifactError(f"{source}: {problem}; rebuild the basis (see README) or point to another file")

        if not isinstance(meta, dict):
            raise fail(f"basis header is a JSON {type(meta).__name__}, not an object")
        k = meta.get("n_components")
        if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= 1000:
            raise fail(f"'n_components' must be an integer in [1, 1000], got {str(k)[:40]}")
        params = {}
        for key in ("eps", "eta"):
            value = meta.get(key)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
                raise fail(f"{key!r} must be a finite positive number, got {str(value)[:40]}")
            params[key] = float(value)
        names = meta.get("training_names", [])
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise fail("'training_names' must be a list of strings")
        provenance = meta.get("provenance", {})
        if not isinstance(provenance, dict):
            raise fail("'provenance' must be a JSON object")
        space = cls(n_components=k, **params)
        for name, (kinds, ndim) in cls._SCHEMA.items():
            a = arrays.get(name)
            if not isinstance(a, np.ndarray):
                raise fail(f"basis array {name!r} is missing")
            if a.dtype.kind not in kinds or a.ndim != ndim:
                raise fail(f"basis array {name!r} has dtype {a.dtype} and {a.ndim} dimensions, expected kind "
                           f"{kinds!r} and {ndim}")
            if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
                raise fail(f"basis array {name!r} contains NaN or infinity")
            setattr(space, name + "_", a)
        n = len(space.cells_)
        m = len(space.training_coefficients_)
        expected = {"cos_weight": (n,), "median": (n,), "mean": (n,), "components": (n, k), "singular_values": (k,),
                    "explained_variance_ratio": (k,), "training_coefficients": (m, k, 3)}
        for name, shape in expected.items():
            if arrays[name].shape != shape:
                raise fail(f"array {name!r} has shape {arrays[name].shape}, expected {shape}")
        if n < k or space.cells_.min() < 0 or space.cells_.max() >= N_CELLS or np.any(np.diff(space.cells_) <= 0):
            raise fail("cell indices must be increasing indices of the MERL grid, at least one per component")
        if names and len(names) != m:
            raise fail(f"{len(names)} training names for {m} training materials")
        _check_ranges(space, fail)
        space.cells_ = space.cells_.astype(np.int64)
        space.training_names_ = tuple(names)
        space.provenance_ = provenance
        stored = meta.get("fingerprint")
        if stored != space.fingerprint():
            if stored == space._legacy_fingerprint():
                raise fail("was written by an older version whose fingerprint does not cover eps, eta and every "
                           "array, so it cannot be verified")
            raise ArtifactError(f"{source}: contents do not match the fingerprint in its header (corrupt or edited)")
        return space

    def save(self, path: str | Path) -> None:
        """Write the basis as a versioned ``.npz`` (atomic; no pickle)."""
        meta, arrays = self.to_parts()
        save_npz(path, KIND, FORMAT_VERSION, meta, arrays)

    @classmethod
    def load(cls, path: str | Path) -> "PCSpace":
        """Read a basis written by :meth:`save`, validating kind, version, shapes and the fingerprint."""
        meta, arrays = load_npz(path, KIND, FORMAT_VERSION, cls._SCHEMA, extra=False)
        return cls.from_parts(meta, arrays, source=str(path))


# -- streamed fit ----------------------------------------------------------------------------------
# Cells per chunk: 100 materials x 8192 cells x 3 channels is 10 MB of float32, so a chunk's temporaries
# stay in cache and below the allocator's threshold for fresh (page-faulting) memory maps.
STREAM_CHUNK = 1 << 13


def cell_chunks(n_cells: int, chunk: int = STREAM_CHUNK) -> list[slice]:
    """Consecutive slices of at most ``chunk`` cells covering ``range(n_cells)``."""
    return [slice(start, min(start + chunk, n_cells)) for start in range(0, n_cells, chunk)]


class StreamedFit:
    """:meth:`PCSpace.fit`, computed over chunks of cells so that no (n, N, 3) array is ever held.

    The mapping is per cell (median, mean), so each chunk of cells is mapped on its own; the PCA
    needs only the (3n x 3n) Gram matrix of the mapped, centred rows, summed over chunks.

    1. :meth:`add` every chunk of :attr:`chunks` once, in order, with the BRDF values (n, m, 3)
       of all training materials at its cells: medians, means, Gram matrix, row sums.
    2. :meth:`solve`: eigenvectors, singular values, axis signs, and the training coefficients,
       which follow from the Gram matrix alone (``centred @ components = G U``), so they need no
       second pass. Returns the :class:`PCSpace` with its components still to fill.
    3. :meth:`add_components` every chunk again, with the same values: its rows of the components
       (or :meth:`add_centred`, with the centred block :meth:`add` returned for it: no second mapping).

    Precision: values, mapping and components are float32, as in :meth:`PCSpace.fit`. The Gram
    matrix, row sums, eigen-decomposition and training coefficients are float64: each Gram entry
    sums a million products (float32 sums would lose ~1e-4 of them), and the fifth eigenvalue is
    below 1 % of the total variance, so its eigenvector needs the small entries exact.
    """

    def __init__(self, cells: np.ndarray, n_materials: int, n_components: int = 5, eps: float = EPS,
                 eta: float = ETA, chunk: int = STREAM_CHUNK):
        self.space = PCSpace(n_components=n_components, eps=eps, eta=eta)
        self.cells = np.asarray(cells, dtype=np.int64)
        self.n = int(n_materials)
        if 3 * self.n <= n_components:
            raise ValueError(f"need more than {n_components} observations, got {3 * self.n} from {self.n} BRDFs")
        self.chunks = cell_chunks(len(self.cells), chunk)
        self.cos_weight = merl_grid().cos_product[self.cells].astype(np.float32)
        self.median = np.empty(len(self.cells), dtype=np.float32)
        self.mean = np.empty(len(self.cells), dtype=np.float32)
        self.gram = np.zeros((3 * self.n, 3 * self.n))
        self.row_sums = np.zeros(3 * self.n)
        self._added = 0
        self._eigvec = None
        self._block: np.ndarray | None = None  # pass 1's float64 copy of a chunk, reused

    def _centred(self, values: np.ndarray, rows: slice, first: bool = False) -> np.ndarray:
        """Mapped, centred observations (m, 3n) float32 of ``values`` (n, m, 3) at the cells ``rows``.

        Cells-major (one row per cell, the 3n observations ``3 i + c`` along it) so that the per-cell
        median and mean read contiguous memory. ``first``: compute and store the chunk's median and mean.
        """
        values = np.asarray(values)
        m = rows.stop - rows.start
        if values.shape != (self.n, m, 3):
            raise ValueError(f"values must have shape ({self.n}, {m}, 3) for cells {rows.start}:{rows.stop}, "
                             f"got {values.shape}")
        if not np.all(np.isfinite(values)):
            raise ValueError("brdfs contains NaN or infinity")
        x = np.empty((m, self.n, 3), dtype=np.float32)
        if values.dtype == np.float32 and values.flags.c_contiguous and m:
            # Each cell's three channels moved as one 12-byte item, so the transposing copy runs along
            # the materials rather than along rows of 3 (twice as fast); abs, in place after it, is the same.
            x.reshape(m, 3 * self.n).view("V12")[...] = values.reshape(self.n, 3 * m).view("V12").T
            np.abs(x, out=x)
        else:
            np.abs(values.transpose(1, 0, 2), out=x, casting="same_kind")
        x = x.reshape(m, 3 * self.n)
        x *= self.cos_weight[rows, None]
        if first:
            self.median[rows] = np.median(x, axis=1)
        # The same float32 operations as PCSpace._map_weighted, done in place.
        x += np.float32(self.space.eps)
        x /= (self.median[rows] + np.float32(self.space.eps))[:, None]
        np.log(x, out=x)
        if first:
            self.mean[rows] = x.mean(axis=1, dtype=np.float64).astype(np.float32)
        x -= self.mean[rows, None]
        return x

    def add(self, values: np.ndarray, index: int) -> np.ndarray:
        """Pass 1 over chunk ``index`` (in order): ``values`` (n, m, 3), 1/sr, at the chunk's cells.

        Returns the chunk's mapped, centred block (m, 3n) float32: kept until pass 2, it is all
        :meth:`add_centred` needs (the block :meth:`centred` would compute again, bit for bit).
        """
        if index != self._added:
            raise ValueError(f"chunks must be added in order: expected chunk {self._added}, got {index}")
        centred = self._centred(values, self.chunks[index], first=True)
        # The float64 copy goes to one buffer kept for every chunk: a fresh 20 MB array each time
        # cost three times the copy itself in page faults.
        if self._block is None:
            self._block = np.empty((self.chunks[0].stop - self.chunks[0].start, 3 * self.n))
        block = self._block[: len(centred)]
        np.copyto(block, centred)
        # float64 products: each entry sums a million of them, and the eigenvalues span five orders
        # of magnitude. (numpy hands block.T @ block to BLAS as a symmetric product.)
        self.gram += block.T @ block
        self.row_sums += block.sum(axis=0)
        self._added += 1
        return centred

    def centred(self, values: np.ndarray, index: int) -> np.ndarray:
        """After pass 1: the mapped, centred block (m, 3n) float32 of chunk ``index`` from its ``values`` (n, m, 3)."""
        if self._added <= index:
            raise ValueError(f"pass 1 has not seen chunk {index} yet: its medians and means are unknown")
        return self._centred(values, self.chunks[index])

    def solve(self, names=(), provenance=None) -> PCSpace:
        """After pass 1: the fitted :class:`PCSpace`, components still zero (fill them with :meth:`add_components`)."""
        if self._added != len(self.chunks):
            raise ValueError(f"pass 1 saw {self._added} of {len(self.chunks)} chunks")
        self._block = None
        space, k = self.space, self.space.n_components
        eigval, eigvec = np.linalg.eigh(self.gram)
        order = np.argsort(eigval)[::-1][:k]
        # The sum of each component over the cells is row_sums @ U: the sign rule of _orient without the components.
        u = eigvec[:, order]
        signs = np.where(self.row_sums @ u < 0, -1.0, 1.0)
        paper_signs = np.ones(k)
        paper_signs[: len(PAPER_AXIS_SIGNS)] = PAPER_AXIS_SIGNS[:k]
        signs *= paper_signs
        self._eigvec = (u * signs).astype(np.float32)
        space.cells_ = self.cells
        space.cos_weight_ = self.cos_weight
        space.median_ = self.median
        space.mean_ = self.mean
        space.components_ = np.zeros((len(self.cells), k), dtype=np.float32)
        space.singular_values_ = np.sqrt(np.maximum(eigval[order], 0.0))
        space.explained_variance_ratio_ = eigval[order] / eigval.sum()
        space.training_names_ = tuple(names)
        weights = 1.0 / (space.singular_values_**2 + space.eta)
        # centred @ components = centred @ centred.T @ U = G U, for every training row at once.
        coefficients = (self.gram @ (u * signs)) * weights  # (3n, K)
        space.training_coefficients_ = np.swapaxes(coefficients.reshape(self.n, 3, k), 1, 2).copy()
        space.provenance_ = dict(provenance or {})
        return space

    def add_components(self, values: np.ndarray, index: int) -> None:
        """Pass 2 over chunk ``index``: its rows of ``space.components_`` from the same ``values`` as in pass 1."""
        if self._eigvec is None:
            raise ValueError("call solve() after pass 1 before add_components()")
        self.add_centred(self._centred(values, self.chunks[index]), index)

    def add_centred(self, centred: np.ndarray, index: int) -> None:
        """Pass 2 over chunk ``index`` from its centred block (m, 3n) float32, as :meth:`add` returned it.

        The same rows as :meth:`add_components` gives from the values, bit for bit, without mapping
        the values again (the log and the division were half of the two passes' arithmetic).
        """
        if self._eigvec is None:
            raise ValueError("call solve() after pass 1 before add_centred()")
        rows = self.chunks[index]
        m = rows.stop - rows.start
        if centred.shape != (m, 3 * self.n) or centred.dtype != np.float32:
            raise ValueError(f"centred must be float32 of shape ({m}, {3 * self.n}) for cells {rows.start}:"
                             f"{rows.stop}, got {centred.dtype} {centred.shape}")
        self.space.components_[rows] = centred @ self._eigvec
