# SPDX-License-Identifier: GPL-3.0-or-later
"""Starting from the artist's own material, end to end through the real ``bpy`` wheel.

One ``bpy`` subprocess installs the development zip, makes "My Red" (a red Principled BSDF with a
Value node driving its roughness) and "My Wood" (an image texture in Base Color), chooses the small
synthetic control space from a file, and then, as an artist would: checks that choosing the space
changed nothing, starts from the material, drags a slider, resets, reverts, and tries the explicit
library and file starts. The node trees are compared as plain data (nodes, their input values and
links) before and after.
"""

from __future__ import annotations

import numpy as np
import pytest

import blender_helpers
from core.brdf.merl import write_binary

pytestmark = pytest.mark.blender

SCRIPT = r'''
import sys
import traceback

import bpy
import numpy as np

import blender_helpers as bh

zip_path, space_path, root = sys.argv[1:4]
recorder = bh.Steps()
result, step = recorder.result, recorder.step


def tree(material):
    """The node tree as plain data: nodes (type, inputs' values and links) and links."""
    out = {}
    for node in material.node_tree.nodes:
        inputs = {}
        for s in node.inputs:
            value = getattr(s, "default_value", None)
            inputs[s.identifier] = [round(float(v), 6) for v in value] if hasattr(value, "__len__") else (
                None if value is None else round(float(value), 6))
        out[node.name] = {"type": node.bl_idname, "inputs": inputs}
    links = sorted([l.from_node.name, l.from_socket.identifier, l.to_node.name, l.to_socket.identifier]
                   for l in material.node_tree.links)
    return {"nodes": out, "links": links}


def surface_from(material):
    out = next(n for n in material.node_tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial" and n.is_active_output)
    s = out.inputs["Surface"]
    return s.links[0].from_node.name if s.is_linked else None


def state(material):
    p = material.perceptual
    return {"source": p.source, "status": p.status, "applied": p.applied, "lab": [round(v, 4) for v in p.lab],
            "glossy": p.glossy, "surface_from": surface_from(material)}


def make(name):
    m = bpy.data.materials.new(name)
    if m.node_tree is None:  # Blender 4.5
        m.use_nodes = True
    bsdf = next(n for n in m.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    return m, bsdf


def activate(material):
    obj = bpy.data.objects.new("Obj " + material.name, bpy.data.meshes.new("Mesh " + material.name))
    obj.data.materials.append(material)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj


try:
    module = bh.install_extension(zip_path, repo_module="pm_start")
    addon = sys.modules[module + ".addon"]
    live, start = addon.live, addon.start
    red, bsdf = make("My Red")
    bsdf.inputs["Base Color"].default_value = (0.6, 0.03, 0.03, 1.0)
    value = red.node_tree.nodes.new("ShaderNodeValue")
    value.name = "Rough Value"
    value.outputs[0].default_value = 0.3
    red.node_tree.links.new(value.outputs[0], bsdf.inputs["Roughness"])
    activate(red)
    original = tree(red)
except Exception:
    result["errors"]["setup"] = traceback.format_exc()
    bh.emit(result)
    raise SystemExit(0)



@step("bind")
def _():
    returned = bpy.ops.appearance.load_space(filepath=space_path)
    return {"returned": sorted(returned), "state": state(red), "tree_unchanged": tree(red) == original,
            "panel": bh.draw_panel(bpy.types.APPEARANCE_PT_main, bpy.context)}


@step("waiting")
def _():
    # Bound to a space, no start chosen yet: a slider moved meanwhile, and Reset.
    red.perceptual.glossy = min(1.0, red.perceptual.glossy + 0.1)
    live.flush()
    moved = state(red)
    try:
        bpy.ops.appearance.reset()
        reset = "FINISHED"
    except RuntimeError as exc:  # an operator's ERROR report, in background mode
        reset = str(exc)
    return {"moved": moved, "reset": reset, "tree_unchanged": tree(red) == original}


@step("start")
def _():
    returned = bpy.ops.appearance.start_from_material()
    s = state(red)
    preview = start.comparison_preview(red)
    return {"returned": sorted(returned), "state": s, "preview": None if preview is None else list(preview.image_size),
            "user_nodes_kept": all(n in red.node_tree.nodes for n in original["nodes"]),
            "panel": bh.draw_panel(bpy.types.APPEARANCE_PT_main, bpy.context)}


@step("slider")
def _():
    p = red.perceptual
    before = state(red)
    p.glossy = min(1.0, p.glossy + 0.2)
    live.flush()
    return {"before": before, "after": state(red)}


@step("same_space_again")
def _():
    # The space the edit is made in, loaded again (as pressing its button again): the own start stays.
    before = state(red)
    returned = bpy.ops.appearance.load_space(filepath=space_path)
    return {"returned": sorted(returned), "before": before, "after": state(red)}


@step("own_preset")
def _():
    import json
    edited = state(red)
    saved = bpy.ops.appearance.save_preset(name="My Red Glossy", description="from my own material")
    path = addon.operators.user_presets_dir() / "my-red-glossy.json"
    data = json.loads(path.read_text())
    menu = [kw.get("text") for _, m, args, kw in bh.draw_panel(bpy.types.APPEARANCE_MT_presets, bpy.context)
            if m == "operator" and list(args) == ["appearance.load_preset"]]
    bpy.ops.appearance.choose_source(source="m03")  # somewhere else, then the preset back
    elsewhere = state(red)
    loaded = bpy.ops.appearance.load_preset(filepath=str(path))
    applied = state(red)
    red.perceptual.glossy = max(0.0, red.perceptual.glossy - 0.3)
    live.flush()
    return {"saved": sorted(saved), "format_version": data["format_version"], "start_lab": data["start"]["lab"],
            "source": data["source"], "menu": menu, "elsewhere": elsewhere, "loaded": sorted(loaded),
            "applied": applied, "edited": edited, "moved": state(red)}


@step("preset_after_space_changed")
def _():
    props = red.perceptual
    kept = props.space_fingerprint
    props.space_fingerprint = "a space whose contents changed since"
    try:
        bpy.ops.appearance.save_preset(name="Stale", description="")
        outcome = "FINISHED"
    except RuntimeError as exc:  # an operator's ERROR report, in background mode
        outcome = str(exc)
    finally:
        props.space_fingerprint = kept
    return {"outcome": outcome, "written": (addon.operators.user_presets_dir() / "stale.json").exists()}


@step("reset")
def _():
    started = result["steps"]["start"]["state"]
    returned = bpy.ops.appearance.reset()
    return {"returned": sorted(returned), "lab_back": state(red)["lab"] == started["lab"], "state": state(red)}


@step("revert")
def _():
    returned = bpy.ops.appearance.revert()
    return {"returned": sorted(returned), "tree_identical": tree(red) == original, "state": state(red)}


@step("texture")
def _():
    wood, wood_bsdf = make("My Wood")
    image = bpy.data.images.new("wood", 4, 4, float_buffer=True)
    image.pixels.foreach_set(np.tile([0.4, 0.2, 0.1, 1.0], 16).astype(np.float32))
    tex = wood.node_tree.nodes.new("ShaderNodeTexImage")
    tex.image = image
    wood.node_tree.links.new(tex.outputs["Color"], wood_bsdf.inputs["Base Color"])
    noise = wood.node_tree.nodes.new("ShaderNodeTexNoise")
    wood.node_tree.links.new(noise.outputs["Fac"], wood_bsdf.inputs["Metallic"])
    values, notes = start.read_principled(wood)
    with bpy.context.temp_override(material=wood):
        bpy.ops.appearance.load_space(filepath=space_path)
        returned = bpy.ops.appearance.start_from_material()
    return {"values": values, "notes": notes, "returned": sorted(returned), "status": wood.perceptual.status}


@step("explicit_choices")
def _():
    library = bpy.ops.appearance.choose_source(source="m03")
    after_library = state(red)
    missing = None
    try:
        bpy.ops.appearance.start_from_file(filepath=root + "/no-such.binary")
    except RuntimeError as exc:
        missing = str(exc)
    black = None
    try:  # a valid MERL file whose every sample is 0 (written by the fixture): no material to start from
        bpy.ops.appearance.start_from_file(filepath=root + "/black.binary")
    except RuntimeError as exc:
        black = str(exc)
    after_black = state(red)
    other, _ = make("My Glass")
    glass = other.node_tree.nodes.new("ShaderNodeBsdfGlass")
    out = next(n for n in other.node_tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    other.node_tree.links.new(glass.outputs[0], out.inputs["Surface"])
    try:
        start.read_principled(other)
        not_principled = None
    except ValueError as exc:
        not_principled = str(exc)
    return {"library": sorted(library), "after_library": after_library, "missing_file": missing,
            "black_file": black, "after_black": after_black, "not_principled": not_principled}


@step("revert_after_deleting_the_shader")
def _():
    import types
    blue, blue_bsdf = make("My Blue")
    activate(blue)
    bpy.ops.appearance.load_space(filepath=space_path)
    bpy.ops.appearance.start_from_material()
    blue.node_tree.nodes.remove(blue_bsdf)  # the artist deletes their own shader while the edit shows
    reports = []
    stand_in = types.SimpleNamespace(report=lambda kind, message: reports.append([sorted(kind)[0], message]))
    returned = bpy.types.APPEARANCE_OT_revert.execute(stand_in, bpy.context)
    return {"returned": sorted(returned), "reports": reports, "surface_from": surface_from(blue)}


@step("principled_without_output")
def _():
    loose, _ = make("My Loose")  # a Principled BSDF that feeds no Material Output
    for n in [n for n in loose.node_tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"]:
        loose.node_tree.nodes.remove(n)
    activate(loose)
    untouched = tree(loose)
    bpy.ops.appearance.load_space(filepath=space_path)
    waiting = {"source": loose.perceptual.source, "status": loose.perceptual.status,
               "tree_unchanged": tree(loose) == untouched}
    returned = bpy.ops.appearance.start_from_material()
    return {"waiting": waiting, "returned": sorted(returned), "source": loose.perceptual.source}


@step("another_space_after_an_own_start")
def _():
    green, green_bsdf = make("My Green")
    green_bsdf.inputs["Base Color"].default_value = (0.05, 0.5, 0.1, 1.0)
    activate(green)
    bpy.ops.appearance.load_space(filepath=space_path)
    untouched = tree(green)
    bpy.ops.appearance.start_from_material()
    started = state(green)
    bpy.ops.appearance.load_space(filepath=root + "/other-space.npz")  # another space: the start means nothing there
    return {"started": started, "after": state(green), "tree_restored": tree(green) == untouched}


bh.emit(result)
'''


@pytest.fixture(scope="module")
def run(extension_zip, synthetic_space, custom_space, tmp_path_factory):
    root = tmp_path_factory.mktemp("bpy_start")
    space = root / "synthetic-space.npz"
    synthetic_space.save(space)
    custom_space.save(root / "other-space.npz")  # another study's space on the same library: another fingerprint
    write_binary(root / "black.binary", np.zeros((90, 90, 180, 3)))
    result = blender_helpers.run_bpy_script(SCRIPT, root, str(extension_zip), str(space), str(root), timeout=300)
    if "setup" in result["errors"]:
        pytest.fail("setup failed:\n" + result["errors"]["setup"] + result["_stderr"][-3000:], pytrace=False)
    return result


steps = blender_helpers.step_outcome


def operators(calls):
    return [args[0] for _, m, args, _ in calls if m == "operator"]


def test_choosing_a_space_changes_nothing_and_offers_this_material_first(run):
    b = steps(run, "bind")
    assert b["returned"] == ["FINISHED"]
    assert b["tree_unchanged"] and b["state"]["surface_from"] == "Principled BSDF"
    assert b["state"]["source"] == "" and not b["state"]["applied"]
    assert "Choose a start" in b["state"]["status"]
    ops = operators(b["panel"])
    assert {"appearance.start_from_material", "appearance.choose_source", "appearance.start_from_file"} <= set(ops)


def test_waiting_for_a_start_a_slider_or_reset_says_so_and_changes_nothing(run):
    w = steps(run, "waiting")
    # The missing stored Lab of a material with no edit yet was once reported as damage.
    assert "Choose a start" in w["moved"]["status"] and "stored" not in w["moved"]["status"]
    assert "No start chosen yet" in w["reset"] and w["tree_unchanged"] and w["moved"]["source"] == ""


def test_start_from_this_material_reports_the_match_and_what_it_used(run):
    s = steps(run, "start")
    assert s["returned"] == ["FINISHED"]
    state = s["state"]
    assert state["source"] == "My Red (its Principled BSDF)" and state["applied"]
    assert state["surface_from"] == "PM Lookup BRDF" and s["user_nodes_kept"]
    assert "start matches your material within \N{GREEK CAPITAL LETTER DELTA}E" in state["status"]
    assert "Roughness: used the value of node 'Rough Value'" in state["status"]
    assert s["preview"] == [66, 32]  # before | gap | after, 32 x 32 each


def test_a_slider_moves_the_material_from_its_own_start(run):
    s = steps(run, "slider")
    assert s["before"]["lab"] == steps(run, "start")["state"]["lab"]  # the edit began at the user's material
    assert s["after"]["lab"] != s["before"]["lab"]


def test_choosing_the_space_the_edit_is_in_again_keeps_the_own_start(run):
    s = steps(run, "same_space_again")
    assert s["returned"] == ["FINISHED"]
    # It once started again from the library's first material, losing the start from the material.
    assert s["after"] == s["before"] and s["after"]["source"] == "My Red (its Principled BSDF)"


def test_an_edit_of_an_own_start_saves_as_a_preset_that_brings_it_back(run):
    o = steps(run, "own_preset")
    assert o["saved"] == ["FINISHED"] and o["format_version"] == 2
    assert o["source"] == "My Red (its Principled BSDF)" and "My Red Glossy (predicted)" in o["menu"]
    start = steps(run, "start")["state"]
    # The preset's start is the material's own (the panel's Lab: float32, shown here to 4 decimals).
    assert [v for row in o["start_lab"] for v in row] == pytest.approx(start["lab"], abs=1e-3)
    assert o["elsewhere"]["source"] == "m03" and o["loaded"] == ["FINISHED"]
    assert o["applied"]["source"] == o["source"] and o["applied"]["lab"] == pytest.approx(o["edited"]["lab"], abs=1e-3)
    assert o["moved"]["lab"] != o["applied"]["lab"] and "Traceback" not in o["moved"]["status"]


def test_an_edit_made_in_a_space_since_changed_is_not_saved_as_a_preset_of_this_one(run):
    """Its Lab, and its own start (recorded for the old space only), would be saved as this space's."""
    p = steps(run, "preset_after_space_changed")
    assert "Could not save the preset: " in p["outcome"] and "not the control space" in p["outcome"]
    assert not p["written"]


def test_reset_returns_to_the_material_and_revert_restores_the_tree_exactly(run):
    r = steps(run, "reset")
    assert r["returned"] == ["FINISHED"] and r["lab_back"]
    v = steps(run, "revert")
    assert v["returned"] == ["FINISHED"] and v["tree_identical"]
    assert v["state"]["surface_from"] == "Principled BSDF"


def test_revert_says_when_the_shader_it_would_restore_was_deleted(run):
    r = steps(run, "revert_after_deleting_the_shader")
    # It once said "Original shading restored" and left the material black.
    assert r["returned"] == ["FINISHED"] and r["surface_from"] is None
    assert r["reports"][0][0] == "WARNING" and "was deleted since" in r["reports"][0][1]


def test_another_space_after_an_own_start_brings_the_artists_shading_back_and_asks_for_a_start(run):
    a = steps(run, "another_space_after_an_own_start")
    assert a["started"]["source"] == "My Green (its Principled BSDF)" and a["started"]["applied"]
    # It once put the other space's first library material in the own start's place.
    assert a["after"]["source"] == "" and "Choose a start" in a["after"]["status"]
    assert not a["after"]["applied"] and a["after"]["surface_from"] == "Principled BSDF" and a["tree_restored"]


def test_a_principled_bsdf_without_an_output_is_offered_as_the_start(run):
    p = steps(run, "principled_without_output")
    # Choosing a space once started from the library's first material at once.
    waiting = p["waiting"]
    assert waiting["source"] == "" and "Choose a start" in waiting["status"] and waiting["tree_unchanged"]
    assert p["returned"] == ["FINISHED"] and p["source"] == "My Loose (its Principled BSDF)"


def test_texture_and_link_inputs_say_what_was_used(run):
    t = steps(run, "texture")
    assert t["returned"] == ["FINISHED"]
    assert t["values"]["base_color"] == pytest.approx([0.4, 0.2, 0.1], abs=1e-6)  # a float image: linear already
    notes = " ".join(t["notes"])
    assert "Base Color: used the average colour of image 'wood'" in notes
    assert "Metallic: used its own value (it is driven by 'Noise Texture'" in notes
    assert "average colour of image" in t["status"]


def test_library_and_file_starts_stay_explicit_choices(run):
    e = steps(run, "explicit_choices")
    assert e["library"] == ["FINISHED"] and e["after_library"]["source"] == "m03"
    assert e["missing_file"] is not None and "not found" in e["missing_file"]
    # A black file is refused in one line, and the material keeps the start it had.
    assert e["black_file"] is not None and "reflects no light (every sample is 0)" in e["black_file"]
    assert "\n" not in e["black_file"].strip() and e["after_black"]["source"] == "m03"
    assert e["not_principled"] is not None and "not a Principled BSDF" in e["not_principled"]


def test_no_tracebacks_in_blender_output(run):
    assert "Traceback" not in run["_stdout"] + run["_stderr"]
