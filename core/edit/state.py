"""Editing a material in a control space: attribute targets through the inverse solve, colour controls after.

A material's state is its per-component CIELab ``lab`` (K, 3) of PC coefficient triples. Attribute
edits move the L column (the control-space coordinates, times 100) and keep a and b (the paper edits
colour separately, Fig. 4).

The colour controls act on the material's appearance, measured by its direction-averaged reflectance
(:func:`mean_reflectance`, per channel): ``hue_shift_deg`` rotates and ``saturation`` scales the chroma
vectors (a_k, b_k) of all components together (1 keeps, 0 greys out), which sets the new
chromaticity; ``lightness`` scales the luminance (1 keeps, 0.5 halves it). Rotating a and b at fixed L
alone does not keep the luminance: L fixes the luminance of each component's coefficient triple, a
geometric mean over the channels of the log-relative mapping, and the reflectance is the exponential of
that mapping, so spreading the channels apart raises the luminance and greying them lowers it (on the
built-in red-fabric saturation 0 gave 0.72x, 1.5 gave 1.45x). :func:`colour_adjusted` therefore follows
the chroma rotation with a per-channel reflectance scale (:meth:`.pcaspace.PCSpace.scale_reflectance`,
re-projected, a few fixed-point rounds) that brings each channel's direction-averaged reflectance to
the new chromaticity at the old luminance times ``lightness``. Per-channel factors rather than one
factor hold the chromaticity where the log mapping compresses dark channels (its epsilon), and they
work on reflectances, so the CIELab cube-root threshold of the coefficients plays no part.

The scale moves L, so the attributes move: under lightness mostly "bright" (as a paint lightened
is brighter); under hue and saturation a little, by the luminance they would otherwise have lost or
gained. Every edit reports the attributes after the change.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..brdf.colour import RGB_TO_XYZ
from ..space.control import ControlSpace, coordinates
from ..brdf.grid import N_PHI_D, N_THETA_D, N_THETA_H
from .inverse import EditResult, solve


@dataclass(frozen=True)
class EditOutcome:
    """What an edit produced: the new per-PC Lab, and the solve's report (None for colour-only edits)."""

    lab: np.ndarray  # (K, 3), colour controls applied
    solve: EditResult | None
    before: dict[str, float]  # normalised attribute values before
    after: dict[str, float]  # and after
    uncoloured: np.ndarray | None = None  # (K, 3): after the attribute solve, before the colour controls

    @property
    def reached(self) -> bool:
        return self.solve is None or self.solve.reached

    @property
    def at_boundary(self) -> bool:
        return self.solve is not None and self.solve.at_boundary


def adjust_colour(lab: np.ndarray, hue_shift_deg: float = 0.0, saturation: float = 1.0) -> np.ndarray:
    """Per-PC Lab (K, 3) with every chroma vector (a, b) rotated by ``hue_shift_deg`` and scaled by ``saturation``."""
    if not np.isfinite(hue_shift_deg) or not np.isfinite(saturation) or saturation < 0:
        raise ValueError(f"hue_shift_deg must be finite and saturation >= 0, got {hue_shift_deg}, {saturation}")
    lab = np.array(lab, dtype=np.float64)
    angle = np.radians(hue_shift_deg)
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    lab[..., 1:] = saturation * lab[..., 1:] @ rotation.T
    return lab


# Live editing projects the reflectance change over every 16th basis cell: 4-6 ms instead of about
# 120, and within 0.02% of the full projection's change on the human-rated space
# (tests/test_controlspace.py bounds it on a small synthetic basis).
LIVE_STRIDE = 16
# Fixed-point rounds of the per-channel scale, and the factor change that ends them: one round leaves
# the channel means within about 1% (the projection is nearly linear in log factor), two within 0.1%.
_COLOUR_ROUNDS = 6
_COLOUR_TOL = 2e-3  # 0.2%: well inside the 3% the colour controls promise, and one or two rounds
# The direction average reads every 4th of the cells the projection reads, but never fewer than about
# 16,000 cells: a mean of that many cells of a smooth function was within 0.1% of the all-cell mean
# on the built-in space, at a quarter the cost. Small bases (tests) are averaged over every cell.
_MEAN_STRIDE = 4
_MEAN_CELLS = 16000


def _mean_stride(basis, stride: int) -> int:
    return max(1, min(int(stride) * _MEAN_STRIDE, len(basis.cells_) // _MEAN_CELLS))


def _check_lightness(lightness: float) -> None:
    if not np.isfinite(lightness) or lightness <= 0:
        raise ValueError(f"lightness must be a positive number (1 keeps the material), got {lightness}")


def cell_measure(cells: np.ndarray) -> np.ndarray:
    """Measure (N,) of the pairs of directions in MERL cells ``cells`` (flat indices), up to a constant.

    In Rusinkiewicz's angles d omega_i d omega_o = 4 sin(theta_h) sin(theta_d) cos(theta_d)
    d theta_h d phi_h d theta_d d phi_d; phi_h and phi_d steps are uniform, so a cell weighs the
    integral of sin(theta_h) over its (square-root spaced) theta_h bin times that of
    sin(theta_d) cos(theta_d) over its theta_d bin. Without it a mean over cells would be dominated by
    the specular peak, which MERL's theta_h spacing samples densely.
    """
    ih, rest = np.divmod(np.asarray(cells, dtype=np.int64), N_THETA_D * N_PHI_D)
    idd = rest // N_PHI_D
    h_edges = (np.arange(N_THETA_H + 1) / N_THETA_H) ** 2 * (np.pi / 2)
    d_edges = np.arange(N_THETA_D + 1) / N_THETA_D * (np.pi / 2)
    h = np.cos(h_edges[:-1]) - np.cos(h_edges[1:])
    d = 0.5 * (np.sin(d_edges[1:]) ** 2 - np.sin(d_edges[:-1]) ** 2)
    return h[ih] * d[idd]


def mean_reflectance(basis, coefficients: np.ndarray, stride: int = LIVE_STRIDE) -> np.ndarray:
    """Direction-averaged reflectance (3,) (R, G, B, linear) of coefficients (K, 3): the mean of
    rho cos(theta_i) cos(theta_o) (1/sr) over the pairs of directions of every ``stride``-th basis
    cell (the valid ones), each weighted by its measure (:func:`cell_measure`): what a uniformly lit
    object reflects, on average, towards every view.

    Its luminance (:data:`.colour.RGB_TO_XYZ` row 1) is what the colour controls keep or scale, its
    channel ratios the chromaticity they set.
    """
    rows = slice(None, None, int(stride))
    weight = cell_measure(basis.cells_[rows]) * basis.cos_weight_[rows]
    return (weight @ basis.reconstruct_cells(coefficients, rows).astype(np.float64)) / weight.sum()


def luminance(rgb: np.ndarray) -> np.ndarray:
    """CIE Y of linear RGB (..., 3)."""
    return np.asarray(rgb, dtype=np.float64) @ RGB_TO_XYZ[1]


def _match_reflectance(basis, coefficients: np.ndarray, target: np.ndarray, stride: int) -> np.ndarray:
    """Coefficients whose :func:`mean_reflectance` is ``target`` (3,), by per-channel reflectance scales."""
    c = np.asarray(coefficients, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    for _ in range(_COLOUR_ROUNDS):
        current = mean_reflectance(basis, c, _mean_stride(basis, stride))
        # A channel with no reflectance left (an extreme chroma edit can empty one) cannot be scaled:
        # it keeps factor 1 and the others carry the luminance. Factors are capped per round so one
        # round never jumps by more than 1e6x.
        live = (current > 0) & (target > 0)
        factor = np.ones(3)
        factor[live] = np.clip(target[live] / current[live], 1e-6, 1e6)
        if not live.any() or np.max(np.abs(factor - 1.0)) < _COLOUR_TOL:
            break
        c = basis.scale_reflectance(c, factor, stride)
    return c


def adjust_lightness(basis, lab: np.ndarray, lightness: float = 1.0, stride: int = LIVE_STRIDE) -> np.ndarray:
    """Per-PC Lab (K, 3) of the BRDF of ``lab`` with its luminance times ``lightness`` (> 0; 1 keeps it)
    and its chromaticity kept (every channel's direction-averaged reflectance times ``lightness``).

    ``basis`` is the :class:`.pcaspace.PCSpace` ``lab`` lives in; ``stride`` as
    :meth:`.pcaspace.PCSpace.scale_reflectance`.
    """
    return colour_adjusted(basis, lab, lightness=lightness, stride=stride)


def colour_adjusted(basis, lab: np.ndarray, hue_shift_deg: float = 0.0, saturation: float = 1.0,
                    lightness: float = 1.0, stride: int = LIVE_STRIDE) -> np.ndarray:
    """All three colour controls on a per-PC Lab (K, 3); see the module docstring.

    The chromaticity is that of :func:`adjust_colour` (chroma vectors rotated by ``hue_shift_deg`` and
    scaled by ``saturation``), the luminance that of ``lab`` times ``lightness``, both as
    :func:`mean_reflectance` measures them. The identity controls return ``lab`` unchanged.
    """
    _check_lightness(lightness)
    lab = np.array(lab, dtype=np.float64)
    if hue_shift_deg == 0.0 and saturation == 1.0 and lightness == 1.0:
        return lab
    coloured = adjust_colour(lab, hue_shift_deg, saturation)
    before = mean_reflectance(basis, basis.from_lab(lab), _mean_stride(basis, stride))
    start = basis.from_lab(coloured)
    chroma = mean_reflectance(basis, start, _mean_stride(basis, stride))
    y_chroma = luminance(chroma)
    if y_chroma <= 0:
        return coloured
    target = chroma * (lightness * luminance(before) / y_chroma)
    return basis.to_lab(_match_reflectance(basis, start, target, stride))


def edit(
    space: ControlSpace,
    lab: np.ndarray,
    targets: Mapping[str, float] | None = None,
    hold: Mapping[str, float] | None = None,
    hue_shift_deg: float = 0.0,
    saturation: float = 1.0,
    slide: bool = True,
    lightness: float = 1.0,
) -> EditOutcome:
    """Apply attribute ``targets`` ({name: value in [0, 1]}) and colour controls to a material's per-PC Lab (K, 3).

    The attribute solve runs first, on the material as it is; the colour controls then act on its
    result (:func:`colour_adjusted`), and ``after`` reports the attributes of what comes out.

    The result is a function of its arguments alone. A caller that lets a user move sliders should
    pass the *start* material's Lab and every slider the user has set (see :func:`slider_targets`),
    never the previous result: chaining solves from the last state makes the state depend on the
    path taken (100 cycles of metallic 0.2 <-> 0.8 on the built-in space drifted 0.515 in
    coordinates that way), whereas solving from the start gives one state per slider value.
    """
    lab = np.asarray(lab, dtype=np.float64)
    if lab.shape != (space.basis.n_components, 3):
        raise ValueError(f"lab must have shape ({space.basis.n_components}, 3), got {lab.shape}")
    for name, value in (targets or {}).items():
        if not (0.0 <= float(value) <= 1.0):
            raise ValueError(f"target for {name!r} must lie in [0, 1] (the sliders' scale), got {value}")
    x0 = coordinates(lab)
    before = dict(zip(space.attributes, space.attribute_values(x0).tolist()))
    result = None
    new = lab.copy()
    _check_lightness(lightness)
    if targets:
        result = solve(space.stacked, space.hull, x0, targets, hold, slide=slide)
        new[:5, 0] = result.x * 100.0
    coloured = colour_adjusted(space.basis, new, hue_shift_deg, saturation, lightness)
    after = dict(zip(space.attributes, space.attribute_values(coordinates(coloured)).tolist()))
    return EditOutcome(coloured, result, before, after, new)


def slider_targets(previous: Mapping[str, float] | None, moved: Mapping[str, float]) -> dict[str, float]:
    """The targets of a slider edit solved from its start: the sliders set before, updated by those just moved.

    A slider the user set stays a target (at its current value) until the edit starts again, so the
    state for given slider values does not depend on the order they were set in or on the sliders
    moved meanwhile; sliders never set follow the solve.
    """
    out = {name: float(value) for name, value in (previous or {}).items()}
    out.update({name: float(value) for name, value in moved.items()})
    return out


def slider_path(space: ControlSpace, start: np.ndarray, attribute: str, values, hold: Mapping[str, float] | None = None,
                chained: bool = False) -> list[EditOutcome]:
    """The states (one :class:`EditOutcome` per entry of ``values``) of one slider set to ``values`` in turn.

    Each state is solved from ``start`` (per-PC Lab (K, 3)), the material the edit began with, as the
    add-on does: the state for a slider value does not depend on the values visited before it.
    ``chained=True`` solves each from the previous state instead (the add-on before it solved from
    the start), for comparison: benchmarks/bench_uniformity.py measures both.
    """
    start = np.asarray(start, dtype=np.float64)
    out, lab = [], start
    for value in values:
        outcome = edit(space, lab if chained else start, {attribute: float(value)}, hold)
        out.append(outcome)
        lab = outcome.lab
    return out


def reconstruct(space: ControlSpace, lab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Full MERL table (90, 90, 180, 3) in 1/sr and its measured mask for a material's per-PC Lab (K, 3)."""
    return space.basis.reconstruct(space.basis.from_lab(lab))
