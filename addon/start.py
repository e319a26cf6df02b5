# SPDX-License-Identifier: GPL-3.0-or-later
"""Where an edit starts: the artist's own material (the default), a library material, or a MERL / .h5 file.

Choosing a control space for a material that already renders a surface shader changes nothing in the
material (:func:`.live.wait_for_choice`, called by :func:`.live.bind_space`): the panel then offers
*Start from This Material* first, with the library search and *Start from File* beside it.

*Start from This Material* (:class:`APPEARANCE_OT_start_from_material`) reads the material's Principled
BSDF (:func:`read_principled`: Base Color, Metallic, Roughness, IOR, Specular IOR Level and Tint, Coat and
Sheen), hands the values to :func:`core.edit.principled.start_from_principled` -- which tabulates them,
projects them into the space and moves them to the nearest point inside the hull -- and starts the
sliders there through :func:`.live.start_at`. Where an input is driven by a link it says what it used:
the average colour (or value) of an image texture, the value of an RGB / Value node, else the socket's
own value. The status line says how close the start is ("start matches your material within ΔE 1.8",
from a 32 x 32 numpy render of both), and a before / after thumbnail is kept for the panel.

The user's nodes are never edited: the look is shown by the lookup node group beside them (see
:mod:`.nodes`), and *Revert* restores the original Surface link. What a start was made from is kept on
the material (custom property :data:`START_PROPERTY`), so *Reset* returns to it.
"""

from __future__ import annotations

import json
from pathlib import Path

import bpy
import bpy.utils.previews
import numpy as np
from bpy.props import StringProperty
from bpy.types import Operator

from ..core.errors import CoreError
from . import live, nodes, session, thumbnail
from .prologue import material_operator
from .properties import active_material

#: Custom property of the material: JSON of the last start made from the material or a file.
START_PROPERTY = live.START_PROPERTY
_PRINCIPLED = "ShaderNodeBsdfPrincipled"
#: (field of core.edit.principled.PrincipledInputs, socket names tried in order, is a colour).
_SOCKETS = (
    ("base_color", ("Base Color",), True),
    ("metallic", ("Metallic",), False),
    ("roughness", ("Roughness",), False),
    ("ior", ("IOR",), False),
    ("specular", ("Specular IOR Level", "Specular"), False),
    ("specular_tint", ("Specular Tint",), True),
    ("coat_weight", ("Coat Weight", "Clearcoat"), False),
    ("coat_roughness", ("Coat Roughness", "Clearcoat Roughness"), False),
    ("coat_ior", ("Coat IOR",), False),
    ("coat_tint", ("Coat Tint",), True),
    ("sheen_weight", ("Sheen Weight", "Sheen"), False),
    ("sheen_roughness", ("Sheen Roughness",), False),
    ("sheen_tint", ("Sheen Tint",), True),
)
_LUMA = np.array([0.2126, 0.7152, 0.0722])
_previews = None  # bpy.utils.previews collection for the before / after thumbnails


def register() -> None:
    global _previews
    if _previews is None:
        _previews = bpy.utils.previews.new()


def unregister() -> None:
    global _previews
    if _previews is not None:
        bpy.utils.previews.remove(_previews)
        _previews = None


def comparison_preview(material):
    """The material's before / after thumbnail (``ImagePreview``), or None before a start from the material."""
    return None if _previews is None or material is None else _previews.get("start:" + material.name_full)


# ------------------------------------------------------------------------------------------------
# Reading the material


def find_principled(material):
    """The Principled BSDF the material renders with (or rendered with before the edit), else None."""
    tree = material.node_tree
    if tree is None:
        return None
    shader = live.surface_shader(material)
    if shader is not None and shader.bl_idname == _PRINCIPLED:
        return shader
    record = material.get(nodes.PREVIOUS_LINK_PROPERTY)  # while the edit is shown: the remembered link
    if record:
        previous = (json.loads(record).get("link") or {}).get("node")
        node = tree.nodes.get(previous or "")
        if node is not None and node.bl_idname == _PRINCIPLED:
            return node
    if shader is not None:
        return None  # renders with another shader: never guess at an unconnected Principled
    return next((n for n in tree.nodes if n.bl_idname == _PRINCIPLED), None)


def _image_average(image, alpha: bool = False) -> np.ndarray | None:
    """Mean linear RGB (3,) (or alpha (1,)) of an image's pixels, or None when it has none."""
    width, height = image.size
    if width * height == 0:
        return None
    pixels = np.empty(width * height * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    pixels = pixels.reshape(-1, 4)
    if alpha:
        return np.array([pixels[:, 3].mean()])
    rgb = pixels[:, :3].astype(np.float64)
    # Image.pixels are not colour managed: byte images hold display-encoded (sRGB) values.
    if image.colorspace_settings.name in ("sRGB", "sRGB 2.1") and not image.is_float:
        rgb = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    return rgb.mean(axis=0)


def _linked_value(socket, is_colour: bool):
    """``(value, what was used)`` for a linked input; value None means "use the socket's own value"."""
    link = socket.links[0]
    node, out = link.from_node, link.from_socket
    while node.bl_idname == "NodeReroute" and node.inputs[0].is_linked:
        link = node.inputs[0].links[0]
        node, out = link.from_node, link.from_socket
    label = f"'{node.name}'"
    if node.bl_idname == "ShaderNodeTexImage" and node.image is not None:
        mean = _image_average(node.image, alpha=out.name == "Alpha")
        if mean is not None:
            if mean.size == 1:
                value = float(mean[0])
            else:
                value = mean.tolist() if is_colour else float(mean @ _LUMA)
            return value, f"the average {'colour' if is_colour else 'value'} of image {node.image.name!r}"
    if node.bl_idname in ("ShaderNodeRGB", "ShaderNodeValue"):
        raw = out.default_value
        value = list(raw)[:3] if is_colour and node.bl_idname == "ShaderNodeRGB" else (
            float(np.asarray(list(raw)[:3]) @ _LUMA) if node.bl_idname == "ShaderNodeRGB" else float(raw))
        if is_colour and not isinstance(value, list):
            value = [value] * 3
        return value, f"the value of node {label}"
    return None, f"its own value (it is driven by {label}, which a single start cannot follow)"


def read_principled(material) -> tuple[dict, list[str]]:
    """``(inputs, notes)``: the Principled BSDF's inputs (fields of ``PrincipledInputs``) and what was used where.

    Raises ``ValueError`` (one line, for the artist) when the material has no Principled BSDF to read.
    """
    node = find_principled(material)
    if node is None:
        shader = live.surface_shader(material)
        if shader is not None:
            raise ValueError(f"'{material.name}' renders with '{shader.name}', not a Principled BSDF: start from "
                             "a library material or a MERL file instead")
        raise ValueError(f"'{material.name}' has no Principled BSDF to start from: start from a library material "
                         "or a MERL file instead")
    values, notes = {}, []
    for field, names, is_colour in _SOCKETS:
        socket = next((node.inputs[n] for n in names if n in node.inputs), None)
        if socket is None or is_colour != (socket.type == 'RGBA'):
            continue  # e.g. Blender 3's float "Specular Tint" / "Sheen Tint": left at the default
        value = None
        if socket.is_linked:
            value, used = _linked_value(socket, is_colour)
            notes.append(f"{socket.name}: used {used}")
        if value is None:
            raw = socket.default_value
            value = list(raw)[:3] if is_colour else float(raw)
        values[field] = value
    return values, notes


# ------------------------------------------------------------------------------------------------
# Starting


def restart(material, loaded) -> bool:
    """Reset to the last start made from the material or a file (if that is the current source); True if done."""
    record = live.recorded_start(material, loaded)
    if record is None:
        return False
    live.start_at(material, loaded, np.asarray(record["lab"], dtype=np.float64), record["source"], record["status"])
    return True


def _set_comparison(material, start) -> None:
    if _previews is None or not start.images:
        return
    rgba = thumbnail.comparison_rgba(start.images["original"], start.images["start"], start.images["mask"])
    key = "start:" + material.name_full
    preview = _previews.get(key) or _previews.new(key)
    preview.image_size = (rgba.shape[1], rgba.shape[0])
    preview.image_pixels_float.foreach_set(rgba.ravel())


def start_from_material(material, loaded):
    """Start ``material``'s edit from its own Principled BSDF; returns the core ``Start`` (raises ValueError)."""
    from ..core.edit.principled import start_from_principled

    values, notes = read_principled(material)
    start = start_from_principled(loaded.space, values)
    source = f"{material.name} (its Principled BSDF)"
    status = "; ".join([start.summary(), *notes, *start.notes])
    live.start_at(material, loaded, start.lab, source, status)
    live.remember_start(material, {"source": source, "status": status, "lab": start.lab.tolist(),
                                   "inputs": values, "delta_e": start.delta_e,
                                   "space_fingerprint": loaded.fingerprint})
    _set_comparison(material, start)
    return start


def start_from_file(material, loaded, path: Path) -> str:
    """Start from a MERL ``.binary`` or neural ``.h5`` file, moved into the hull; returns the status line."""
    from ..core.space.sources import project_file
    from ..core.edit.principled import into_hull

    space = loaded.space
    lab, distance = into_hull(space, space.basis.to_lab(project_file(space.basis, Path(path))))
    status = f"started from {Path(path).name}" + (" (moved into the space of real materials)" if distance > 1e-9 else "")
    live.start_at(material, loaded, lab, Path(path).name, status)
    live.remember_start(material, {"source": Path(path).name, "status": status, "lab": lab.tolist(),
                                   "file": str(path), "space_fingerprint": loaded.fingerprint})
    return status


class APPEARANCE_OT_start_from_material(Operator):
    """Start the sliders from this material's own Principled BSDF (its nodes are kept; Revert restores them)"""

    bl_idname = "appearance.start_from_material"
    bl_label = "Start from This Material"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        material = active_material(context)
        return material is not None and material.perceptual.space_kind != 'NONE'

    @material_operator(ValueError)  # the material has no Principled BSDF to read
    def execute(self, context, material, loaded):
        start = start_from_material(material, loaded)
        self.report({'INFO'}, material.perceptual.status if len(material.perceptual.status) < 200 else start.summary())
        return {'FINISHED'}


class APPEARANCE_OT_start_from_file(Operator):
    """Start the sliders from a measured material: a MERL .binary or a neural-BRDF .h5 file"""

    bl_idname = "appearance.start_from_file"
    bl_label = "Start from File"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(name="File", subtype='FILE_PATH', options={'SKIP_SAVE'},
                             description="A MERL .binary or neural-BRDF .h5 file to start from")
    filter_glob: StringProperty(default="*.binary;*.h5", options={'HIDDEN'})

    @classmethod
    def poll(cls, context):
        material = active_material(context)
        return material is not None and material.perceptual.space_kind != 'NONE'

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    # The file is checked before the space is loaded: space=False, and the body asks for it.
    @material_operator(session.SpaceError, CoreError, ValueError, OSError, space=False)
    def execute(self, context, material, _loaded):
        path = Path(bpy.path.abspath(self.filepath)) if self.filepath else None
        if path is None or not path.is_file():
            self.report({'ERROR'}, f"Material file not found: {self.filepath or '(none given)'}; pick a MERL "
                        ".binary or neural .h5 file")
            return {'CANCELLED'}
        status = start_from_file(material, session.for_material(material.perceptual), path)
        self.report({'INFO'}, status)
        return {'FINISHED'}


def draw_choices(layout, material) -> None:
    """The start buttons of the panel's source chooser, and the before / after thumbnail once there is one."""
    row = layout.row(align=True)
    row.operator("appearance.start_from_material", icon='MATERIAL_DATA')
    row.operator("appearance.start_from_file", text="", icon='FILE_FOLDER')
    preview = comparison_preview(material)
    if preview is not None and material.perceptual.source.endswith("(its Principled BSDF)"):
        layout.template_icon(icon_value=preview.icon_id, scale=4.0)
        layout.label(text="Left: your material. Right: the start")


classes = (APPEARANCE_OT_start_from_material, APPEARANCE_OT_start_from_file)
