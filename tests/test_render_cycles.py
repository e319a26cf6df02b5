# SPDX-License-Identifier: GPL-3.0-or-later
"""The numpy reference renderer against Cycles, through the real ``bpy`` wheel.

One ``bpy`` subprocess (module fixture) builds the scenes of ``addon/render_scene.py`` and renders:

- mirror balls (Glossy roughness 0, 1 sample: a delta BSDF, so noise-free) under a
  *direction-coded* environment, RGB = (1 + d) / 2, with an orthographic and a perspective camera at
  a non-square resolution, and a tilted mirror plane: every pixel then spells out the world
  direction Cycles looked up, on the object (reflection) and around it (camera rays hitting the
  world). This pins down the world mapping (azimuth origin, mirror, poles), the camera
  (orientation, scale, field of view, aspect) and the plane's placement;
- a sphere under the bundled courtyard HDRI at 96 x 96, 256 samples, denoising off: Glossy GGX
  (single-scatter) at roughness 0.3 and 0.6, and Diffuse, each twice with two seeds (the noise floor).

The pytest side renders the same scenes with ``core.render.reference`` and compares. Thresholds: mean
CIEDE2000 <= 1 over the sphere (one pixel in from the silhouette); the seed-to-seed difference is
the noise floor, and numpy-vs-Cycles must stay below it (a render compared with the exact image
shows ~1/sqrt(2) of the seed-to-seed difference when nothing but noise separates them).
Set ``PM_CONTACT_SHEET=/path/sheet.png`` to save the renders and error maps side by side.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

import blender_helpers
from core.brdf import analytic
from core.render import hdri
from core.render import imagediff
from core.render import reference as render

pytestmark = pytest.mark.blender

HDRI_NAME = "courtyard.exr"  # no sun: a moderate dynamic range keeps 256-sample noise low
SPP = 256
SIZE = 96
GLOSSY_COLOR = (0.9, 0.6, 0.3)
DIFFUSE_COLOR = (0.8, 0.5, 0.3)
MIRROR_CAMERAS = {
    "ortho": render.Camera(48, 40, projection="ORTHO"),
    "persp": render.Camera(48, 40, projection="PERSP", fov=math.radians(60.0)),
    "plane": render.Camera(48, 40, projection="PERSP", fov=math.radians(60.0)),
}
PLANE = {"shape": "plane", "plane_tilt": math.radians(30.0), "plane_size": 1.6}
# Quadrature heights (rows of the box-filtered HDRI) that converge each lobe (see core/render/reference.py).
LIGHTING_HEIGHT = {"ggx03": 64, "ggx06": 32, "lambert": 32}
LOBES = tuple(LIGHTING_HEIGHT)

SCRIPT = r'''
import importlib.util
import math
import sys
import time
import traceback
from pathlib import Path

import bpy

import blender_helpers as bh

repo, out, dircode, hdri_path, spp, size = sys.argv[1:7]
result = {"blender": bpy.app.version_string, "timings": {}, "settings": {}}
try:
    # Load the repository as the package Blender would (so addon/ can import ..core).
    spec = importlib.util.spec_from_file_location(
        "perceptual_materials", Path(repo) / "__init__.py", submodule_search_locations=[repo])
    package = importlib.util.module_from_spec(spec)
    sys.modules["perceptual_materials"] = package
    spec.loader.exec_module(package)
    import numpy as np
    from perceptual_materials.addon import render_scene as rs
    from perceptual_materials.core.render.reference import Camera

    def timed_render(name, scene):
        start = time.perf_counter()
        np.save(Path(out) / (name + ".npy"), rs.render_to_array(scene))
        result["timings"][name] = time.perf_counter() - start

    start = time.perf_counter()
    for proj, fov in (("ORTHO", 60.0), ("PERSP", 60.0)):
        camera = Camera(48, 40, projection=proj, fov=math.radians(fov))
        scene = rs.build_scene(dircode, camera=camera, samples=1)
        rs.assign_material(rs.scene_object(scene), rs.glossy_material(0.0))
        timed_render("mirror_" + proj.lower(), scene)
    # A tilted mirror plane: the plane's placement, orientation and size.
    scene = rs.build_scene(dircode, camera=Camera(48, 40, projection="PERSP", fov=math.radians(60.0)), samples=1,
                           shape="plane", plane_tilt=math.radians(30.0), plane_size=1.6)
    rs.assign_material(rs.scene_object(scene), rs.glossy_material(0.0))
    timed_render("mirror_plane", scene)

    scene = rs.build_scene(hdri_path, int(size), int(spp))
    obj = rs.scene_object(scene)
    materials = {
        "ggx03": rs.glossy_material(0.3, (0.9, 0.6, 0.3)),
        "ggx06": rs.glossy_material(0.6, (0.9, 0.6, 0.3)),
        "lambert": rs.diffuse_material((0.8, 0.5, 0.3)),
    }
    for name, material in materials.items():
        rs.assign_material(obj, material)
        for seed in (0, 1):  # two seeds: their difference is the noise floor
            scene.cycles.seed = seed
            timed_render("%s_s%d" % (name, seed), scene)
    result["timings"]["total"] = time.perf_counter() - start
    # Blender's own EXR loader (the fallback without OpenEXR) must read what OpenEXR reads.
    from perceptual_materials.core.render import hdri
    result["loader_max_difference"] = float(np.abs(rs.read_exr_with_blender(hdri_path) - hdri.read_exr(hdri_path)).max())

    glossy = [n for n in bpy.data.materials["PM Glossy GGX 0.3"].node_tree.nodes if n.type == "BSDF_GLOSSY"][0]
    result["settings"] = {
        "engine": scene.render.engine,
        "device": scene.cycles.device,
        "view_transform": scene.view_settings.view_transform,
        "look": scene.view_settings.look,
        "exposure": scene.view_settings.exposure,
        "film_transparent": scene.render.film_transparent,
        "denoising": scene.cycles.use_denoising,
        "samples": scene.cycles.samples,
        "distribution": glossy.distribution,
        "max_bounces": scene.cycles.max_bounces,
        "lights": sum(o.type == "LIGHT" for o in scene.objects),
    }
except Exception:
    result["error"] = traceback.format_exc()
bh.emit(result)
'''


@pytest.fixture(scope="module")
def cycles(bpy_available, tmp_path_factory) -> dict:
    """Run the Blender script once; return its result with the renders loaded as arrays."""
    paths = [p for p in hdri.bundled_hdris() if p.name == HDRI_NAME]
    if not paths:
        pytest.skip(f"{HDRI_NAME} is not in the bpy wheel")
    root = tmp_path_factory.mktemp("cycles_render")
    dircode = root / "dircode.exr"
    hdri.write_exr(dircode, direction_env(256).astype(np.float32))
    result = blender_helpers.run_bpy_script(
        SCRIPT, root, str(blender_helpers.REPO_ROOT), str(root), str(dircode), str(paths[0]), str(SPP), str(SIZE),
        timeout=600.0,
    )
    assert "error" not in result, result["error"]
    result["images"] = {p.stem: np.load(p) for p in root.glob("*.npy")}
    result["hdri"] = hdri.read_exr(paths[0])
    return result


@pytest.fixture(scope="module")
def references(cycles) -> dict:
    """The numpy renders of the HDRI scenes, keyed like the Cycles ones."""
    env = cycles["hdri"]
    camera = render.Camera(SIZE, SIZE)
    lobes = {
        "ggx03": analytic.Microfacet("ggx", 0.3**2, analytic.Constant(GLOSSY_COLOR)),
        "ggx06": analytic.Microfacet("ggx", 0.6**2, analytic.Constant(GLOSSY_COLOR)),
        "lambert": analytic.Lambertian(DIFFUSE_COLOR),
    }
    return {key: render.render(lobe, env, camera, lighting_height=LIGHTING_HEIGHT[key]) for key, lobe in lobes.items()}


def direction_env(height: int) -> np.ndarray:
    return 0.5 + 0.5 * hdri.pixel_directions(height, 2 * height)


def decode(image: np.ndarray) -> np.ndarray:
    d = np.asarray(image, dtype=np.float64) * 2.0 - 1.0
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


def test_scene_settings(cycles):
    print("Cycles wall times (s):", {k: round(v, 2) for k, v in cycles["timings"].items()})
    assert cycles["blender"].startswith(("5.0", "4.5"))
    assert cycles["settings"] == {
        "engine": "CYCLES", "device": "CPU", "view_transform": "Standard", "look": "None", "exposure": 0.0,
        "film_transparent": False, "denoising": False, "samples": SPP, "distribution": "GGX",
        "max_bounces": 1, "lights": 0,
    }
    assert cycles["loader_max_difference"] == 0.0


@pytest.mark.parametrize("camera_name", sorted(MIRROR_CAMERAS))
def test_world_mapping_and_camera_match_cycles(cycles, camera_name):
    """Every pixel of a Cycles mirror ball (or plane) decodes to the direction numpy predicts."""
    camera = MIRROR_CAMERAS[camera_name]
    shape = PLANE if camera_name == "plane" else {}
    seen = decode(cycles["images"]["mirror_" + camera_name])
    env = direction_env(256)
    predicted = decode(render.render_mirror(env, camera, **shape).image)
    mask, _, _ = render.trace(camera, **shape)
    ball, sky = imagediff.erode(mask, 2), imagediff.erode(~mask, 2)
    err = angle_deg(seen, predicted)
    print(camera_name, "direction error (deg) on the object: median %.4f p99 %.3f; world: median %.4f max %.3f" % (
        np.median(err[ball]), np.percentile(err[ball], 99), np.median(err[sky]), err[sky].max()))
    assert np.median(err[ball]) < 0.05 and np.percentile(err[ball], 99) < 0.5, (np.median(err[ball]), err[ball].max())
    assert np.median(err[sky]) < 0.05 and err[sky].max() < 0.5
    # The test discriminates: a mirror-imaged (u -> 1 - u) or half-turned map is far off.
    for wrong in (env[:, ::-1], np.roll(env, env.shape[1] // 2, axis=1)):
        assert np.median(angle_deg(seen, decode(render.render_mirror(wrong, camera, **shape).image))[ball]) > 10.0


def compare(reference: render.Render, image: np.ndarray) -> dict:
    mask = imagediff.erode(reference.mask, 1)
    stats = imagediff.summary(imagediff.ciede2000(reference.image, image, mask), mask)
    stats["ratio"] = (image[mask].mean(0) / reference.image[mask].mean(0)).tolist()
    return stats


def noise_floor(cycles, key: str, mask: np.ndarray) -> dict:
    first, second = cycles["images"][key + "_s0"], cycles["images"][key + "_s1"]
    return imagediff.summary(imagediff.ciede2000(first, second, mask))


@pytest.mark.parametrize("key", LOBES)
def test_analytic_lobes_match_cycles(cycles, references, key):
    """GGX (Microfacet with Constant Fresnel, alpha = r^2) vs Glossy GGX; Lambertian vs Diffuse."""
    stats = compare(references[key], cycles["images"][key + "_s0"])
    print(key, "numpy vs Cycles:", {k: np.round(v, 4) for k, v in stats.items()})
    assert stats["mean"] <= 1.0
    np.testing.assert_allclose(stats["ratio"], 1.0, atol=0.01)  # mean radiance per channel within 1 %


@pytest.mark.parametrize("key", LOBES)
def test_numpy_vs_cycles_is_within_the_noise(cycles, references, key):
    """Beyond the fixed threshold: the discrepancy is what Cycles' noise alone gives, no systematic part."""
    mask = imagediff.erode(references[key].mask, 1)
    floor = noise_floor(cycles, key, mask)
    print(key, "seed-to-seed CIEDE2000 at %d spp:" % SPP, {k: np.round(v, 3) for k, v in floor.items()})
    assert floor["mean"] < 1.0  # so that the threshold of 1 can tell a mismatch from noise
    first, second = cycles["images"][key + "_s0"], cycles["images"][key + "_s1"]
    model = compare(references[key], first)["mean"]
    averaged = compare(references[key], 0.5 * (first + second))["mean"]
    assert model < 0.85 * floor["mean"]  # noise alone gives ~1/sqrt(2) = 0.71 of the floor
    assert averaged < 0.85 * model  # twice the samples -> closer to the reference: the error is noise


def test_contact_sheet_of_the_comparison(cycles, references, tmp_path):
    """numpy, Cycles and their CIEDE2000 map per lobe; kept at $PM_CONTACT_SHEET when that is set."""
    rows, labels = [], []
    for key in LOBES:
        ref = references[key]
        img = cycles["images"][key + "_s0"]
        de = imagediff.ciede2000(ref.image, img, imagediff.erode(ref.mask, 1))
        rows.append([ref.image, img, imagediff.error_map_image(de, vmax=3.0)])
        labels.append([f"numpy {key}", f"Cycles {SPP} spp", f"CIEDE2000 mean {np.nanmean(de):.2f}"])
    path = Path(os.environ.get("PM_CONTACT_SHEET") or tmp_path / "sheet.png")
    imagediff.contact_sheet(rows, labels, path, title=f"{HDRI_NAME}, {SIZE}x{SIZE}")
    assert path.read_bytes()[:4] == b"\x89PNG"
