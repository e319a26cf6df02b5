# SPDX-License-Identifier: GPL-3.0-or-later
"""The add-on's preferences: the one place that lists every control space the add-on knows.

Edit > Preferences > Add-ons > Perceptual Materials shows the built-in space, the human-rated one
and every space file loaded in the panel or added here (for example one built on the command line
with ``python -m core build-space``), each with its name, whether its attributes are rated by people
or predicted by a model, and whether it is loaded, on disk or still to be made. The list of files is
stored in the preferences (:attr:`PerceptualPreferences.space_files`); the "Human" button of the
panel uses a human-rated file from it when the human-rated space was not built here.
"""

from __future__ import annotations

from pathlib import Path

import bpy
from bpy.props import CollectionProperty, StringProperty
from bpy.types import AddonPreferences, Operator, PropertyGroup

from . import session

_KIND_ICONS = {'BUILTIN': 'PACKAGE', 'HUMAN': 'COMMUNITY', 'FILE': 'FILE'}


class PerceptualSpaceFile(PropertyGroup):
    """A control-space file the user loaded or added to the list."""

    path: StringProperty(name="File", subtype='FILE_PATH',
                         description="A control-space .npz file (written by `python -m core build-space` "
                                     "or saved by this add-on)")


class PerceptualPreferences(AddonPreferences):
    """Preferences of Perceptual Materials: the control spaces it knows (see the module docstring)."""

    bl_idname = session._PACKAGE

    space_files: CollectionProperty(type=PerceptualSpaceFile, name="Space Files",
                                    description="Control-space files loaded in the panel or added here")

    def draw(self, context):
        draw_spaces(self.layout)


def draw_spaces(layout) -> None:
    """The list of known spaces (label, rated or predicted, state), with Add / Remove for files."""
    layout.label(text="Control spaces")
    col = layout.column(align=True)
    for known in session.known_spaces():
        box = col.box()
        row = box.row(align=True)
        row.label(text=f"{known.label}: attributes {known.rated}", icon=_KIND_ICONS[known.kind])
        if known.kind == 'FILE':
            row.operator("appearance.forget_space_file", text="", icon='X').path = str(known.path)
        box.label(text=f"{known.state.capitalize()}: {known.path}")
        if known.note:
            box.label(text=known.note, icon='INFO')
    row = layout.row(align=True)
    row.operator("appearance.add_space_file", icon='FILE_FOLDER')
    layout.label(text=f"Downloading the human-rated data needs {session.ONLINE_ACCESS}", icon='INFO')


class APPEARANCE_OT_add_space_file(Operator):
    """Add a control-space file (e.g. one built with `python -m core build-space`) to the list of spaces"""

    bl_idname = "appearance.add_space_file"
    bl_label = "Add Space File"
    bl_options = {'REGISTER'}

    filepath: StringProperty(name="File", subtype='FILE_PATH', options={'SKIP_SAVE'},
                             description="The control-space .npz file to add")
    filter_glob: StringProperty(default="*.npz", options={'HIDDEN'})

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def execute(self, context):
        path = Path(bpy.path.abspath(self.filepath)) if self.filepath else None
        info = session.peek(path) if path is not None else {"error": "no file given"}
        if info["error"]:
            self.report({'ERROR'}, f"Cannot add {self.filepath or 'a space'}: {info['error']}")
            return {'CANCELLED'}
        if session.preferences() is None:
            self.report({'ERROR'}, "The add-on's preferences are not available (is the extension enabled?)")
            return {'CANCELLED'}
        session.remember(path)
        self.report({'INFO'}, f"Added {info['label']} ({path.name})")
        return {'FINISHED'}


class APPEARANCE_OT_forget_space_file(Operator):
    """Remove this file from the list of spaces (the file itself is kept)"""

    bl_idname = "appearance.forget_space_file"
    bl_label = "Remove from List"
    bl_options = {'REGISTER'}

    path: StringProperty(name="File", default="", options={'SKIP_SAVE'},
                         description="The space file to remove from the list")

    def execute(self, context):
        removed = session.forget(self.path) if self.path else 0
        if not removed:
            self.report({'WARNING'}, "That file is not in the saved list (a space loaded in this session "
                                     "stays listed until Blender closes)")
            return {'CANCELLED'}
        return {'FINISHED'}


classes = (PerceptualSpaceFile, PerceptualPreferences, APPEARANCE_OT_add_space_file,
           APPEARANCE_OT_forget_space_file)
