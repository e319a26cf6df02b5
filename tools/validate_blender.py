#!/usr/bin/env python3
# SPDX-License-Identifier: GPL-3.0-or-later
"""The Blender side of ``python -m core validate``: render a validation job list with Cycles.

    python tools/validate_blender.py JOBS.json

Run with the Python that has the bpy wheel: the command line (``core/cli/validate.py``) gives
:class:`core.render.validate.CyclesRenderer` this script and ``sys.executable`` as its runner. Loads this
repository as the package ``perceptual_materials`` (as Blender loads the extension, so ``addon/`` imports
the core relatively), renders every job with :func:`addon.validate_scene.render_jobs`, prints one
progress line per render (prefixed ``@@VALIDATE_PROGRESS@@``) and finally one JSON result line (prefixed
``@@VALIDATE_RESULT@@``; ``{"error": traceback}`` on failure). The prefixes are needed because Blender
prints its own messages to the same stdout. Exit code 0 on success, 1 on failure.
"""

from __future__ import annotations

import importlib.util
import json
import sys
import traceback
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULT_MARKER = "@@VALIDATE_RESULT@@ "
PROGRESS_MARKER = "@@VALIDATE_PROGRESS@@ "


def _load_package():
    """Import the repository as the package ``perceptual_materials`` (for addon/'s relative imports)."""
    if "perceptual_materials" in sys.modules:
        return sys.modules["perceptual_materials"]
    spec = importlib.util.spec_from_file_location(
        "perceptual_materials", REPO / "__init__.py", submodule_search_locations=[str(REPO)])
    package = importlib.util.module_from_spec(spec)
    sys.modules["perceptual_materials"] = package
    spec.loader.exec_module(package)
    return package


def main(argv=None) -> int:
    """Render the job list named by ``argv[0]``; print the result line; return the exit code."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print(__doc__, file=sys.stderr)
        return 1
    try:
        try:
            manifest = json.loads(Path(argv[0]).read_text(encoding="utf-8"))
        except RecursionError:
            raise ValueError(f"{argv[0]} is nested too deeply to be a job list") from None
        _load_package()
        from perceptual_materials.addon import validate_scene

        def progress(message):
            sys.stdout.write(PROGRESS_MARKER + message + "\n")
            sys.stdout.flush()

        result = validate_scene.render_jobs(manifest, progress=progress)
        code = 0
    except Exception:  # report every failure as data: the caller shows it
        result = {"error": traceback.format_exc()}
        code = 1
    sys.stdout.write(RESULT_MARKER + json.dumps(result) + "\n")
    sys.stdout.flush()
    return code


if __name__ == "__main__":
    sys.exit(main())
