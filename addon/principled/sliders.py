# SPDX-License-Identifier: GPL-3.0-or-later
"""The slider solve: attribute targets -> Principled parameters (synchronous), and the sliders that follow."""

from __future__ import annotations

import time

import numpy as np

from ...core.perception.ratings import ATTRIBUTE_LABELS, ATTRIBUTES
from ...core.space.control import outdated_functionals
from .node import driven, read_params, write_node
from .space import load_functionals, space_for

_writing = 0  # > 0 while this module writes sliders itself (their callbacks must not solve)
#: Seconds the last slider solve took (edit + node write); for the panel and the tests.
last_latency_s = 0.0


def params_of(props) -> dict:
    """The parameters stored on the material's properties."""
    return {"base_color": list(props.base_color), "metallic": props.metallic_input,
            "roughness": props.roughness_input, "specular": props.specular_input}


def start_of(props) -> dict:
    """The parameters the edit began with: every slider solve starts from them."""
    r, g, b, metallic, roughness, specular = props.start
    return {"base_color": [r, g, b], "metallic": metallic, "roughness": roughness, "specular": specular}


def _start_here(props, params: dict) -> None:
    """Begin a new edit at ``params``: they become the start, and no slider is a target yet."""
    props.start = [*params["base_color"], params["metallic"], params["roughness"], params["specular"]]
    props.targeted = [False] * len(ATTRIBUTES)
    props.has_start = True


def node_params(node, space) -> dict:
    """``node``'s parameters, clipped into the model's bounds (a Roughness of 0 reads as its least, 0.05)."""
    return space.model.to_dict(space.model.from_dict(read_params(node)))


def _hand_edited(node, props, space) -> dict | None:
    """The node's parameters (:func:`node_params`) when they are not those the sliders last stored --
    the artist changed the node by hand -- else None."""
    current = space.model.from_dict(node_params(node, space))
    # Node sockets and properties are both float32, so untouched values agree far within 1e-5, and a
    # value clipped on enable (a Roughness of 0) compares as its clipped self.
    changed = np.max(np.abs(current - space.model.from_dict(params_of(props)))) > 1e-5
    return space.model.to_dict(current) if changed else None


def targets_of(props) -> dict[str, float]:
    """The sliders set since the edit began, at the values they show: ``{attribute: target}``."""
    return {a: float(getattr(props, a)) for a, flag in zip(ATTRIBUTES, props.targeted) if flag}


def _store(props, space, params, keep=()) -> dict:
    """Store ``params`` and their predicted attributes; sliders follow the predictions (but those in ``keep``)."""
    global _writing
    values = space.attributes(params)
    _writing += 1
    try:
        props.base_color = params["base_color"]
        props.metallic_input, props.roughness_input = params["metallic"], params["roughness"]
        props.specular_input = params["specular"]
        props.predicted = [values.get(a, 0.0) for a in ATTRIBUTES]
        for a in ATTRIBUTES:
            if a in values and a not in keep:
                setattr(props, a, min(max(values[a], 0.0), 1.0))
    finally:
        _writing -= 1
    return values


def bind(material, node, path) -> dict:
    """Enable ``material``: read ``node``'s params, load the functionals at ``path``, set the sliders."""
    props = material.perceptual_principled
    space = load_functionals(path)
    params = node_params(node, space)
    props.functionals_path = str(path)
    props.node_name = node.name
    provenance = space.provenance or {}
    # The source reads "library of <space label>", and a space's label already says its score kind;
    # the panel says "Fitted to the library of: <space name> (...)", so only the name is kept here.
    source = str(provenance.get("source", "unknown source")).removeprefix("library of ")
    scores = {"human": "rated by people", "predicted": "predicted"}.get(provenance.get("scores"), "unknown scores")
    props.source_label = f"{source.partition(' (')[0]} ({scores})"
    props.outdated_recipe = outdated_functionals(provenance)
    _start_here(props, params)
    _store(props, space, params)
    props.enabled = True
    props.status = "Sliders show predicted attributes of the node's current values"
    return params


def on_slider(material, name: str) -> None:
    """``update`` of slider ``name``: solve for it, write the node and the other sliders (synchronous)."""
    global last_latency_s
    if _writing or material is None:
        return
    props = material.perceptual_principled
    if not props.enabled:
        return
    started = time.perf_counter()
    prepared = _prepare(material, props)
    if prepared is None:
        return
    space, node, restarted = prepared
    # Solved from the start with every slider set since as a target, as the main edit is: a slider
    # value gives one set of parameters, whatever the path to it (solving from the last result drifted
    # up to 0.63 in a parameter over 100 back-and-forth cycles on the built-in space's functionals).
    targets = {**targets_of(props), name: float(getattr(props, name))}
    params = space.edit(start_of(props), targets)
    _set_targeted(props, name, True)  # only once solved: a failed solve leaves no slider set
    values = _store(props, space, params, keep=targets)
    write_node(node, space, params)
    last_latency_s = time.perf_counter() - started
    props.status = _restarted_note(restarted) + _outcome(f"{ATTRIBUTE_LABELS[name]}: reached", targets, values)


def release(material, name: str) -> bool:
    """Let slider ``name`` follow the solve again: it stops being a target, and the parameters are solved
    from the start for the sliders still set (the start itself when none is). After a change to the
    node by hand the edit starts again at the node, as at a slider move, so then no slider is set and
    the node keeps the change. False when it was not set, or when the functionals file or the node is
    gone (said in the status)."""
    props = material.perceptual_principled
    if not props.enabled or not props.targeted[ATTRIBUTES.index(name)]:
        return False
    prepared = _prepare(material, props)
    if prepared is None:
        return False
    space, node, restarted = prepared
    targets = {a: v for a, v in targets_of(props).items() if a != name}  # none after a change by hand
    params = space.edit(start_of(props), targets) if targets else start_of(props)
    _set_targeted(props, name, False)  # only once solved: a failed solve leaves the slider set
    values = _store(props, space, params, keep=targets)
    write_node(node, space, params)
    label = ATTRIBUTE_LABELS[name]
    props.status = _restarted_note(restarted) + (_outcome(f"{label} released", targets, values) if targets
                                                  else f"{label} released: the node is at its start")
    return True


def _prepare(material, props):
    """``(space, node, restarted)`` for a solve, after following a renamed node and a change by hand
    (``restarted``: the node's parameters the edit now begins at, or None); None, said in the status,
    when the functionals file or the node is gone."""
    space = space_for(props)
    node = driven(material, props)
    if space is None or node is None:
        props.status = ("The functionals file is missing: click Enable again" if space is None
                        else "The Principled BSDF node is gone: click Enable again")
        return None
    if node.name != props.node_name:  # renamed, or another Principled BSDF found in its place
        props.node_name = node.name
    outdated = outdated_functionals(space.provenance or {})
    if props.outdated_recipe != outdated:  # enabled by a version that kept no such flag
        props.outdated_recipe = outdated
    restarted = _hand_edited(node, props, space)
    if restarted is not None:  # the artist's own change to the node is kept: the edit begins there
        _start_here(props, restarted)
    elif not props.has_start:  # enabled by a version that kept no start: the edit begins where it is
        _start_here(props, params_of(props))
    return space, node, restarted


def _set_targeted(props, name: str, flag: bool) -> None:
    flags = list(props.targeted)
    flags[ATTRIBUTES.index(name)] = flag
    props.targeted = flags


def _restarted_note(restarted) -> str:
    return "The node was changed by hand:\nthe sliders start again from it\n" if restarted is not None else ""


#: Set sliders the status lists one per line before it says how many more it missed.
STATUS_MISSED_LINES = 4


def _outcome(reached: str, targets: dict[str, float], values: dict[str, float]) -> str:
    """The status of a solve, in lines short enough for the sidebar: ``reached`` when it met every set
    slider, else every set slider missed and where it ended."""
    missed = [f"{ATTRIBUTE_LABELS[a]} {values.get(a, 0.0):.2f} (set {t:.2f})" for a, t in targets.items()
              if abs(values.get(a, t) - t) >= 0.02]
    if not missed:
        return reached
    more = len(missed) - STATUS_MISSED_LINES
    shown = missed[:STATUS_MISSED_LINES] + ([f"and {more} more"] if more > 0 else [])
    return "\n".join(["As far as a Principled BSDF goes:", *shown])
