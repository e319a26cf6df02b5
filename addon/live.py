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

The edit itself is the core's :class:`core.edit.state.EditState`: :func:`edit_state` reads it from the
material, the core solves and bakes, and :func:`write_solution` writes it back. This module keeps only
what Blender needs around it: the timer, the property writes and the node group.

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
from ..core.edit.state import EditState, check_releasable
from ..core.space.control import coordinates
from . import guard, nodes, plot, session, stored
from .stored import check_stored, current_lab, stored_state_problem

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
    """``update`` callback of hue shift, saturation and lightness: schedule a re-bake."""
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


#: Raw ID property on the ``perceptual`` group: 2 once ``hue_shift`` is stored in radians. Files of the
#: add-on from before that change have no marker and hold degrees (see :func:`migrate_units`).
UNITS_KEY = "units_version"
UNITS_VERSION = 2


def mark_units(props) -> None:
    """Record that this material's state is in the current units (``hue_shift`` in radians)."""
    props[UNITS_KEY] = UNITS_VERSION


def clamp_saturation(props) -> bool:
    """Bring a saturation above :data:`core.limits.SATURATION` (saved when it allowed up to 10) down to it;
    True if it did. RNA returns a stored value beyond the property's ``max`` as it is, and the core
    refuses it, so without this every solve of such a file would fail. The look is re-baked at the new
    value by the next solve; beyond 2 the old one had lost its luminance anyway."""
    high = limits.SATURATION[1]
    raw = props.get("saturation")
    if isinstance(raw, (int, float)) and not isinstance(raw, bool) and raw > high:
        with writing():
            props.saturation = high
        _set_status(props, f"saturation {raw:g} lowered to {high:g}, its limit now")
        return True
    return False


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


def edit_state(material, loaded, start: np.ndarray | None = None) -> EditState:
    """The material's edit as the core's :class:`EditState`, read from its properties (checked first; a
    saturation saved beyond its limit is lowered first, :func:`clamp_saturation`).

    The start is :func:`start_lab` unless given; the sliders set since then (``targeted``) are the
    targets, at the values their sliders show; the Lab is the stored float32 one, so whatever is
    computed from the state (the look, a preset) is a function of the saved state alone.
    """
    props, space = material.perceptual, loaded.space
    clamp_saturation(props)  # a file opened before the add-on was enabled missed after_load's
    lab = current_lab(props, space.n_components)
    names = space.attributes
    return EditState.restore(
        space, start_lab(material, loaded) if start is None else start, lab, source=props.source,
        targets={n: stored.slider_value(props, n) for n in names if stored.is_targeted(props, n)},
        sliders={n: stored.slider_value(props, n) for n in names},
        hue_shift_deg=hue_shift_deg(props), saturation=props.saturation, lightness=props.lightness,
        reached=props.reached, at_boundary=props.at_boundary)


def pending_targets(props, space) -> dict[str, float]:
    """Sliders moved since the last solve: ``{attribute: slider value}`` (empty when up to date)."""
    out = {}
    for name in space.attributes:
        value = stored.slider_value(props, name)
        if abs(value - stored.solved_value(props, name)) > _TOLERANCE:
            out[name] = value
    return out


def has_pending(props) -> bool:
    """Whether any slider differs from the values the stored Lab was solved for (no space needed)."""
    return any(abs(stored.slider_value(props, n) - stored.solved_value(props, n)) > _TOLERANCE
               for n in stored.slider_names(props))


def write_solution(props, state: EditState, status: str = "") -> None:
    """Store a solved state: its Lab, the sliders (= ``state.sliders``), ``solved``, the report, a path point."""
    with writing():
        mark_units(props)  # every start, preset and solve comes through here
        stored.store_lab(props, state.lab)
        for name, value in state.sliders.items():
            stored.set_slider(props, name, value)
        for name in stored.slider_names(props):  # attributes the space lacks never count as pending
            stored.set_solved(props, name, stored.slider_value(props, name))
        props.reached, props.at_boundary = bool(state.reached), bool(state.at_boundary)
        props.status = status
        stored.add_path_point(props, coordinates(state.lab))


def _check_edited_in(props, loaded) -> None:
    """Raise :class:`session.SpaceError` when the loaded space is not the one the edit was made in."""
    if props.space_fingerprint and props.space_fingerprint != loaded.fingerprint:
        raise session.SpaceError(
            f"{loaded.path.name} is not the control space this material was edited in (its contents "
            "changed); press Reset to start again from the starting material in this space")


def update(material, loaded, look: bool = True) -> bool:
    """Solve the material's pending slider targets (if any) and re-bake its look; True if it solved.

    Raises :class:`session.SpaceError` when the loaded space is not the one the edit was made in.
    """
    props = material.perceptual
    space = loaded.space
    _check_edited_in(props, loaded)
    if not props.source:  # bound to a space, but no start chosen yet: nothing to edit from
        return False
    moved = pending_targets(props, space)
    if moved:
        # Solved from the starting material with every slider set so far, never from the last state
        # (EditState.set_attributes): the state is then a function of the slider values alone.
        state = edit_state(material, loaded)
        state.set_attributes(moved)
        with writing():
            for name in state.targets:
                stored.set_targeted(props, name, True)
        write_solution(props, state, state.status())
    if look:
        # From the stored (float32) Lab, not the solver's float64 one: the look is then a function
        # of the saved state alone, and re-baking after an undo or a reload gives the same pixels.
        apply_look(material, loaded)
    plot.schedule(material)
    return bool(moved)


def release(material, loaded, name: str) -> bool:
    """Let the slider of attribute ``name`` follow the solve again (:meth:`EditState.release`): the state is
    solved from the start for the sliders still set, written back and re-baked. Slider moves not solved
    yet are solved first, so none is lost. False, with nothing changed, when the slider is not set.

    Raises :class:`session.SpaceError` as :func:`update` does, and the core's ``EditStateError`` for an
    attribute the space lacks.
    """
    props = material.perceptual
    check_releasable(loaded.space, [name])  # before the pending moves are solved: an unknown name changes nothing
    if not props.source or not stored.is_targeted(props, name):
        return False
    update(material, loaded, look=False)
    state = edit_state(material, loaded)
    state.release(name)
    with writing():
        stored.set_targeted(props, name, False)
    label = loaded.space.vocabulary[name].shown_label
    write_solution(props, state, f"{label} released; " + (state.status() or "no slider is set"))
    _pending.discard(material.name_full)
    apply_look(material, loaded)
    plot.schedule(material)
    return True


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


def apply_look(material, loaded, state: EditState | None = None) -> None:
    """Bake the edited material (``state``, else :func:`edit_state`) and show it on ``material`` (its own
    node group and texture).

    The fast path rewrites only the texture's pixels; the group is created, and wired beside the
    user's nodes, only the first time (or after a revert). Relinking every time would make EEVEE
    recompile the material's shader on every slider step.
    """
    props = material.perceptual
    if state is None:  # the look is the stored Lab with the colour controls: it needs no start
        state = edit_state(material, loaded, start=current_lab(props, loaded.space.n_components))
    bake = state.bake(loaded.baker)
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
    _restart(material, loaded, EditState.from_library(loaded.space, name), f"started from {name}")


#: Custom property holding the last start made from the material's own shader or a file (JSON): its
#: source name, status line, Lab and the fingerprint of the space it was made in.
START_PROPERTY = "perceptual_start"


def remember_start(material, record: dict) -> None:
    """Record an own or file start on the material (``source``, ``status``, ``lab``, ``space_fingerprint``, ...)."""
    material[START_PROPERTY] = json.dumps(record)


def _own_start(material) -> dict | None:
    """The own or file start recorded for the material's current source, in whichever space, or None."""
    raw = material.get(START_PROPERTY)
    try:
        record = json.loads(raw) if isinstance(raw, str) else None
    except ValueError:
        return None
    return record if isinstance(record, dict) and record.get("source") == material.perceptual.source else None


def recorded_start(material, loaded) -> dict | None:
    """The start recorded for the material's current source in ``loaded``'s space, or None."""
    record = _own_start(material)
    return record if record is not None and record.get("space_fingerprint") == loaded.fingerprint else None


def start_lab(material, loaded) -> np.ndarray:
    """Per-component Lab (K, 3) of the edit's start: the library material, or the recorded own or file start.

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
    return current_lab(props, space.n_components)


def _restart(material, loaded, state: EditState, status: str, path_from_start: bool = False) -> None:
    """Make ``state`` (a new edit) the material's: its source, colour controls, sliders set and solution.

    ``path_from_start``: the edit path begins at the start (a preset's), not at the solution alone.
    """
    props = material.perceptual
    with writing():
        props.source = state.source
        # Starting again makes this space the one the edit belongs to (Reset after a space changed).
        props.space_fingerprint, props.space_label = loaded.fingerprint, loaded.space.label
        props.hue_shift = math.radians(state.hue_shift_deg)
        props.saturation, props.lightness = state.saturation, state.lightness
        stored.clear_targeted(props)
        for name in state.targets:
            stored.set_targeted(props, name, True)
        props.path.clear()
        if path_from_start:
            stored.add_path_point(props, coordinates(state.start))
    write_solution(props, state, status)
    _pending.discard(material.name_full)
    apply_look(material, loaded)
    plot.schedule(material)


def start_at(material, loaded, lab: np.ndarray, source: str, status: str) -> None:
    """Restart the edit at per-component Lab ``lab`` (K, 3), named ``source``: its attributes, no colour change."""
    _restart(material, loaded, EditState(loaded.space, lab, source), status)


def surface_shader(material):
    """The node feeding the active Material Output's Surface, unless it is the add-on's own group; else None."""
    tree = material.node_tree if material is not None else None
    if tree is None:
        return None
    outputs = sorted((n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"),
                     key=lambda n: not n.is_active_output)
    for out in outputs[:1]:
        surface = out.inputs["Surface"]
        if surface.is_linked and surface.links[0].from_node.name != nodes.NODE_NAME:
            return surface.links[0].from_node
    return None


def wait_for_choice(material, loaded) -> bool:
    """Called when a space is chosen: if the material renders its own shader (or has a Principled BSDF to
    start from, even one that feeds no output), change nothing and say so.

    Returns True when it waits (the caller then starts nothing); False when the material shows the edit
    already or has nothing of its own to start from, where a library start changes nothing of the user's.
    """
    props = material.perceptual
    tree = material.node_tree
    # A Principled BSDF that feeds no output yet is still the artist's material to start from.
    principled = tree is not None and any(n.bl_idname == "ShaderNodeBsdfPrincipled" for n in tree.nodes)
    if props.applied or (surface_shader(material) is None and not principled):
        return False
    with writing():
        props.source = ""
        props.space_fingerprint, props.space_label = loaded.fingerprint, loaded.space.label
        props.status = "Choose a start: this material, a library material or a file"
    return True


def bind_space(material, loaded, kind: str, path: str = "") -> None:
    """Edit ``material`` in ``loaded``'s space from now on, starting again from its source (if in it); an
    edit made in that very space already (the same fingerprint) goes on untouched.

    A material that renders its own surface shader is left untouched until the user picks a start
    (:func:`wait_for_choice`); "Start from this material" (:mod:`.start`) is then offered first.
    """
    props = material.perceptual
    space = loaded.space
    if props.source and props.space_fingerprint == loaded.fingerprint:
        # The space the edit is made in already (its button pressed again, or the same file loaded): the
        # edit goes on as it is. Starting again would replace an own or file start by a library material.
        with writing():
            props.space_kind = kind
            props.space_path = path if kind == 'FILE' else ""
        return
    # A start from the material itself or a file, made in another space: its coordinates mean nothing in
    # this one, and a library material in its place would throw the artist's start away. The artist's own
    # shading comes back, and the panel asks for a start (Start from This Material first).
    elsewhere = props.source and props.source not in space.library_names and _own_start(material) is not None
    with writing():
        mark_units(props)  # the colour controls can be set before a start is chosen
        props.space_kind = kind
        props.space_path = path if kind == 'FILE' else ""
    if elsewhere and nodes.previous_surface_node(material) is not None:
        revert(material)
    if wait_for_choice(material, loaded):  # the material has its own shader: keep it until asked
        return
    source = props.source if props.source in space.library_names else space.library_names[0]
    start_from_library(material, loaded, source)



def apply_preset(material, loaded, preset) -> None:
    """Set the material to a preset's result (stored when made in this space, else solved afresh).

    Everything that can fail (unknown source, a preset for another kind of space, a damaged result)
    fails before the material is touched (:func:`core.edit.presets.state_of`).
    """
    state = core_presets.state_of(loaded.space, preset)
    if preset.start is not None:  # a start of its own: recorded, so the sliders solve from it (and Reset)
        remember_start(material, {"source": state.source, "status": f"the start of preset {preset.name!r}",
                                  "lab": state.start.tolist(), "space_fingerprint": loaded.fingerprint})
    _restart(material, loaded, state, f"preset {preset.name!r}", path_from_start=True)


def preset_from_state(material, loaded, name: str, description: str = ""):
    """A :class:`core.edit.presets.Preset` of the material's edit: the sliders set, as its targets, from its start
    (a library material, or the material's own or file start, which then applies in this space only).

    Raises :class:`session.SpaceError` when the edit was made in another space: its Lab (and an own start,
    no longer recorded for this space) would be saved as this space's coordinates.
    """
    _check_edited_in(material.perceptual, loaded)
    return core_presets.from_state(edit_state(material, loaded), name, description, loaded.fingerprint)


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
        clamp_saturation(props)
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
