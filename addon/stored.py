# SPDX-License-Identifier: GPL-3.0-or-later
"""Reading the edit state stored on a material (``Material.perceptual``), checked before it is used.

The material holds the edit's per-component Lab (``lab``, before the colour controls) and the slider
values it was solved for (``solved``) as float vectors. Both are read here, for :mod:`.live` (which
turns them into a :class:`core.edit.state.EditState`) and for :mod:`.plot`; this module imports
neither, so both may import it. Nothing here writes to Blender data.
"""

from __future__ import annotations

import numpy as np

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
    is what a dropped one looks like afterwards). Only meaningful once a space is chosen.
    """
    if props.space_kind == 'NONE':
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


def current_lab(props) -> np.ndarray:
    """The stored per-component Lab (K, 3), before the colour controls; checked first (:func:`check_stored`)."""
    check_stored(props)
    return np.asarray(props.lab, dtype=np.float64).reshape(-1, 3)
