# SPDX-License-Identifier: GPL-3.0-or-later
"""Perceptual sliders that drive an ordinary Principled BSDF, no baking (Serrano et al. 2016, Sec. 7).

State lives on ``Material.perceptual_principled`` (:class:`PerceptualPrincipledProperties`): the 14
sliders, the Principled parameters they were last solved to (base colour, metallic, roughness,
specular), the attribute values those parameters are predicted to have, the node being driven and
the functionals file (:class:`core.edit.analytic.AnalyticFunctionals`).

:class:`APPEARANCE_OT_principled_enable` finds the material's Principled BSDF (the one feeding the
active Material Output, else the first; with none, one is added and wired to an unlinked output;
a surface driven by another shader is an error), reads its current inputs and loads the
parameter-space functionals: from the given ``.npz``, or from the cache under the extension's user
folder, or -- built with :func:`core.edit.analytic.build_from_space` from the built-in space -- in a
background job of :mod:`.session`.

A slider change is solved synchronously in its ``update`` callback: :meth:`PrincipledSpace.edit` on the
4 parameter features takes a few milliseconds (measured 2-6 ms with the synthetic test space), far
below a redraw, so no debounce timer is needed (unlike :mod:`.live`, which bakes a BRDF). The solved
parameters are written to the node's sockets and the other sliders follow the new predictions.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import bpy
from bpy.props import (
    BoolProperty,
    FloatProperty,
    FloatVectorProperty,
    PointerProperty,
    StringProperty,
)
from bpy.types import Operator, Panel, PropertyGroup

from ..core.perception.ratings import ATTRIBUTE_LABELS, ATTRIBUTE_TOOLTIPS, ATTRIBUTES
from . import guard, session
from .properties import ATTRIBUTE_GROUPS, SHORT_LABELS, active_material

#: Sockets of the Principled BSDF read on enable (Blender 4+ / 5.0 names) and the params they give.
SPECULAR_SOCKETS = ("Specular IOR Level", "Specular")  # Blender 4+, then Blender 3
_PRINCIPLED = "ShaderNodeBsdfPrincipled"

_loaded: dict[str, object] = {}  # resolved path -> core.edit.analytic.PrincipledSpace
_writing = 0  # > 0 while this module writes sliders itself (their callbacks must not solve)
#: Seconds the last slider solve took (edit + node write); for the panel and the tests.
last_latency_s = 0.0


# ------------------------------------------------------------------------------------------------
# Functionals files


def cache_path() -> Path:
    """Where functionals built from the built-in space are cached (named after that space's file)."""
    return session.user_dir("principled") / f"{session.builtin_space_path().stem}-principled.npz"


def _key(path) -> str:
    return os.path.normcase(os.path.realpath(os.fspath(path)))


def load_functionals(path):
    """The Principled space of the artefact at ``path`` (cached per session); raises ``SpaceError``."""
    from ..core.edit.analytic import PrincipledSpace
    from ..core.artifact import ArtifactError

    key = _key(path)
    if key not in _loaded:
        if not os.path.isfile(path):
            raise session.SpaceError(f"functionals file not found: {path}")
        try:
            _loaded[key] = PrincipledSpace.load(path)
        except (ArtifactError, OSError, ValueError, KeyError) as exc:
            raise session.SpaceError(f"cannot read the Principled functionals {path}: {exc}") from exc
    return _loaded[key]


def space_for(props):
    """The loaded Principled space of a material's properties, or None when not enabled / unreadable."""
    if not props.enabled or not props.functionals_path:
        return None
    try:
        return load_functionals(bpy.path.abspath(props.functionals_path))
    except session.SpaceError:
        return None


# ------------------------------------------------------------------------------------------------
# The node


def find_principled(material):
    """The Principled BSDF feeding the active output's Surface, else the first one, else None."""
    tree = material.node_tree
    if tree is None:
        return None
    nodes = list(tree.nodes)
    outputs = [n for n in nodes if n.bl_idname == "ShaderNodeOutputMaterial"]
    outputs.sort(key=lambda n: not n.is_active_output)
    for out in outputs:
        surface = out.inputs["Surface"]
        if surface.is_linked and surface.links[0].from_node.bl_idname == _PRINCIPLED:
            return surface.links[0].from_node
    return next((n for n in nodes if n.bl_idname == _PRINCIPLED), None)


def ensure_principled(material):
    """``(node, added)``: the Principled node, added and wired to an unlinked output when missing.

    Raises ``ValueError`` when the output's Surface is driven by some other shader (never replaced).
    """
    node = find_principled(material)
    if node is not None:
        return node, False
    if material.node_tree is None:
        material.use_nodes = True  # Blender < 5: a material may have no node tree yet
    tree = material.node_tree
    out = next((n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial" and n.is_active_output),
               None) or next((n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"), None)
    if out is not None and out.inputs["Surface"].is_linked:
        shader = out.inputs["Surface"].links[0].from_node
        raise ValueError(f"'{material.name}' renders with '{shader.name}', not a Principled BSDF: "
                         "connect a Principled BSDF to the Material Output first")
    if out is None:
        out = tree.nodes.new("ShaderNodeOutputMaterial")
    node = tree.nodes.new(_PRINCIPLED)
    node.location = (out.location[0] - 300.0, out.location[1])
    tree.links.new(node.outputs["BSDF"], out.inputs["Surface"])
    return node, True


def _socket(node, *names):
    return next((node.inputs[n] for n in names if n in node.inputs), None)


def read_params(node) -> dict:
    """Principled parameters of ``node``'s unlinked input values (linked inputs: their default value)."""
    colour = node.inputs["Base Color"].default_value
    spec = _socket(node, *SPECULAR_SOCKETS)
    return {"base_color": [float(colour[0]), float(colour[1]), float(colour[2])],
            "metallic": float(node.inputs["Metallic"].default_value),
            "roughness": float(node.inputs["Roughness"].default_value),
            "specular": float(spec.default_value) if spec is not None else 0.5}


def write_node(node, space, params) -> None:
    """Write :meth:`PrincipledSpace.node_inputs` of ``params`` into ``node``'s sockets."""
    for name, value in space.node_inputs(params).items():
        socket = _socket(node, name, *(SPECULAR_SOCKETS if name == SPECULAR_SOCKETS[0] else ()))
        if socket is not None:
            socket.default_value = value


def _node(material, props):
    tree = material.node_tree
    node = tree.nodes.get(props.node_name) if tree is not None and props.node_name else None
    return node if node is not None and node.bl_idname == _PRINCIPLED else find_principled(material)


# ------------------------------------------------------------------------------------------------
# State <-> parameters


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
    node = _node(material, props)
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


def _show_status(text: str, props, *_args) -> None:
    props.status = text


def _slider_update(name):
    @guard.guarded_update(f"the Principled {name} slider", show=_show_status)  # a failure is a status line
    def update(self, context):
        on_slider(self.id_data, name)
    return update


# ------------------------------------------------------------------------------------------------
# Properties


class PerceptualPrincipledProperties(PropertyGroup):
    """Perceptual sliders driving a material's Principled BSDF (see the module docstring)."""

    enabled: BoolProperty(name="Enabled", default=False, options=set(),
                          description="The sliders drive this material's Principled BSDF")
    functionals_path: StringProperty(
        name="Functionals File", subtype='FILE_PATH', options={'PATH_SUPPORTS_BLEND_RELATIVE'}, default="",
        description="Parameter-space functionals (.npz of `python -m core analytic-functionals`)")
    source_label: StringProperty(name="Predicted From", options=set(),
                                 description="Library and score kind the functionals were fitted to")
    node_name: StringProperty(name="Node", options=set(), description="The Principled BSDF node driven")
    base_color: FloatVectorProperty(name="Base Color", size=3, subtype='COLOR', min=0.0, max=1.0,
                                    default=(0.8, 0.8, 0.8), options=set(),
                                    description="Solved base colour (linear RGB)")
    metallic_input: FloatProperty(name="Metallic", min=0.0, max=1.0, default=0.0, options=set(),
                            description="Solved Metallic input")
    roughness_input: FloatProperty(name="Roughness", min=0.0, max=1.0, default=0.5, options=set(),
                             description="Solved Roughness input")
    specular_input: FloatProperty(name="Specular IOR Level", min=0.0, max=1.0, default=0.5, options=set(),
                            description="Solved Specular IOR Level input (at IOR 1.5)")
    predicted: FloatVectorProperty(name="Predicted", size=len(ATTRIBUTES), options=set(),
                                   description="Attributes predicted for the solved parameters")
    status: StringProperty(name="Status", options=set(), description="Last message of the sliders")

    # The 14 sliders are named by the attribute keys ("metallic" is the *attribute*; the node's
    # Metallic input is ``metallic_input``).

    for _name in ATTRIBUTES:
        __annotations__[_name] = FloatProperty(
            name=ATTRIBUTE_LABELS[_name], description=ATTRIBUTE_TOOLTIPS[_name],
            default=0.5, min=0.0, max=1.0, subtype='FACTOR', precision=3,
            options=set(), update=_slider_update(_name))
    del _name

    # The pointer is attached and detached with the class itself, so registering the classes
    # (addon/__init__.py's tuple) is all the add-on has to do.
    @classmethod
    def register(cls):
        register_pointer()

    @classmethod
    def unregister(cls):
        unregister_pointer()


# ------------------------------------------------------------------------------------------------
# Operator


class APPEARANCE_OT_principled_enable(Operator):
    """Drive this material's Principled BSDF with perceptual sliders (no baking). Reads the node's \
current values; the functionals come from a file or are fitted once to the built-in space"""

    bl_idname = "appearance.principled_enable"
    bl_label = "Perceptual Principled Sliders"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(name="Functionals File", subtype='FILE_PATH', options={'SKIP_SAVE'},
                             description="Use this .npz instead of the functionals of the built-in space")

    @classmethod
    def poll(cls, context):
        return active_material(context) is not None

    def execute(self, context):
        material = active_material(context)
        if material is None:
            self.report({'ERROR'}, "No active material")
            return {'CANCELLED'}
        path = bpy.path.abspath(self.filepath) if self.filepath else str(cache_path())
        if self.filepath:
            try:
                load_functionals(path)
            except session.SpaceError as exc:
                self.report({'ERROR'}, str(exc))
                return {'CANCELLED'}
        try:
            node, added = ensure_principled(material)
        except ValueError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        if self.filepath or os.path.isfile(path):
            try:
                bind(material, node, path)
            except session.SpaceError as exc:
                self.report({'ERROR'}, str(exc))
                return {'CANCELLED'}
            self.report({'INFO'}, f"Perceptual sliders drive '{node.name}'" + (" (added)" if added else ""))
            return {'FINISHED'}
        _build_in_background(material.name_full, node.name, Path(path))
        self.report({'INFO'}, "Fitting the Principled functionals to the built-in space in the background")
        return {'FINISHED'}


def _build_in_background(material_name: str, node_name: str, path: Path) -> None:
    builtin = session.builtin_space_path()

    def work(job):
        from ..core.edit.analytic import build_from_space

        loaded = session.cached(builtin)
        if loaded is None:
            from ..core.space.build import load_or_build_default

            job.report("loading the built-in space" if builtin.is_file()
                       else "building the built-in space (about a minute, only once)")
            loaded = session.add(load_or_build_default(builtin.parent, log=job.log), builtin)
        job.report("fitting the Principled BSDF to the space's library")
        result = build_from_space(loaded.space, log=job.log)
        result.save(path)
        return path

    def on_done(job):
        material = bpy.data.materials.get(material_name)
        if job.result is None or material is None or material.node_tree is None:
            return
        node = material.node_tree.nodes.get(node_name) or find_principled(material)
        if node is not None:
            bind(material, node, job.result)
            bpy.ops.ed.undo_push(message="Perceptual Principled Sliders")

    session.start("principled", "Principled functionals", work, on_done)


class APPEARANCE_OT_principled_disable(Operator):
    """Stop driving the Principled BSDF (its current values stay)"""

    bl_idname = "appearance.principled_disable"
    bl_label = "Disable"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        material = active_material(context)
        return material is not None and material.perceptual_principled.enabled

    def execute(self, context):
        active_material(context).perceptual_principled.enabled = False
        return {'FINISHED'}


# ------------------------------------------------------------------------------------------------
# Panels


def draw_principled(layout, context) -> None:
    """The sliders, the parameters they drive and where their predictions come from."""
    material = active_material(context)
    if material is None:
        layout.label(text="No active material", icon='INFO')
        return
    props = material.perceptual_principled
    running = [j for j in session.jobs() if j.key == "principled"]
    if not props.enabled:
        layout.label(text="Drive the Principled BSDF with perceptual sliders", icon='NODE_MATERIAL')
        for job in running:
            layout.label(text=job.message, icon='SORTTIME')
        layout.operator("appearance.principled_enable", text="Enable", icon='CHECKMARK')
        return
    box = layout.box()
    box.label(text="Attributes predicted from the active space's scores", icon='INFO')
    box.label(text=f"Fitted to the library of: {props.source_label}")
    row = layout.row(align=True)
    row.label(text=f"Node: {props.node_name}", icon='NODE')
    row.operator("appearance.principled_enable", text="", icon='FILE_REFRESH')
    row.operator("appearance.principled_disable", text="", icon='X')
    if props.status:
        layout.label(text=props.status)
    for heading, names in ATTRIBUTE_GROUPS:
        col = layout.column(align=True)
        col.label(text=heading)
        for name in names:
            col.prop(props, name, text=SHORT_LABELS.get(name, ATTRIBUTE_LABELS[name]), slider=True)
    col = layout.column(align=True)
    col.label(text="Principled BSDF")
    col.enabled = False  # a readout: the sliders set these
    for name in ("base_color", "metallic_input", "roughness_input", "specular_input"):
        col.prop(props, name)


class APPEARANCE_PT_principled(Panel):
    """Perceptual sliders on the Principled BSDF (3D Viewport sidebar, Appearance tab)."""

    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Appearance"
    bl_label = "Principled Sliders"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        draw_principled(self.layout, context)


class APPEARANCE_PT_principled_material(Panel):
    """Perceptual sliders on the Principled BSDF (Properties editor, Material tab)."""

    bl_space_type = 'PROPERTIES'
    bl_region_type = 'WINDOW'
    bl_context = "material"
    bl_label = "Perceptual Principled Sliders"
    bl_options = {'DEFAULT_CLOSED'}

    @classmethod
    def poll(cls, context):
        return getattr(context, "material", None) is not None

    def draw(self, context):
        draw_principled(self.layout, context)


classes = (
    PerceptualPrincipledProperties,
    APPEARANCE_OT_principled_enable,
    APPEARANCE_OT_principled_disable,
    APPEARANCE_PT_principled,
    APPEARANCE_PT_principled_material,
)


def register_pointer():
    """Attach ``Material.perceptual_principled`` (idempotent)."""
    if not hasattr(bpy.types.Material, "perceptual_principled"):
        bpy.types.Material.perceptual_principled = PointerProperty(type=PerceptualPrincipledProperties)


def unregister_pointer():
    """Detach ``Material.perceptual_principled`` (idempotent)."""
    if hasattr(bpy.types.Material, "perceptual_principled"):
        del bpy.types.Material.perceptual_principled
