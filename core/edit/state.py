"""Editing a material in a control space: attribute targets through the inverse solve, colour controls after.

:class:`EditState` owns one material's edit (the space, the start, the sliders set, the colour controls)
and is what the add-on, the presets, the demo and the command line drive; :func:`edit` is the one
solve it runs, a pure function of its arguments.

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
the chroma rotation with a per-channel reflectance scale (:meth:`core.space.pca.PCSpace.scale_reflectance`,
re-projected, a few fixed-point rounds) that brings each channel's direction-averaged reflectance to
the new chromaticity at the old luminance times ``lightness``. Per-channel factors rather than one
factor hold the chromaticity where the log mapping compresses dark channels (its epsilon), and they
work on reflectances, so the CIELab cube-root threshold of the coefficients plays no part.

The scale moves L, so the attributes move. Under lightness Bright moves most on about half the
materials (0.5 lowered it by a median 0.09 on the built-in space, 0.21 on the human-rated one) and
the others nearly as much; under hue and saturation little on most materials and much on saturated
ones, whose emptied channels the scale cannot refill (at saturation 2 some attribute moved by more
than 0.2 on 11% of edits on the built-in space; blue-acrylic at hue 180 lost 0.87 of Bright). The
README gives the figures. Every edit reports the attributes after the change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..brdf.colour import RGB_TO_XYZ
from ..errors import CoreError
from .. import limits
from ..limits import HOLD_WEIGHT
from ..space.control import ControlSpace, coordinates
from ..brdf.grid import N_PHI_D, N_THETA_D, N_THETA_H
from ..space.inverse import EditResult, solve_continued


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


def _check_factors(lightness: float, saturation: float = 1.0) -> None:
    """Raise ValueError unless ``lightness`` > 0 and ``saturation`` lies in :data:`core.limits.SATURATION`."""
    if not np.isfinite(lightness) or lightness <= 0:
        raise ValueError(f"lightness must be a positive number (1 keeps the material), got {lightness}")
    low, high = limits.SATURATION
    if not (np.isfinite(saturation) and low <= saturation <= high):
        raise ValueError(f"saturation must be a number in [{low:g}, {high:g}] (1 keeps the colour; beyond "
                         f"{high:g} the luminance cannot be held), got {saturation}")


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
    """Direction-averaged reflectance (3,) (R, G, B, linear) of coefficients (K, 3): the mean of rho
    (1/sr) over the pairs of directions of every ``stride``-th basis cell (the valid ones), each weighted
    by its measure (:func:`cell_measure`) times cos(theta_i) cos(theta_o): what a uniformly lit object
    reflects, on average, towards every view (up to a constant factor).

    Its luminance (:data:`core.brdf.colour.RGB_TO_XYZ` row 1) is what the colour controls keep or scale, its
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

    ``basis`` is the :class:`core.space.pca.PCSpace` ``lab`` lives in; ``stride`` as
    :meth:`core.space.pca.PCSpace.scale_reflectance`.
    """
    return colour_adjusted(basis, lab, lightness=lightness, stride=stride)


def colour_adjusted(basis, lab: np.ndarray, hue_shift_deg: float = 0.0, saturation: float = 1.0,
                    lightness: float = 1.0, stride: int = LIVE_STRIDE) -> np.ndarray:
    """All three colour controls on a per-PC Lab (K, 3); see the module docstring.

    The chromaticity is that of :func:`adjust_colour` (chroma vectors rotated by ``hue_shift_deg`` and
    scaled by ``saturation``), the luminance that of ``lab`` times ``lightness``, both as
    :func:`mean_reflectance` measures them. The identity controls return ``lab`` unchanged.
    """
    _check_factors(lightness, saturation)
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

    The attribute solve runs first, on the material as it is, by continuation from its own values
    (:func:`~core.space.inverse.solve_continued`: it tends to stay on the branch of solutions that
    leads from the material, so a slider seldom jumps to another family); the colour controls then act
    on its result (:func:`colour_adjusted`), and ``after`` reports the attributes of what comes out.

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
    _check_factors(lightness, saturation)
    if targets:
        result = solve_continued(space.stacked, space.hull, x0, targets, hold, slide=slide)
        new[:len(result.x), 0] = result.x * 100.0  # the coordinates are the L column
    coloured = colour_adjusted(space.basis, new, hue_shift_deg, saturation, lightness)
    after = dict(zip(space.attributes, space.attribute_values(coordinates(coloured)).tolist()))
    return EditOutcome(coloured, result, before, after, new)


def slider_targets(previous: Mapping[str, float] | None, moved: Mapping[str, float]) -> dict[str, float]:
    """The targets of a slider edit solved from its start: the sliders set before, updated by those just moved.

    A slider the user set stays a target (at its current value) until it is released
    (:meth:`EditState.release`) or the edit starts again, so the state for given slider values does
    not depend on the order they were set in or on the sliders moved meanwhile; sliders never set
    follow the solve.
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


# ------------------------------------------------------------------------------------------------
# The edit of one material

KIND = "perceptual-edit-state"
FORMAT_VERSION = 1
#: How near a library material's attributes must be to missed targets for the status to suggest starting from
#: it (sliders' [0, 1] scale): within a twentieth, where the eye barely tells the values apart.
REACH_HINT = 0.05
#: How far outside the hull of real materials (L / 100) a start must lie for a missed target's status to say
#: so: beyond where the projections of 90% of the MERL materials into the built-in space lie (0.18), so
#: that the note marks a start out of the ordinary, not every file of one's own.
OUTSIDE_NOTE = 0.2
#: Per-component Lab of any real material lies within a few hundred of 0; a stored value beyond this is damage.
LAB_LIMIT = 1e4


class EditStateError(CoreError, ValueError):
    """An edit state's input or stored form is not valid; the message names the field and what is expected."""


def check_releasable(space: ControlSpace, names) -> None:
    """Raise :class:`EditStateError` naming the first of the attributes ``names`` that ``space`` lacks, for
    :meth:`EditState.release` and the callers that check before they release."""
    unknown = [n for n in names if n not in space.attributes]
    if unknown:
        raise EditStateError(f"cannot release unknown attribute {unknown[0]!r}; known: {', '.join(space.attributes)}")


def _lab_array(value, k: int, where: str) -> np.ndarray:
    """``value`` as a float64 (k, 3) per-component Lab, finite and within +-:data:`LAB_LIMIT`."""
    try:
        lab = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        lab = None
    if lab is None or lab.shape != (k, 3) or not np.all(np.isfinite(lab)) or np.abs(lab).max() > LAB_LIMIT:
        shape = "unreadable" if lab is None else lab.shape
        raise EditStateError(f"{where} must be {k} rows of 3 finite numbers within +-{LAB_LIMIT:g} "
                             f"(per-component L, a, b), got {shape}")
    return lab


def _number(value, where: str, low: float = -math.inf, high: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not math.isfinite(value) or not (low <= float(value) <= high):
        raise EditStateError(f"{where} must be a finite number in [{low:g}, {high:g}], got {value!r}")
    return float(value)


def _per_attribute(mapping, attributes, where: str, low: float, high: float) -> dict[str, float]:
    """``{attribute: number in [low, high]}`` with every name one of ``attributes``."""
    if not isinstance(mapping, Mapping):
        raise EditStateError(f"{where} must be a mapping of attribute: number, got {type(mapping).__name__}")
    out = {}
    for name, value in mapping.items():
        if name not in attributes:
            raise EditStateError(f"{where} names unknown attribute {name!r}; known: {', '.join(attributes)}")
        out[name] = _number(value, f"{where}[{name!r}]", low, high)
    return out


def _colour(hue_shift_deg, saturation, lightness) -> tuple[float, float, float]:
    """The colour controls checked as :func:`colour_adjusted` needs them: finite hue, saturation in
    :data:`core.limits.SATURATION`, lightness > 0."""
    hue = _number(hue_shift_deg, "hue_shift_deg")
    for name, value in (("saturation", saturation), ("lightness", lightness)):
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise EditStateError(f"{name} must be a number, got {value!r}")
    try:
        _check_factors(float(lightness), float(saturation))
    except ValueError as exc:
        raise EditStateError(str(exc)) from None
    return hue, float(saturation), float(lightness)


def shown_sliders(values: Mapping[str, float], targets: Mapping[str, float] | None = None) -> dict[str, float]:
    """What the sliders show for attribute ``values`` of the solved material: a slider set (in ``targets``)
    the value it was set to, reached or not; each of the others its attribute, clipped to the sliders' [0, 1]."""
    return {**{name: min(max(float(value), 0.0), 1.0) for name, value in values.items()}, **(targets or {})}


class EditState:
    """One material's edit in a control space: its start, the sliders set, the colour controls.

    ``space`` is the :class:`ControlSpace`; ``start`` (K, 3) the per-component CIELab of the material
    the edit began with, ``source`` its name (a library material, a file, the artist's own shader);
    ``hold`` ({attribute: weight in :data:`core.limits.HOLD_WEIGHT`}) keeps attributes near their start values in
    every solve and ``slide`` lets the solve slide along the hull (both as :func:`edit`).

    The state, on the sliders' [0, 1] scale:

    - ``targets``: the sliders set since the start, each at the value it was set to, reached or not. A
      slider set stays a target until it is released (:meth:`release`) or the edit starts again, so the
      state for given slider values does not depend on the order they were set in
      (:func:`slider_targets`) or on the targets missed on the way, and every solve runs from
      ``start``, never from the last state (chaining solves drifted 0.515 in coordinates over 100
      cycles of one slider on the built-in space).
    - ``sliders``: what every slider shows: a slider set, its target; the others, the attributes of
      ``lab``, clipped to [0, 1]. Where a target was missed, :meth:`status` gives the value reached.
    - ``lab`` (K, 3): the material after the attribute solve, before the colour controls.
    - ``hue_shift_deg`` (degrees), ``saturation`` and ``lightness`` (factors): the colour controls of
      :func:`colour_adjusted`, applied after the solve by :meth:`apply`. They have this one meaning
      for the add-on, the presets and the command line.
    - ``reached``, ``at_boundary``: how the last solve ended (True, False at the start).

    Inputs are checked when they arrive (:class:`EditStateError`, a ``ValueError``, names the field).
    """

    def __init__(self, space: ControlSpace, start: np.ndarray, source: str = "", *,
                 hold: Mapping[str, float] | None = None, slide: bool = True):
        self.space = space
        self.source = str(source)
        self.start = _lab_array(start, space.basis.n_components, "the start's Lab")
        self.hold = _per_attribute(hold or {}, space.attributes, "hold", *HOLD_WEIGHT)
        self.slide = bool(slide)
        self.lab = self.start.copy()
        self.targets: dict[str, float] = {}
        self.sliders = shown_sliders(self.start_attributes())
        self.hue_shift_deg, self.saturation, self.lightness = 0.0, 1.0, 1.0
        self.reached, self.at_boundary = True, False
        self.solved_: EditOutcome | None = None  # the last solve's outcome (before the colour controls)
        self.requested_: dict[str, float] = {}  # and the targets it was given

    @classmethod
    def from_library(cls, space: ControlSpace, name: str, **kwargs) -> "EditState":
        """An edit starting at library material ``name`` of ``space`` (``KeyError`` when it has none)."""
        lab = space.basis.to_lab(space.library_coefficients[space.library_index(name)])
        return cls(space, lab, name, **kwargs)

    @classmethod
    def restore(cls, space: ControlSpace, start: np.ndarray, lab: np.ndarray, *, source: str = "",
                targets: Mapping[str, float] | None = None, sliders: Mapping[str, float] | None = None,
                hue_shift_deg: float = 0.0, saturation: float = 1.0, lightness: float = 1.0,
                reached: bool = True, at_boundary: bool = False, hold: Mapping[str, float] | None = None,
                slide: bool = True) -> "EditState":
        """A state as it was stored (by :meth:`to_dict`, or on a Blender material), every field checked.

        ``sliders`` defaults to the attributes of ``lab`` (clipped); a stored one is kept as it is, since
        a slider may have been moved and not solved yet.
        """
        state = cls(space, start, source, hold=hold, slide=slide)
        state.lab = _lab_array(lab, space.basis.n_components, "the edited Lab")
        state.targets = _per_attribute(targets or {}, space.attributes, "targets", 0.0, 1.0)
        state.sliders = (shown_sliders(state.attributes(coloured=False)) if sliders is None
                         else _per_attribute(sliders, space.attributes, "sliders", 0.0, 1.0))
        state.set_colour(hue_shift_deg, saturation, lightness)
        state.reached, state.at_boundary = bool(reached), bool(at_boundary)
        return state

    # -- editing ---------------------------------------------------------------------------------
    def set_attributes(self, moved: Mapping[str, float]) -> EditOutcome:
        """Move sliders ``moved`` ({attribute: value in [0, 1]}) and solve, from the start, for every slider set.

        Returns the solve's :class:`EditOutcome` (its ``lab`` and ``after`` before the colour controls).
        """
        moved = _per_attribute(moved, self.space.attributes, "slider values", 0.0, 1.0)
        targets = slider_targets(self.targets, moved)
        outcome = edit(self.space, self.start, targets, self.hold or None, slide=self.slide)
        self.lab = outcome.lab  # no colour controls were passed: the solve's result itself
        # The sliders set keep the values asked for, reached or not, and stay the targets of later solves:
        # the state is a function of the values set, whatever the path to them. (When a missed target
        # became the value reached, the other sliders' targets moved with it: releasing the slider that
        # stopped them did not bring them back.) The sliders not set follow the solve.
        self.targets = dict(targets)
        self.sliders = shown_sliders(outcome.after, self.targets)
        self.reached, self.at_boundary = outcome.reached, outcome.at_boundary
        self.solved_, self.requested_ = outcome, targets
        return outcome

    def set_attribute(self, name: str, value: float) -> EditOutcome:
        """Move one slider and solve (:meth:`set_attributes`)."""
        return self.set_attributes({name: value})

    def release(self, names) -> EditOutcome | None:
        """Let the sliders ``names`` (attributes) follow the solve again: they stop being targets, and the
        state is solved from the start for the sliders still set, as if those alone had been moved.

        With none left set, the state is the start's (the colour controls are kept). Returns the solve's
        :class:`EditOutcome`, or None when nothing was solved. Names not set are ignored; unknown ones raise.
        """
        names = [names] if isinstance(names, str) else list(names)
        check_releasable(self.space, names)
        kept = {n: v for n, v in self.targets.items() if n not in names}
        if len(kept) == len(self.targets):
            return None
        if kept:
            targets, self.targets = self.targets, {}
            try:
                return self.set_attributes(kept)
            except Exception:
                self.targets = targets  # a failed solve changes nothing
                raise
        self.targets = {}
        self.lab = self.start.copy()
        self.sliders = shown_sliders(self.start_attributes())
        self.reached, self.at_boundary = True, False
        self.solved_, self.requested_ = None, {}
        return None

    def set_colour(self, hue_shift_deg: float | None = None, saturation: float | None = None,
                   lightness: float | None = None) -> None:
        """Set the colour controls (None keeps one): hue shift in degrees, saturation and lightness factors.

        Nothing is solved: the colour controls act on the solved material, in :meth:`apply`.
        """
        self.hue_shift_deg, self.saturation, self.lightness = _colour(
            self.hue_shift_deg if hue_shift_deg is None else hue_shift_deg,
            self.saturation if saturation is None else saturation,
            self.lightness if lightness is None else lightness)

    # -- reading ---------------------------------------------------------------------------------
    def apply(self) -> np.ndarray:
        """The edited material's per-component Lab (K, 3): the solved ``lab`` with the colour controls applied."""
        return colour_adjusted(self.space.basis, self.lab, self.hue_shift_deg, self.saturation, self.lightness)

    def _attributes_of(self, lab: np.ndarray) -> dict[str, float]:
        return dict(zip(self.space.attributes, self.space.attribute_values(coordinates(lab)).tolist(), strict=True))

    def attributes(self, coloured: bool = True) -> dict[str, float]:
        """Normalised attribute values ([0, 1] scale, unclipped) of the edited material.

        ``coloured`` False: of ``lab``, before the colour controls (what the solve reached).
        """
        return self._attributes_of(self.apply() if coloured else self.lab)

    def start_attributes(self) -> dict[str, float]:
        """Normalised attribute values of the start (unclipped)."""
        return self._attributes_of(self.start)

    def outcome(self) -> EditOutcome:
        """The edit as :func:`edit` reports it: edited Lab, last solve, attributes before and after (coloured)."""
        coloured = self.apply()
        return EditOutcome(coloured, None if self.solved_ is None else self.solved_.solve, self.start_attributes(),
                           self._attributes_of(coloured), self.lab.copy())

    def status(self) -> str:
        """One line on how the last solve ended ("target reached", or which targets it missed); "" before any."""
        if self.solved_ is None:
            return ""
        if self.reached:
            return "target reached" + (" at the boundary of real materials" if self.at_boundary else "")
        after = self.solved_.after
        missed = [f"{n} {after[n]:.2f} (target {v:.2f})" for n, v in self.requested_.items()
                  if abs(after[n] - v) > 1e-3]
        where = "stopped at the boundary of real materials" if self.at_boundary else "closest from this start"
        other = self.reaching_material()
        hint = f"; start from {other} to reach {'it' if len(missed) == 1 else 'them'}" if other else ""
        return f"not reached, {where}: " + ", ".join(missed) + hint + self.outside_note()

    def start_outside(self) -> float:
        """How far the start lies outside the hull of the space's real materials, in coordinates (L / 100; a
        lower bound, 0 inside). Out there the functionals extrapolate, and far out a slider may not move it."""
        return max(0.0, float(self.space.hull.signed_distance(coordinates(self.start))))

    def outside_note(self) -> str:
        """"; the start lies ... outside the real materials ..." when it lies beyond :data:`OUTSIDE_NOTE`, else ""."""
        outside = self.start_outside()
        return (f"; the start lies at least {outside:.2f} (L / 100) outside the space's real materials, where its "
                "attributes are extrapolated" if outside > OUTSIDE_NOTE else "")

    def reaching_material(self, within: float = REACH_HINT) -> str | None:
        """The library material nearest the start (Euclidean, in control-space coordinates) whose attributes
        lie within ``within`` of every target of the last solve, or None (also before any solve): where to
        start from when this start cannot reach them. Another family of materials, usually: the solve
        does not jump to it by itself (:func:`edit`)."""
        if not self.requested_:
            return None
        names = list(self.requested_)
        library = self.space.library_coordinates
        values = self.space.attribute_values(library)[:, [self.space.attributes.index(n) for n in names]]
        close = np.all(np.abs(values - np.array([self.requested_[n] for n in names])) <= within, axis=1)
        if not close.any():
            return None
        distance = np.linalg.norm(library - coordinates(self.start), axis=1)
        return self.space.library_names[int(np.flatnonzero(close)[np.argmin(distance[close])])]

    def bake(self, baker, **kwargs):
        """The edited material baked by ``baker`` (a :class:`core.bake.lobes.CoefficientBaker` of the space's
        basis): the :class:`core.bake.lobes.Bake` behind the lookup texture; ``kwargs`` go to the baker."""
        return baker(self.space.basis.from_lab(self.apply()), **kwargs)

    def lut_pixels(self, baker) -> np.ndarray:
        """The lookup-texture pixels (m, 1 + n, 4) float32 of the edited material (``baker.lut``)."""
        return baker.lut(self.space.basis.from_lab(self.apply()))

    # -- stored form -----------------------------------------------------------------------------
    def to_dict(self, fingerprint: str | None = None) -> dict:
        """The state as JSON-able data, versioned (:data:`KIND`, :data:`FORMAT_VERSION`).

        ``fingerprint``: the space's, when the caller has it already (:meth:`ControlSpace.fingerprint`
        hashes the whole basis).
        """
        return {
            "kind": KIND, "format_version": FORMAT_VERSION,
            "space_fingerprint": fingerprint or self.space.fingerprint(),
            "source": self.source,
            "start": self.start.tolist(), "lab": self.lab.tolist(),
            "targets": dict(self.targets), "sliders": dict(self.sliders),
            "hold": dict(self.hold), "slide": self.slide,
            "colour": {"hue_shift_deg": self.hue_shift_deg, "saturation": self.saturation,
                       "lightness": self.lightness},
            "reached": self.reached, "at_boundary": self.at_boundary,
        }

    @classmethod
    def from_dict(cls, space: ControlSpace, data, where: str = "edit state") -> "EditState":
        """The state of :meth:`to_dict` data, checked field by field and against ``space``'s fingerprint.

        Raises :class:`EditStateError` naming ``where`` and the field at fault.
        """
        def fail(message):
            raise EditStateError(f"{where}: {message}")

        if not isinstance(data, Mapping):
            fail("must be a JSON object")
        if data.get("kind") != KIND:
            fail(f"'kind' must be {KIND!r}, got {data.get('kind')!r}")
        if data.get("format_version") != FORMAT_VERSION:
            fail(f"format_version {data.get('format_version')!r} is not supported (this code reads {FORMAT_VERSION})")
        if data.get("space_fingerprint") != space.fingerprint():
            fail("it was made in another control space (its space_fingerprint differs); start the edit again here")
        colour = data.get("colour", {})
        if not isinstance(data.get("source", ""), str) or not isinstance(colour, Mapping):
            fail("'source' must be a string and 'colour' an object")
        for key in ("slide", "reached", "at_boundary"):
            if not isinstance(data.get(key, True), bool):
                fail(f"'{key}' must be true or false")
        try:
            return cls.restore(
                space, data.get("start"), data.get("lab"), source=data.get("source", ""),
                targets=data.get("targets", {}), sliders=data.get("sliders"), hold=data.get("hold", {}),
                hue_shift_deg=colour.get("hue_shift_deg", 0.0), saturation=colour.get("saturation", 1.0),
                lightness=colour.get("lightness", 1.0), reached=data.get("reached", True),
                at_boundary=data.get("at_boundary", False), slide=data.get("slide", True))
        except EditStateError as exc:
            fail(str(exc))
