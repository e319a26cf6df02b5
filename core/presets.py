"""Presets: versioned JSON recipes of perceptual edits, and the results they produced.

A preset names a source material of a control space's library, the recipe (attribute targets on the
sliders' [0, 1] scale, held attributes, hue shift, saturation and lightness) and, once applied, the resulting
per-component CIELab coordinates with the space they came from. A recipe without a result is portable
between spaces; a result is only reused in the space whose fingerprint it records.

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

from .artifact import write_text_atomic
from .errors import CoreError
from .controlspace import ControlSpace, coordinates
from .editing import EditOutcome, edit

KIND = "perceptual-preset"
FORMAT_VERSION = 1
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

    def to_json(self) -> str:
        data = {"kind": KIND, "format_version": FORMAT_VERSION, **asdict(self)}
        return json.dumps(data, indent=1, sort_keys=True)


def _fail(source, message):
    raise PresetError(f"{source}: {message}; see presets/README.md for the format")


def _number(value, where, source, lo=-math.inf, hi=math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (lo <= value <= hi):
        _fail(source, f"{where} must be a number in [{lo}, {hi}], got {value!r}")
    return float(value)


def parse(data: dict, source: str = "preset", attributes=None) -> Preset:
    """Validate a preset's JSON object and build the :class:`Preset`; ``attributes`` restricts names."""
    if not isinstance(data, dict):
        _fail(source, "a preset must be a JSON object")
    if data.get("kind") != KIND:
        _fail(source, f"'kind' must be {KIND!r}, got {data.get('kind')!r}")
    if data.get("format_version") != FORMAT_VERSION:
        _fail(source, f"format_version {data.get('format_version')!r} is not supported "
                      f"(this code reads {FORMAT_VERSION})")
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
    saturation = _number(recipe.get("saturation", 1.0), "recipe.saturation", source, 0.0, 10.0)
    lightness = _number(recipe.get("lightness", 1.0), "recipe.lightness", source, 0.05, 20.0)
    result = data.get("result")
    if result is not None:
        if not isinstance(result, dict):
            _fail(source, "'result' must be an object with 'lab' (and optional 'base_lab')")
        for key in ("lab", "base_lab"):
            if key == "base_lab" and key not in result:
                continue  # presets saved before lightness existed
            lab = np.asarray(result.get(key), dtype=object)
            if lab.shape != (5, 3) or not np.all(np.isfinite(lab.astype(float))):
                _fail(source, f"'result.{key}' must be 5 rows of 3 finite numbers (per-component L, a, b)")
    return Preset(data["name"], data["source"], Recipe(dict(targets), dict(hold), hue, saturation, lightness),
                  data.get("space", "any"), str(data.get("description", "")), result)


def load(path: str | Path, attributes=None) -> Preset:
    """Read and validate a preset file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PresetError(f"{path}: not a readable JSON preset ({exc})") from exc
    return parse(data, str(path), attributes)


def save(path: str | Path, preset: Preset) -> None:
    """Write a preset atomically."""
    write_text_atomic(path, preset.to_json() + "\n")


def apply(space: ControlSpace, preset: Preset) -> tuple[Preset, EditOutcome]:
    """Apply a preset's recipe to its source material in ``space``; returns the preset with its result."""
    if preset.space != "any" and preset.space != space.score_kind:
        raise PresetError(f"preset {preset.name!r} is for a {preset.space} space; this one is {space.score_kind}")
    lab = space.basis.to_lab(space.library_coefficients[space.library_index(preset.source)])
    r = preset.recipe
    outcome = edit(space, lab, r.targets or None, r.hold or None, r.hue_shift_deg, r.saturation,
                   lightness=r.lightness)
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
    return Preset(preset.name, preset.source, preset.recipe, preset.space, preset.description, result), outcome


def result_lab(space: ControlSpace, preset: Preset) -> np.ndarray:
    """The stored result when it was made in ``space`` (same fingerprint), else the recipe applied afresh."""
    if preset.result and preset.result.get("space_fingerprint") == space.fingerprint():
        return np.asarray(preset.result["lab"], dtype=np.float64)
    return apply(space, preset)[1].lab
