# SPDX-License-Identifier: GPL-3.0-or-later
"""Packaging: the manifest, its wheel list and lock, and what the built zip holds.

The manifest and lock checks need no Blender. The zip checks use the session's development zip
(``extension_zip``: ``tools/build_extension.py --dev``, no wheels) and Blender's own CLI. The release
tests build the linux-x64 zip once (``tools/build_extension.py --platform linux-x64``, the default
mode: wheels fetched from PyPI into a cache and verified against the lock) and install it into a
``bpy`` whose Python cannot import scipy, scikit-learn or h5py, as in a stock Blender.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

import blender_helpers

ROOT = blender_helpers.REPO_ROOT
sys.path.insert(0, str(ROOT / "tools"))
import build_extension as be  # noqa: E402  (tools/ is not a package)

MANIFEST = be.load_manifest()
WHEELS = be.wheel_filenames(MANIFEST)
#: Distributions the core needs inside Blender (which bundles numpy only), with scikit-learn's
#: runtime dependencies; binary ones need a wheel per platform.
BINARY = ("scipy", "scikit_learn", "h5py")
PURE = ("joblib", "threadpoolctl", "narwhals")
DEV_FOLDERS = ("tests/", "tools/", "benchmarks/", ".ci/", "out/", "wheels/", "dist/")


def _blender_ext_module():
    """Blender's extension CLI, imported as a plain module (it never imports bpy)."""
    try:
        path = be.find_blender_ext()
    except FileNotFoundError as exc:
        pytest.skip(str(exc))
    spec = importlib.util.spec_from_file_location("blender_ext_cli", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# ------------------------------------------------------------------------------------------------
# Manifest and lock


def test_manifest_parses_and_declares_the_supported_range():
    assert MANIFEST["schema_version"] == "1.0.0"
    assert MANIFEST["id"] == blender_helpers.EXTENSION_ID
    assert MANIFEST["blender_version_min"] == "4.5.0"
    assert MANIFEST["blender_version_max"] == "5.1.0"  # wheels are cp311; Blender 5.1 moves to Python 3.13
    assert set(MANIFEST["platforms"]) >= {"linux-x64", "windows-x64", "macos-arm64"}
    assert all(w.startswith("./wheels/") for w in MANIFEST["wheels"])


def test_every_manifest_wheel_is_in_the_lock_and_nothing_else():
    lock = be.read_lock()
    assert set(WHEELS) == set(lock), "regenerate tools/wheels.lock with build_extension.py --update-lock"
    assert len(set(lock.values())) == len(lock)


def test_wheels_are_exact_pins_for_cpython_311_on_every_platform():
    """One wheel per binary distribution per platform, all of the same version, for CPython 3.11."""
    cli = _blender_ext_module()
    versions: dict[str, set[str]] = {}
    for name in WHEELS:
        dist, version, abi, platform_tags = be.wheel_tags(name)
        versions.setdefault(dist, set()).add(version)
        assert abi in ("cp311", "none"), name
        # Our platform mapping (used to narrow a build to some platforms) agrees with Blender's.
        blender = set() if platform_tags == ("any",) else {
            p for tag in platform_tags for p in cli.blender_platforms_from_wheel_platform(tag)}
        assert be.wheel_platforms(name) == blender, name
    assert set(versions) == set(BINARY) | set(PURE)
    assert all(len(v) == 1 for v in versions.values()), versions
    for platform in MANIFEST["platforms"]:
        for dist in BINARY:
            matching = [w for w in WHEELS if be.wheel_tags(w)[0] == dist and platform in be.wheel_platforms(w)]
            assert len(matching) == 1, (platform, dist, matching)


def test_wheel_versions_satisfy_the_projects_dependency_ranges():
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    ranges = {canonicalize_name(r.name): r.specifier for r in map(Requirement, project["dependencies"])}
    for name in WHEELS:
        dist, version = be.wheel_tags(name)[:2]
        spec = ranges.get(canonicalize_name(dist))
        if spec is not None:
            assert spec.contains(version), (name, str(spec))


def test_build_excludes_development_folders():
    patterns = MANIFEST["build"]["paths_exclude_pattern"]
    for folder in DEV_FOLDERS:
        assert "/" + folder in patterns, folder
    # Nothing may exclude what the add-on reads at run time.
    assert not any(p.endswith((".json", "presets/", "/core/", "/addon/")) for p in patterns)


def test_staged_manifests():
    text = be.MANIFEST.read_text()
    dev = tomllib.loads(be.staged_manifest(text, None, False))
    assert "wheels" not in dev and "platforms" not in dev
    assert dev["id"] == MANIFEST["id"] and dev["build"] == MANIFEST["build"]
    linux = tomllib.loads(be.staged_manifest(text, ["linux-x64"], True))
    assert linux["platforms"] == ["linux-x64"]
    names = be.wheel_filenames(linux)
    assert len(names) == len(BINARY) + len(PURE)
    assert all(not be.wheel_platforms(n) or be.wheel_platforms(n) == {"linux-x64"} for n in names)


def test_fetch_refuses_a_wheel_whose_hash_differs_and_keeps_verified_ones(tmp_path, monkeypatch):
    """No network: pip is replaced by a stand-in that "downloads" a file with the wrong content."""
    good, bad = "good-1.0-py3-none-any.whl", "bad-1.0-py3-none-any.whl"
    wheels = tmp_path / "wheels"
    wheels.mkdir()
    (wheels / good).write_bytes(b"verified")
    lock = {good: hashlib.sha256(b"verified").hexdigest(), bad: hashlib.sha256(b"the real wheel").hexdigest()}
    fetched = []

    def fake_pip_download(names, dest):
        fetched.extend(names)
        for name in names:
            (dest / name).write_bytes(b"tampered")

    monkeypatch.setattr(be, "pip_download", fake_pip_download)
    with pytest.raises(SystemExit, match="does not match"):
        be.fetch_wheels([good, bad], lock, wheels)
    assert fetched == [bad]  # the verified file is not downloaded again
    assert not (wheels / bad).exists()  # and the tampered one never lands in wheels/
    with pytest.raises(SystemExit, match="no hash"):
        be.fetch_wheels(["unlisted-1.0-py3-none-any.whl"], lock, wheels)


# ------------------------------------------------------------------------------------------------
# The development zip


def _names(zip_path: Path) -> list[str]:
    with zipfile.ZipFile(zip_path) as zf:
        return zf.namelist()


@pytest.mark.blender
def test_zip_holds_the_addon_core_data_and_presets(extension_zip):
    names = set(_names(extension_zip))
    for required in ("__init__.py", "blender_manifest.toml", "addon/__init__.py", "addon/nodes.py",
                     "core/__init__.py", "core/perception/predictor_coefficients.json", "core/upstream/manifest.json"):
        assert required in names, required
    presets = sorted(p.name for p in (ROOT / "presets").iterdir() if p.is_file())
    assert presets and {f"presets/{p}" for p in presets} <= names


@pytest.mark.blender
def test_zip_leaves_out_development_files(extension_zip):
    names = _names(extension_zip)
    for folder in DEV_FOLDERS:
        assert not [n for n in names if n.startswith(folder)], folder
    assert not [n for n in names if "__pycache__" in n or n.endswith((".pyc", ".whl"))]
    assert "pyproject.toml" not in names and not [n for n in names if n.startswith(".")]
    with zipfile.ZipFile(extension_zip) as zf:
        manifest = tomllib.loads(zf.read("blender_manifest.toml").decode())
    assert "wheels" not in manifest and "platforms" not in manifest


@pytest.mark.blender
def test_zip_validates(extension_zip):
    cli = be.find_blender_ext()
    tags = be.find_valid_tags(cli)
    proc = subprocess.run([sys.executable, str(cli), "validate", str(extension_zip),
                           *(["--valid-tags", str(tags)] if tags else [])], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


INSTALLED_SCRIPT = r'''
import importlib
import sys
from pathlib import Path

import bpy

import blender_helpers as bh

module = bh.install_extension(sys.argv[1], repo_module="pm_pack")
package = Path(sys.modules[module].__file__).parent
# The core's scientific dependencies come from this Python here (no wheels bundled).
spaces = importlib.import_module(module + ".core.space.build")
bh.emit({
    "enabled": module in bpy.context.preferences.addons,
    "presets": sorted(p.name for p in (package / "presets").glob("*.json")),
    "data": [(package / "core" / n).is_file() for n in ("perception/predictor_coefficients.json", "upstream/manifest.json")],
    "spaces_module": spaces.__name__,
})
'''


@pytest.mark.blender
def test_installed_extension_has_its_presets_and_imports_the_core(extension_zip, tmp_path):
    result = blender_helpers.run_bpy_script(INSTALLED_SCRIPT, tmp_path, str(extension_zip))
    assert result["enabled"]
    assert result["presets"] == sorted(p.name for p in (ROOT / "presets").glob("*.json"))
    assert result["data"] == [True, True]
    assert result["spaces_module"].endswith("perceptual_materials.core.space.build")


# ------------------------------------------------------------------------------------------------
# The release build (downloads the linux-x64 wheels, ~50 MB, once into a cache in the temp folder)

#: Distributions a stock Blender's Python lacks; the release zip must bring them as wheels.
NOT_IN_BLENDER = ("scipy", "sklearn", "h5py", "joblib", "threadpoolctl", "narwhals")

#: Put first on PYTHONPATH: makes the test environment's copies of NOT_IN_BLENDER unimportable, so the
#: add-on can only import them from the wheels Blender unpacked for it, as in a stock Blender.
BLOCKER = r"""
import importlib.machinery
import os
import sys

BLOCKED = set(os.environ["PM_BLOCKED_MODULES"].split(","))
HIDDEN = [os.path.realpath(p) for p in os.environ["PM_BLOCKED_SITE"].split(os.pathsep) if p]


def _hidden(entry):
    real = os.path.realpath(entry or os.curdir)
    return any(real == h or real.startswith(h + os.sep) for h in HIDDEN)


class StockBlenderFinder:
    # Top-level imports of the blocked names search sys.path without the test environment's site-packages.
    @classmethod
    def find_spec(cls, name, path=None, target=None):
        if path is not None or name not in BLOCKED:
            return None  # submodules follow their parent's __path__
        spec = importlib.machinery.PathFinder.find_spec(name, [p for p in sys.path if not _hidden(p)])
        if spec is None:
            raise ModuleNotFoundError(f"No module named {name!r} (not in a stock Blender)", name=name)
        return spec


sys.meta_path.insert(0, StockBlenderFinder)
"""

RELEASE_SCRIPT = r"""
import os
import sys

import bpy
import numpy as np

import blender_helpers as bh

zip_path, space_path = sys.argv[1:3]
out = {}
try:
    import scipy  # noqa: F401
    out["scipy_before_install"] = scipy.__file__
except ImportError as exc:
    out["scipy_before_install"] = None
    out["block_message"] = str(exc)
module = bh.install_extension(zip_path, repo_module="pm_release")
addon = sys.modules[module + ".addon"]
ext_root = os.path.realpath(os.environ["BLENDER_USER_EXTENSIONS"])
out["enabled"] = module in bpy.context.preferences.addons
import scipy, sklearn, h5py  # noqa: E401  (what the add-on uses, now from the unpacked wheels)
out["from_wheels"] = {m.__name__: os.path.realpath(m.__file__).startswith(ext_root) for m in (scipy, sklearn, h5py)}
mat = bpy.data.materials.new("Release")
if mat.node_tree is None:
    mat.use_nodes = True
obj = bpy.data.objects.new("Release", bpy.data.meshes.new("Release"))
obj.data.materials.append(mat)
bpy.context.scene.collection.objects.link(obj)
bpy.context.view_layer.objects.active = obj
out["load"] = sorted(bpy.ops.appearance.load_space(filepath=space_path))
out["start"] = sorted(bpy.ops.appearance.choose_source(source="m00"))
p = mat.perceptual
image = addon.nodes.lut_image(p.node_group)
before = addon.nodes.lut_pixels(image).copy()
lab = list(p.lab)
p.glossy = min(1.0, p.glossy + 0.2)
addon.live.flush()
out["lab_changed"] = list(p.lab) != lab
out["pixels_changed"] = float(np.abs(addon.nodes.lut_pixels(image) - before).max())
out["status"] = p.status
bh.emit(out)
"""


@pytest.fixture(scope="session")
def linux_release_zip(bpy_available, tmp_path_factory) -> tuple[Path, str]:
    """The linux-x64 release zip, built once per session; ``(path, build stdout)``.

    The wheels are kept between runs in ``<temp>/perceptual-materials-wheels`` (each verified against
    tools/wheels.lock by the tool before use), so only the first run downloads them from PyPI.
    """
    import tempfile

    wheels = Path(tempfile.gettempdir()) / "perceptual-materials-wheels"
    out = tmp_path_factory.mktemp("release_dist")
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "build_extension.py"), "--platform", "linux-x64",
                           "--wheels-dir", str(wheels), "--output-dir", str(out)],
                          capture_output=True, text=True, timeout=900)
    if proc.returncode != 0:
        pytest.fail("release build failed:\n" + proc.stdout[-3000:] + proc.stderr[-3000:], pytrace=False)
    return Path(proc.stdout.strip().splitlines()[-1]), proc.stdout + proc.stderr


@pytest.mark.blender
def test_default_build_is_the_release_zip_with_verified_wheels(linux_release_zip):
    zip_path, log = linux_release_zip
    assert zip_path.name == "{}-{}-linux_x64.zip".format(MANIFEST["id"], MANIFEST["version"])
    assert "Success parsing TOML" in log  # blender_ext.py validate ran on it
    assert f"built {zip_path.name}: " in log and " MB" in log  # the size is printed
    lock = be.read_lock()
    with zipfile.ZipFile(zip_path) as zf:
        wheels = [n for n in zf.namelist() if n.endswith(".whl")]
        for name in wheels:
            assert hashlib.sha256(zf.read(name)).hexdigest() == lock[Path(name).name], name
        generated = tomllib.loads(zf.read("blender_manifest.toml").decode())["build"]["generated"]
    assert len(wheels) == len(BINARY) + len(PURE)
    assert generated["platforms"] == ["linux-x64"]


@pytest.mark.blender
def test_dev_zip_says_it_has_no_wheels(extension_zip):
    assert extension_zip.name == "{}-{}-dev-no-wheels.zip".format(MANIFEST["id"], MANIFEST["version"])


@pytest.mark.blender
def test_release_zip_works_in_a_blender_without_scipy_sklearn_h5py(linux_release_zip, synthetic_space, tmp_path):
    """As in a stock Blender: the add-on enables, imports its dependencies from the bundled wheels, edits."""
    import site

    zip_path, _ = linux_release_zip
    space = tmp_path / "space.npz"
    synthetic_space.save(space)
    blocker = tmp_path / "blocker"
    blocker.mkdir()
    (blocker / "sitecustomize.py").write_text(BLOCKER)
    script = tmp_path / "bpy_script.py"
    script.write_text(RELEASE_SCRIPT)
    env = blender_helpers.blender_env(tmp_path)
    env["PYTHONPATH"] = os.pathsep.join([str(blocker), env["PYTHONPATH"]])
    env["PM_BLOCKED_MODULES"] = ",".join(NOT_IN_BLENDER)
    env["PM_BLOCKED_SITE"] = os.pathsep.join([*site.getsitepackages(), site.getusersitepackages()])
    proc = subprocess.run([sys.executable, str(script), str(zip_path), str(space)], capture_output=True, text=True,
                          timeout=600, env=env, cwd=str(tmp_path))
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith(blender_helpers.RESULT_MARKER)]
    assert lines, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = json.loads(lines[-1][len(blender_helpers.RESULT_MARKER):])
    assert result["scipy_before_install"] is None, "the blocker let the test environment's scipy through"
    assert result["enabled"], proc.stderr[-3000:]
    assert result["from_wheels"] == {"scipy": True, "sklearn": True, "h5py": True}
    assert result["load"] == ["FINISHED"] and result["start"] == ["FINISHED"]
    assert result["lab_changed"] and result["pixels_changed"] > 1e-4, result
    assert "Traceback" not in proc.stdout + proc.stderr
