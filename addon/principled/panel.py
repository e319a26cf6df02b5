# SPDX-License-Identifier: GPL-3.0-or-later
"""Panels of the Principled sliders: the sliders, the parameters they drive and where their predictions come from."""

from __future__ import annotations

from bpy.types import Panel

from ...core.perception.ratings import ATTRIBUTE_LABELS, ATTRIBUTES
from .. import session
from ..properties import ATTRIBUTE_GROUPS, SHORT_LABELS, active_material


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
    if props.outdated_recipe:
        # Such a file is kept and still drives the sliders; only the artist decides to fit it again.
        box.label(text="Fitted by an earlier version:", icon='ERROR')
        box.label(text="its sliders move less evenly.")
        box.label(text="Refresh, or refit your file")
    row = layout.row(align=True)
    row.label(text=f"Node: {props.node_name}", icon='NODE')
    row.operator("appearance.principled_enable", text="", icon='FILE_REFRESH')
    row.operator("appearance.principled_disable", text="", icon='X')
    for line in props.status.splitlines():
        layout.label(text=line)
    for heading, names in ATTRIBUTE_GROUPS:
        col = layout.column(align=True)
        col.label(text=heading)
        for name in names:
            row = col.row(align=True)
            row.prop(props, name, text=SHORT_LABELS.get(name, ATTRIBUTE_LABELS[name]), slider=True)
            if props.targeted[ATTRIBUTES.index(name)]:  # a pin: held at its value by every solve; click to release
                row.operator("appearance.principled_release", text="", icon='PINNED').attribute = name
            else:
                row.label(text="", icon='UNPINNED')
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
