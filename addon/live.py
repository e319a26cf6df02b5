# SPDX-License-Identifier: GPL-3.0-or-later
"""Live editing: slider change -> (debounced) inverse solve -> bake -> lookup-texture pixels.

Why a timer: a slider's ``update`` callback runs inside Blender's UI handling, many times a second
while the user drags. Solving there (15-20 ms for the built-in space, plus a 5 ms bake) would make the
drag stutter, and 14 sliders writing each other back would trigger 13 more solves per change. So an
``update`` callback only records the material (:func:`schedule`); a ``bpy.app.timers`` callback
:data:`DEBOUNCE_S` later solves once for everything that changed meanwhile (:func:`flush`).

What to solve is read from the material, not from memory: the sliders that differ from
``perceptual.solved`` are the targets (see :mod:`.properties`). So the state on the material alone
decides the result, which keeps undo, redo and file loading consistent: :func:`after_undo` and
:func:`after_load` finish whatever edit the restored state still holds, exactly as the timer would
have, and re-bake the look from the stored Lab.

Re-entrancy: while this module writes the solution back (the 14 sliders, the colour controls), the
``update`` callbacks fire again; :func:`writing` marks those writes so the callbacks ignore them.

Tests and scripts (no event loop, so no timers) call :func:`flush` themselves.
"""

from __future__ import annotations

import json
import math
from contextlib import contextmanager

import bpy
import numpy as np

from ..core import limits
from ..core.edit import presets as core_presets
from ..core.space.control import coordinates
from ..core.edit.state import colour_adjusted, edit, slider_targets
from ..core.perception.ratings import ATTRIBUTES
from . import guard, nodes, plot, session
from .stored import LAB_SIZE as N_LAB, MAX_COMPONENTS as N_COMPONENTS, PATH_LENGTH

#: Delay between the first slider change and the solve; later changes within it are coalesced.
DEBOUNCE_S = 0.04
#: Slider and solved values are float32 properties written from the same float64: equal or changed.
_TOLERANCE = 1e-6

_pending: set[str] = set()  # names of materials with changes to solve
_writing = 0  # > 0 while this module writes properties back
_waiting: dict[str, set[str]] = {}  # space file -> materials waiting for its background load


@contextmanager
def writing():
    """Mark property writes made by this module, so the ``update`` callbacks ignore them."""
    global _writing
    _writing += 1
    try:
        yield
    finally:
        _writing -= 1


# ------------------------------------------------------------------------------------------------
# Scheduling


def on_attribute_changed(material, name: str) -> None:
    """``update`` callback of slider ``name``: plot that attribute and schedule the solve."""
    if _writing or material is None or material.perceptual.space_kind == 'NONE':
        return
    with writing():
        material.perceptual.active_attribute = name
    schedule(material)


def on_colour_changed(material) -> None:
    """``update`` callback of hue shift and saturation: schedule a re-bake."""
    if _writing or material is None or material.perceptual.space_kind == 'NONE':
        return
    schedule(material)


def schedule(material) -> None:
    """Update ``material`` within :data:`DEBOUNCE_S` (together with any other pending change)."""
    if material is None:
        return
    _pending.add(material.name_full)
    if not bpy.app.timers.is_registered(_tick):
        bpy.app.timers.register(_tick, first_interval=DEBOUNCE_S)


def pending() -> set[str]:
    """Names of the materials waiting for an update."""
    return set(_pending)


@guard.guarded("the live update")
def _tick():
    # From the timer, never block on loading a space: load it in the background and come back.
    flush(load=False, with_plot=False)
    return None


def flush(load: bool = True, with_plot: bool = True) -> int:
    """Run the pending updates now; returns how many materials were updated.

    ``load``: load a space that is not in memory yet right here (else in a background job, after
    which the material is scheduled again). ``with_plot``: redraw the slice plots now as well (else
    they follow on their own timer).
    """
    names = sorted(_pending)
    _pending.clear()
    if bpy.app.timers.is_registered(_tick):
        bpy.app.timers.unregister(_tick)
    done = 0
    for name in names:
        material = bpy.data.materials.get(name)
        if material is not None and _flush_one(material, load):
            done += 1
    if with_plot:
        plot.flush()
    session.redraw()
    return done


def _flush_one(material, load: bool) -> bool:
    props = material.perceptual
    if props.space_kind == 'NONE':
        return False
    try:
        check_stored(props)
        loaded = session.cached(session.space_file(props))
        if loaded is None:
            if not load:
                _load_then_schedule(material)
                return False
            loaded = session.for_material(props)
        update(material, loaded)
        return True
    except Exception as exc:  # a timer must never raise: Blender would print it and drop the timer
        _set_status(props, guard.message(exc, "the update"))
    return False


def _load_then_schedule(material) -> None:
    path = session.space_file(material.perceptual)
    if path is None or not path.is_file():
        session.for_material(material.perceptual)  # raises SpaceError saying what is missing
    key = str(path)
    _waiting.setdefault(key, set()).add(material.name_full)
    _set_status(material.perceptual, f"loading the control space {path.name}")

    def work(job):
        return session.load(path)

    def on_done(job):
        for name in _waiting.pop(key, set()):
            other = bpy.data.materials.get(name)
            if other is None:
                continue
            if job.error:
                _set_status(other.perceptual, job.error)
            else:
                schedule(other)
                plot.schedule(other)

    session.start("load:" + key, f"Loading {path.name}", work, on_done)


def _set_status(props, message: str) -> None:
    with writing():
        props.status = message


# ------------------------------------------------------------------------------------------------
# State on the material


class StoredStateError(ValueError):
    """The edit state stored on a material (``lab``, ``solved``) is not what this add-on writes."""


#: The stored arrays checked by :func:`stored_state_problem`: (property, length, what it is in words).
_STORED = (("lab", N_LAB, "Lab"), ("solved", len(ATTRIBUTES), "slider values"))


def stored_state_problem(props) -> str | None:
    """Why the material's stored ``lab`` / ``solved`` cannot be used, in one line; None when they can.

    Read from the raw ID properties, before anything reads them through RNA: RNA reads an array of
    the wrong length or type as zeros (and Blender then drops it), which would restart the edit from
    Lab 0 and report "target reached". A missing array on an edited material is a problem too (that
    is what a dropped one looks like afterwards). Only meaningful once a space is chosen.
    """
    if props.space_kind == 'NONE':
        return None
    for key, size, what in _STORED:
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
    """The stored per-component Lab (5, 3), before the colour controls; checked first (:func:`check_stored`)."""
    check_stored(props)
    return np.asarray(props.lab, dtype=np.float64).reshape(N_COMPONENTS, 3)


#: Raw ID property on the ``perceptual`` group: 2 once ``hue_shift`` is stored in radians. Files of the
#: add-on from before that change have no marker and hold degrees (see :func:`migrate_units`).
UNITS_KEY = "units_version"
UNITS_VERSION = 2


def mark_units(props) -> None:
    """Record that this material's state is in the current units (``hue_shift`` in radians)."""
    props[UNITS_KEY] = UNITS_VERSION


def migrate_units() -> int:
    """Convert ``hue_shift`` of materials saved before it was an angle (degrees) to radians; return how many.

    Why: the property used to be a plain float in degrees and is now ``subtype='ANGLE'`` in radians,
    so an old file's 40 would read as 40 rad. A used state (a space chosen or a Lab stored) without
    the :data:`UNITS_KEY` marker is such a file: its raw stored value (RNA may clamp it to +-pi) is
    read as degrees, clamped to ``limits.HUE_SHIFT_DEG``. Written inside :func:`writing`, so nothing
    is solved and the look (baked from the same hue) stays as it was.
    """
    converted = 0
    for material in bpy.data.materials:
        props = material.perceptual
        if material.library is not None:  # linked: read-only here, converted when its own file is opened
            continue
        if props.get(UNITS_KEY) is not None or (props.space_kind == 'NONE' and props.get("lab") is None):
            continue
        raw = props.get("hue_shift")  # None: never set, the default 0 means the same in both units
        with writing():
            if isinstance(raw, (int, float)) and not isinstance(raw, bool) and math.isfinite(raw):
                low, high = limits.HUE_SHIFT_DEG
                props.hue_shift = math.radians(min(max(float(raw), low), high))
                converted += 1
            mark_units(props)
    return converted


def hue_shift_deg(props) -> float:
    """The hue shift in degrees, as the core takes it (the property is an angle, stored in radians)."""
    return math.degrees(props.hue_shift)


def effective_lab(props, space, lab: np.ndarray | None = None) -> np.ndarray:
    """The Lab (5, 3) that is rendered: the stored one with lightness, hue shift and saturation applied."""
    lab = current_lab(props) if lab is None else lab
    return colour_adjusted(space.basis, lab, hue_shift_deg(props), props.saturation, props.lightness)


def pending_targets(props, space) -> dict[str, float]:
    """Sliders moved since the last solve: ``{attribute: slider value}`` (empty when up to date)."""
    out = {}
    for i, name in enumerate(ATTRIBUTES):
        value = getattr(props, name)
        if name in space.attributes and abs(value - props.solved[i]) > _TOLERANCE:
            out[name] = float(value)
    return out


def has_pending(props) -> bool:
    """Whether any slider differs from the values the stored Lab was solved for (no space needed)."""
    return any(abs(getattr(props, n) - props.solved[i]) > _TOLERANCE for i, n in enumerate(ATTRIBUTES))


def write_solution(props, space, lab: np.ndarray, values: dict, reached: bool = True,
                   at_boundary: bool = False, status: str = "") -> None:
    """Store a solved state: Lab, sliders (= ``values``, clipped to [0, 1]), ``solved``, report, path point."""
    with writing():
        mark_units(props)  # every start, preset and solve comes through here
        props.lab = np.asarray(lab, dtype=np.float64).ravel().tolist()
        solved = list(props.solved)
        for i, name in enumerate(ATTRIBUTES):
            if name in values:
                # Normalised values may leave [0, 1] slightly; the slider would clamp but `solved` not.
                setattr(props, name, float(np.clip(values[name], 0.0, 1.0)))
            solved[i] = getattr(props, name)  # attributes the space lacks never count as pending
        props.solved = solved
        props.reached, props.at_boundary = bool(reached), bool(at_boundary)
        props.status = status
        point = props.path.add()
        point.x = coordinates(np.asarray(lab)).tolist()
        while len(props.path) > PATH_LENGTH:
            props.path.remove(0)


def _report(outcome, targets: dict) -> str:
    if outcome.reached:
        return "target reached" + (" at the boundary of real materials" if outcome.at_boundary else "")
    missed = [f"{n} {outcome.after[n]:.2f} (target {v:.2f})" for n, v in targets.items()
              if abs(outcome.after[n] - v) > 1e-3]
    where = "stopped at the boundary of real materials" if outcome.at_boundary else "closest reachable"
    return f"not reached, {where}: " + ", ".join(missed)


def update(material, loaded, look: bool = True) -> bool:
    """Solve the material's pending slider targets (if any) and re-bake its look; True if it solved.

    Raises :class:`session.SpaceError` when the loaded space is not the one the edit was made in.
    """
    props = material.perceptual
    space = loaded.space
    if props.space_fingerprint and props.space_fingerprint != loaded.fingerprint:
        raise session.SpaceError(
            f"{loaded.path.name} is not the control space this material was edited in (its contents "
            "changed); press Reset to start again from the starting material in this space")
    if not props.source:  # bound to a space, but no start chosen yet: nothing to edit from
        return False
    targets = pending_targets(props, space)
    if targets:
        # Solved from the starting material with every slider set so far, never from the last state:
        # the state is then a function of the slider values alone (chained solves drifted 0.515 in
        # coordinates over 100 cycles of one slider on the built-in space).
        targets = slider_targets({n: float(getattr(props, n)) for i, n in enumerate(ATTRIBUTES)
                                  if props.targeted[i] and n in space.attributes}, targets)
        outcome = edit(space, start_lab(material, loaded), targets)
        with writing():
            props.targeted = [t or n in targets for t, n in zip(props.targeted, ATTRIBUTES)]
        write_solution(props, space, outcome.lab, outcome.after, outcome.reached, outcome.at_boundary,
                       _report(outcome, targets))
    if look:
        # From the stored (float32) Lab, not the solver's float64 one: the look is then a function
        # of the saved state alone, and re-baking after an undo or a reload gives the same pixels.
        apply_look(material, loaded, effective_lab(props, loaded.space))
    plot.schedule(material)
    return bool(targets)


# ------------------------------------------------------------------------------------------------
# The look: node group and lookup texture


def _group_name(material) -> str:
    base = f"PM {material.name}"
    name, i = base, 0
    while name in bpy.data.node_groups:
        i += 1
        name = f"{base}.{i:03d}"
    return name


def _owns(material, group) -> bool:
    """False when another edited material uses ``group`` too (a copy of this material shares it)."""
    # Users of a group owned by one material: its fake user, the property and the material's node.
    if group.users <= 3:
        return True
    return not any(m != material and m.perceptual.node_group == group for m in bpy.data.materials)


def _assigned(material, group) -> bool:
    tree = material.node_tree
    node = tree.nodes.get(nodes.NODE_NAME) if tree is not None else None
    if node is None or getattr(node, "node_tree", None) != group:
        return False
    return any(link.to_socket.name == "Surface" and link.to_node.bl_idname == "ShaderNodeOutputMaterial"
               for link in node.outputs[0].links)


def apply_look(material, loaded, lab: np.ndarray) -> None:
    """Bake the effective Lab (5, 3) and show it on ``material`` (its own node group and texture).

    The fast path rewrites only the texture's pixels; the group is created, and wired beside the
    user's nodes, only the first time (or after a revert). Relinking every time would make EEVEE
    recompile the material's shader on every slider step.
    """
    props = material.perceptual
    bake = loaded.baker(loaded.space.basis.from_lab(lab))
    own = props.node_group is not None and _owns(material, props.node_group)
    name = props.node_group.name if own else _group_name(material)
    group = nodes.ensure_lut_node_group(bake, name)
    with writing():
        if props.node_group != group:
            props.node_group = group
        if not _assigned(material, group):
            nodes.assign_to_material(material, group)
        props.applied = True


def revert(material) -> bool:
    """Give the material back its original Surface link; the edit state is kept. False if nothing to do."""
    reverted = nodes.revert_material(material)
    with writing():
        material.perceptual.applied = False
    _pending.discard(material.name_full)
    return reverted


# ------------------------------------------------------------------------------------------------
# Whole-state operations (called by the operators)


def start_from_library(material, loaded, name: str) -> None:
    """Restart the edit from library material ``name``: its Lab, its attributes, no colour change."""
    space = loaded.space
    lab = space.basis.to_lab(space.library_coefficients[space.library_index(name)])
    start_at(material, loaded, lab, name, f"started from {name}")


#: Custom property holding the last start made from the material's own shader or a file (JSON): its
#: source name, status line, Lab and the fingerprint of the space it was made in.
START_PROPERTY = "perceptual_start"


def recorded_start(material, loaded) -> dict | None:
    """The start recorded for the material's current source in ``loaded``'s space, or None."""
    raw = material.get(START_PROPERTY)
    try:
        record = json.loads(raw) if isinstance(raw, str) else None
    except ValueError:
        return None
    if not isinstance(record, dict) or record.get("source") != material.perceptual.source or \
            record.get("space_fingerprint") != loaded.fingerprint:
        return None
    return record


def start_lab(material, loaded) -> np.ndarray:
    """Per-component Lab (5, 3) of the edit's start: the library material, or the recorded own or file start.

    Every slider solve starts here, so a slider value gives one state whatever path led to it. Falls
    back to the current state only for an edit whose start is known neither way (a preset's source
    missing from the library, say).
    """
    space, props = loaded.space, material.perceptual
    if props.source in space.library_names:
        return space.basis.to_lab(space.library_coefficients[space.library_index(props.source)])
    record = recorded_start(material, loaded)
    if record is not None:
        return np.asarray(record["lab"], dtype=np.float64)
    return current_lab(props)


def start_at(material, loaded, lab: np.ndarray, source: str, status: str) -> None:
    """Restart the edit at per-component Lab ``lab`` (5, 3), named ``source``: its attributes, no colour change."""
    space = loaded.space
    values = dict(zip(space.attributes, space.attribute_values(coordinates(lab)).tolist(), strict=True))
    props = material.perceptual
    with writing():
        props.source = source
        # Starting again makes this space the one the edit belongs to (Reset after a space changed).
        props.space_fingerprint, props.space_label = loaded.fingerprint, space.label
        props.hue_shift, props.saturation, props.lightness = 0.0, 1.0, 1.0
        props.targeted = [False] * len(ATTRIBUTES)
        props.path.clear()
    write_solution(props, space, lab, values, status=status)
    _pending.discard(material.name_full)
    apply_look(material, loaded, effective_lab(props, loaded.space))
    plot.schedule(material)


def bind_space(material, loaded, kind: str, path: str = "") -> None:
    """Edit ``material`` in ``loaded``'s space from now on, starting again from its source (if in it).

    A material that renders its own surface shader is left untouched until the user picks a start
    (:func:`.start.wait_for_choice`); "Start from this material" is then offered first.
    """
    props = material.perceptual
    space = loaded.space
    with writing():
        mark_units(props)  # the colour controls can be set before a start is chosen
        props.space_kind = kind
        props.space_path = path if kind == 'FILE' else ""
    from . import start  # deferred: start imports this module
    if start.wait_for_choice(material, loaded):  # the material has its own shader: keep it until asked
        return
    source = props.source if props.source in space.library_names else space.library_names[0]
    start_from_library(material, loaded, source)


def apply_preset(material, loaded, preset) -> None:
    """Set the material to a preset's result (stored when made in this space, else solved afresh).

    Everything that can fail (unknown source, a preset for another kind of space) fails before the
    material is touched.
    """
    space = loaded.space
    source = space.basis.to_lab(space.library_coefficients[space.library_index(preset.source)])
    # The stored result counts only when it was made in this space and its numbers check out.
    stored = core_presets.stored_result(space, preset)  # raises PresetError for an edited or damaged one
    if stored is not None and "base_lab" in stored:
        lab = np.asarray(stored["base_lab"], dtype=np.float64)
        reached, at_boundary = bool(stored.get("reached", True)), bool(stored.get("at_boundary", False))
    elif stored is not None:
        # An older preset (no lightness, checked by stored_result): hue and saturation only move a and
        # b, so the uncoloured Lab is the result's L with the source's a, b.
        lab = source.copy()
        lab[:, 0] = np.asarray(stored["lab"], dtype=np.float64)[:, 0]
        reached, at_boundary = bool(stored.get("reached", True)), bool(stored.get("at_boundary", False))
    else:
        _, outcome = core_presets.apply(space, preset)  # raises PresetError for the wrong kind of space
        lab, reached, at_boundary = outcome.uncoloured, outcome.reached, outcome.at_boundary
    values = dict(zip(space.attributes, space.attribute_values(coordinates(lab)).tolist(), strict=True))
    props = material.perceptual
    with writing():
        props.source = preset.source
        props.space_fingerprint, props.space_label = loaded.fingerprint, space.label
        props.hue_shift = math.radians(preset.recipe.hue_shift_deg)
        props.saturation = preset.recipe.saturation
        props.lightness = preset.recipe.lightness
        props.targeted = [n in preset.recipe.targets for n in ATTRIBUTES]
        props.path.clear()
        props.path.add().x = coordinates(source).tolist()
    write_solution(props, space, lab, values, reached, at_boundary, f"preset {preset.name!r}")
    _pending.discard(material.name_full)
    apply_look(material, loaded, effective_lab(props, loaded.space))
    plot.schedule(material)


def preset_from_state(material, loaded, name: str, description: str = ""):
    """A :class:`core.edit.presets.Preset` of the material's edit: targets where the sliders left the source."""
    props = material.perceptual
    space = loaded.space
    source = space.basis.to_lab(space.library_coefficients[space.library_index(props.source)])
    start = dict(zip(space.attributes, space.attribute_values(coordinates(source)).tolist(), strict=True))
    targets = {a: float(getattr(props, a)) for a in space.attributes if abs(getattr(props, a) - start[a]) > 1e-3}
    lab = effective_lab(props, space)
    result = {
        "space_fingerprint": loaded.fingerprint,
        "space_label": space.label,
        "lab": lab.tolist(),
        "base_lab": current_lab(props).tolist(),
        "coordinates": coordinates(lab).tolist(),
        "attributes": {a: float(getattr(props, a)) for a in space.attributes},
        "reached": bool(props.reached),
        "at_boundary": bool(props.at_boundary),
    }
    recipe = core_presets.Recipe(targets, {}, hue_shift_deg(props), float(props.saturation),
                                 float(props.lightness))
    return core_presets.Preset(name, props.source, recipe, space.score_kind, description, result)


# ------------------------------------------------------------------------------------------------
# Undo, redo and file loading


def _edited_materials():
    return [m for m in bpy.data.materials if m.perceptual.space_kind != 'NONE']


def after_undo() -> None:
    """``undo_post`` / ``redo_post``: make every edited material's look match its restored state.

    The restored step may hold a slider that was moved but not solved yet (Blender pushes the undo
    step when the drag ends, before the timer ran); that solve is finished here, as the timer would
    have done it. Texture pixels are not part of every undo step, so the look is re-baked.
    """
    _pending.clear()
    for material in _edited_materials():
        props = material.perceptual
        if not props.applied:
            continue
        problem = stored_state_problem(props)
        if problem is not None:
            _set_status(props, problem)
            continue
        loaded = session.cached(session.space_file(props))
        if loaded is None:
            if has_pending(props):
                schedule(material)
            continue
        try:
            update(material, loaded)
        except Exception as exc:  # a handler must not raise either
            _set_status(props, guard.message(exc, "the undo update"))
    plot.flush()


def after_load() -> None:
    """``load_post``: finish edits saved half-way, and load the file's spaces in the background.

    The look itself needs no work: the lookup texture is packed in the .blend. Loading the spaces
    ahead makes the first slider drag responsive and lets the slice plots appear. Old units are
    converted first (:func:`migrate_units`), before anything reads the state.
    """
    migrate_units()
    _pending.clear()
    _waiting.clear()
    plot.clear()
    for material in _edited_materials():
        props = material.perceptual
        problem = stored_state_problem(props)
        if problem is not None:
            _set_status(props, problem)
            continue
        if has_pending(props):
            schedule(material)
        elif not bpy.app.background and session.cached(session.space_file(props)) is None:
            path = session.space_file(props)
            if path is not None and path.is_file():
                _load_then_schedule(material)
        plot.schedule(material)


def unregister() -> None:
    """Stop the timer and forget pending work (idempotent)."""
    if bpy.app.timers.is_registered(_tick):
        bpy.app.timers.unregister(_tick)
    _pending.clear()
    _waiting.clear()
