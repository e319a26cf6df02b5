# SPDX-License-Identifier: GPL-3.0-or-later
"""The headless main job (``tools/demo_blender.py``), reduced: 2 steps, 48 x 48 pixels, 8 samples.

One run per module, in a fresh ``bpy`` subprocess: it installs the session's extension zip (the
``extension_zip`` fixture) into a temporary user repository, edits the synthetic control space
(conftest's ``synthetic_space``, saved to a file, so the run takes seconds rather than the minute the
default space needs), bakes, renders with Cycles and writes the figures and the report. The tests
check one output each.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import blender_helpers

pytestmark = pytest.mark.blender

STEPS, SIZE, SAMPLES = 2, 48, 8
MATERIAL, TARGET = "m00", 0.3  # m00 starts near 0.97 metallic: a big move, so the renders must differ


@pytest.fixture(scope="module")
def demo(extension_zip, synthetic_space, tmp_path_factory) -> dict:
    """Run the reduced demo once; return its report, output folder and console output."""
    root = tmp_path_factory.mktemp("demo_blender")
    space_path = root / "space.npz"
    synthetic_space.save(space_path)
    out = root / "out"
    cmd = [sys.executable, str(blender_helpers.REPO_ROOT / "tools" / "demo_blender.py"),
           "--out", str(out), "--cache", str(root / "cache"), "--space", str(space_path),
           "--material", MATERIAL, "--target", str(TARGET), "--steps", str(STEPS),
           "--resolution", str(SIZE), "--samples", str(SAMPLES), "--zip", str(extension_zip)]
    # blender_env keeps HOME and the XDG folders (thumbnails) inside the test's folder too.
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=blender_helpers.blender_env(root),
                          cwd=str(root))
    if proc.returncode != 0:
        pytest.fail(f"demo failed (exit code {proc.returncode}):\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}",
                    pytrace=False)
    report = json.loads((out / "report.json").read_text())
    return {"report": report, "out": out, "stdout": proc.stdout, "stderr": proc.stderr}


def test_runs_through_the_installed_extension(demo):
    assert "enabled bl_ext.pm_demo.perceptual_materials" in demo["stdout"]
    assert "demo: m00 made less metallic-like, in 1 slider step (2 states)" in demo["stdout"]  # about 0.97 to 0.3


DEMO = str(blender_helpers.REPO_ROOT / "tools" / "demo_blender.py")


@pytest.mark.parametrize("args, message", [
    (["--target", "1.5"], "--target 1.5: must be a number between 0 and 1"),
    (["--target", "nan"], "--target nan: must be a number between 0 and 1"),
    (["--steps", "1"], "--steps 1: must be an integer between 2 and 100"),
    (["--samples", "0"], "--samples 0: must be an integer between 1 and 65536"),
    (["--resolution", "0"], "--resolution 0: must be an integer between 8 and 4096"),
    (["--space", "no-such.npz"], "--space no-such.npz: no such file; or name 'default' or 'human'"),
    (["--zip", "no-such.zip"], "--zip no-such.zip: no such file"),
    (["--hdri", "no-such"], "no HDRI 'no-such': give an EXR path or a bundled name ("),
])
def test_bad_settings_end_in_one_line_before_blender_starts(tmp_path, args, message):
    proc = subprocess.run([sys.executable, DEMO, "--out", str(tmp_path / "out"), "--cache", str(tmp_path / "cache"),
                           *args], capture_output=True, text=True, timeout=120, cwd=str(tmp_path))
    lines = proc.stderr.splitlines()
    assert proc.returncode == 1 and len(lines) == 1 and lines[0].startswith(f"error: {message}"), proc.stderr
    assert "installing" not in proc.stdout  # Blender was never started
    assert not (tmp_path / "out").exists()


def test_names_the_space_lacks_end_in_one_line(extension_zip, synthetic_space, tmp_path):
    space_path = tmp_path / "space.npz"
    synthetic_space.save(space_path)
    base = [sys.executable, DEMO, "--out", str(tmp_path / "out"), "--cache", str(tmp_path / "cache"),
            "--space", str(space_path), "--zip", str(extension_zip)]
    for extra, message in ((["--material", "nosuch"], "error: --material: no material 'nosuch' in this space's "
                                                       "library of 30"),
                           (["--attribute", "shiny"], "error: --attribute 'shiny': not an attribute of this space")):
        proc = subprocess.run(base + extra, capture_output=True, text=True, timeout=600, cwd=str(tmp_path),
                              env=blender_helpers.blender_env(tmp_path))
        assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
        assert "Traceback" not in proc.stderr and proc.stderr.strip().splitlines()[-1].startswith(message), proc.stderr


def test_report_is_versioned_and_labels_the_space(demo):
    report = demo["report"]
    assert report["kind"] == "perceptual-materials/fig1-demo"
    assert report["format_version"] == 1
    assert report["space"]["scores"] == "predicted"
    assert "not rated by people" in report["space"]["label"]
    assert report["space"]["source"] == "file"
    assert report["material"] == MATERIAL and report["attribute"] == "metallic"
    assert report["title"] == f"{MATERIAL} made less metallic-like"  # it lowered metallic
    assert report["render"]["engine"] == "CYCLES"
    assert report["render"]["resolution"] == [SIZE, SIZE] and report["render"]["samples"] == SAMPLES


def test_every_step_reports_all_attributes_and_flags(demo):
    report = demo["report"]
    steps = report["steps"]
    assert [s["index"] for s in steps] == list(range(STEPS))
    assert len(report["attributes"]) == 14
    for step in steps:
        assert list(step["attributes"]) == report["attributes"]
        assert all(-0.05 <= v <= 1.05 for v in step["attributes"].values())  # the sliders' scale
        assert isinstance(step["reached"], bool) and isinstance(step["at_boundary"], bool)
        assert len(step["x"]) == 5 and np.asarray(step["lab"]).shape == (5, 3)
        assert step["timings_s"]["render_s"] > 0
    assert steps[0]["target"] == pytest.approx(steps[0]["attributes"]["metallic"])
    assert steps[-1]["target"] == pytest.approx(TARGET)
    if steps[-1]["reached"]:
        assert steps[-1]["attributes"]["metallic"] == pytest.approx(TARGET, abs=0.02)
    assert set(report["timings_s"]) >= {"space_s", "edits_s", "bake_and_render_s", "plots_s", "total_s"}


def test_outputs_exist_and_are_pngs(demo):
    from matplotlib.image import imread

    out = demo["out"]
    for name in demo["report"]["files"]:
        path = out / name
        assert path.is_file(), name
        if name.endswith(".png"):
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    for name in ("contact_sheet.png", "path.png"):
        height, width = imread(out / name).shape[:2]
        assert width >= 600 and height >= 300, (name, width, height)
    for step in demo["report"]["steps"]:
        assert imread(out / step["render"]).shape[:2] == (SIZE, SIZE)


def test_renders_show_the_edit(demo):
    """The sphere is lit (not black) and the edit changes how it looks."""
    from matplotlib.image import imread

    images = [imread(demo["out"] / s["render"])[..., :3] for s in demo["report"]["steps"]]
    centre = slice(SIZE // 4, 3 * SIZE // 4)
    for image in images:
        assert image[centre, centre].mean() > 0.05
    assert np.abs(images[0] - images[-1])[centre, centre].mean() > 0.02
