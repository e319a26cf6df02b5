# SPDX-License-Identifier: GPL-3.0-or-later
"""The parameter-space functionals the Principled sliders solve with: loaded once per session, cached on disk."""

from __future__ import annotations

import os
from pathlib import Path

import bpy

from .. import session

_loaded: dict[str, object] = {}  # resolved path -> core.edit.analytic.PrincipledSpace


def cache_path() -> Path:
    """Where functionals built from the built-in space are cached (named after that space's file)."""
    return session.user_dir("principled") / f"{session.builtin_space_path().stem}-principled.npz"


def _key(path) -> str:
    return os.path.normcase(os.path.realpath(os.fspath(path)))


def load_functionals(path):
    """The Principled space of the artefact at ``path`` (cached per session); raises ``SpaceError``."""
    from ...core.edit.analytic import PrincipledSpace
    from ...core.artifact import ArtifactError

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
