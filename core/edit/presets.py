"""Presets: versioned JSON recipes of perceptual edits, and the results they produced.

A preset names a source material of a control space's library, the recipe (attribute targets on the
sliders' [0, 1] scale, held attributes, hue shift, saturation and lightness) and, once applied, the resulting
per-component CIELab coordinates with the space they came from. A recipe without a result is portable
between spaces; a result is only reused in the space whose fingerprint it records.

An edit that started from an artist's own material or a file has no library source: its preset
(``format_version`` 2) records that start instead, ``"start": {"lab": [[L, a, b] x 5],
"space_fingerprint": "...", "space_label": "..."}``, and applies in that space only, since coordinates
mean nothing in another. Library presets are written as version 1, which readers of either version read.

    {"kind": "perceptual-preset", "format_version": 1, "name": "...", "space": "human" | "predicted" | "any",
     "source": "red-fabric2", "recipe": {"targets": {...}, "hold": {...}, "hue_shift_deg": 0, "saturation": 1,
                "lightness": 1},
     "result": {"space_fingerprint": "...", "space_label": "...", "lab": [[L, a, b] x 5],
                "base_lab": [[L, a, b] x 5], "attributes": {...}}}

``lab`` is the material as it looks (colour controls applied), ``base_lab`` the same edit before them.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import limits
from ..artifact import read_json_file, write_text_atomic
from ..errors import CoreError
from ..space.control import ControlSpace, coordinates
from .state import LAB_LIMIT, EditOutcome, EditState, colour_adjusted, shown_sliders

KIND = "perceptual-preset"
#: Version 2 adds ``start`` (an edit's own start, see the module docstring); version 1 is what a library
#: preset is written as. Both are read.
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
SPACES = ("human", "predicted", "any")


class PresetError(CoreError, ValueError):
    """A preset file is malformed; the message names the file, the field and what is expected."""


@dataclass(frozen=True)
class Recipe:
    """An edit to apply: attribute targets in [0, 1], held attributes (weights), and colour controls."""

    targets: dict = field(default_factory=dict)
    hold: dict = field(default_factory=dict)
    hue_shift_deg: float = 0.0
    saturation: float = 1.0
    lightness: float = 1.0


@dataclass(frozen=True)
class Preset:
    """A named recipe on a source material, with the result of applying it (``None`` before that)."""

    name: str
    source: str
    recipe: Recipe
    space: str = "any"
    description: str = ""
    result: dict | None = None
    start: dict | None = None  # an own start (lab, space_fingerprint, space_label) instead of a library source

    def to_json(self) -> str:
        data = {"kind": KIND, "format_version": 1 if self.start is None else FORMAT_VERSION, **asdict(self)}
        if self.start is None:
            del data["start"]
        return json.dumps(data, indent=1, sort_keys=True)


def _fail(source, message):
    raise PresetError(f"{source}: {message}; see presets/README.md for the format")


def _number(value, where, source, lo=-math.inf, hi=math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (lo <= value <= hi):
        shown = repr(value)
        _fail(source, f"{where} must be a number in [{lo}, {hi}], got {shown if len(shown) <= 40 else shown[:37] + '...'}")
    return float(value)


def parse(data: dict, source: str = "preset", attributes=None) -> Preset:
    """Validate a preset's JSON object and build the :class:`Preset`; ``attributes`` restricts names."""
    if not isinstance(data, dict):
        _fail(source, "a preset must be a JSON object")
    if data.get("kind") != KIND:
        _fail(source, f"'kind' must be {KIND!r}, got {data.get('kind')!r}")
    version = data.get("format_version")
    if isinstance(version, bool) or version not in READABLE_VERSIONS:
        _fail(source, f"format_version {version!r} is not supported "
                      f"(this code reads {', '.join(map(str, READABLE_VERSIONS))})")
    for key in ("name", "source"):
        if not isinstance(data.get(key), str) or not data[key]:
            _fail(source, f"{key!r} must be a non-empty string")
    if data.get("space", "any") not in SPACES:
        _fail(source, f"'space' must be one of {SPACES}, got {data.get('space')!r}")
    recipe = data.get("recipe")
    if not isinstance(recipe, dict):
        _fail(source, "'recipe' must be an object with 'targets' and optional 'hold', 'hue_shift_deg', 'saturation', "
              "'lightness'")
    targets = recipe.get("targets", {})
    hold = recipe.get("hold", {})
    for label, mapping, lo, hi in (("recipe.targets", targets, 0.0, 1.0), ("recipe.hold", hold, 0.0, 1e3)):
        if not isinstance(mapping, dict):
            _fail(source, f"{label} must be an object of attribute: number")
        for name, value in mapping.items():
            if attributes is not None and name not in attributes:
                _fail(source, f"{label} names unknown attribute {name!r}; known: {', '.join(attributes)}")
            _number(value, f"{label}.{name}", source, lo, hi)
    hue = _number(recipe.get("hue_shift_deg", 0.0), "recipe.hue_shift_deg", source, -360.0, 360.0)
    if not limits.HUE_SHIFT_DEG[0] <= hue <= limits.HUE_SHIFT_DEG[1]:
        hue = (hue + 180.0) % 360.0 - 180.0  # the same rotation, in the range the add-on and the CLI hold
    saturation = _number(recipe.get("saturation", 1.0), "recipe.saturation", source, *limits.SATURATION)
    lightness = _number(recipe.get("lightness", 1.0), "recipe.lightness", source, *limits.LIGHTNESS)
    description = data.get("description", "")
    if not isinstance(description, str):
        _fail(source, "'description' must be a string")
    result = data.get("result")
    if result is not None:
        _check_result(result, source)
    start = data.get("start")
    if start is not None:
        if version < 2:
            _fail(source, "'start' needs format_version 2")
        _check_start(start, source)
    return Preset(data["name"], data["source"], Recipe(dict(targets), dict(hold), hue, saturation, lightness),
                  data.get("space", "any"), description, result, start)


def _check_start(start, source) -> None:
    """Types of an own start: ``lab`` rows and the fingerprint (and label) of the space it was made in."""
    if not isinstance(start, dict):
        _fail(source, "'start' must be an object with 'lab' and 'space_fingerprint'")
    _lab_rows(start.get("lab"), "start.lab", source)
    if not isinstance(start.get("space_fingerprint"), str) or not start["space_fingerprint"]:
        _fail(source, "'start.space_fingerprint' must be a non-empty string")
    if not isinstance(start.get("space_label", ""), str):
        _fail(source, "'start.space_label' must be a string")


def _lab_rows(value, where: str, source) -> None:
    """``value`` must be 5 rows of 3 finite numbers within +-LAB_LIMIT (per-component L, a, b)."""
    ok = isinstance(value, list) and len(value) == 5 and all(
        isinstance(row, list) and len(row) == 3
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and abs(v) <= LAB_LIMIT
                for v in row)
        for row in value)
    if not ok:
        _fail(source, f"'{where}' must be 5 rows of 3 finite numbers within +-{LAB_LIMIT:g} (per-component L, a, b)")


def _check_result(result, source) -> None:
    """Types and ranges of a stored result's fields (consistency with a space: :func:`stored_result`)."""
    if not isinstance(result, dict):
        _fail(source, "'result' must be an object with 'lab' (and optional 'base_lab')")
    _lab_rows(result.get("lab"), "result.lab", source)
    if "base_lab" in result:  # absent in presets saved before lightness existed
        _lab_rows(result["base_lab"], "result.base_lab", source)
    for key in ("space_fingerprint", "space_label"):
        if key in result and not isinstance(result[key], str):
            _fail(source, f"'result.{key}' must be a string")
    for key in ("reached", "at_boundary"):
        if key in result and not isinstance(result[key], bool):
            _fail(source, f"'result.{key}' must be true or false")
    attributes = result.get("attributes", {})
    if not isinstance(attributes, dict):
        _fail(source, "'result.attributes' must be an object of attribute: number")
    for name, value in attributes.items():
        _number(value, f"result.attributes.{name}", source, -LAB_LIMIT, LAB_LIMIT)
    coords = result.get("coordinates")
    if coords is not None and not (isinstance(coords, list) and len(coords) == 5 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in coords)):
        _fail(source, "'result.coordinates' must be 5 finite numbers")


def load(path: str | Path, attributes=None) -> Preset:
    """Read and validate a preset file (a regular JSON file of at most :data:`MAX_PRESET_BYTES`).

    Raises :class:`PresetError` naming the file and the problem; a missing file is also a ``FileNotFoundError``.
    """
    path = Path(path)
    data = read_json_file(path, "a preset (JSON)", error=_preset_error, max_bytes=MAX_PRESET_BYTES)
    return parse(data, str(path), attributes)


#: A preset is a few hundred bytes; a megabyte is far more than any holds.
MAX_PRESET_BYTES = 1 << 20


def _preset_error(message: str) -> PresetError:
    return PresetError(f"{message}; see presets/README.md for the format")


def save(path: str | Path, preset: Preset) -> None:
    """Write a preset atomically."""
    write_text_atomic(path, preset.to_json() + "\n")


def _check_kind(space: ControlSpace, preset: Preset) -> None:
    if preset.space != "any" and preset.space != space.score_kind:
        raise PresetError(f"preset {preset.name!r} is for a {preset.space} space; this one is {space.score_kind}")


def source_lab(space: ControlSpace, preset: Preset) -> np.ndarray:
    """Per-component Lab (K, 3) where the preset's edit starts in ``space``: its library source or own start.

    Raises ``KeyError`` for a source missing from the library, :class:`PresetError` for an own start made
    in another space, named like a library material, or lying outside this one's hull (edited or damaged).
    """
    if preset.start is None:
        return space.basis.to_lab(space.library_coefficients[space.library_index(preset.source)])
    start, name = preset.start, f"preset {preset.name!r}"
    if start["space_fingerprint"] != space.fingerprint():
        label = start.get("space_label", "")
        if label and label == space.label:  # same name, other numbers: rebuilt, or built on another machine
            raise PresetError(f"{name} starts from {preset.source!r}, a start of its own made in another build of "
                              f"the space '{label}' (its fingerprint differs), and applies only there: save the "
                              "preset again in this build, or from a library material")
        made_in = f" '{label}'" if label else ""
        raise PresetError(f"{name} starts from {preset.source!r}, a start of its own made in another space{made_in}, "
                          f"and applies only there: load that space, or save the preset from a library material")
    if preset.source in space.library_names:
        # The add-on starts an edit whose source is a library material from that material: the two would
        # disagree about where the sliders solve from.
        raise PresetError(f"{name} names the library material {preset.source!r} as its source and also carries a "
                          "start of its own; it was edited: delete 'start' to start from the library material")
    lab = np.asarray(start["lab"], dtype=np.float64)
    if lab.shape != (space.basis.n_components, 3):
        raise PresetError(f"{name}: its start has {len(lab)} components, this space {space.basis.n_components}")
    # 1e-6 in coordinates (L / 100): a start is moved inside the hull up to that rounding.
    if not space.hull.contains(coordinates(lab)[None], tol=1e-6)[0]:
        raise PresetError(f"{name}: its start lies outside the space's hull; it was edited or damaged")
    return lab


def _recipe_state(space: ControlSpace, preset: Preset) -> EditState:
    """A fresh edit of the preset's source with its holds and colour controls, nothing solved yet."""
    r = preset.recipe
    state = EditState(space, source_lab(space, preset), preset.source, hold=r.hold)
    state.set_colour(r.hue_shift_deg, r.saturation, r.lightness)
    return state


def apply(space: ControlSpace, preset: Preset) -> tuple[Preset, EditOutcome]:
    """Apply a preset's recipe to its source material in ``space``; returns the preset with its result."""
    _check_kind(space, preset)
    state = _recipe_state(space, preset)
    state.set_attributes(preset.recipe.targets)
    outcome = state.outcome()
    result = {
        "space_fingerprint": space.fingerprint(),
        "space_label": space.label,
        "lab": outcome.lab.tolist(),
        "base_lab": outcome.uncoloured.tolist(),
        "coordinates": coordinates(outcome.lab).tolist(),
        "attributes": outcome.after,
        "reached": outcome.reached,
        "at_boundary": outcome.at_boundary,
    }
    return Preset(preset.name, preset.source, preset.recipe, preset.space, preset.description, result,
                  preset.start), outcome


def state_of(space: ControlSpace, preset: Preset) -> EditState:
    """The edit a preset gives in ``space``: its stored result when made in this space and consistent
    (:func:`stored_result`), else its recipe solved afresh.

    The recipe's targets are the sliders set; their values are what the sliders show. Raises
    :class:`PresetError` (a preset for another kind of space, a damaged result, an own start made in
    another space) or ``KeyError`` (a source missing from the library) before anything is returned.
    """
    state = _recipe_state(space, preset)
    stored = stored_result(space, preset)  # raises PresetError for an edited or damaged one
    if stored is None:
        _check_kind(space, preset)  # a stored result made in this space counts whatever the preset says
        state.set_attributes(preset.recipe.targets)
        return state
    if "base_lab" in stored:
        lab = np.asarray(stored["base_lab"], dtype=np.float64)
    else:
        # An older preset (no lightness, checked by stored_result): hue and saturation only move a and
        # b, so the uncoloured Lab is the result's L with the source's a, b.
        lab = state.start.copy()
        lab[:, 0] = np.asarray(stored["lab"], dtype=np.float64)[:, 0]
    state.lab = lab
    # As EditState.set_attributes leaves them: the sliders set at the values asked for, the others where
    # the result puts them.
    state.targets = {name: float(v) for name, v in preset.recipe.targets.items() if name in space.attributes}
    state.sliders = shown_sliders(state.attributes(coloured=False), state.targets)
    state.reached, state.at_boundary = bool(stored.get("reached", True)), bool(stored.get("at_boundary", False))
    return state


def from_state(state: EditState, name: str, description: str = "", fingerprint: str | None = None) -> Preset:
    """A :class:`Preset` of an edit: the sliders set (its targets, at the values asked for), and the result.

    The sliders that followed the solve are not targets: applied again, the recipe lets them follow it. An edit
    whose source is not a library material (an artist's own material, a file) records its start, so the
    preset applies in this space only (see the module docstring). ``fingerprint``: the space's, when the
    caller has it already.
    """
    space = state.space
    fingerprint = fingerprint or space.fingerprint()
    own = None
    if state.source not in space.library_names:
        own = {"lab": state.start.tolist(), "space_fingerprint": fingerprint, "space_label": space.label}
    targets = dict(state.targets)
    lab = state.apply()
    result = {
        "space_fingerprint": fingerprint,
        "space_label": space.label,
        "lab": lab.tolist(),
        "base_lab": state.lab.tolist(),
        "coordinates": coordinates(lab).tolist(),
        "attributes": shown_sliders(state.attributes(coloured=False)),
        "reached": bool(state.reached),
        "at_boundary": bool(state.at_boundary),
    }
    recipe = Recipe(targets, dict(state.hold), state.hue_shift_deg, state.saturation, state.lightness)
    return Preset(name, state.source or "own start", recipe, space.score_kind, description, result, own)


def stored_result(space: ControlSpace, preset: Preset) -> dict | None:
    """The preset's stored result when it was made in ``space`` (same fingerprint) and is consistent, else None.

    A matching fingerprint only says which space the result claims; the numbers are checked too: the
    uncoloured ``base_lab`` keeps the source material's a, b and has its L either unchanged or inside the
    hull, and ``lab`` is ``base_lab`` with the recipe's colour controls applied. Raises :class:`PresetError`
    when they are not (an edited or damaged result).
    """
    result = preset.result
    if not result or result.get("space_fingerprint") != space.fingerprint():
        return None
    k = space.basis.n_components
    name = f"preset {preset.name!r}"
    source = source_lab(space, preset)
    lab = np.asarray(result["lab"], dtype=np.float64)
    base = np.asarray(result["base_lab"], dtype=np.float64) if "base_lab" in result else None
    if lab.shape != (k, 3) or (base is not None and base.shape != (k, 3)):
        raise PresetError(f"{name}: its stored result has {len(lab)} components, this space {k}")
    r = preset.recipe
    if base is None:  # saved before lightness existed: hue and saturation only move a and b
        if r.lightness != 1.0:
            raise PresetError(f"{name}: its stored result lacks 'base_lab', which a lightness change needs")
        base = source.copy()
        base[:, 0] = lab[:, 0]
    # 1e-6 relative: the add-on stores Lab in float32 properties (rounding up to 6e-8 relative), the CLI in
    # float64; an edited value is still caught.
    if not np.allclose(base[:, 1:], source[:, 1:], rtol=1e-6, atol=1e-6):
        raise PresetError(f"{name}: its stored result changes the source's colour (a, b) before the colour "
                          "controls; it was edited or damaged: delete 'result' to re-apply the recipe")
    unchanged = np.allclose(base[:, 0], source[:, 0], rtol=1e-6, atol=1e-6)
    # 1e-6 in coordinates (L / 100): the solve ends inside the hull up to its own rounding.
    if not unchanged and not space.hull.contains(coordinates(base)[None], tol=1e-6)[0]:
        raise PresetError(f"{name}: its stored result lies outside the space's hull; it was edited or damaged: "
                          "delete 'result' to re-apply the recipe")
    expected = colour_adjusted(space.basis, base, r.hue_shift_deg, r.saturation, r.lightness)
    # 1e-6 Lab units: the colour controls are deterministic; this allows rounding across machines only.
    if not np.allclose(lab, expected, rtol=1e-6, atol=1e-6):
        raise PresetError(f"{name}: its stored 'lab' is not its 'base_lab' with the recipe's colour controls; it was "
                          "edited or damaged: delete 'result' to re-apply the recipe")
    return result


def result_lab(space: ControlSpace, preset: Preset) -> np.ndarray:
    """The stored result when it was made in ``space`` and checks out (:func:`stored_result`), else the recipe applied afresh."""
    result = stored_result(space, preset)
    if result is not None:
        return np.asarray(result["lab"], dtype=np.float64)
    return apply(space, preset)[1].lab
