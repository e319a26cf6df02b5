# SPDX-License-Identifier: GPL-3.0-or-later
"""Blender-facing part of Perceptual Materials (the only package that imports ``bpy``).

Modules: :mod:`.properties` (state on ``Material.perceptual``), :mod:`.stored` (that state read back
and checked), :mod:`.live` (debounced slider -> the core's ``EditState`` -> bake -> texture),
:mod:`.start` (where an edit starts: the material's own shader, the library, a file), :mod:`.session`
(loaded spaces, their files, background jobs), :mod:`.operators` and :mod:`.prologue` (what every
editing operator does first), :mod:`.panels`, :mod:`.preferences` (the list of known spaces),
:mod:`.plot` (slice plot), :mod:`.principled` (perceptual sliders on a plain Principled BSDF: its own
properties, operators and panels), :mod:`.thumbnail` (Cycles asset thumbnails), :mod:`.nodes` (the
lookup node group), :mod:`.render_scene` (reference renders) and :mod:`.guard` (turns a failure in any
callback Blender calls on its own -- timer, handler, property update -- into a status line instead of a
traceback).

``register``/``unregister`` are symmetric and idempotent: registering twice, or unregistering
when nothing is registered, is a no-op rather than an error.  Blender's add-on machinery can
call them out of step (a failed enable followed by a disable, a reload during development).
"""

import bpy
from bpy.app.handlers import persistent

from . import guard, live, operators, panels, plot, preferences, properties, session
from . import principled, start

# Registration order matters: the PropertyGroups must exist before the PointerProperty that
# uses them; unregistration runs in reverse.
_classes = (
    *properties.classes,
    *preferences.classes,
    *operators.classes,
    *panels.classes,
    *principled.classes,
    *start.classes,
)


# ``persistent``: Blender drops non-persistent handlers when a file is loaded.
@persistent
@guard.guarded("the undo update")
def _on_undo_redo(*_args):
    live.after_undo()


@persistent
@guard.guarded("loading the file's edits")
def _on_load(*_args):
    live.after_load()


_HANDLERS = (
    (bpy.app.handlers.undo_post, _on_undo_redo),
    (bpy.app.handlers.redo_post, _on_undo_redo),
    (bpy.app.handlers.load_post, _on_load),
)


def _remove_handlers() -> None:
    # By name as well as identity: a reloaded module brings new function objects, and the
    # handlers of the previous load must not linger.
    for handlers, function in _HANDLERS:
        for h in list(handlers):
            if h is function or (getattr(h, "__module__", None) == __name__
                                 and getattr(h, "__name__", None) == function.__name__):
                handlers.remove(h)


def register():
    """Register the add-on's classes, attach ``Material.perceptual`` and install the handlers."""
    for cls in _classes:
        if not cls.is_registered:
            bpy.utils.register_class(cls)
    properties.register_pointer()
    principled.register_pointer()
    plot.register()
    start.register()
    _remove_handlers()
    for handlers, function in _HANDLERS:
        handlers.append(function)


def unregister():
    """Undo :func:`register`; safe to call when not (or only partly) registered."""
    _remove_handlers()
    session.shutdown()
    live.unregister()
    plot.unregister()
    start.unregister()
    principled.unregister_pointer()
    properties.unregister_pointer()
    for cls in reversed(_classes):
        if cls.is_registered:
            bpy.utils.unregister_class(cls)
