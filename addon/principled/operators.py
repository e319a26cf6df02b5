# SPDX-License-Identifier: GPL-3.0-or-later
"""Operators of the Principled sliders: enable (find or add the node, load or fit the functionals), release
a slider, disable."""

from __future__ import annotations

import os
from pathlib import Path

import bpy
from bpy.props import StringProperty
from bpy.types import Operator

from ...core.perception.ratings import ATTRIBUTES
from .. import guard, session
from ..prologue import material_operator
from ..properties import active_material
from .node import ensure_principled, find_principled
from .sliders import bind, release
from .space import cache_path, load_functionals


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

    @material_operator(session.SpaceError, ValueError, space=False)
    def execute(self, context, material, _loaded):
        path = bpy.path.abspath(self.filepath) if self.filepath else str(cache_path())
        if self.filepath:
            load_functionals(path)  # before the node is touched: a missing file changes nothing
        node, added = ensure_principled(material)  # ValueError: the surface is another shader
        if self.filepath or os.path.isfile(path):
            bind(material, node, path)
            self.report({'INFO'}, f"Perceptual sliders drive '{node.name}'" + (" (added)" if added else ""))
            return {'FINISHED'}
        _build_in_background(material.name_full, node.name, Path(path))
        self.report({'INFO'}, "Fitting the Principled functionals to the built-in space in the background")
        return {'FINISHED'}


def _build_in_background(material_name: str, node_name: str, path: Path) -> None:
    builtin = session.builtin_space_path()

    def work(job):
        from ...core.edit.analytic import build_from_space

        loaded = session.cached(builtin)
        if loaded is None:
            from ...core.space.build import load_or_build_default

            job.report("loading the built-in space" if builtin.is_file()
                       else "building the built-in space (under a minute, only once)")
            # workers=1: no process is forked from Blender's (its threads could hold locks the child needs).
            loaded = session.add(load_or_build_default(builtin.parent, log=job.log, workers=1,
                                                       progress=job.progress), builtin)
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


class APPEARANCE_OT_principled_release(Operator):
    """Release this slider: it follows the sliders still set again, instead of holding its value"""

    bl_idname = "appearance.principled_release"
    bl_label = "Release Slider"
    bl_options = {'REGISTER', 'UNDO', 'INTERNAL'}

    attribute: StringProperty(name="Attribute", options={'HIDDEN', 'SKIP_SAVE'},
                              description="Key of the attribute whose slider to release")

    @classmethod
    def poll(cls, context):
        material = active_material(context)
        return material is not None and material.perceptual_principled.enabled

    def execute(self, context):
        if self.attribute not in ATTRIBUTES:
            self.report({'ERROR'}, f"Unknown attribute {self.attribute!r}; known: {', '.join(ATTRIBUTES)}")
            return {'CANCELLED'}
        material = active_material(context)
        props = material.perceptual_principled
        if not props.targeted[ATTRIBUTES.index(self.attribute)]:
            self.report({'WARNING'}, f"The {self.attribute} slider is not set: nothing to release")
            return {'CANCELLED'}
        try:
            released = release(material, self.attribute)
        except ValueError as exc:  # the solve failed: one line, as a slider's failure is
            self.report({'ERROR'}, guard.message(exc, "releasing the slider"))
            return {'CANCELLED'}
        if not released:  # the functionals file or the node is gone
            self.report({'ERROR'}, props.status)
            return {'CANCELLED'}
        return {'FINISHED'}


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
