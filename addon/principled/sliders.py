# SPDX-License-Identifier: GPL-3.0-or-later
"""The slider solve: attribute targets -> Principled parameters (synchronous), and the sliders that follow."""

from __future__ import annotations

import time

from ...core.perception.ratings import ATTRIBUTE_LABELS, ATTRIBUTES
from .node import driven, read_params, write_node
from .space import load_functionals, space_for

_writing = 0  # > 0 while this module writes sliders itself (their callbacks must not solve)
#: Seconds the last slider solve took (edit + node write); for the panel and the tests.
last_latency_s = 0.0


def params_of(props) -> dict:
    """The parameters stored on the material's properties."""
    return {"base_color": list(props.base_color), "metallic": props.metallic_input,
            "roughness": props.roughness_input, "specular": props.specular_input}


def _store(props, space, params, keep: str | None = None) -> dict:
    """Store ``params`` and their predicted attributes; sliders follow the predictions (but ``keep``)."""
    global _writing
    values = space.attributes(params)
    _writing += 1
    try:
        props.base_color = params["base_color"]
        props.metallic_input, props.roughness_input = params["metallic"], params["roughness"]
        props.specular_input = params["specular"]
        props.predicted = [values.get(a, 0.0) for a in ATTRIBUTES]
        for a in ATTRIBUTES:
            if a in values and a != keep:
                setattr(props, a, min(max(values[a], 0.0), 1.0))
    finally:
        _writing -= 1
    return values


def bind(material, node, path) -> dict:
    """Enable ``material``: read ``node``'s params, load the functionals at ``path``, set the sliders."""
    props = material.perceptual_principled
    space = load_functionals(path)
    params = space.model.to_dict(space.model.from_dict(read_params(node)))  # clipped into the model's bounds
    props.functionals_path = str(path)
    props.node_name = node.name
    provenance = space.provenance or {}
    # The source reads "library of <space label>", and a space's label already says its score kind;
    # the panel says "Fitted to the library of: <space name> (...)", so only the name is kept here.
    source = str(provenance.get("source", "unknown source")).removeprefix("library of ")
    scores = {"human": "rated by people", "predicted": "predicted"}.get(provenance.get("scores"), "unknown scores")
    props.source_label = f"{source.partition(' (')[0]} ({scores})"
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
    space = space_for(props)
    node = driven(material, props)
    if space is None or node is None:
        props.status = ("The functionals file is missing: click Enable again" if space is None
                        else "The Principled BSDF node is gone: click Enable again")
        return
    target = getattr(props, name)
    params = space.edit(params_of(props), {name: target})
    values = _store(props, space, params, keep=name)
    write_node(node, space, params)
    last_latency_s = time.perf_counter() - started
    miss = abs(values.get(name, target) - target)
    props.status = (f"{ATTRIBUTE_LABELS[name]}: reached" if miss < 0.02 else
                    f"{ATTRIBUTE_LABELS[name]}: {values.get(name, 0.0):.2f} is as far as a Principled BSDF goes")
