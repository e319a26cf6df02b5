# SPDX-License-Identifier: GPL-3.0-or-later
"""One guard for the code Blender calls on its own: timers, handlers, property updates, job threads.

Why: an exception escaping a ``bpy.app.timers`` callback prints a traceback to the console and
unregisters the timer (the edit then silently stops updating); one escaping a property ``update``
callback or a handler prints a traceback the user never sees in the UI. So every such entry point
goes through :func:`guarded` (or, where the failure belongs to one material, :func:`message`), which
turns the exception into one line for the panel -- the material's status line or the add-on's
status line (:data:`.session.last_message`) -- and keeps the traceback for developers only:
it is printed when the environment variable :data:`DEBUG_ENV` is set (``PERCEPTUAL_MATERIALS_DEBUG=1``).

Nothing here imports ``bpy`` or another add-on module, and :func:`message` never touches Blender,
so job threads may use it, and every add-on module may import this one. The add-on's status line
itself belongs to :mod:`.session`, which hands it over with :func:`set_status_line` when imported.
"""

from __future__ import annotations

import functools
import os
import sys
import traceback

from ..core.errors import CoreError

#: Set this environment variable (to anything but "" or "0") to print the tracebacks of guarded failures.
DEBUG_ENV = "PERCEPTUAL_MATERIALS_DEBUG"


def debug() -> bool:
    """Whether guarded failures also print their traceback (see :data:`DEBUG_ENV`)."""
    return os.environ.get(DEBUG_ENV, "") not in ("", "0")


def _expected(exc: BaseException) -> bool:
    """Errors whose message is already written for a user (the core's and the add-on's
    :class:`core.errors.CoreError`, file errors)."""
    return isinstance(exc, (CoreError, OSError, ValueError, KeyError))


def message(exc: BaseException, where: str = "") -> str:
    """One line describing ``exc`` for the panel; prints its traceback in debug mode.

    Expected errors (see :func:`_expected`) give their own message; anything else is an internal
    error and says where it happened and its type, so a bug report can name it. ``MemoryError``
    says so in words. Newlines are folded: a status line is one line.
    """
    if debug():
        traceback.print_exception(type(exc), exc, exc.__traceback__, file=sys.stderr)
    if isinstance(exc, MemoryError):
        text = "not enough memory" + (f" for {where}" if where else "")
    else:
        raw = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        text = " ".join(str(raw).split()).strip("'\"") or type(exc).__name__
        if not _expected(exc):
            text = f"{where or 'internal'} failed ({type(exc).__name__}: {text})"
    return text


_status_line = None  # show(text): the add-on's status line, set by set_status_line


def set_status_line(show) -> None:
    """Send :func:`show_status` lines to ``show(text)`` (:mod:`.session` passes its status line)."""
    global _status_line
    _status_line = show


def show_status(text: str) -> None:
    """Show ``text`` on the add-on's status line (drawn under the material name); printed until there is one."""
    if _status_line is None:
        print(f"Perceptual Materials: {text}", file=sys.stderr)
    else:
        _status_line(text)


def _call(function, args, kwargs, where: str, show, fallback):
    """Run ``function(*args, **kwargs)``; on an exception show one line and return ``fallback()`` (or None)."""
    try:
        return function(*args, **kwargs)
    except Exception as exc:
        text = message(exc, where)
        try:
            if show is None:
                show_status(text)
            else:
                show(text, *args, **kwargs)
        except Exception as inner:  # showing must not raise either (e.g. data already freed)
            if debug():
                traceback.print_exception(type(inner), inner, inner.__traceback__, file=sys.stderr)
        return None if fallback is None else fallback()


def guarded(where: str, *, show=None, fallback=None):
    """Decorator: run the function; on an exception show one line (never raise) and return ``fallback()``.

    ``where`` names the callback in messages about internal errors. ``show(text, *args, **kwargs)``
    receives the line and the call's arguments (e.g. to write a material's status); by default it
    goes to the add-on's status line (:func:`show_status`). ``fallback`` (no arguments) gives the
    return value after a failure: a timer's next interval, for example; None by default, which
    ends a timer.
    """
    def decorate(function):
        @functools.wraps(function)
        def wrapper(*args, **kwargs):
            return _call(function, args, kwargs, where, show, fallback)
        return wrapper
    return decorate


def guarded_update(where: str, *, show=None):
    """:func:`guarded` for a property's ``update`` callback, which Blender requires to take exactly
    ``(self, context)`` (it checks the function's argument count, so ``*args`` is refused)."""
    def decorate(function):
        @functools.wraps(function)
        def update(self, context):
            return _call(function, (self, context), {}, where, show, None)
        return update
    return decorate
