"""The vocabulary of a control space: which perceptual attributes it has, and how a user reads them.

An :class:`Attribute` is a key (``"glossy"``, the name the functionals, ratings, presets and command line
use), a label (``"Glossy"``), the group it is shown under (the sidebar's headings), a one-sentence
description (the slider's tooltip) and an optional short label for use under its group's heading
(``"Strength"`` under "Reflections"). A :class:`Vocabulary` is the ordered tuple of them; its order is the
functionals' order. A control space carries its vocabulary in its file, so a space built from another study
(say three attributes ``warm``, ``wet``, ``dusty``) brings its own sliders.

:data:`PAPER` is the vocabulary of Serrano et al. 2016: the 14 attributes in the paper's order (that of
``serrano2016/attributes.txt``) and its three groups. :func:`default_for` is what a space without a
vocabulary of its own gets: the paper's entries for the paper's keys, plain ones made from the key otherwise.

Blender-independent: the standard library only.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

from ..errors import CoreError

__all__ = ["PAPER", "Attribute", "Vocabulary", "VocabularyError", "default_for"]

#: A key: a lower-case identifier, so it works as a CSV header, a ``--set NAME=VALUE`` name and a Python name.
_KEY = re.compile(r"[a-z][a-z0-9_]{0,63}")
#: Longest label, group or short label, and longest description, in characters (a sidebar row, a tooltip).
MAX_LABEL = 64
MAX_DESCRIPTION = 500
#: Most attributes in one vocabulary (the paper has 14; a study of hundreds would be no slider panel).
MAX_ATTRIBUTES = 64
#: The group of an attribute made by :meth:`Vocabulary.generic`.
GENERIC_GROUP = "Attributes"


class VocabularyError(CoreError, ValueError):
    """A vocabulary is malformed: a bad key, a duplicate, an empty or oversize text; the message says which."""


@dataclass(frozen=True)
class Attribute:
    """One perceptual attribute: key, label, group heading, description (tooltip) and short label ("" = label)."""

    name: str
    label: str
    group: str
    description: str
    short_label: str = ""

    @property
    def shown_label(self) -> str:
        """The label to show under the group's heading: the short label when there is one."""
        return self.short_label or self.label

    def to_json(self) -> dict:
        """A JSON object of the five fields (``short_label`` left out when empty)."""
        out = {"name": self.name, "label": self.label, "group": self.group, "description": self.description}
        if self.short_label:
            out["short_label"] = self.short_label
        return out


_FIELDS = {"name", "label", "group", "description", "short_label"}


def _text(value, what: str, limit: int, source: str, empty_ok: bool = False) -> str:
    if not isinstance(value, str):
        raise VocabularyError(f"{source}: {what} must be a string, got {type(value).__name__}")
    if (not value.strip() and not empty_ok) or len(value) > limit or any(c in value for c in "\r\n\t\0"):
        raise VocabularyError(f"{source}: {what} must be one line of 1 to {limit} characters, got {value[:80]!r}")
    return value


def _validate(attributes: tuple, source: str) -> None:
    """Raise :class:`VocabularyError`, naming ``source``, unless every field of every attribute is well formed."""
    if not 1 <= len(attributes) <= MAX_ATTRIBUTES:
        raise VocabularyError(f"{source}: a vocabulary holds 1 to {MAX_ATTRIBUTES} attributes, got {len(attributes)}")
    seen = set()
    for i, a in enumerate(attributes):
        if not isinstance(a, Attribute):
            raise VocabularyError(f"{source}: entry {i} is a {type(a).__name__}, not an Attribute")
        if not isinstance(a.name, str) or not _KEY.fullmatch(a.name):
            raise VocabularyError(f"{source}: attribute key {str(a.name)[:80]!r} must be a lower-case identifier "
                                  "(a letter, then letters, digits or _; at most 64)")
        if a.name in seen:
            raise VocabularyError(f"{source}: attribute {a.name!r} appears twice")
        seen.add(a.name)
        _text(a.label, f"the label of {a.name!r}", MAX_LABEL, source)
        _text(a.group, f"the group of {a.name!r}", MAX_LABEL, source)
        _text(a.description, f"the description of {a.name!r}", MAX_DESCRIPTION, source)
        _text(a.short_label, f"the short label of {a.name!r}", MAX_LABEL, source, empty_ok=True)


@dataclass(frozen=True)
class Vocabulary:
    """An ordered, validated tuple of :class:`Attribute` (keys unique); see the module docstring."""

    attributes: tuple[Attribute, ...]

    def __post_init__(self):
        object.__setattr__(self, "attributes", tuple(self.attributes))
        _validate(self.attributes, "vocabulary")

    # -- reading ----------------------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        """The keys, in order."""
        return tuple(a.name for a in self.attributes)

    def __len__(self) -> int:
        return len(self.attributes)

    def __iter__(self) -> Iterator[Attribute]:
        return iter(self.attributes)

    def __contains__(self, name) -> bool:
        return any(a.name == name for a in self.attributes)

    def __getitem__(self, name: str) -> Attribute:
        """The attribute of key ``name`` (``KeyError`` naming the known keys otherwise)."""
        for a in self.attributes:
            if a.name == name:
                return a
        raise KeyError(f"no attribute {name!r} in this vocabulary ({', '.join(self.names)})")

    def index(self, name: str) -> int:
        """Position of key ``name`` (``ValueError`` when absent)."""
        return self.names.index(name)

    def groups(self) -> tuple[tuple[str, tuple[str, ...]], ...]:
        """``((group heading, keys), ...)``: each group once, where its first attribute stands, keys in order."""
        order: dict[str, list[str]] = {}
        for a in self.attributes:
            order.setdefault(a.group, []).append(a.name)
        return tuple((group, tuple(names)) for group, names in order.items())

    def subset(self, names: Sequence[str]) -> "Vocabulary":
        """The attributes of ``names``, in that order (``KeyError`` for a key not in this vocabulary)."""
        return Vocabulary(tuple(self[n] for n in names))

    # -- files ------------------------------------------------------------------------------------
    def to_json(self) -> list:
        """A JSON list of one object per attribute (:meth:`Attribute.to_json`), in order."""
        return [a.to_json() for a in self.attributes]

    @classmethod
    def from_json(cls, data, source: str = "vocabulary") -> "Vocabulary":
        """Read :meth:`to_json`'s list back; :class:`VocabularyError` naming ``source`` for anything else."""
        if not isinstance(data, list):
            raise VocabularyError(f"{source}: a vocabulary is a JSON list of attributes, got {type(data).__name__}")
        if not 1 <= len(data) <= MAX_ATTRIBUTES:
            raise VocabularyError(f"{source}: a vocabulary holds 1 to {MAX_ATTRIBUTES} attributes, got {len(data)}")
        attributes = []
        for i, entry in enumerate(data):
            if not isinstance(entry, dict):
                raise VocabularyError(f"{source}: attribute {i} is a JSON {type(entry).__name__}, not an object")
            unknown = sorted(set(entry) - _FIELDS)
            missing = sorted({"name", "label", "group", "description"} - set(entry))
            if unknown or missing:
                problem = f"unknown field(s) {', '.join(map(str, unknown))[:120]}" if unknown else \
                    f"missing field(s) {', '.join(missing)}"
                raise VocabularyError(f"{source}: attribute {i} has {problem}")
            attributes.append(Attribute(entry["name"], entry["label"], entry["group"], entry["description"],
                                        entry.get("short_label", "")))
        _validate(tuple(attributes), source)
        return cls(tuple(attributes))

    @classmethod
    def generic(cls, names: Iterable[str]) -> "Vocabulary":
        """A plain vocabulary for keys with no entries: label from the key, one group, a generic description."""
        return cls(tuple(_plain(name) for name in names))


def _plain(name: str) -> Attribute:
    label = str(name).replace("_", " ").capitalize()
    return Attribute(name, label, GENERIC_GROUP,
                     f"How {label.lower()} the material looks, on this space's rating scale.")


def default_for(names: Sequence[str]) -> Vocabulary:
    """The vocabulary of a space that has none of its own: :data:`PAPER`'s entries where it has the key."""
    return Vocabulary(tuple(PAPER[n] if n in PAPER else _plain(n) for n in names))


_MATERIAL, _VISUAL, _REFLECTIONS = "Material-like", "Visual", "Reflections"

#: The 14 attributes of Serrano et al. 2016, in the paper's order, with its labels and groups.
PAPER = Vocabulary((
    Attribute("plastic", "Plastic-like", _MATERIAL,
              "How much the material looks like plastic: a smooth coloured body under a clear, glossy coat."),
    Attribute("rubber", "Rubber-like", _MATERIAL,
              "How much the material looks like rubber: a low, soft sheen with broad, dim highlights."),
    Attribute("metallic", "Metallic-like", _MATERIAL,
              "How much the material looks like metal: strong, coloured reflections and little diffuse colour."),
    Attribute("fabric", "Fabric-like", _MATERIAL,
              "How much the material looks like cloth: matte, with a soft sheen at grazing angles."),
    Attribute("ceramic", "Ceramic-like", _MATERIAL,
              "How much the material looks like glazed ceramic or porcelain: a smooth body under a shiny glaze."),
    Attribute("soft", "Soft", _VISUAL, "How soft the surface would feel to the touch, judged from its look."),
    Attribute("hard", "Hard", _VISUAL, "How hard and rigid the surface would feel to the touch, judged from its look."),
    Attribute("matte", "Matte", _VISUAL,
              "How flat and non-shiny the surface looks: light is scattered evenly, with no visible highlights."),
    Attribute("glossy", "Glossy", _VISUAL,
              "How shiny the surface looks: how clearly it shows highlights and reflections."),
    Attribute("bright", "Bright", _VISUAL,
              "How light the material looks overall: how much of the light falling on it it sends back."),
    Attribute("rough", "Rough", _VISUAL,
              "How rough the surface looks: blurred, spread-out highlights instead of crisp ones."),
    Attribute("refstrng", "Strength of reflections", _REFLECTIONS,
              "How intense the reflections of the surroundings are on the surface.", "Strength"),
    Attribute("refsharp", "Sharpness of reflections", _REFLECTIONS,
              "How crisp the reflections are: sharp mirror-like images versus blurry smears.", "Sharpness"),
    Attribute("reftint", "Tint of reflections", _REFLECTIONS,
              "How much the reflections take on the material's own colour instead of the light's colour.", "Tint"),
))
