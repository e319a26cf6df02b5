# SPDX-License-Identifier: GPL-3.0-or-later
"""The "PM Lookup BRDF" node group (addon/nodes.py), through the real ``bpy`` wheel.

One fresh ``bpy`` subprocess loads the repository as the package ``perceptual_materials`` (as Blender
loads the extension, so ``addon.nodes`` imports the core relatively), bakes two analytic materials with
``core.bake.lobes``, and then: builds the group; rewrites the texture (the live-slider fast path, timed);
rebuilds the group in place for another lobe set; assigns it to a material and reverts; saves the .blend
and opens it again; and renders a 32 x 32 Cycles image of a sphere with the group at 16 samples. The
subprocess reports one JSON document; the tests below check one aspect each.
"""

from __future__ import annotations

import numpy as np
import pytest

import blender_helpers

pytestmark = pytest.mark.blender

SCRIPT = r'''
import importlib.util
import json
import math
import os
import sys
import time
import traceback

import bpy
import numpy as np

import blender_helpers as bh

repo, root = sys.argv[1], sys.argv[2]
result = {"blender": bpy.app.version_string, "errors": []}
step = "import"


def describe(group):
    """What the group is made of, as plain data."""
    # nodes.new("ShaderNodeBsdfGlossy") makes a node whose bl_idname is "ShaderNodeBsdfAnisotropic"
    # (the two were merged in 4.0 and the old Anisotropic name kept).
    glossy = [n for n in group.nodes if n.bl_idname in ("ShaderNodeBsdfGlossy", "ShaderNodeBsdfAnisotropic")]
    textures = [n for n in group.nodes if n.bl_idname == "ShaderNodeTexImage"]
    uvs = sorted((n for n in group.nodes if n.bl_idname == "ShaderNodeCombineXYZ"), key=lambda n: n.name)
    image = nodes.lut_image(group)
    return {
        "pointer": group.as_pointer(),
        "n_nodes": len(group.nodes),
        "node_types": sorted({n.bl_idname for n in group.nodes}),
        "n_diffuse": sum(n.bl_idname == "ShaderNodeBsdfDiffuse" for n in group.nodes),
        "glossy_distributions": sorted({n.distribution for n in glossy}),
        "glossy_roughness": sorted(n.inputs["Roughness"].default_value for n in glossy),
        "texture_settings": sorted({(n.interpolation, n.extension, n.image.name) for n in textures}),
        "u": [n.inputs["X"].default_value for n in uvs],
        "outputs": [(s.name, s.socket_type) for s in group.interface.items_tree if s.item_type == "SOCKET"],
        "image": None if image is None else {
            "name": image.name,
            "size": list(image.size),
            "is_float": image.is_float,
            "packed": image.packed_file is not None,
            "colorspace": image.colorspace_settings.name,
        },
    }


try:
    spec = importlib.util.spec_from_file_location(
        "perceptual_materials", os.path.join(repo, "__init__.py"), submodule_search_locations=[repo])
    package = importlib.util.module_from_spec(spec)
    sys.modules["perceptual_materials"] = package
    spec.loader.exec_module(package)
    from perceptual_materials.addon import nodes
    from perceptual_materials.core.brdf import analytic
    from perceptual_materials.core.bake.lobes import BakeBasis, fit
    from perceptual_materials.core.brdf.grid import merl_grid
    from perceptual_materials.core.bake.lut import lut_rgba

    step = "bake"
    grid = merl_grid()
    basis = BakeBasis(stride=199)
    small = BakeBasis(roughness=(0.1, 0.3, 0.6), stride=199)

    def bake(lobe, b=basis):
        return fit(lobe.evaluate(grid.wi[b.cells], grid.wo[b.cells]), b)

    plastic = bake(analytic.plastic((0.8, 0.25, 0.1), 0.02))
    gold = bake(analytic.Microfacet("ggx", 0.05, analytic.Conductor.metal("gold")))
    three = bake(analytic.plastic(0.5, 0.1), small)
    result["roughness"] = [float(r) for r in basis.roughness]

    step = "build"
    group = nodes.ensure_lut_node_group(plastic)
    result["built"] = describe(group)
    image = nodes.lut_image(group)
    result["pixels_match_bake"] = bool(np.array_equal(nodes.lut_pixels(image), lut_rgba(plastic)))

    step = "update"
    before = nodes.lut_pixels(image).copy()
    times = []
    for i in range(30):
        start = time.perf_counter()
        nodes.update_lut_image(image, gold if i % 2 == 0 else plastic)
        times.append(time.perf_counter() - start)
    nodes.update_lut_image(image, gold)
    after = nodes.lut_pixels(image)
    result["update"] = {
        "median_ms": 1e3 * float(np.median(times)),
        "changed": bool(not np.array_equal(before, after)),
        "matches_new_bake": bool(np.array_equal(after, lut_rgba(gold))),
        "still_packed": image.packed_file is not None,
    }

    step = "rebuild"
    same = nodes.ensure_lut_node_group(plastic)  # same lobe set: pixels only
    result["same_lobes"] = describe(same)
    other = nodes.ensure_lut_node_group(three)  # another lobe set: nodes rebuilt in place
    result["other_lobes"] = describe(other)
    group = nodes.ensure_lut_node_group(plastic)
    result["n_groups"] = len(bpy.data.node_groups)

    step = "assign"
    material = bpy.data.materials.new("PM Material")
    if material.node_tree is None:  # Blender 4.5: Principled BSDF + Material Output only on request
        material.use_nodes = True
    tree = material.node_tree
    output = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    surface = output.inputs["Surface"]
    result["before"] = surface.links[0].from_node.name
    nodes.assign_to_material(material, group)
    nodes.assign_to_material(material, group)  # twice: reuses the node, keeps the first record
    result["assigned"] = {
        "surface_from": surface.links[0].from_node.name,
        "group_of_node": surface.links[0].from_node.node_tree.name,
        "node_names": sorted(n.name for n in tree.nodes),
        "record": json.loads(material[nodes.PREVIOUS_LINK_PROPERTY]),
    }
    result["reverted"] = nodes.revert_material(material)
    result["after_revert"] = {
        "surface_from": surface.links[0].from_node.name if surface.is_linked else None,
        "node_names": sorted(n.name for n in tree.nodes),
        "has_record": nodes.PREVIOUS_LINK_PROPERTY in material,
        "revert_again": nodes.revert_material(material),
    }
    nodes.assign_to_material(material, group)

    step = "assign_without_output"
    bare = bpy.data.materials.new("PM Bare")
    if bare.node_tree is None:
        bare.use_nodes = True
    for n in [n for n in bare.node_tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"]:
        bare.node_tree.nodes.remove(n)
    before = sorted(n.name for n in bare.node_tree.nodes)
    nodes.assign_to_material(bare, group)
    added = json.loads(bare[nodes.PREVIOUS_LINK_PROPERTY])["added_output"]
    nodes.revert_material(bare)
    plain = bpy.data.materials.new("PM Plain")
    had_tree = plain.node_tree is not None  # Blender 4.5: no tree until asked for one
    nodes.assign_to_material(plain, group)
    nodes.revert_material(plain)
    result["without_output"] = {"added": added, "before": before, "after": sorted(n.name for n in bare.node_tree.nodes),
                                "had_tree": had_tree, "uses_nodes_after": None if had_tree else plain.use_nodes}

    step = "scene"
    scene = bpy.context.scene
    for obj in list(scene.objects):
        bpy.data.objects.remove(obj)
    bpy.ops.mesh.primitive_uv_sphere_add(segments=32, ring_count=16, radius=1.0)
    sphere = bpy.context.active_object
    bpy.ops.object.shade_smooth()
    sphere.data.materials.clear()
    sphere.data.materials.append(material)
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    camera.location = (0.0, -4.0, 0.0)
    camera.rotation_euler = (math.pi / 2, 0.0, 0.0)
    scene.collection.objects.link(camera)
    scene.camera = camera
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = 3.0
    sun.rotation_euler = (math.radians(50), 0.0, math.radians(30))
    scene.collection.objects.link(sun)
    world = scene.world or bpy.data.worlds.new("World")
    scene.world = world
    if world.node_tree is None:
        world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.5
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 16
    scene.cycles.use_denoising = False
    scene.render.resolution_x = scene.render.resolution_y = 32
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "OPEN_EXR"

    step = "save"
    blend = os.path.join(root, "lookup.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)

    step = "reopen"
    bpy.ops.wm.open_mainfile(filepath=blend)
    group = bpy.data.node_groups.get(nodes.GROUP_NAME)
    material = bpy.data.materials["PM Material"]
    surface = next(n for n in material.node_tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial").inputs["Surface"]
    pixels = None if group is None else nodes.lut_pixels(nodes.lut_image(group))
    result["reopened"] = {
        "group": None if group is None else describe(group),
        "pixels_match_bake": pixels is not None and bool(np.array_equal(pixels, lut_rgba(plastic))),
        "surface_from": surface.links[0].from_node.name if surface.is_linked else None,
    }

    step = "render"
    scene = bpy.context.scene
    scene.render.filepath = os.path.join(root, "render.exr")
    start = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    seconds = time.perf_counter() - start
    rendered = bpy.data.images.load(scene.render.filepath)
    w, h = rendered.size
    rgba = np.empty(w * h * 4, dtype=np.float32)
    rendered.pixels.foreach_get(rgba)
    rgba = rgba.reshape(h, w, 4)
    centre = rgba[h // 2 - 4 : h // 2 + 4, w // 2 - 4 : w // 2 + 4, :3]
    result["render"] = {
        "seconds": seconds,
        "size": [w, h],
        "finite": bool(np.all(np.isfinite(rgba))),
        "centre_mean": [float(v) for v in centre.reshape(-1, 3).mean(axis=0)],
        "max": float(rgba[..., :3].max()),
    }
    step = "done"
except Exception:
    result["errors"].append("{:s}: {:s}".format(step, traceback.format_exc()))
result["failed_step"] = None if step == "done" else step
bh.emit(result)
'''


@pytest.fixture(scope="module")
def run(bpy_available, tmp_path_factory):
    """Run the whole scenario once in a fresh bpy subprocess; return its JSON result."""
    root = tmp_path_factory.mktemp("bpy_nodes")
    result = blender_helpers.run_bpy_script(SCRIPT, root, str(blender_helpers.REPO_ROOT), str(root), timeout=150)
    if result["failed_step"] is not None or result["errors"]:
        pytest.fail("bpy scenario failed at step {!r}:\n{:s}\n--- stderr tail ---\n{:s}".format(
            result["failed_step"], "\n".join(result["errors"]), result["_stderr"][-3000:]), pytrace=False)
    return result


def test_group_has_one_diffuse_and_a_ggx_lobe_per_roughness(run):
    built = run["built"]
    assert built["n_diffuse"] == 1
    assert built["glossy_distributions"] == ["GGX"]  # not 5.0's default Multiscatter GGX
    np.testing.assert_allclose(built["glossy_roughness"], run["roughness"], rtol=1e-6)
    assert built["outputs"] == [["BSDF", "NodeSocketShader"]]
    assert "ShaderNodeNewGeometry" in built["node_types"] and "ShaderNodeAddShader" in built["node_types"]


def test_texture_is_sampled_at_column_centres_linearly_with_extend(run):
    built = run["built"]
    width = len(run["roughness"]) + 1
    np.testing.assert_allclose(built["u"], (np.arange(width) + 0.5) / width, rtol=1e-6)
    assert built["texture_settings"] == [["Linear", "EXTEND", built["image"]["name"]]]


def test_image_is_a_packed_float_non_colour_texture_holding_the_bake(run):
    image = run["built"]["image"]
    assert image["is_float"] and image["packed"] and image["colorspace"] == "Non-Color"
    assert image["size"] == [len(run["roughness"]) + 1, 16]
    assert run["pixels_match_bake"]


def test_update_rewrites_pixels_quickly(run):
    update = run["update"]
    assert update["changed"] and update["matches_new_bake"] and update["still_packed"]
    print("update_lut_image median: {:.3f} ms".format(update["median_ms"]))
    assert update["median_ms"] < 20


def test_group_is_rebuilt_in_place(run):
    built, same, other = run["built"], run["same_lobes"], run["other_lobes"]
    assert same["pointer"] == built["pointer"] and same["n_nodes"] == built["n_nodes"]
    assert other["pointer"] == built["pointer"]  # same datablock, so materials follow
    np.testing.assert_allclose(other["glossy_roughness"], [0.1, 0.3, 0.6], rtol=1e-6)
    assert other["image"]["size"] == [4, 16] and other["image"]["name"] == built["image"]["name"]
    assert run["n_groups"] == 1


def test_assign_keeps_the_users_nodes_and_revert_restores_them(run):
    assert run["before"] == "Principled BSDF"
    assigned = run["assigned"]
    assert assigned["surface_from"] == "PM Lookup BRDF" and assigned["group_of_node"] == "PM Lookup BRDF"
    assert "Principled BSDF" in assigned["node_names"]
    assert assigned["node_names"].count("PM Lookup BRDF") == 1
    assert assigned["record"]["link"] == {"node": "Principled BSDF", "socket": "BSDF"}
    assert run["reverted"] is True
    after = run["after_revert"]
    assert after["surface_from"] == "Principled BSDF" and "PM Lookup BRDF" not in after["node_names"]
    assert not after["has_record"] and after["revert_again"] is False


def test_revert_takes_away_the_output_and_the_node_tree_it_added(run):
    w = run["without_output"]
    # A Material Output added for the edit was once left behind; so was the node tree of a 4.x material.
    assert w["added"] is True and w["after"] == w["before"]
    assert w["had_tree"] or w["uses_nodes_after"] is False


def test_group_and_packed_image_survive_save_and_reopen(run):
    reopened = run["reopened"]
    assert reopened["group"] is not None
    assert reopened["group"]["image"]["packed"] and reopened["group"]["image"]["is_float"]
    assert reopened["pixels_match_bake"]
    assert reopened["surface_from"] == "PM Lookup BRDF"


def test_cycles_renders_the_group(run):
    render = run["render"]
    print("32 x 32 Cycles render, 16 samples: {:.2f} s, centre {}".format(render["seconds"], render["centre_mean"]))
    assert render["size"] == [32, 32] and render["finite"]
    centre = np.array(render["centre_mean"])
    assert centre.min() > 1e-3  # lit, not black
    assert centre[0] > centre[2]  # the baked plastic is orange: red over blue


# ---------------------------------------------------------------------------------------------
# End to end: Cycles renders what Bake.evaluate predicts

# The scene of addon/render_scene.py (sphere under the bundled courtyard HDRI, no lights, 1 bounce),
# rendered once per seed with a material whose surface is the LUT group read back from an EXR file,
# against core/render/reference.py's numpy render of Bake.evaluate. Only broad lobes (roughness 0.6, 0.9), so the
# numpy quadrature converges at a 32-row environment; the plastic's Fresnel makes the weights strongly
# view-dependent (glossy weight ~0.47 at grazing views, ~0.05 head-on), so a wrong v mapping would show:
# the view-independent control is 3-4 times further from Cycles than the bake is.
HDRI_NAME = "courtyard.exr"
E2E_SIZE = 48
E2E_SPP = 256
E2E_ROUGHNESS = (0.6, 0.9)

E2E_SCRIPT = r'''
import importlib.util
import os
import sys
import time
import traceback

import bpy
import numpy as np

import blender_helpers as bh

repo, out, lut_path, hdri_path, spp, size = sys.argv[1:7]
result = {"timings": {}}
try:
    spec = importlib.util.spec_from_file_location(
        "perceptual_materials", os.path.join(repo, "__init__.py"), submodule_search_locations=[repo])
    package = importlib.util.module_from_spec(spec)
    sys.modules["perceptual_materials"] = package
    spec.loader.exec_module(package)
    from perceptual_materials.addon import nodes
    from perceptual_materials.addon import render_scene as rs
    from perceptual_materials.core.bake.lut import read_lut

    scene = rs.build_scene(hdri_path, int(size), int(spp))
    material = bpy.data.materials.new("PM Baked")
    nodes.assign_to_material(material, nodes.ensure_lut_node_group(read_lut(lut_path)))
    rs.assign_material(rs.scene_object(scene), material)
    for seed in (0, 1):
        scene.cycles.seed = seed
        start = time.perf_counter()
        np.save(os.path.join(out, "baked_s%d.npy" % seed), rs.render_to_array(scene))
        result["timings"]["s%d" % seed] = time.perf_counter() - start
except Exception:
    result["error"] = traceback.format_exc()
bh.emit(result)
'''


@pytest.fixture(scope="module")
def end_to_end(bpy_available, tmp_path_factory):
    """The bake, its Cycles renders (two seeds) and numpy renders of the bake and of a control."""
    from core.brdf import analytic
    from core.render import hdri
    from core.render import reference as render
    from core.bake.lobes import Bake, BakeBasis, fit
    from core.brdf.grid import merl_grid
    from core.bake.lut import write_lut

    paths = [p for p in hdri.bundled_hdris() if p.name == HDRI_NAME]
    if not paths:
        pytest.skip(f"{HDRI_NAME} is not in the bpy wheel")
    g = merl_grid()
    basis = BakeBasis(roughness=E2E_ROUGHNESS, stride=199)
    bake = fit(analytic.plastic((0.7, 0.4, 0.2), 0.36).evaluate(g.wi[basis.cells], g.wo[basis.cells]), basis)
    root = tmp_path_factory.mktemp("bpy_nodes_e2e")
    write_lut(root / "lut.exr", bake)
    result = blender_helpers.run_bpy_script(
        E2E_SCRIPT, root, str(blender_helpers.REPO_ROOT), str(root), str(root / "lut.exr"), str(paths[0]),
        str(E2E_SPP), str(E2E_SIZE), timeout=150)
    assert "error" not in result, result["error"]
    env = hdri.read_exr(paths[0])
    camera = render.Camera(E2E_SIZE, E2E_SIZE)
    # The control: the same bake with its weights averaged over the bins (view-independent).
    flat = Bake(bake.roughness, bake.cos_theta_o, np.broadcast_to(bake.weights.mean(axis=0), bake.weights.shape),
                bake.relative_error)
    return {
        "timings": result["timings"],
        "cycles": [np.load(root / f"baked_s{seed}.npy") for seed in (0, 1)],
        "numpy": render.render(bake.evaluate, env, camera, lighting_height=32),
        "control": render.render(flat.evaluate, env, camera, lighting_height=32),
    }


def test_cycles_renders_what_the_bake_evaluates(end_to_end):
    from core.render import imagediff

    reference = end_to_end["numpy"]
    mask = imagediff.erode(reference.mask, 1)
    first, second = end_to_end["cycles"]

    def mean_de(a, b):
        return imagediff.summary(imagediff.ciede2000(a, b, mask), mask)["mean"]

    model = mean_de(reference.image, first)
    floor = mean_de(first, second)
    control = mean_de(end_to_end["control"].image, first)
    ratio = first[mask].mean(0) / reference.image[mask].mean(0)
    print("Cycles (LUT group) vs numpy (Bake.evaluate): mean CIEDE2000 %.3f, seed-to-seed %.3f, "
          "vs view-independent control %.3f; radiance ratio %s; Cycles %s s"
          % (model, floor, control, np.round(ratio, 4), {k: round(v, 2) for k, v in end_to_end["timings"].items()}))
    assert model <= 1.0
    assert model < 0.85 * floor  # within Cycles' own noise: no systematic difference
    np.testing.assert_allclose(ratio, 1.0, atol=0.01)
    assert control > 2 * model  # the comparison sees the view dependence
