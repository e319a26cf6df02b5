"""Per-attribute similarity of materials (Serrano et al. 2016, Fig. 13) beside a cosine-weighted RMSE.

A global metric folds every difference between two BRDFs into one number; the functionals split it by
attribute: the distance of two materials in attribute k is ``|phi_k(x_a) - phi_k(x_b)|`` on the
editor's normalised [0, 1] scale (``x`` the control-space coordinates, L / 100 of the five PC triples).

The global metric is the cosine-weighted RMSE of Fores et al. 2012: BRDF values (1/sr) multiplied by
``cos(theta_i) cos(theta_o)`` at every cell where both directions are above the horizon, RMSE over those
cells per colour channel, then the mean of the three channels (or, with ``luminance=True``, the RMSE
of the luminance Y = 0.2127 R + 0.7152 G + 0.0722 B). Every cell counts once, as MERL tabulates it
(the grid is denser near the specular direction); units are 1/sr. Both measures compare the same BRDFs:
the space's 5-component reconstructions of the materials.

``python -m core similarity SPACE --find-example`` searches the space's measured materials for the
situation of Fig. 13: two pairs sharing a material A whose RMSEs (A-B, A-C) are nearly equal while one
attribute (default: bright) tells them far apart.

Never imports bpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..brdf import colour
from ..space.control import ControlSpace, coordinates
from ..brdf.grid import merl_grid

_LUMA = colour.RGB_TO_XYZ[1]
# Cells used when RMSEs of every pair are needed: enough for three significant digits, cheap for 100 materials.
_PAIRWISE_CELLS = 100_000


def attribute_distance(space: ControlSpace, lab_a, lab_b) -> dict[str, float]:
    """Per-attribute distance ``|phi_k(a) - phi_k(b)|`` of two materials on the sliders' [0, 1] scale.

    ``lab_a``, ``lab_b``: per-PC CIELab (K, 3) of the materials' coefficient triples (``basis.to_lab``).
    """
    values = space.attribute_values(np.stack([coordinates(lab_a), coordinates(lab_b)]))
    return dict(zip(space.attributes, np.abs(values[0] - values[1]).tolist()))


def _cosine_weights(cells) -> tuple[np.ndarray, np.ndarray]:
    c = merl_grid().cos_product[np.asarray(cells, dtype=np.int64)]
    valid = c > 0.0
    return c, valid


def cosine_weighted_rmse(values_a, values_b, cells, luminance: bool = False) -> float:
    """Cosine-weighted RMSE (1/sr) of two BRDFs given as values (N, 3) in 1/sr at MERL cells ``cells`` (N,).

    RMSE of ``(a - b) cos_i cos_o`` over the cells above the horizon, per channel and averaged over
    R, G, B; or of the luminance difference with ``luminance=True`` (Fores et al. 2012; module docstring).
    """
    a = np.asarray(values_a, dtype=np.float64)
    b = np.asarray(values_b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3 or len(a) != len(cells):
        raise ValueError(f"values must both have shape ({len(cells)}, 3) to match cells, got {a.shape} and {b.shape}")
    c, valid = _cosine_weights(cells)
    diff = (a - b)[valid] * c[valid, None]
    if luminance:
        return float(np.sqrt(np.mean((diff @ _LUMA) ** 2)))
    return float(np.mean(np.sqrt(np.mean(diff**2, axis=0))))


def pairwise_cosine_weighted_rmse(basis, coefficients, max_cells: int = _PAIRWISE_CELLS) -> np.ndarray:
    """Cosine-weighted RMSE (n, n), 1/sr, between the reconstructions of coefficients (n, K, 3).

    Estimated on an evenly strided subset of at most ``max_cells`` basis cells (the full set when it is
    smaller) through Gram matrices per channel, ``|a - b|^2 = |a|^2 + |b|^2 - 2 a.b``, in float64.
    """
    coefficients = np.asarray(coefficients, dtype=np.float64)
    stride = max(1, -(-len(basis.cells_) // max_cells))
    rows = np.arange(0, len(basis.cells_), stride)
    c, valid = _cosine_weights(basis.cells_[rows])
    rows, c = rows[valid], c[valid]
    weighted = np.stack([basis.reconstruct_cells(k)[rows] for k in coefficients]).astype(np.float64)
    weighted *= c[None, :, None]
    rmse = np.zeros((len(coefficients), len(coefficients)))
    for ch in range(3):
        v = weighted[:, :, ch]
        gram = v @ v.T
        norms = np.diag(gram)
        per_channel = np.maximum(norms[:, None] + norms[None, :] - 2.0 * gram, 0.0) / len(rows)
        rmse += np.sqrt(per_channel) / 3.0
    np.fill_diagonal(rmse, 0.0)
    return rmse


@dataclass(frozen=True)
class Example:
    """Two pairs sharing material ``a`` (A-B, A-C): RMSEs nearly equal, one attribute far apart."""

    attribute: str
    a: str
    b: str
    c: str
    rmse_ab: float  # cosine-weighted RMSE, 1/sr, on all basis cells
    rmse_ac: float
    distance_ab: float  # |phi(a) - phi(b)| of ``attribute``, normalised scale
    distance_ac: float

    def to_dict(self) -> dict:
        return dict(vars(self))


def _candidates(space: ControlSpace) -> list[int]:
    # Measured materials (the basis's own training set) make a more convincing example than library
    # extensions; a library without them falls back to everything.
    measured = set(space.basis.training_names_)
    chosen = [i for i, n in enumerate(space.library_names) if n in measured]
    return chosen or list(range(len(space.library_names)))


def find_example(space: ControlSpace, attribute: str = "bright", tolerance: float = 0.01,
                 min_rmse_quantile: float = 0.25) -> Example:
    """The Fig. 13 situation among the space's measured materials, found by exhaustive search.

    Over anchors A and pairs (B, C): ``|RMSE(A,B) - RMSE(A,C)| <= tolerance * max`` (relative), both
    RMSEs above the ``min_rmse_quantile`` quantile of all pairs (so the materials do differ), maximising
    ``|d_k(A,C) - d_k(A,B)|`` for the attribute k. Deterministic; the reported RMSEs are recomputed on
    all basis cells.
    """
    if attribute not in space.attributes:
        raise KeyError(f"unknown attribute {attribute!r}; known: {', '.join(space.attributes)}")
    idx = _candidates(space)
    if len(idx) < 3:
        raise ValueError("the space's library needs at least 3 materials")
    coefficients = space.library_coefficients[idx]
    rmse = pairwise_cosine_weighted_rmse(space.basis, coefficients)
    k = space.attributes.index(attribute)
    phi = space.attribute_values(coordinates(space.basis.to_lab(coefficients)))[:, k]
    dist = np.abs(phi[:, None] - phi[None, :])
    floor = np.quantile(rmse[np.triu_indices(len(idx), 1)], min_rmse_quantile)
    best, best_gap = None, -1.0
    distinct = ~np.eye(len(idx), dtype=bool)  # B and C two materials, not one pair counted twice
    for a in range(len(idx)):
        r, d = rmse[a], dist[a]
        ok = (r > floor) & (np.arange(len(idx)) != a)
        close = distinct & (np.abs(r[:, None] - r[None, :]) <= tolerance * np.maximum(r[:, None], r[None, :]))
        gap = np.where(close & ok[:, None] & ok[None, :], d[None, :] - d[:, None], -np.inf)  # B rows, C columns
        b, c = np.unravel_index(np.argmax(gap), gap.shape)
        if gap[b, c] > best_gap:
            best, best_gap = (a, b, c), float(gap[b, c])
    if best is None or not np.isfinite(best_gap):
        raise ValueError(f"no two pairs have RMSEs within {tolerance:.0%} of each other; raise --tolerance")
    a, b, c = best
    full = [space.basis.reconstruct_cells(space.library_coefficients[idx[i]]) for i in (a, b, c)]
    cells = space.basis.cells_
    return Example(attribute, *(space.library_names[idx[i]] for i in (a, b, c)),
                   cosine_weighted_rmse(full[0], full[1], cells), cosine_weighted_rmse(full[0], full[2], cells),
                   float(dist[a, b]), float(dist[a, c]))


# ---------------------------------------------------------------------------------------------------------
# Two materials side by side


def compare(space: ControlSpace, coeff_a, coeff_b) -> dict:
    """Per-attribute distances and the cosine-weighted RMSEs (RGB mean and luminance) of two materials."""
    lab_a, lab_b = space.basis.to_lab(coeff_a), space.basis.to_lab(coeff_b)
    va, vb = space.basis.reconstruct_cells(coeff_a), space.basis.reconstruct_cells(coeff_b)
    cells = space.basis.cells_
    return {"attribute_distance": attribute_distance(space, lab_a, lab_b),
            "cosine_weighted_rmse": cosine_weighted_rmse(va, vb, cells),
            "cosine_weighted_rmse_luminance": cosine_weighted_rmse(va, vb, cells, luminance=True)}
