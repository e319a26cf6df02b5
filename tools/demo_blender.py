#!/usr/bin/env python3
# SPDX-License-Identifier: GPL-3.0-or-later
"""The headless main job: Fig. 1 of Serrano et al. 2016 reproduced in Blender (``python3 tools/run.py demo``).

Run with the project's Python, whose ``bpy`` wheel is a whole Blender::

    .venv/bin/python tools/demo_blender.py [--out out/demo] [--space default|human|FILE] [--steps 5]
                                           [--resolution 128] [--samples 32] [--material NAME] [--zip ZIP]

It installs the extension the way a user does -- the development zip (built here with
``tools/build_extension.py``, no bundled wheels: this Python already has scipy & co.) into a
temporary local user repository, enabled with *Install from Disk*'s operator -- and then calls
``addon.demo.run`` through the installed package ``bl_ext.<repo>.perceptual_materials``, so the
demo exercises the code users get, not the working tree. Blender's user folders point into a
temporary directory: the user's own Blender preferences are never read or written.

Outputs go to ``--out`` (see :mod:`addon.demo`: ``report.json``, ``contact_sheet.png``,
``path.png``, ``renders/``); built control spaces are cached in ``--cache`` (default ``out/cache``).
No network and no data directory are needed; with the upstream data present (``$MATERIAL_APPEARANCE_DATA``)
the human-rated space and ``red-fabric2`` are used instead of the embedded default and ``red-fabric``.
"""

from __future__ import annotations

import argparse
import importlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO_ROOT))

from core.artifact import one_line  # noqa: E402  (no bpy yet)
from core.errors import CoreError, UsageError  # noqa: E402
from core.outputs import in_range, writable_output  # noqa: E402
from core.render.hdri import find_hdri  # noqa: E402

REPO_MODULE = "pm_demo"  # the temporary user repository: the add-on is bl_ext.pm_demo.perceptual_materials
EXTENSION_ID = "perceptual_materials"


def redirect_blender_user_dirs(root: Path) -> None:
    """Point every Blender user folder into ``root``. Must run before ``import bpy``, which reads them."""
    for name, sub in (("BLENDER_USER_RESOURCES", ""), ("BLENDER_USER_CONFIG", "config"),
                      ("BLENDER_USER_SCRIPTS", "scripts"), ("BLENDER_USER_EXTENSIONS", "extensions"),
                      ("BLENDER_USER_DATAFILES", "datafiles")):
        path = root / "blender" / sub
        path.mkdir(parents=True, exist_ok=True)
        os.environ[name] = str(path)


def build_zip(output_dir: Path) -> Path:
    """Build the no-wheels extension zip into ``output_dir``; return its path."""
    cmd = [sys.executable, str(REPO_ROOT / "tools" / "build_extension.py"), "--no-wheels",
           "--output-dir", str(output_dir)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        sys.exit(f"error: building the extension failed:\n{proc.stdout}\n{proc.stderr}")
    return Path(proc.stdout.strip().splitlines()[-1])


def install_extension(zip_path: Path) -> str:
    """Install and enable ``zip_path`` in a new local repository; return the add-on's module name.

    A local repository (no remote URL) needs no network and no "online access" permission.
    """
    import bpy

    repo = bpy.context.preferences.extensions.repos.new(
        name=REPO_MODULE, module=REPO_MODULE,
        custom_directory=os.path.join(os.environ["BLENDER_USER_EXTENSIONS"], REPO_MODULE))
    result = bpy.ops.extensions.package_install_files(filepath=str(zip_path), repo=repo.module,
                                                      enable_on_install=True)
    if result != {"FINISHED"}:
        sys.exit(f"error: installing {zip_path} returned {result}")
    module = f"bl_ext.{repo.module}.{EXTENSION_ID}"
    if module not in bpy.context.preferences.addons:
        sys.exit(f"error: {module} was installed but is not enabled")
    return module


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=REPO_ROOT / "out" / "demo", help="output folder (default out/demo)")
    parser.add_argument("--cache", type=Path, default=REPO_ROOT / "out" / "cache",
                        help="where built control spaces are cached (default out/cache)")
    parser.add_argument("--space", default=None,
                        help="'default', 'human' or a control-space .npz (default: human if the upstream data "
                             "is available, else default)")
    parser.add_argument("--material", default=None, help="library material (default red-fabric / red-fabric2)")
    parser.add_argument("--attribute", default="metallic", help="attribute to move (default metallic)")
    parser.add_argument("--target", type=float, default=0.9, help="final slider value (default 0.9)")
    parser.add_argument("--steps", type=int, default=5, help="slider positions, start included (default 5)")
    parser.add_argument("--resolution", type=int, default=128, help="render size in pixels (default 128)")
    parser.add_argument("--samples", type=int, default=32, help="Cycles samples per pixel (default 32)")
    parser.add_argument("--hdri", default=None, help="bundled HDRI name or an .exr file (default courtyard)")
    parser.add_argument("--zip", type=Path, default=None, help="install this extension zip instead of building one")
    return parser.parse_args(argv)


def check_settings(args: argparse.Namespace) -> None:
    """The settings a user can get wrong on their own, checked before a whole Blender starts (one
    :class:`UsageError` line). Names of materials and attributes need the space: the demo checks those
    itself, also in one line, before it writes into ``--out`` (the space may be built and cached first)."""
    in_range(args.target, "--target", 0.0, 1.0)
    in_range(args.steps, "--steps", 2, 100, integer=True)
    in_range(args.resolution, "--resolution", 8, 4096, integer=True)
    in_range(args.samples, "--samples", 1, 65536, integer=True)
    writable_output(args.out, "--out", folder=True)
    writable_output(args.cache, "--cache", folder=True)
    find_hdri(args.hdri or "courtyard")
    for option, path in (("--space", args.space if args.space not in (None, "default", "human") else None),
                         ("--zip", args.zip)):
        if path is not None and not Path(path).is_file():
            raise UsageError(f"{option} {path}: no such file" + ("; or name 'default' or 'human'" if option == "--space"
                                                                 else ""))


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        check_settings(args)
    except CoreError as exc:
        print(f"error: {one_line(exc)}", file=sys.stderr)
        return 1
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="pm-demo-") as tmp:
        tmp = Path(tmp)
        redirect_blender_user_dirs(tmp)
        zip_path = args.zip.resolve() if args.zip else build_zip(tmp / "dist")
        if not zip_path.is_file():
            sys.exit(f"error: no extension zip at {zip_path}")
        print(f"[demo] installing {zip_path.name} into a temporary Blender user repository", flush=True)
        import bpy  # noqa: F401  (a whole Blender starts here; after the user folders are redirected)

        module = install_extension(zip_path)
        print(f"[demo] Blender {bpy.app.version_string}; enabled {module}", flush=True)
        demo = importlib.import_module(module + ".addon.demo")
        installed_errors = importlib.import_module(module + ".core.errors").CoreError  # the installed copy's
        space = args.space
        if space not in (None, "default", "human"):
            space = str(Path(space).resolve())
        try:
            report = demo.run(args.out.resolve(), space=space, cache_dir=args.cache.resolve(), material=args.material,
                              attribute=args.attribute, target=args.target, steps=args.steps,
                              resolution=args.resolution, samples=args.samples, hdri=args.hdri)
        except (installed_errors, OSError) as exc:
            print(f"error: {one_line(exc)}", file=sys.stderr)
            return 1
    moves = len(report["steps"]) - 1  # the states, the start included
    print(f"demo: {report['title']}, in {moves} slider step{'s' if moves != 1 else ''} ({len(report['steps'])} "
          f"states), {time.perf_counter() - started:.0f} s; "
          f"{report['space']['label']}")
    for name in report["files"]:
        print(f"  {args.out / name}")
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    # Leave without Blender's exit handlers: the outputs are written and the temporary folders gone,
    # and Blender 4.5's bpy module can deadlock in them (a static destructor waiting on its file-closing
    # thread, seen when an add-on's unregister raised during shutdown), which would hang the job.
    os._exit(code)
