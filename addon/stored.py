# SPDX-License-Identifier: GPL-3.0-or-later
"""Where a material's edit state is stored: sliders by attribute key, vectors sized by the space's basis.

Blender defines properties when a class is registered, so the add-on cannot grow one slider property
per attribute of whatever space a material is edited in. The layout, read and written only through
the functions below:

- **The paper's 14 attributes** (:data:`core.perception.vocabulary.PAPER`) keep one FloatProperty each
  on the material's ``perceptual`` group (``props.glossy`` ...), their solved values and set flags at
  their paper index in ``props.solved`` and ``props.targeted``. That is what every .blend file of the
  add-on holds, so those files load as they are, and these sliders keep their own tooltips.
- **Any other attribute** (a study's own, e.g. ``warm``) is an item of ``props.sliders`` named by its
  key, holding its value, solved value and set flag. The item is made when its value is first written
  (:func:`set_slider`; a panel cannot write, so it draws a missing one as a label). Its tooltip is the
  generic one of :class:`.properties.PerceptualSlider`: one property serves every item; the panel shows
  the vocabulary's label.
- **Per-component vectors** (``props.lab``, each path point's ``x``) keep room for
  :data:`MAX_COMPONENTS`, the paper's five, the size every file holds. A space of K components uses the
  first 3 K (Lab) or K (coordinates) values; K is the space's (``space.n_components``), and the space is
  the one the material's fingerprint names. A basis of more components is refused in one line
  (:func:`check_components`); supporting one needs larger vectors and a migration of the stored ones.

It also checks the stored vectors before they are used (:func:`check_stored`, :func:`current_lab`): RNA reads
an array of the wrong length or type as zeros. Nothing here imports ``bpy`` or another add-on module, so
every add-on module may import this one; only the setters write to Blender data.
"""

from __future__ import annotations

import numpy as np

from ..core.perception.vocabulary import PAPER

#: Room for per-component values: the paper's five components (what every saved file holds).
MAX_COMPONENTS = 5
LAB_SIZE = 3 * MAX_COMPONENTS
#: Most points kept in the edit path shown by the slice plot (older ones are dropped).
PATH_LENGTH = 64
#: Value of a slider never written (the properties' default).
DEFAULT_VALUE = 0.5


class ComponentsError(ValueError):
    """A space has more components than a material can store (:data:`MAX_COMPONENTS`)."""


def in_paper(name: str) -> bool:
    """Whether attribute ``name`` has its own properties (one of the paper's 14)."""
    return name in PAPER


def _item(props, name: str, create: bool = False):
    item = props.sliders.get(name)
    if item is None and create:
        item = props.sliders.add()
        item.name = name
    return item


def slider_value(props, name: str) -> float:
    """The slider of attribute ``name`` (normalised, [0, 1]); :data:`DEFAULT_VALUE` if never written."""
    if in_paper(name):
        return float(getattr(props, name))
    item = _item(props, name)
    return DEFAULT_VALUE if item is None else float(item.value)


def set_slider(props, name: str, value: float) -> None:
    """Write the slider of attribute ``name`` (Blender clamps it to [0, 1]); runs its ``update`` callback."""
    if in_paper(name):
        setattr(props, name, float(value))
    else:
        _item(props, name, create=True).value = float(value)


def solved_value(props, name: str) -> float:
    """The value the stored Lab was solved for, for attribute ``name``."""
    if in_paper(name):
        return float(props.solved[PAPER.index(name)])
    item = _item(props, name)
    return DEFAULT_VALUE if item is None else float(item.solved)


def set_solved(props, name: str, value: float) -> None:
    """Record the value the stored Lab was solved for, for attribute ``name``."""
    if in_paper(name):
        props.solved[PAPER.index(name)] = float(value)
    else:
        _item(props, name, create=True).solved = float(value)


def is_targeted(props, name: str) -> bool:
    """Whether the slider of ``name`` was set since the edit started (a target of every later solve)."""
    if in_paper(name):
        return bool(props.targeted[PAPER.index(name)])
    item = _item(props, name)
    return item is not None and bool(item.targeted)


def set_targeted(props, name: str, flag: bool) -> None:
    """Mark (or clear) the slider of ``name`` as set since the edit started."""
    if in_paper(name):
        props.targeted[PAPER.index(name)] = bool(flag)
    else:
        _item(props, name, create=True).targeted = bool(flag)


def clear_targeted(props) -> None:
    """No slider set since the edit started (a new start)."""
    props.targeted = [False] * len(PAPER)
    for item in props.sliders:
        item.targeted = False


def slider_property(props, name: str):
    """``(data, property name)`` that holds the slider of ``name``, for ``layout.prop``; None if not stored yet."""
    if in_paper(name):
        return props, name
    item = _item(props, name)
    return None if item is None else (item, "value")


def stored_names(props) -> tuple[str, ...]:
    """Keys of the attributes not in the paper's vocabulary that the material stores, in the order stored."""
    return tuple(item.name for item in props.sliders)


def slider_names(props) -> tuple[str, ...]:
    """Every slider the material stores: the paper's 14, then the other keys in the order stored."""
    return (*PAPER.names, *stored_names(props))


# ------------------------------------------------------------------------------------------------
# Per-component vectors


def check_components(n_components: int) -> int:
    """``n_components`` when a material can store that many; :class:`ComponentsError` (one line) otherwise."""
    n = int(n_components)
    if not 1 <= n <= MAX_COMPONENTS:
        raise ComponentsError(f"this control space has {n} principal components; the add-on stores 1 to "
                              f"{MAX_COMPONENTS} per material, so edit it with `python -m core edit`")
    return n


def stored_lab(props, n_components: int) -> np.ndarray:
    """The stored per-component Lab (K, 3) of a space of ``n_components`` K, as float64 (no validity check)."""
    n = check_components(n_components)
    return np.asarray(props.lab, dtype=np.float64)[: 3 * n].reshape(n, 3)


def store_lab(props, lab: np.ndarray) -> None:
    """Store a per-component Lab (K, 3); the room past 3 K is zero."""
    lab = np.asarray(lab, dtype=np.float64).reshape(-1, 3)
    flat = np.zeros(LAB_SIZE)
    flat[: 3 * check_components(len(lab))] = lab.ravel()
    props.lab = flat.tolist()


def path_points(props, n_components: int) -> np.ndarray:
    """The edit path's points (n, K), oldest first, in one bulk read."""
    n = check_components(n_components)
    flat = np.empty(len(props.path) * MAX_COMPONENTS)
    props.path.foreach_get("x", flat)
    return flat.reshape(-1, MAX_COMPONENTS)[:, :n]


def add_path_point(props, x: np.ndarray) -> None:
    """Append coordinates (K,) to the edit path, dropping the oldest beyond :data:`PATH_LENGTH`."""
    x = np.asarray(x, dtype=np.float64).ravel()
    padded = np.zeros(MAX_COMPONENTS)
    padded[: check_components(len(x))] = x
    props.path.add().x = padded.tolist()
    while len(props.path) > PATH_LENGTH:
        props.path.remove(0)


# ------------------------------------------------------------------------------------------------
# Checks of the stored state, before anything reads it through RNA


#: The stored vectors checked by :func:`stored_state_problem`: (property, what it is in words).
_STORED = (("lab", "Lab"), ("solved", "slider values"))


class StoredStateError(ValueError):
    """The edit state stored on a material (``lab``, ``solved``) is not what this add-on writes."""


def _declared_size(props, key: str) -> int:
    """The length the property group declares for vector ``key`` (what RNA reads and writes)."""
    return props.bl_rna.properties[key].array_length


def stored_state_problem(props) -> str | None:
    """Why the material's stored ``lab`` / ``solved`` cannot be used, in one line; None when they can.

    Read from the raw ID properties, before anything reads them through RNA: RNA reads an array of
    the wrong length or type as zeros (and Blender then drops it), which would restart the edit from
    Lab 0 and report "target reached". A missing array on an edited material is a problem too (that
    is what a dropped one looks like afterwards). Only meaningful once a space and a start are chosen: a
    material waiting for its start (no ``source``) has no edit stored yet.
    """
    if props.space_kind == 'NONE' or not props.source:
        return None
    for key, what in _STORED:
        size = _declared_size(props, key)
        raw = props.get(key)
        if raw is None:
            problem = "is missing"
        elif not hasattr(raw, "typecode"):
            problem = f"is a {type(raw).__name__}, not {size} numbers"
        elif raw.typecode not in "fd":
            problem = f"holds {'integers' if raw.typecode == 'i' else 'values of another type'}, not {size} numbers"
        elif len(raw) != size:
            problem = f"has {len(raw)} values instead of {size}"
        elif not np.all(np.isfinite(np.asarray(raw.to_list(), dtype=np.float64))):
            problem = "holds NaN or infinity"
        else:
            continue
        start = f"from {props.source}" if props.source else "again"
        return (f"the stored {what} of material {props.id_data.name!r} {problem} (saved by another version "
                f"or changed by a script); press Reset to start {start}")
    return None


def check_stored(props) -> None:
    """Raise :class:`StoredStateError` when :func:`stored_state_problem` finds one."""
    problem = stored_state_problem(props)
    if problem is not None:
        raise StoredStateError(problem)


def current_lab(props, n_components: int = MAX_COMPONENTS) -> np.ndarray:
    """The stored per-component Lab (K, 3) of a space of ``n_components`` K, before the colour controls;
    checked first (:func:`check_stored`)."""
    check_stored(props)
    return stored_lab(props, n_components)
