# SPDX-License-Identifier: GPL-3.0-or-later
"""The prologue every editing operator shares: find the material, its control space, report failures.

:func:`material_operator` wraps an operator's ``execute`` so that its body receives the active
material and its loaded space, and every expected failure -- the space missing or unreadable
(:class:`.session.SpaceError`), or an error the operator names -- becomes ``self.report({'ERROR'}, ...)``
and ``{'CANCELLED'}`` before anything was changed, never a traceback.
"""

from __future__ import annotations

import functools

from . import session
from .properties import active_material


def message(exc: BaseException) -> str:
    """The line an operator reports for ``exc``: its message (a ``KeyError``'s without the quotes)."""
    if isinstance(exc, KeyError) and exc.args:
        return str(exc.args[0]).strip("'\"")
    return str(exc)


def material_operator(*errors: type[BaseException], prefix: str = "", space: bool = True):
    """Decorator for ``execute(self, context, material, loaded)``: the shared prologue of an editing operator.

    The wrapper is the ``execute(self, context)`` Blender calls. It finds the active material
    (:func:`.properties.active_material`) and, with ``space``, its loaded control space
    (:func:`.session.for_material`; else ``loaded`` is None), then runs the body. A
    :class:`.session.SpaceError` from the lookup, or one of ``errors`` raised by the body, is reported as
    ``prefix`` + :func:`message` and the operator cancels.
    """
    def decorate(body):
        @functools.wraps(body)
        def execute(self, context):  # exactly (self, context): Blender checks the argument count
            material = active_material(context)
            if material is None:
                self.report({'ERROR'}, "No active material")
                return {'CANCELLED'}
            try:
                loaded = session.for_material(material.perceptual) if space else None
            except session.SpaceError as exc:
                self.report({'ERROR'}, str(exc))
                return {'CANCELLED'}
            try:
                return body(self, context, material, loaded)
            except errors as exc:
                self.report({'ERROR'}, prefix + message(exc))
                return {'CANCELLED'}
        return execute
    return decorate


class MaterialOperator:
    """Mixin: an operator available when there is a material to edit."""

    @classmethod
    def poll(cls, context):
        return active_material(context) is not None
