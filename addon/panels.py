# SPDX-License-Identifier: GPL-3.0-or-later
"""Panels: the "Appearance" tab of the 3D Viewport and Shader Editor sidebars, and Properties > Material.

One layout (:func:`draw_editor`) in three places. From top to bottom: which control space is active
(and that its attributes are predicted, not rated by people, when they are), the starting material
with Reset / Revert, the last edit's report, one slider per attribute of the space's vocabulary under
its group headings (the paper's 14 in its three groups for the built-in and human-rated spaces; beside
each slider a pin that says whether it is set, and releases it when it is), the
Base Color controls, the slice plot, and presets / asset. With no space chosen yet it offers the
built-in space at once and the human-rated one (from a loaded file, local data or a download).
Sections are collapsible layout panels (``layout.panel``, Blender 4.2+). ``draw`` reads state only:
nothing here loads or computes (the presets menu reads each preset's few header fields, cached).
"""

import textwrap

import bpy
from bpy.types import Menu, Panel

from . import live, plot, session, start, stored
from .operators import preset_files, preset_fit, preset_info, preset_label
from .properties import active_material, material_vocabulary

_SPACE_ICONS = {'BUILTIN': 'PACKAGE', 'HUMAN': 'COMMUNITY', 'FILE': 'FILE'}


def _draw_jobs(layout) -> None:
    for job in session.jobs():
        layout.label(text=job.label, icon='SORTTIME')
        row = layout.row(align=True)
        # Always a bar (UILayout.progress, Blender 4.0+): the fraction comes from the job's steps or
        # download, and the text (with the seconds elapsed) changes while a long step runs.
        row.progress(factor=job.fraction or 0.0, type='BAR', text=job.text)
        row.operator("appearance.cancel_job", text="", icon='CANCEL').key = job.key
    if session.last_message and not session.jobs():
        layout.label(text=session.last_message, icon='INFO')


def _draw_first_run(layout) -> None:
    box = layout.box()
    box.label(text="Choose a control space to start", icon='QUESTION')
    box.operator("appearance.use_builtin_space", text="Built-in Space (offline)", icon='PACKAGE')
    box.label(text="Its attributes are predicted, not rated by people")
    row = box.row()
    row.operator("appearance.use_human_space", text="Human-Rated Space", icon='COMMUNITY')
    box.label(text="Uses a file you loaded, else local data, else downloads")
    if not bpy.app.online_access:
        box.label(text="Downloading needs " + session.ONLINE_ACCESS, icon='INFO')
    box.operator("appearance.load_space", text="Load Space from File", icon='FILE_FOLDER')
    box.label(text="All spaces: Preferences > Add-ons > Perceptual Materials")


def _draw_space(layout, props, loaded) -> None:
    label = loaded.space.label if loaded is not None else (props.space_label or props.space_kind.title())
    name, _, note = label.partition(" (")
    box = layout.box()
    box.label(text=f"Space: {name}", icon=_SPACE_ICONS.get(props.space_kind, 'NONE'))
    if note:
        note = note.rstrip(")")
        box.label(text=note[:1].upper() + note[1:])
    if loaded is None:
        box.label(text="Loads when a slider moves", icon='TIME')
    row = box.row(align=True)
    row.operator("appearance.use_builtin_space", text="Built-in", icon='PACKAGE')
    row.operator("appearance.use_human_space", text="Human", icon='COMMUNITY')
    row.operator("appearance.load_space", text="From File", icon='FILE_FOLDER')


def _draw_source(layout, props) -> None:
    """Where the edit starts: a library material (searchable), then Reset and Revert / Apply."""
    row = layout.row(align=True)
    row.label(text=f"Start: {props.source or '-'}", icon='MATERIAL')
    row.operator("appearance.choose_source", text="", icon='VIEWZOOM')
    start.draw_choices(layout, props.id_data)  # Start from This Material / from a file, and the thumbnail
    row = layout.row(align=True)
    row.operator("appearance.reset", icon='LOOP_BACK')
    if props.applied:
        row.operator("appearance.revert", icon='X')
    else:
        row.operator("appearance.apply", icon='CHECKMARK')


#: Characters per line of the status in the sidebar: a longer line would be cut off at its default width.
STATUS_WIDTH = 40


def _draw_status(layout, material, props) -> None:
    if material.name_full in live.pending():
        layout.label(text="Updating...", icon='SORTTIME')
    elif props.status:
        # Wrapped, not cut: a missed target's report names every slider it missed, with their values.
        col = layout.column(align=True)
        for i, line in enumerate(textwrap.wrap(props.status, STATUS_WIDTH, break_on_hyphens=False)):
            col.label(text=line, icon=('CHECKMARK' if props.reached else 'ERROR') if i == 0 else 'BLANK1')
    if props.at_boundary:
        layout.label(text="At the boundary of real materials", icon='INFO')


def _draw_attributes(layout, props) -> None:
    """One slider per attribute of the material's vocabulary (:func:`.properties.material_vocabulary`), by group."""
    header, body = layout.panel("appearance_attributes", default_closed=False)
    header.label(text="Attributes")
    if body is None:
        return
    vocabulary = material_vocabulary(props)
    for group, names in vocabulary.groups():
        col = body.column(align=True)
        col.label(text=group)
        for name in names:
            attribute = vocabulary[name]
            held = stored.slider_property(props, name)
            row = col.row(align=True)
            if held is None:  # not written yet: the next start or solve makes it (a panel cannot)
                row.enabled = False
                row.label(text=attribute.shown_label)
            else:
                row.prop(held[0], held[1], text=attribute.shown_label, slider=True)
                if stored.is_targeted(props, name):  # a pin: held at its value by every solve; click to release
                    row.operator("appearance.release_slider", text="", icon='PINNED').attribute = name
                else:
                    row.label(text="", icon='UNPINNED')


def _draw_colour(layout, props) -> None:
    header, body = layout.panel("appearance_colour", default_closed=False)
    header.label(text="Base Color")
    if body is not None:
        col = body.column(align=True)
        col.prop(props, "hue_shift")
        col.prop(props, "saturation", slider=True)
        col.prop(props, "lightness", slider=True)


def _draw_plot(layout, material, props) -> None:
    header, body = layout.panel("appearance_plot", default_closed=True)
    header.label(text="Slice Plot")
    if body is None:
        return
    body.prop(props, "active_attribute", text="")
    row = body.row(align=True)
    row.prop(props, "plot_x", text="Horizontal")
    row.prop(props, "plot_y", text="Vertical")
    image = plot.preview(material)
    if image is not None:
        # icon_id is 0 without a GPU (background mode); the call is kept so the layout is the same.
        body.template_icon(icon_value=image.icon_id, scale=8.0)
        body.label(text="Dot: current point. Line: edit path. Dim: no real material")
    else:
        body.label(text="Shown once the space is loaded", icon='INFO')


def _draw_presets(layout) -> None:
    header, body = layout.panel("appearance_presets", default_closed=True)
    header.label(text="Presets and Assets")
    if body is None:
        return
    row = body.row(align=True)
    row.menu("APPEARANCE_MT_presets", text="Load Preset", icon='PRESET')
    row.operator("appearance.save_preset", text="Save", icon='ADD')
    body.operator("appearance.save_asset", icon='ASSET_MANAGER')


def draw_editor(layout, context) -> None:
    """The add-on's whole layout for the material of ``context`` (shared by the three panels)."""
    material = active_material(context)
    if material is None:
        # Not an error: the panel stays visible so users find the tab before picking a material.
        layout.label(text="No active material", icon='INFO')
    else:
        props = material.perceptual
        layout.label(text=material.name, icon='MATERIAL')
        _draw_jobs(layout)
        if props.space_kind == 'NONE':
            _draw_first_run(layout)
        else:
            loaded = session.cached(session.space_file(props))
            _draw_space(layout, props, loaded)
            _draw_source(layout, props)
            _draw_status(layout, material, props)
            _draw_attributes(layout, props)
            _draw_colour(layout, props)
            _draw_plot(layout, material, props)
            _draw_presets(layout)


class AppearancePanelMixin:
    """Shared settings of the sidebar panels; subclasses only choose the editor."""

    bl_region_type = 'UI'
    bl_category = "Appearance"
    bl_label = "Perceptual Material"

    def draw(self, context):
        draw_editor(self.layout, context)


class APPEARANCE_PT_main(AppearancePanelMixin, Panel):
    """Perceptual material editing (3D Viewport sidebar)."""

    bl_space_type = 'VIEW_3D'


class APPEARANCE_PT_shader_editor(AppearancePanelMixin, Panel):
    """Perceptual material editing (Shader Editor sidebar)."""

    bl_space_type = 'NODE_EDITOR'

    @classmethod
    def poll(cls, context):
        # The node editor also hosts geometry/compositor trees, where a material panel is noise.
        space = getattr(context, "space_data", None)
        return getattr(space, "tree_type", None) == 'ShaderNodeTree'


class APPEARANCE_PT_material(Panel):
    """Perceptual material editing (Properties editor, Material tab)."""

    bl_space_type = 'PROPERTIES'
    bl_region_type = 'WINDOW'
    bl_context = "material"
    bl_label = "Perceptual Material"
    bl_options = {'DEFAULT_CLOSED'}

    @classmethod
    def poll(cls, context):
        return getattr(context, "material", None) is not None

    def draw(self, context):
        draw_editor(self.layout, context)


class APPEARANCE_MT_presets(Menu):
    """Presets shipped with the extension and the user's own.

    Each label names the kind of space the preset is for. With the material's space loaded, presets
    that cannot apply in it (made for the other kind of space, or starting from a material its
    library lacks) are listed greyed out with the reason, so nothing in the menu fails when picked.
    """

    bl_label = "Presets"

    def draw(self, context):
        layout = self.layout
        material = active_material(context)
        loaded = session.cached(session.space_file(material.perceptual)) if material is not None else None
        group = None
        files = preset_files()
        for name, path in files:
            if name != group:
                if group is not None:
                    layout.separator()
                layout.label(text=name)
                group = name
            reason = preset_fit(preset_info(path), loaded)
            if reason is None:
                layout.operator("appearance.load_preset", text=preset_label(path)).filepath = str(path)
            else:
                row = layout.row()
                row.enabled = False
                row.label(text=f"{preset_label(path)}: {reason}")
        if not files:
            layout.label(text="No presets yet")
        layout.separator()
        layout.operator("appearance.load_preset", text="From File...", icon='FILE_FOLDER')


classes = (
    APPEARANCE_MT_presets,
    APPEARANCE_PT_main,
    APPEARANCE_PT_shader_editor,
    APPEARANCE_PT_material,
)
