# SPDX-License-Identifier: GPL-3.0-or-later
"""Helpers for tests that drive the real ``bpy`` wheel in a subprocess.

Two sides use this module:

- the pytest side (no ``bpy`` import): :func:`bpy_import_error`, :func:`blender_env` and
  :func:`run_bpy_script`, which runs a script in a fresh ``python`` with ``import bpy`` and
  parses the one JSON result line it prints;
- the Blender side (imported by that script, ``tests/`` is put on its ``PYTHONPATH``):
  :func:`emit`, :func:`install_extension`, :func:`draw_panel` and :class:`RecordingLayout`.

Why a subprocess per script: ``bpy`` is a whole Blender in-process; its preferences, registered
classes and loaded add-ons are global state that cannot be reset, so each scenario gets a fresh
interpreter, with every Blender user directory redirected into pytest's ``tmp_path``.

Nothing at module level imports ``bpy``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import traceback
import textwrap
from pathlib import Path
from typing import Any

TESTS_DIR = Path(__file__).resolve().parent
REPO_ROOT = TESTS_DIR.parent

#: Prefix of the single line a Blender-side script prints with its JSON result. A marker (rather
#: than "the last line") because Blender prints its own messages to stdout at exit.
RESULT_MARKER = "@@BLENDER_TEST_RESULT@@ "

#: The extension id from ``blender_manifest.toml``.
EXTENSION_ID = "perceptual_materials"


# ---------------------------------------------------------------------------------------------
# pytest side


def bpy_import_error(timeout: float = 60.0) -> str | None:
    """Return why ``import bpy`` fails in a fresh interpreter, or None when it works.

    Checked in a subprocess: a wheel can be installed yet fail to load (missing system
    libraries), and importing it into the pytest process would leak Blender state into it.
    """
    import tempfile

    try:
        with tempfile.TemporaryDirectory(prefix="bpy-probe-") as root:
            proc = subprocess.run(
                [sys.executable, "-c", "import bpy; print(bpy.app.version_string)"],
                capture_output=True, text=True, timeout=timeout, env=blender_env(Path(root)),
            )
    except (OSError, subprocess.TimeoutExpired) as ex:
        return "import bpy failed: {!r}".format(ex)
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["(no output)"]
        return "import bpy failed: {:s}".format(tail[0])
    return None


def blender_env(root: Path) -> dict[str, str]:
    """Environment for a ``bpy`` subprocess whose user directories all live under ``root``.

    ``BLENDER_USER_RESOURCES`` alone would move config/scripts/extensions/datafiles, but each is
    set explicitly so a Blender that prefers the specific variable still stays out of ``~``.
    ``HOME``/``XDG_*`` are redirected too: Blender writes ``~/.cache/thumbnails`` regardless.
    ``MATERIAL_APPEARANCE_DATA`` is dropped, so the add-on under test sees the same (empty) data
    folders whether or not the suite itself was given the upstream data; scripts that need data
    get their files as arguments.
    """
    env = {name: value for name, value in os.environ.items() if name != "MATERIAL_APPEARANCE_DATA"}
    root = Path(root)
    dirs = {
        "BLENDER_USER_RESOURCES": root / "blender",
        "BLENDER_USER_CONFIG": root / "blender" / "config",
        "BLENDER_USER_SCRIPTS": root / "blender" / "scripts",
        "BLENDER_USER_EXTENSIONS": root / "blender" / "extensions",
        "BLENDER_USER_DATAFILES": root / "blender" / "datafiles",
        "HOME": root / "home",
        "XDG_CONFIG_HOME": root / "home" / ".config",
        "XDG_CACHE_HOME": root / "home" / ".cache",
        "XDG_DATA_HOME": root / "home" / ".local" / "share",
    }
    for name, path in dirs.items():
        path.mkdir(parents=True, exist_ok=True)
        env[name] = str(path)
    # The Blender-side script imports this module.
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(TESTS_DIR), env.get("PYTHONPATH", "")) if p)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def run_bpy_script(
        script: str,
        root: Path,
        *args: str,
        timeout: float = 120.0,
) -> dict[str, Any]:
    """Run ``script`` under ``import bpy`` in a fresh interpreter; return its JSON result.

    The script must call :func:`emit` exactly once.  Raises ``AssertionError`` carrying the
    tail of the child's output when it crashes, times out or prints no result, so a failing
    test shows Blender's own messages rather than a bare parse error.
    """
    root = Path(root)
    script_path = root / "bpy_script.py"
    script_path.write_text(textwrap.dedent(script), encoding="utf-8")
    cmd = [sys.executable, str(script_path), *args]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=blender_env(root),
                              cwd=str(root))
    except subprocess.TimeoutExpired as ex:
        raise AssertionError("bpy script timed out after {:.0f} s:\n{:s}".format(
            timeout, _tail((ex.stdout or b"").decode(errors="replace") if isinstance(ex.stdout, bytes)
                           else (ex.stdout or "")))) from None
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith(RESULT_MARKER):
            result = json.loads(line[len(RESULT_MARKER):])
            result["_stdout"] = proc.stdout
            result["_stderr"] = proc.stderr
            result["_returncode"] = proc.returncode
            return result
    raise AssertionError(
        "bpy script printed no result (exit code {:d})\n--- stdout ---\n{:s}\n--- stderr ---\n{:s}".format(
            proc.returncode, _tail(proc.stdout), _tail(proc.stderr)))


def step_outcome(result: dict[str, Any], name: str) -> Any:
    """The recorded outcome of one step of a :class:`Steps` script (fails with its traceback if it raised)."""
    import pytest

    for failed in ("setup", name):
        if failed in result["errors"]:
            pytest.fail(f"step {failed!r} raised:\n{result['errors'][failed]}", pytrace=False)
    return result["steps"][name]


def _tail(text: str, lines: int = 60) -> str:
    return "\n".join(text.splitlines()[-lines:])


# ---------------------------------------------------------------------------------------------
# Blender side (called from inside the bpy subprocess)


def emit(payload: dict[str, Any]) -> None:
    """Print the script's result as one marked JSON line (non-JSON values via ``repr``)."""
    sys.stdout.write(RESULT_MARKER + json.dumps(payload, default=repr) + "\n")
    sys.stdout.flush()


class Steps:
    """A script's record of its steps: each one's return value, or its traceback, by name.

    ``recorder = Steps(); result = recorder.result`` then ``@recorder.step("name")`` on a function runs it at once
    and records it; ``emit(result)`` at the end. Extra ``fields`` go into the result as they are. The
    test reads a step back with :func:`step_outcome`.
    """

    def __init__(self, **fields: Any):
        self.result: dict[str, Any] = {**fields, "errors": {}, "steps": {}}

    def step(self, name: str):
        def run(function):
            try:
                self.result["steps"][name] = function()
            except Exception:
                self.result["errors"][name] = traceback.format_exc()
            return function
        return run


def install_extension(zip_path: str, repo_module: str = "pm_test", repo_dir: str | None = None) -> str:
    """Install ``zip_path`` into a new local user repository and enable it, as the UI does.

    Uses ``preferences.extensions.repos.new`` (a local repository: no remote URL, so no network
    and no "online access" needed) and ``bpy.ops.extensions.package_install_files`` with
    ``enable_on_install=True`` -- the operator behind *Install from Disk*.  Returns the add-on's
    module name, ``bl_ext.<repo_module>.<id>``.
    """
    import bpy

    prefs = bpy.context.preferences
    if repo_dir is None:
        repo_dir = os.path.join(os.environ["BLENDER_USER_EXTENSIONS"], repo_module)
    repo = prefs.extensions.repos.new(name=repo_module, module=repo_module, custom_directory=repo_dir)
    result = bpy.ops.extensions.package_install_files(
        filepath=str(zip_path), repo=repo.module, enable_on_install=True,
    )
    if result != {'FINISHED'}:
        raise RuntimeError("package_install_files returned {!r}".format(result))
    return "bl_ext.{:s}.{:s}".format(repo.module, EXTENSION_ID)


def draw_panel(panel_cls: type, context: Any) -> list[tuple]:
    """Run ``panel_cls.draw`` against a :class:`RecordingLayout`; return the recorded calls.

    ``draw`` is called unbound with a stand-in ``self`` because a real Panel instance only
    exists while Blender redraws a region, which never happens in background mode.
    """
    calls: list[tuple] = []
    stand_in = type("PanelStandIn", (), {})()
    stand_in.layout = RecordingLayout(calls)
    stand_in.bl_space_type = getattr(panel_cls, "bl_space_type", None)
    panel_cls.draw(stand_in, context)
    return calls


class RecordingOperatorProperties:
    """What ``layout.operator()`` returns: records the operator properties a panel sets."""

    def __init__(self, calls: list[tuple], path: str):
        object.__setattr__(self, "_calls", calls)
        object.__setattr__(self, "_path", path)

    def __setattr__(self, name: str, value: Any) -> None:
        self._calls.append((self._path, "operator_property", (name, value), {}))
        object.__setattr__(self, name, value)


class RecordingLayout:
    """Duck-typed ``bpy.types.UILayout`` that records each call as ``(path, method, args, kwargs)``.

    ``path`` locates the sub-layout (``"layout"``, ``"layout.column[0]"``, ...).  Containers
    (row, column, box, split, ...) return child recorders; ``prop`` fails like Blender would
    when the property does not exist on ``data``, because a typo there is the usual panel bug.
    Layout flags (``enabled``, ``use_property_split``, ...) are accepted and recorded.
    """

    _CONTAINERS = ("row", "column", "box", "split", "column_flow", "grid_flow", "menu_pie")

    def __init__(self, calls: list[tuple], path: str = "layout"):
        object.__setattr__(self, "_calls", calls)
        object.__setattr__(self, "_path", path)
        object.__setattr__(self, "_children", 0)

    # Flags such as ``layout.enabled = False`` are part of what a panel draws.
    def __setattr__(self, name: str, value: Any) -> None:
        self._calls.append((self._path, "set", (name, value), {}))
        object.__setattr__(self, name, value)

    def _record(self, method: str, args: tuple, kwargs: dict) -> None:
        self._calls.append((self._path, method, tuple(_describe(a) for a in args),
                            {k: _describe(v) for k, v in kwargs.items()}))

    def _child(self, kind: str) -> RecordingLayout:
        index = self._children
        object.__setattr__(self, "_children", index + 1)
        return RecordingLayout(self._calls, "{:s}.{:s}[{:d}]".format(self._path, kind, index))

    def __getattr__(self, method: str):
        if method.startswith("_"):
            raise AttributeError(method)
        if method in self._CONTAINERS:
            def container(*args, **kwargs):
                self._record(method, args, kwargs)
                return self._child(method)
            return container

        def call(*args, **kwargs):
            self._record(method, args, kwargs)
        return call

    def prop(self, data: Any, property: str, **kwargs: Any) -> None:  # noqa: A002 (Blender's name)
        rna = getattr(data, "bl_rna", None)
        if data is None or (rna is not None and property not in rna.properties):
            raise AttributeError("UILayout.prop(): property {!r} not found in {!r}".format(property, data))
        self._record("prop", (data, property), kwargs)

    def operator(self, operator: str, **kwargs: Any) -> RecordingOperatorProperties:
        self._record("operator", (operator,), kwargs)
        return RecordingOperatorProperties(self._calls, self._path)

    def panel(self, idname: str, **kwargs: Any) -> tuple[RecordingLayout, RecordingLayout]:
        """Blender 4.2+ ``layout.panel()`` returns ``(header, body)``; body is drawn open."""
        self._record("panel", (idname,), kwargs)
        return self._child("panel_header"), self._child("panel_body")


def _describe(value: Any) -> Any:
    """JSON-friendly stand-in for a layout argument (RNA data becomes its type and name)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (tuple, list)):
        return [_describe(v) for v in value]
    rna = getattr(value, "bl_rna", None)
    if rna is not None:
        name = getattr(value, "name", None)
        return "<{:s}{:s}>".format(rna.identifier, " " + repr(name) if isinstance(name, str) else "")
    return repr(value)
