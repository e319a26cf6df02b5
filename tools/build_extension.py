#!/usr/bin/env python3
# SPDX-License-Identifier: GPL-3.0-or-later
"""Build (and validate) the Perceptual Materials extension zips with Blender's own tool.

Runs ``blender_ext.py`` -- the script behind ``blender --command extension build|validate`` --
straight from the ``bpy`` wheel, so no Blender executable is needed. Two modes::

    # Release zips, one per platform, each with that platform's wheels (the default; what users install):
    .venv/bin/python tools/build_extension.py                       # -> dist/perceptual_materials-0.1.0-linux_x64.zip, ...
    .venv/bin/python tools/build_extension.py --platform linux-x64  # just one platform

    # Development zip, no bundled wheels (only on request; what the tests and the demo install):
    .venv/bin/python tools/build_extension.py --dev   # -> dist/perceptual_materials-0.1.0-dev-no-wheels.zip

Why two: Blender bundles numpy but not scipy, scikit-learn or h5py, so the zip a user installs must
carry them as wheels (``wheels = [...]`` in ``blender_manifest.toml``); without them the add-on fails
to register in a stock Blender. Those wheels are ~170 MB for all platforms and are not committed: a
release build downloads exactly the files the manifest lists (``pip download --only-binary=:all:
--no-deps --platform ... --python-version 3.11``) into ``wheels/`` (or ``--wheels-dir``), checks each
file's SHA-256 against ``tools/wheels.lock``, and builds with ``--split-platforms`` so every zip
holds only its platform's wheels, as Blender's own ``--split-platforms`` build does. Verified wheels
already present are reused, so a second build needs no network. In the tests and the demo the venv's
Python (which already has scipy & co.) is Blender's Python, so the wheel-less ``--dev`` zip is
enough; its name says it carries no wheels, so nobody mistakes it for the release.

Both modes build from a staging copy of the source tree whose manifest is rewritten (wheels dropped,
or platforms narrowed to those asked for), because ``blender_ext.py`` always reads the manifest of
the folder it builds; the exclude patterns of the manifest's ``[build]`` table still decide what
ships. Every zip written is then checked with ``blender_ext.py validate``, with the tag list
Blender itself passes (``--valid-tags``), which is as strict as ``blender --command extension build``.

``--update-lock`` rewrites ``tools/wheels.lock`` from freshly downloaded files (after changing the
manifest's wheel list; review the diff). Prints the zip paths last, one per line (each with its size
on stderr); exits non-zero on any failure. Deliberately does not import ``bpy`` (slow, and
unnecessary: the CLI is plain Python).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:  # a script: the repository root is not on the path
    sys.path.insert(0, str(REPO_ROOT))
from core.artifact import sha256_file  # noqa: E402
MANIFEST = REPO_ROOT / "blender_manifest.toml"
LOCK = REPO_ROOT / "tools" / "wheels.lock"
WHEELS_DIR = REPO_ROOT / "wheels"
BLENDER_EXT_REL = Path("scripts", "addons_core", "bl_pkg", "cli", "blender_ext.py")
VALID_TAGS_REL = Path("scripts", "modules", "_bpy_internal", "extensions", "tags.py")
#: The CPython the wheels are for: Blender 4.5 LTS and 5.0 both embed 3.11.
PYTHON_VERSION = "3.11"
#: Top-level entries of the checkout never copied to the staging tree (large, and excluded anyway).
_STAGING_SKIP_TOP = {"out", "dist", "build", "wheels"}
#: Suffix of the development zip's name: it bundles no wheels and needs a Python that has the dependencies.
DEV_SUFFIX = "dev-no-wheels"


# ------------------------------------------------------------------------------------------------
# Locating Blender's CLI inside the bpy wheel


def bpy_version_dirs() -> list[Path]:
    """Return the ``<site-packages>/bpy/<major.minor>`` folders of the installed bpy wheel."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        return []
    dirs = []
    for location in spec.submodule_search_locations:
        dirs.extend(sorted(p for p in Path(location).iterdir() if p.is_dir() and p.name[:1].isdigit()))
    return dirs


def find_blender_ext() -> Path:
    """Locate ``blender_ext.py`` inside the bpy wheel (newest version folder wins)."""
    for version_dir in reversed(bpy_version_dirs()):
        candidate = version_dir / BLENDER_EXT_REL
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(
        "blender_ext.py not found: install the bpy wheel (pip install bpy) or pass --blender-ext"
    )


def find_valid_tags(blender_ext: Path) -> Path | None:
    """The tags file shipped next to the CLI, as ``blender --command extension`` uses it."""
    # blender_ext.py lives in <ver>/scripts/addons_core/bl_pkg/cli/.
    version_dir = blender_ext.parents[len(BLENDER_EXT_REL.parts) - 1]
    candidate = version_dir / VALID_TAGS_REL
    return candidate if candidate.is_file() else None


# ------------------------------------------------------------------------------------------------
# Manifest, wheel names and the lock


def load_manifest(path: Path = MANIFEST) -> dict:
    with path.open("rb") as fh:
        return tomllib.load(fh)


def wheel_filenames(manifest: dict) -> list[str]:
    """File names (no folder) of the wheels the manifest lists."""
    return [Path(w).name for w in manifest.get("wheels", [])]


def wheel_tags(filename: str) -> tuple[str, str, str, tuple[str, ...]]:
    """``(distribution, version, abi, platform tags)`` of a wheel file name (PEP 427).

    ``scipy-1.17.1-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl`` gives
    ``("scipy", "1.17.1", "cp311", ("manylinux_2_27_x86_64", "manylinux_2_28_x86_64"))``.
    """
    parts = filename[: -len(".whl")].split("-")
    if not filename.endswith(".whl") or len(parts) not in (5, 6):
        raise ValueError(f"not a wheel file name: {filename!r}")
    return parts[0], parts[1], parts[-2], tuple(parts[-1].split("."))


def wheel_platforms(filename: str) -> set[str]:
    """Blender platforms (``linux-x64``, ...) a wheel installs on; empty for a pure-Python wheel.

    A small copy of blender_ext.py's own mapping, enough for the tags the manifest uses.
    """
    out = set()
    for tag in wheel_tags(filename)[3]:
        if tag == "any":
            return set()
        system = ("linux" if tag.startswith(("manylinux", "musllinux", "linux")) else
                  "windows" if tag.startswith("win") else "macos" if tag.startswith("macosx") else tag)
        machine = ("x64" if tag.endswith(("x86_64", "amd64")) else
                   "arm64" if tag.endswith(("arm64", "aarch64")) else tag.rpartition("_")[2])
        if tag.endswith("universal2"):
            out.update({"macos-x64", "macos-arm64"})
        else:
            out.add(f"{system}-{machine}")
    return out


def read_lock(path: Path = LOCK) -> dict[str, str]:
    """``{wheel file name: sha256}`` from the lock (``sha256sum`` format; ``#`` starts a comment)."""
    lock = {}
    for number, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        digest, _, name = line.partition("  ")
        if not re.fullmatch(r"[0-9a-f]{64}", digest) or not name.strip():
            raise ValueError(f"{path}:{number}: expected '<sha256>  <wheel file name>', got {line!r}")
        lock[name.strip()] = digest
    return lock


def write_lock(digests: dict[str, str], path: Path = LOCK) -> None:
    header = ("# SHA-256 of every wheel listed in blender_manifest.toml, checked by\n"
              "# tools/build_extension.py --fetch-wheels (regenerate with --update-lock; review the diff).\n"
              "# sha256sum's format: in wheels/, `grep -v '^#' ../tools/wheels.lock | sha256sum -c` checks too.\n")
    path.write_text(header + "".join(f"{digests[n]}  {n}\n" for n in sorted(digests)))


# ------------------------------------------------------------------------------------------------
# Fetching the wheels


def pip_download(filenames: list[str], dest: Path) -> None:
    """Download exactly ``filenames`` from the package index into ``dest`` (no dependencies).

    One ``pip download`` per set of platform tags: ``--platform`` takes the wheel's own tags and
    ``--abi`` its ABI, so pip can only choose the very file the manifest names.
    """
    groups: dict[tuple, list[str]] = {}
    for name in filenames:
        dist, version, abi, platforms = wheel_tags(name)
        groups.setdefault((abi, platforms), []).append(f"{dist}=={version}")
    for (abi, platforms), requirements in groups.items():
        cmd = [sys.executable, "-m", "pip", "download", "--disable-pip-version-check", "--no-deps",
               "--only-binary=:all:", "--python-version", PYTHON_VERSION, "--dest", str(dest)]
        if platforms != ("any",):
            cmd += ["--implementation", "cp", "--abi", abi, *(f"--platform={p}" for p in platforms)]
        run(cmd + requirements, label="pip download")
    missing = [n for n in filenames if not (dest / n).is_file()]
    if missing:
        raise SystemExit(f"error: pip downloaded other files than the manifest lists; missing: {missing}")


def fetch_wheels(filenames: list[str], lock: dict[str, str], wheels_dir: Path = WHEELS_DIR) -> None:
    """Make ``wheels_dir`` hold every file of ``filenames`` with the SHA-256 that ``lock`` records.

    Files already present and correct are kept (so a second build needs no network); others are
    downloaded to a temporary folder and moved in only once their hash matches.
    """
    unlocked = [n for n in filenames if n not in lock]
    if unlocked:
        raise SystemExit(f"error: {LOCK.name} has no hash for {unlocked}; run --update-lock and review it")
    wheels_dir.mkdir(exist_ok=True)
    needed = [n for n in filenames if not ((wheels_dir / n).is_file() and sha256_file(wheels_dir / n) == lock[n])]
    print(f"wheels: {len(filenames) - len(needed)} of {len(filenames)} present and verified", flush=True)
    if not needed:
        return
    with tempfile.TemporaryDirectory(prefix="pm-wheels-") as tmp:
        pip_download(needed, Path(tmp))
        for name in needed:
            digest = sha256_file(Path(tmp) / name)
            if digest != lock[name]:
                raise SystemExit(f"error: {name}: SHA-256 {digest} does not match {lock[name]} in {LOCK.name}")
            shutil.move(str(Path(tmp) / name), wheels_dir / name)
            print(f"  verified {name}", flush=True)


def update_lock(filenames: list[str], wheels_dir: Path = WHEELS_DIR) -> None:
    """Download the manifest's wheels afresh and record their hashes in the lock."""
    wheels_dir.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="pm-wheels-") as tmp:
        pip_download(filenames, Path(tmp))
        digests = {n: sha256_file(Path(tmp) / n) for n in filenames}
        for name in filenames:
            shutil.move(str(Path(tmp) / name), wheels_dir / name)
    write_lock(digests)
    print(f"wrote {LOCK} ({len(digests)} wheels)")


# ------------------------------------------------------------------------------------------------
# Staging and building


def _replace_array(text: str, key: str, values: list[str] | None) -> str:
    """``text`` (TOML) with the top-level array ``key = [...]`` replaced, or removed when ``values`` is None."""
    pattern = re.compile(rf"^{key}\s*=\s*\[[^\]]*\]\n?", re.MULTILINE)
    if not pattern.search(text):
        raise ValueError(f"blender_manifest.toml has no top-level array {key!r}")
    if values is None:
        return pattern.sub("", text, count=1)
    body = "".join(f'  "{v}",\n' for v in values)
    return pattern.sub(lambda _: f"{key} = [\n{body}]\n", text, count=1)


def staged_manifest(text: str, platforms: list[str] | None, with_wheels: bool) -> str:
    """The manifest to build with: without wheels, or with only ``platforms`` and their wheels."""
    if not with_wheels:
        # Platforms only restrict where the wheels install; without them the zip runs wherever
        # Blender's Python already has the dependencies (the venv's bpy in tests and the demo).
        note = "# Development build without bundled wheels (tools/build_extension.py --dev).\n"
        return note + _replace_array(_replace_array(text, "wheels", None), "platforms", None)
    manifest = tomllib.loads(text)
    wheels = [w for w in manifest.get("wheels", [])
              if not wheel_platforms(Path(w).name) or wheel_platforms(Path(w).name) & set(platforms)]
    text = _replace_array(text, "platforms", platforms)
    return _replace_array(text, "wheels", wheels)


def stage(dest: Path, manifest_text: str, wheels: list[str], wheels_dir: Path = WHEELS_DIR) -> None:
    """Copy the source tree to ``dest`` with ``manifest_text`` as its manifest and ``wheels`` (from ``wheels_dir``) linked in."""

    def ignore(folder: str, names: list[str]) -> set[str]:
        top = Path(folder).resolve() == REPO_ROOT
        return {n for n in names if n.startswith(".") or n == "__pycache__" or (top and n in _STAGING_SKIP_TOP)}

    shutil.copytree(REPO_ROOT, dest, ignore=ignore)
    (dest / MANIFEST.name).write_text(manifest_text)
    if wheels:
        (dest / "wheels").mkdir()
    for name in wheels:
        try:  # a hard link saves copying ~50 MB per platform; fall back across file systems
            os.link(wheels_dir / name, dest / "wheels" / name)
        except OSError:
            shutil.copy2(wheels_dir / name, dest / "wheels" / name)


def run(cmd: list[str], label: str | None = None) -> None:
    """Run one CLI step, echoing it; raise with the tool's output on failure."""
    print("+ " + " ".join(str(c) for c in cmd), flush=True)
    proc = subprocess.run(cmd, capture_output=True, text=True)
    sys.stdout.write(proc.stdout)
    sys.stderr.write(proc.stderr)
    if proc.returncode != 0:
        raise SystemExit(f"error: {label or cmd[2]} failed with exit code {proc.returncode}")


def build(
        output_dir: Path,
        *,
        with_wheels: bool = False,
        platforms: list[str] | None = None,
        blender_ext: Path | None = None,
        validate: bool = True,
        wheels_dir: Path = WHEELS_DIR,
) -> list[Path]:
    """Build the extension into ``output_dir`` (and validate it); return the zip paths.

    Without wheels: one development zip, ``{id}-{version}-dev-no-wheels.zip`` (the name says what it
    lacks). With wheels (they must already be in ``wheels_dir``, see :func:`fetch_wheels`): one zip per
    platform of ``platforms`` (default: the manifest's), ``{id}-{version}-{platform}.zip`` as
    Blender's ``--split-platforms`` names them.
    """
    blender_ext = blender_ext or find_blender_ext()
    valid_tags = find_valid_tags(blender_ext)
    tags_args = ["--valid-tags", str(valid_tags)] if valid_tags else []
    text = MANIFEST.read_text()
    manifest = tomllib.loads(text)
    stem = "{:s}-{:s}".format(manifest["id"], manifest["version"])
    output_dir.mkdir(parents=True, exist_ok=True)

    if with_wheels:
        platforms = list(platforms or manifest.get("platforms", []))
        unknown = sorted(set(platforms) - set(manifest.get("platforms", [])))
        if not platforms or unknown:
            raise SystemExit(f"error: platforms {unknown or platforms} are not in the manifest's platforms list")
        staged = staged_manifest(text, platforms, True)
        wheels = wheel_filenames(tomllib.loads(staged))
        missing = [w for w in wheels if not (wheels_dir / w).is_file()]
        if missing:
            raise SystemExit(f"error: missing wheels {missing} in {wheels_dir}; build without --no-fetch to download them")
        zips = [output_dir / "{:s}-{:s}.zip".format(stem, p.replace("-", "_")) for p in platforms]
        out_args = ["--output-dir", str(output_dir), "--split-platforms"]
    else:
        staged, wheels = staged_manifest(text, None, False), []
        zips = [output_dir / f"{stem}-{DEV_SUFFIX}.zip"]
        out_args = ["--output-filepath", str(zips[0])]
    # The CLI writes to a dot-prefixed temp file and renames, but an old archive would still
    # be reported as success if the build silently wrote elsewhere; remove it first.
    for path in zips:
        path.unlink(missing_ok=True)

    with tempfile.TemporaryDirectory(prefix="pm-stage-") as tmp:
        source = Path(tmp) / "src"
        stage(source, staged, wheels, wheels_dir)
        run([sys.executable, str(blender_ext), "build", "--source-dir", str(source), *out_args, *tags_args])
    for path in zips:
        if not path.is_file():
            raise SystemExit(f"error: build reported success but {path} is missing")
        if validate:
            run([sys.executable, str(blender_ext), "validate", str(path), *tags_args])
    return zips


def _size(path: Path) -> str:
    """A zip's size as people read it (KB below 1 MB, else MB with one decimal; 1 MB = 10^6 bytes)."""
    n = path.stat().st_size
    return f"{n / 1e3:.0f} KB" if n < 1e6 else f"{n / 1e6:.1f} MB"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--output-dir", type=Path, default=REPO_ROOT / "dist",
                        help="where to write the zips (default: dist/)")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--dev", "--no-wheels", action="store_true", dest="dev",
                      help="build only the development zip, without bundled wheels "
                           "(<id>-<version>-dev-no-wheels.zip; for the tests and the demo, NOT for users)")
    mode.add_argument("--fetch-wheels", action="store_true",
                      help="release zips (the default; kept for older scripts)")
    mode.add_argument("--update-lock", action="store_true",
                      help="download the manifest's wheels and rewrite tools/wheels.lock, then stop")
    parser.add_argument("--platform", action="append", dest="platforms", metavar="PLATFORM",
                        help="release build: only this platform (repeatable; e.g. linux-x64)")
    parser.add_argument("--wheels-dir", type=Path, default=WHEELS_DIR,
                        help="where verified wheels are kept between builds (default: wheels/)")
    parser.add_argument("--no-fetch", action="store_true",
                        help="release build: use only the wheels already in --wheels-dir (no network)")
    parser.add_argument("--blender-ext", type=Path, default=None,
                        help="path to blender_ext.py (default: the one in the installed bpy wheel)")
    parser.add_argument("--no-validate", action="store_true", help="skip the validate step")
    args = parser.parse_args(argv)
    if args.platforms and args.dev:
        parser.error("--platform applies to the release build, not to --dev")

    manifest = load_manifest()
    wheels_dir = args.wheels_dir.resolve()
    if args.update_lock:
        update_lock(wheel_filenames(manifest), wheels_dir)
        return 0
    unknown = sorted(set(args.platforms or ()) - set(manifest.get("platforms", [])))
    if unknown:
        parser.error(f"--platform {', '.join(unknown)}: not in the manifest's platforms {manifest.get('platforms')}")
    release = not args.dev
    if release:
        wanted = staged_manifest(MANIFEST.read_text(), args.platforms or manifest.get("platforms", []), True)
        names = wheel_filenames(tomllib.loads(wanted))
        lock = read_lock()
        if args.no_fetch:
            bad = [n for n in names if not ((wheels_dir / n).is_file() and sha256_file(wheels_dir / n) == lock.get(n))]
            if bad:
                raise SystemExit(f"error: --no-fetch: {len(bad)} wheels missing or unverified in {wheels_dir} "
                                 f"(first: {bad[0]}); build without --no-fetch to download them")
        else:
            fetch_wheels(names, lock, wheels_dir)
    zips = build(args.output_dir.resolve(), with_wheels=release, platforms=args.platforms,
                 blender_ext=args.blender_ext, validate=not args.no_validate, wheels_dir=wheels_dir)
    for path in zips:
        print(f"built {path.name}: {_size(path)}", file=sys.stderr)
    for path in zips:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
