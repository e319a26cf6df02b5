# SPDX-License-Identifier: GPL-3.0-or-later
"""The editing UI, end to end through the real ``bpy`` wheel: sliders, undo, presets, .blend round trip.

One fresh ``bpy`` subprocess installs the extension zip (``extension_zip``), and a small control
space (the ``synthetic_space`` fixture, library m00..m29) is saved beforehand and handed to it: as
the cached built-in space (so "Built-in Space" finds it instead of building the real one, a minute)
and as a file. The script then drives the add-on as a user would -- operators through ``bpy.ops``,
slider changes by setting the properties -- and flushes the debounced live update itself with
``addon.live.flush()``, because timers never fire without Blender's event loop. Undo and redo are
Blender's own (``bpy.ops.ed.undo``), with an undo step pushed where the UI pushes one. Each step is
recorded separately; the tests below check one aspect each.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import blender_helpers

pytestmark = pytest.mark.blender

SCRIPT = r'''
import json
import math
import os
import shutil
import sys
import traceback
import types

import bpy
import numpy as np

import blender_helpers as bh

zip_path, space_path, human_space_path, root = sys.argv[1:5]
recorder = bh.Steps(blender=bpy.app.version_string)
result, step = recorder.result, recorder.step
PANELS = ("APPEARANCE_PT_main", "APPEARANCE_PT_shader_editor", "APPEARANCE_PT_material")



def material():
    return bpy.data.materials["PM Edit"]


def state():
    """Everything the edit consists of, as plain data."""
    p = material().perceptual
    image = nodes.lut_image(p.node_group) if p.node_group else None
    return {
        "kind": p.space_kind, "source": p.source, "lab": list(p.lab), "solved": list(p.solved),
        "sliders": {a: getattr(p, a) for a in ATTRIBUTES}, "hue": p.hue_shift, "saturation": p.saturation,
            "lightness": p.lightness,
        "path": len(p.path), "reached": p.reached, "at_boundary": p.at_boundary, "status": p.status,
        "applied": p.applied, "pixels": None if image is None else nodes.lut_pixels(image).ravel().tolist(),
    }


def surface_from():
    out = next(n for n in material().node_tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    surface = out.inputs["Surface"]
    return surface.links[0].from_node.name if surface.is_linked else None


def op_error(call):
    """Run a bpy.ops call that should fail; Blender turns an ERROR report into a RuntimeError."""
    try:
        call()
    except RuntimeError as exc:
        return str(exc)
    return None


def execute(idname, **props):
    """Call an operator's execute() with a stand-in self, to see its return value and reports."""
    cls = getattr(bpy.types, "APPEARANCE_OT_" + idname)
    reports = []
    stand_in = types.SimpleNamespace(**props)
    stand_in.report = lambda kind, message: reports.append([sorted(kind)[0], message])
    returned = cls.execute(stand_in, bpy.context)
    return {"returned": sorted(returned), "reports": reports}


def draw_all():
    """Every panel (and the presets menu) drawn against a recording layout."""
    context = types.SimpleNamespace(active_object=bpy.context.active_object, material=None,
                                    space_data=types.SimpleNamespace(tree_type="ShaderNodeTree"))
    calls = {name: bh.draw_panel(getattr(bpy.types, name), bpy.context) for name in PANELS[:2]}
    context.material = material()
    calls[PANELS[2]] = bh.draw_panel(bpy.types.APPEARANCE_PT_material, context)
    calls["menu"] = bh.draw_panel(bpy.types.APPEARANCE_MT_presets, context)
    return calls


try:
    module_name = bh.install_extension(zip_path, repo_module="pm_ui")
    addon = sys.modules[module_name + ".addon"]
    live, session, nodes, plot = addon.live, addon.session, addon.nodes, addon.plot
    ATTRIBUTES = sys.modules[module_name + ".core.perception.ratings"].ATTRIBUTES
    mat = bpy.data.materials.new("PM Edit")  # Blender 5.0: a Principled BSDF wired to the output
    if mat.node_tree is None:  # Blender 4.5 creates materials without a node tree
        mat.use_nodes = True
    obj = bpy.data.objects.new("PM Object", bpy.data.meshes.new("PM Mesh"))
    obj.data.materials.append(mat)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    result["original_surface"] = surface_from()
    result["user_dir"] = str(session.user_dir())
except Exception:
    result["errors"]["setup"] = traceback.format_exc()
    bh.emit(result)
    raise SystemExit(0)


@step("first_run")
def _():
    return {"draw": draw_all(), "state": state()}


@step("bad_inputs")
def _():
    before = state()
    missing = os.path.join(root, "no-such-space.npz")
    corrupt = os.path.join(root, "corrupt-space.npz")
    with open(corrupt, "wb") as f:
        f.write(b"not a control space")
    return {
        "missing_space_ops": op_error(lambda: bpy.ops.appearance.load_space(filepath=missing)),
        "missing_space": execute("load_space", filepath=missing),
        "corrupt_space": execute("load_space", filepath=corrupt),
        "human_offline": execute("use_human_space"),
        "online_access": bpy.app.online_access,
        "reset_without_space": execute("reset"),
        "unchanged": state() == before,
    }


@step("builtin")
def _():
    # Seed the cache with the small space, so "Built-in Space" loads it instead of building (a minute).
    target = session.builtin_space_path()
    shutil.copyfile(space_path, target)
    returned = bpy.ops.appearance.use_builtin_space()
    queued = [job.key for job in session.jobs()]
    session.wait(60)
    loaded = session.cached(target)
    # The material has its own Principled BSDF: choosing a space changes nothing until a start is picked.
    waiting = {"source": material().perceptual.source, "surface_from": surface_from(), "applied": material().perceptual.applied}
    bpy.ops.appearance.choose_source(source=loaded.space.library_names[0])
    return {"returned": sorted(returned), "jobs": queued, "state": state(), "waiting": waiting,
            "label": loaded.space.label, "library": list(loaded.space.library_names),
            "attributes": list(loaded.space.attributes), "surface_from": surface_from(),
            "node_names": sorted(n.name for n in material().node_tree.nodes),
            "user_nodes_kept": result["original_surface"] in material().node_tree.nodes}


@step("choose_source")
def _():
    before = state()
    returned = bpy.ops.appearance.choose_source(source="m03")
    return {"returned": sorted(returned), "before": before, "after": state()}


@step("slider")
def _():
    calls = []
    core_state = sys.modules[module_name + ".core.edit.state"]  # the add-on's EditState solves with its edit
    solve = core_state.edit
    core_state.edit = lambda *a, **k: calls.append(sorted(a[2])) or solve(*a, **k)  # count solves
    try:
        p = material().perceptual
        before = state()
        p.glossy = 0.2
        p.matte = 0.7
        p.glossy = 0.3  # three changes in the debounce window: one solve, with the latest values
        waiting = {"pending": sorted(live.pending()), "timer": bpy.app.timers.is_registered(live._tick),
                   "state_unchanged": state() == {**before, "sliders": state()["sliders"]}}
        flushed = live.flush()
        after = state()
        again = live.flush()  # the write-back of the other sliders scheduled nothing
    finally:
        core_state.edit = solve
    return {"before": before, "waiting": waiting, "flushed": flushed, "after": after, "again": again,
            "solves": calls, "pending_after": sorted(live.pending()), "active": p.active_attribute}


@step("release")
def _():
    p = material().perceptual
    stored = addon.stored
    before = state()
    set_before = [a for a in ATTRIBUTES if stored.is_targeted(p, a)]
    drawn = bh.draw_panel(bpy.types.APPEARANCE_PT_main, bpy.context)
    returned = bpy.ops.appearance.release_slider(attribute="glossy")
    released = state()
    set_after = [a for a in ATTRIBUTES if stored.is_targeted(p, a)]
    # What the core gives when matte alone is moved from the start, to the value its slider shows.
    loaded = session.cached(session.space_file(p))
    alone = sys.modules[module_name + ".core.edit.state"].EditState.from_library(loaded.space, p.source)
    alone.set_attributes({"matte": before["sliders"]["matte"]})
    errors = {"not_set": execute("release_slider", attribute="glossy"),
              "unknown": execute("release_slider", attribute="shiny")}
    unchanged = state() == released
    p.glossy = before["sliders"]["glossy"]  # set again where it was
    live.flush()
    both = sys.modules[module_name + ".core.edit.state"].EditState.from_library(loaded.space, p.source)
    both.set_attributes({"matte": released["sliders"]["matte"], "glossy": before["sliders"]["glossy"]})
    return {"before": before, "set_before": set_before, "drawn": drawn, "returned": sorted(returned),
            "released": released, "set_after": set_after, "alone_lab": alone.lab.ravel().tolist(),
            "alone_sliders": alone.sliders, "alone_status": alone.status(), "errors": errors,
            "unchanged_after_errors": unchanged,
            "set_again": [a for a in ATTRIBUTES if stored.is_targeted(p, a)], "restored": state(),
            "both_lab": both.lab.ravel().tolist()}


@step("long_status")
def _():
    p = material().perceptual
    before = p.status
    long = ("not reached, closest from this start: glossy 0.41 (target 0.90), matte 0.52 (target 0.10), "
            "rough 0.33 (target 0.95)")
    with live.writing():
        p.status = long
    try:
        drawn = bh.draw_panel(bpy.types.APPEARANCE_PT_main, bpy.context)
    finally:
        with live.writing():
            p.status = before
    return {"status": long, "drawn": drawn, "reached": p.reached}


@step("colour")
def _():
    before = state()
    material().perceptual.hue_shift = math.radians(40.0)  # an angle property: radians inside Blender
    material().perceptual.saturation = 0.6
    live.flush()
    coloured = state()
    material().perceptual.lightness = 0.7
    live.flush()
    return {"before": before, "coloured": coloured, "after": state()}


@step("undo")
def _():
    p = material().perceptual
    bpy.ops.ed.undo_push(message="before")
    a = state()
    p.rough = 0.8  # as a slider drag: the UI pushes its undo step when the drag ends ...
    bpy.ops.ed.undo_push(message="Rough")
    live.flush()  # ... and the timer solves afterwards
    b = state()
    bpy.ops.ed.undo()
    after_undo = state()
    bpy.ops.ed.redo()
    after_redo = state()
    return {"a": a, "b": b, "after_undo": after_undo, "after_redo": after_redo}


@step("plot")
def _():
    plot.flush()
    image = plot.preview(material())
    pixels = np.empty(plot.SIZE * plot.SIZE * 4, dtype=np.float32)
    image.image_pixels_float.foreach_get(pixels)
    first = pixels.copy()
    material().perceptual.active_attribute = "metallic"
    plot.flush()
    image.image_pixels_float.foreach_get(pixels)
    return {"size": list(image.image_size), "finite": bool(np.isfinite(first).all()),
            "spread": float(first.reshape(-1, 4)[:, :3].std()),
            "changed_with_attribute": bool(np.abs(pixels - first).max() > 0.05)}


@step("presets")
def _():
    p = material().perceptual
    p.glossy = 0.35
    live.flush()
    edited = state()
    returned = bpy.ops.appearance.save_preset(name="Round Trip", description="test")
    path = session.user_dir("presets") / "round-trip.json"
    saved = json.loads(path.read_text())
    bpy.ops.appearance.reset()
    reset = state()
    loaded = bpy.ops.appearance.load_preset(filepath=str(path))
    restored = state()
    # Broken presets: an error report, and the material keeps its state.
    corrupt = session.user_dir("presets") / "corrupt.json"
    corrupt.write_text("{ not json")
    bad_value = session.user_dir("presets") / "bad-value.json"
    bad_value.write_text(json.dumps({**saved, "recipe": {**saved["recipe"], "targets": {"glossy": 7}}}))
    shipped_path = str(next(q for g, q in addon.operators.preset_files() if g == "Shipped"))
    errors = {
        "corrupt": execute("load_preset", filepath=str(corrupt)),
        "bad_value": execute("load_preset", filepath=str(bad_value)),
        "missing": execute("load_preset", filepath=os.path.join(root, "nope.json")),
        "other_library": execute("load_preset", filepath=shipped_path),
        "corrupt_ops": op_error(lambda: bpy.ops.appearance.load_preset(filepath=str(corrupt))),
    }
    return {"returned": sorted(returned), "saved": saved, "edited": edited, "reset": reset,
            "loaded": sorted(loaded), "restored": restored, "errors": errors,
            "unchanged_after_errors": state() == restored,
            "menu_files": [[g, q.name] for g, q in addon.operators.preset_files()]}


@step("revert")
def _():
    reverted = bpy.ops.appearance.revert()
    after_revert = {"surface_from": surface_from(), "state": state(),
                    "node_names": sorted(n.name for n in material().node_tree.nodes)}
    again = execute("revert")
    applied = bpy.ops.appearance.apply()
    return {"reverted": sorted(reverted), "after_revert": after_revert, "again": again,
            "applied": sorted(applied), "surface_after_apply": surface_from()}


@step("copy")
def _():
    original = material()
    before = nodes.lut_pixels(nodes.lut_image(original.perceptual.node_group)).copy()
    copy = original.copy()  # a duplicated material starts out sharing the node group
    copy.name = "PM Copy"
    shared = copy.perceptual.node_group == original.perceptual.node_group
    copy.perceptual.glossy = 0.6
    live.flush()
    group = copy.perceptual.node_group
    return {"shared_at_first": shared, "own_group": group != original.perceptual.node_group,
            "node_uses_it": copy.node_tree.nodes[nodes.NODE_NAME].node_tree == group,
            "original_unchanged": bool(np.array_equal(
                nodes.lut_pixels(nodes.lut_image(original.perceptual.node_group)), before))}


@step("asset")
def _():
    bad = os.path.join(root, "broken.exr")
    with open(bad, "wb") as f:
        f.write(b"this is not an image")
    errors = {
        "unreadable": execute("save_asset", thumbnail="CYCLES", hdri_path=bad),
        "missing": execute("save_asset", thumbnail="CYCLES", hdri_path=os.path.join(root, "nope.exr")),
    }
    unmarked = material().asset_data is None
    n_blocks = {"scenes": len(bpy.data.scenes), "objects": len(bpy.data.objects), "images": len(bpy.data.images)}
    returned = bpy.ops.appearance.save_asset(thumbnail="CYCLES")
    preview = material().preview
    pixels = np.empty(preview.image_size[0] * preview.image_size[1] * 4, dtype=np.float32)
    preview.image_pixels_float.foreach_get(pixels)
    return {"errors": errors, "unmarked_after_errors": unmarked, "returned": sorted(returned),
            "asset": material().asset_data is not None,
            "tags": [t.name for t in material().asset_data.tags] if material().asset_data else [],
            "preview_size": list(preview.image_size), "preview_max": float(pixels.max()),
            "blocks_before": n_blocks,
            "blocks_after": {"scenes": len(bpy.data.scenes), "objects": len(bpy.data.objects),
                             "images": len(bpy.data.images)}}


@step("jobs")
def _():
    import time

    def work(job):
        while True:
            job.report("waiting", 0.5)
            job.check()  # raises once cancelled
            time.sleep(0.01)

    session.start("test-job", "Test job", work)
    draw = bh.draw_panel(bpy.types.APPEARANCE_PT_main, bpy.context)
    returned = bpy.ops.appearance.cancel_job(key="test-job")
    session.wait(10)
    return {"draw": draw, "returned": sorted(returned), "left": [j.key for j in session.jobs()],
            "message": session.last_message}


@step("human_cached")
def _():
    # With the human-rated space already built (here: a small stand-in with human scores), the
    # operator loads it without any download, whatever the online access setting.
    shutil.copyfile(human_space_path, session.human_space_path())
    other = bpy.data.materials.new("PM Human")
    if other.node_tree is None:  # Blender 4.5
        other.use_nodes = True
    with bpy.context.temp_override(material=other):
        returned = bpy.ops.appearance.use_human_space()
        session.wait(60)
        bpy.ops.appearance.choose_source(source="m00")  # its own Principled BSDF waits for a choice of start
        draw = bh.draw_panel(bpy.types.APPEARANCE_PT_material, bpy.context)
    props = other.perceptual
    outcome = {"returned": sorted(returned), "kind": props.space_kind, "label": props.space_label,
               "source": props.source, "applied": props.applied, "draw": draw}
    # The space file no longer matches the one the edit was made in: editing stops with a message
    # (the stored look stays), and Reset starts again in the space as it is now.
    props.space_fingerprint = "0" * 64
    lab = list(props.lab)
    props.glossy = 0.3
    live.flush()
    outcome["mismatch"] = {"status": props.status, "lab_kept": list(props.lab) == lab}
    with bpy.context.temp_override(material=other):
        bpy.ops.appearance.reset()
    props.glossy = 0.3
    live.flush()
    outcome["after_reset"] = {"status": props.status, "lab_changed": list(props.lab) != lab}
    return outcome


@step("draw_edited")
def _():
    return draw_all()


@step("reopen")
def _():
    saved = state()
    blend = os.path.join(root, "edit.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    material().perceptual.glossy = 0.9  # changed after saving: reopening must bring the saved state back
    live.flush()
    session.clear()  # the look must come from the file, not from a space in memory
    bpy.ops.wm.open_mainfile(filepath=blend)
    reopened = state()
    image = nodes.lut_image(material().perceptual.node_group)
    info = {"packed": image.packed_file is not None, "surface_from": surface_from(),
            "pending": sorted(live.pending())}
    material().perceptual.glossy = 0.25  # editing goes on after reopening (loads the space again)
    live.flush()
    return {"saved": saved, "reopened": reopened, "info": info, "edited_after": state()}


bh.emit(result)
'''


@pytest.fixture(scope="module")
def space_file(synthetic_space, tmp_path_factory):
    """The synthetic control space saved to a file the bpy subprocess can load."""
    path = tmp_path_factory.mktemp("ui_space") / "synthetic-space.npz"
    synthetic_space.save(path)
    return path


@pytest.fixture(scope="module")
def human_space_file(synthetic_space, tmp_path_factory):
    """A small stand-in for the human-rated space: the synthetic one, labelled as trained on ratings."""
    from core.space.control import ControlSpace

    s = synthetic_space
    stand_in = ControlSpace(s.basis, s.hull, s.functionals, s.library_names, s.library_coefficients,
                            {**s.provenance, "scores": "human", "name": "stand-in rated space"})
    path = tmp_path_factory.mktemp("ui_human_space") / "human-space.npz"
    stand_in.save(path)
    return path


@pytest.fixture(scope="module")
def ui(extension_zip, space_file, human_space_file, tmp_path_factory):
    """Run the whole UI scenario once; return its JSON result."""
    root = tmp_path_factory.mktemp("bpy_ui")
    result = blender_helpers.run_bpy_script(SCRIPT, root, str(extension_zip), str(space_file),
                                            str(human_space_file), str(root), timeout=180)
    if "setup" in result["errors"]:
        pytest.fail("setup failed:\n" + result["errors"]["setup"] + result["_stderr"][-3000:], pytrace=False)
    return result


steps = blender_helpers.step_outcome


def calls_of(calls, method):
    return [(args, kwargs) for _, m, args, kwargs in calls if m == method]


def labels(calls):
    return [kwargs.get("text", args[0] if args else None) for args, kwargs in calls_of(calls, "label")]


def operators(calls):
    return [args[0] for args, _ in calls_of(calls, "operator")]


def drawn_props(calls):
    return [args[1] for args, _ in calls_of(calls, "prop")]


def pixels(state):
    return np.asarray(state["pixels"], dtype=np.float32)


ATTRIBUTES = ("plastic", "rubber", "metallic", "fabric", "ceramic", "soft", "hard", "matte", "glossy",
              "bright", "rough", "refstrng", "refsharp", "reftint")


# ---------------------------------------------------------------------------------------------
# First run and bad inputs


@pytest.mark.parametrize("panel", ("APPEARANCE_PT_main", "APPEARANCE_PT_shader_editor", "APPEARANCE_PT_material"))
def test_first_run_offers_the_builtin_space_and_the_human_download(ui, panel):
    calls = steps(ui, "first_run")["draw"][panel]
    ops = operators(calls)
    assert {"appearance.use_builtin_space", "appearance.use_human_space", "appearance.load_space"} <= set(ops)
    text = " ".join(t for t in labels(calls) if t)
    assert "predicted, not rated by people" in text
    assert "Preferences > System > Network > Allow Online Access" in text  # bpy runs offline: says where to turn it on
    assert drawn_props(calls) == []  # no sliders before there is a space


def test_missing_or_corrupt_space_file_is_an_error_report_not_a_traceback(ui):
    bad = steps(ui, "bad_inputs")
    for key in ("missing_space", "corrupt_space"):
        assert bad[key]["returned"] == ["CANCELLED"], bad[key]
        assert [kind for kind, _ in bad[key]["reports"]] == ["ERROR"], bad[key]
    assert "not found" in bad["missing_space"]["reports"][0][1]
    assert "cannot read the control space" in bad["corrupt_space"]["reports"][0][1]
    message = bad["missing_space_ops"]
    assert message is not None and message.startswith("Error:") and "Traceback" not in message, message
    assert bad["unchanged"]


def test_human_space_without_online_access_says_how_to_get_it(ui):
    bad = steps(ui, "bad_inputs")
    assert bad["online_access"] is False
    assert bad["human_offline"]["returned"] == ["CANCELLED"]
    kind, message = bad["human_offline"]["reports"][0]
    assert kind == "ERROR" and "Preferences > System > Network > Allow Online Access" in message
    assert "MATERIAL_APPEARANCE_DATA" in message and "python -m core build-space" in message


def test_operators_without_a_space_cancel_with_an_error(ui):
    reset = steps(ui, "bad_inputs")["reset_without_space"]
    assert reset["returned"] == ["CANCELLED"] and reset["reports"][0][0] == "ERROR"


# ---------------------------------------------------------------------------------------------
# Space, source, sliders


def test_builtin_space_is_prepared_in_a_job_and_applied_beside_the_users_nodes(ui):
    built = steps(ui, "builtin")
    assert built["returned"] == ["FINISHED"] and built["jobs"] == ["builtin"]
    state = built["state"]
    assert built["waiting"] == {"source": "", "surface_from": ui["original_surface"], "applied": False}
    assert state["kind"] == "BUILTIN" and state["source"] == built["library"][0] == "m00"
    assert state["applied"] and state["pixels"] is not None
    assert built["surface_from"] == "PM Lookup BRDF"
    assert built["user_nodes_kept"]
    assert "(attributes predicted by a model, not rated by people)" in built["label"]


def test_choosing_a_library_material_restarts_from_it(ui):
    chosen = steps(ui, "choose_source")
    assert chosen["returned"] == ["FINISHED"]
    assert chosen["after"]["source"] == "m03"
    assert chosen["after"]["lab"] != chosen["before"]["lab"]
    assert not np.array_equal(pixels(chosen["after"]), pixels(chosen["before"]))
    assert chosen["after"]["sliders"] == dict(zip(ATTRIBUTES, chosen["after"]["solved"], strict=True))


def test_slider_changes_are_debounced_then_solved_once(ui):
    s = steps(ui, "slider")
    assert s["waiting"]["pending"] == ["PM Edit"] and s["waiting"]["timer"]
    assert s["waiting"]["state_unchanged"]  # nothing solved or baked inside the update callbacks
    assert s["flushed"] == 1 and s["again"] == 0
    assert s["solves"] == [["glossy", "matte"]]  # one solve for three changes; write-back triggers none
    assert s["pending_after"] == []
    assert s["active"] == "glossy"  # the plot follows the slider being moved


def test_slider_change_updates_lut_pixels_and_the_other_attributes(ui):
    s = steps(ui, "slider")
    before, after = s["before"], s["after"]
    assert not np.array_equal(pixels(after), pixels(before))
    changed = [a for a in ATTRIBUTES if abs(after["sliders"][a] - before["sliders"][a]) > 1e-4]
    assert len(set(changed) - {"glossy", "matte"}) >= 3  # the readout of the other sliders moved
    assert after["sliders"] == dict(zip(ATTRIBUTES, after["solved"], strict=True))  # state is consistent
    assert after["path"] == before["path"] + 1
    assert after["status"] and ("reached" in after["status"])
    if not after["reached"]:
        assert "target" in after["status"]


def test_a_pinned_slider_releases_and_the_others_are_solved_alone(ui):
    r = steps(ui, "release")
    assert r["set_before"] == ["matte", "glossy"]
    # A pin beside each set slider releases it; the others show an unpinned icon.
    pins = [args[1] for args, _ in calls_of(r["drawn"], "operator_property") if args[0] == "attribute"]
    assert sorted(pins) == ["glossy", "matte"]
    assert sum(kwargs.get("icon") == "UNPINNED" for _, kwargs in calls_of(r["drawn"], "label")) == len(ATTRIBUTES) - 2
    assert r["returned"] == ["FINISHED"] and r["set_after"] == ["matte"]
    released = r["released"]
    # Stored as float32: the core's float64 solve of matte alone, within float32 rounding.
    np.testing.assert_allclose(np.asarray(released["lab"])[:len(r["alone_lab"])], r["alone_lab"], atol=1e-3)
    assert abs(released["sliders"]["glossy"] - r["alone_sliders"]["glossy"]) < 1e-4
    assert abs(released["sliders"]["glossy"] - r["before"]["sliders"]["glossy"]) > 1e-3  # it follows the solve
    assert released["status"] == "Glossy released; " + r["alone_status"]
    assert not np.array_equal(pixels(released), pixels(r["before"]))  # the look was re-baked
    assert r["errors"]["not_set"] == {"returned": ["CANCELLED"],
                                      "reports": [["WARNING", "The glossy slider is not set: nothing to release"]]}
    unknown = r["errors"]["unknown"]
    assert unknown["returned"] == ["CANCELLED"] and unknown["reports"][0][0] == "ERROR"
    assert "cannot release unknown attribute 'shiny'" in unknown["reports"][0][1]
    assert r["unchanged_after_errors"]
    # Set again, glossy is a target once more, with matte where its slider was left: the add-on's targets
    # are what the sliders show, so a target the release made the solve miss stays missed (undo restores it).
    assert r["set_again"] == ["matte", "glossy"]
    np.testing.assert_allclose(np.asarray(r["restored"]["lab"])[:len(r["both_lab"])], r["both_lab"], atol=1e-3)


def test_a_long_status_is_wrapped_into_sidebar_lines_not_cut(ui):
    r = steps(ui, "long_status")
    words = r["status"].split()
    lines = [(kwargs.get("text"), kwargs.get("icon")) for args, kwargs in calls_of(r["drawn"], "label")]
    first = next(i for i, (text, _) in enumerate(lines) if text and text.split()[0] == words[0])
    shown = []
    for text, icon in lines[first:]:
        shown += text.split()
        assert len(text) <= 40 and icon == ("BLANK1" if len(shown) > len(text.split()) else
                                            ("CHECKMARK" if r["reached"] else "ERROR"))
        if len(shown) >= len(words):
            break
    assert shown == words  # every word, in order, over several lines


def test_colour_controls_change_the_look_but_not_the_attributes(ui):
    c = steps(ui, "colour")
    assert c["after"]["lab"] == c["before"]["lab"]  # stored Lab is before the colour controls
    assert c["after"]["sliders"] == c["before"]["sliders"]
    assert not np.array_equal(pixels(c["after"]), pixels(c["before"]))
    assert c["after"]["hue"] == pytest.approx(math.radians(40.0)) and c["after"]["saturation"] == pytest.approx(0.6)
    # Lightness 0.7 darkens the rendered sphere (scales its reflectance), still without moving the sliders.
    assert c["after"]["lightness"] == pytest.approx(0.7) and c["after"]["sliders"] == c["coloured"]["sliders"]
    rgb = {k: pixels(c[k]).reshape(-1, 4)[:, :3].sum() for k in ("coloured", "after")}  # lobe weights
    assert rgb["after"] < 0.85 * rgb["coloured"]


def test_undo_and_redo_keep_sliders_lab_and_pixels_consistent(ui):
    u = steps(ui, "undo")
    a, b = u["a"], u["b"]
    assert b["lab"] != a["lab"]
    for key in ("lab", "sliders", "solved", "pixels"):
        assert u["after_undo"][key] == a[key], key
        # Redo restores the step pushed before the solve ran; the handler finishes that solve exactly.
        assert u["after_redo"][key] == b[key], key


def test_slice_plot_is_drawn_and_follows_the_plotted_attribute(ui):
    p = steps(ui, "plot")
    assert p["size"] == [64, 64] and p["finite"] and p["spread"] > 0.02
    assert p["changed_with_attribute"]


# ---------------------------------------------------------------------------------------------
# Presets, revert, assets


def test_preset_round_trip_restores_the_edit(ui):
    p = steps(ui, "presets")
    assert p["returned"] == ["FINISHED"] and p["loaded"] == ["FINISHED"]
    saved = p["saved"]
    assert saved["kind"] == "perceptual-preset" and saved["source"] == "m03" and saved["space"] == "predicted"
    assert saved["recipe"]["hue_shift_deg"] == pytest.approx(40.0)
    assert "glossy" in saved["recipe"]["targets"]
    assert p["reset"]["lab"] != p["edited"]["lab"]
    restored, edited = p["restored"], p["edited"]
    np.testing.assert_allclose(restored["lab"], edited["lab"], atol=1e-4)
    for a in ATTRIBUTES:
        assert restored["sliders"][a] == pytest.approx(edited["sliders"][a], abs=1e-4), a
    assert restored["hue"] == pytest.approx(edited["hue"])
    assert restored["saturation"] == pytest.approx(edited["saturation"])
    assert restored["lightness"] == pytest.approx(edited["lightness"])
    assert saved["recipe"]["lightness"] == pytest.approx(0.7)
    np.testing.assert_allclose(pixels(restored), pixels(edited), atol=1e-4)
    assert ["Yours", "round-trip.json"] in p["menu_files"]
    assert any(g == "Shipped" for g, _ in p["menu_files"])


@pytest.mark.parametrize("case", ("corrupt", "bad_value", "missing", "other_library"))
def test_bad_presets_give_an_error_report_and_lose_nothing(ui, case):
    p = steps(ui, "presets")
    outcome = p["errors"][case]
    assert outcome["returned"] == ["CANCELLED"], outcome
    assert [kind for kind, _ in outcome["reports"]] == ["ERROR"], outcome
    assert p["unchanged_after_errors"]
    message = p["errors"]["corrupt_ops"]
    assert message.startswith("Error:") and "Traceback" not in message


def test_revert_restores_the_original_link_and_apply_brings_the_edit_back(ui, ):
    r = steps(ui, "revert")
    assert r["reverted"] == ["FINISHED"]
    assert r["after_revert"]["surface_from"] == ui["original_surface"]
    assert "PM Lookup BRDF" not in r["after_revert"]["node_names"]
    assert not r["after_revert"]["state"]["applied"]
    assert r["again"]["returned"] == ["CANCELLED"] and r["again"]["reports"][0][0] == "WARNING"
    assert r["applied"] == ["FINISHED"] and r["surface_after_apply"] == "PM Lookup BRDF"


def test_save_as_asset_with_a_cycles_thumbnail(ui):
    a = steps(ui, "asset")
    assert a["returned"] == ["FINISHED"] and a["asset"]
    assert "perceptual" in a["tags"] and "m03" in a["tags"]
    assert a["preview_size"] == [128, 128] and a["preview_max"] > 0.05
    assert a["blocks_after"] == a["blocks_before"]  # the thumbnail scene was cleaned up


def test_a_copied_material_gets_its_own_node_group_on_first_edit(ui):
    c = steps(ui, "copy")
    assert c["shared_at_first"] and c["own_group"] and c["node_uses_it"] and c["original_unchanged"]


@pytest.mark.parametrize("case", ("unreadable", "missing"))
def test_unreadable_hdri_is_an_error_and_marks_nothing(ui, case):
    a = steps(ui, "asset")
    outcome = a["errors"][case]
    assert outcome["returned"] == ["CANCELLED"] and outcome["reports"][0][0] == "ERROR"
    assert "HDRI" in outcome["reports"][0][1]
    assert a["unmarked_after_errors"]


def test_jobs_show_progress_and_can_be_cancelled(ui):
    j = steps(ui, "jobs")
    assert calls_of(j["draw"], "progress"), "a running job shows a progress bar"
    assert "appearance.cancel_job" in operators(j["draw"])
    assert j["returned"] == ["FINISHED"] and j["left"] == []
    assert "cancelled" in j["message"]


def test_a_built_human_space_is_used_without_download_and_labelled_as_rated(ui):
    h = steps(ui, "human_cached")
    assert h["returned"] == ["FINISHED"] and h["kind"] == "HUMAN" and h["applied"] and h["source"] == "m00"
    assert "learned from human ratings" in h["label"]
    assert "Attributes learned from human ratings" in labels(h["draw"])


def test_a_changed_space_file_stops_editing_until_reset(ui):
    h = steps(ui, "human_cached")
    assert "not the control space this material was edited in" in h["mismatch"]["status"]
    assert h["mismatch"]["lab_kept"]
    assert "reached" in h["after_reset"]["status"] and h["after_reset"]["lab_changed"]


# ---------------------------------------------------------------------------------------------
# Panels and the .blend round trip


@pytest.mark.parametrize("panel", ("APPEARANCE_PT_main", "APPEARANCE_PT_shader_editor", "APPEARANCE_PT_material"))
def test_edit_panels_show_space_sliders_colour_plot_and_presets(ui, panel):
    calls = steps(ui, "draw_edited")[panel]
    props = drawn_props(calls)
    assert set(ATTRIBUTES) <= set(props)
    assert {"hue_shift", "saturation", "lightness", "active_attribute", "plot_x", "plot_y"} <= set(props)
    text = labels(calls)
    assert "Space: synthetic test space" in text
    assert "Attributes predicted by a model, not rated by people" in text
    assert {"Material-like", "Visual", "Reflections"} <= set(text)
    assert {"appearance.choose_source", "appearance.reset", "appearance.revert", "appearance.save_preset",
            "appearance.save_asset"} <= set(operators(calls))
    assert calls_of(calls, "template_icon"), "the slice plot is shown"
    assert any(args == ["APPEARANCE_MT_presets"] for args, _ in calls_of(calls, "menu"))
    # Blender's words, labelled plot axes, a labelled file button, no version label.
    assert "Base Color" in text and "Colour" not in text
    assert not any(t and t.startswith("Core ") for t in text)
    axis_texts = {args[1]: kwargs.get("text") for args, kwargs in calls_of(calls, "prop")}
    assert axis_texts["plot_x"] == "Horizontal" and axis_texts["plot_y"] == "Vertical"
    assert any(args == ["appearance.load_space"] and kwargs.get("text") for args, kwargs in calls_of(calls, "operator"))


def test_slider_labels_come_from_the_paper_vocabulary(ui):
    calls = steps(ui, "draw_edited")["APPEARANCE_PT_main"]
    texts = {args[1]: kwargs.get("text") for args, kwargs in calls_of(calls, "prop")}
    assert texts["glossy"] == "Glossy" and texts["refsharp"] == "Sharpness" and texts["plastic"] == "Plastic-like"


def test_presets_menu_lists_shipped_and_user_presets(ui):
    calls = steps(ui, "draw_edited")["menu"]
    assert {"Shipped", "Yours"} <= set(labels(calls))
    # The user's good preset and From File...; the corrupt one and the one with a value loading refuses
    # (glossy 7: once listed as enabled) are greyed out, with the reason.
    assert operators(calls).count("appearance.load_preset") >= 2
    assert any("recipe.targets.glossy" in text for text in labels(calls)), labels(calls)


def test_reopening_the_blend_restores_sliders_lab_and_pixels(ui):
    r = steps(ui, "reopen")
    saved, reopened = r["saved"], r["reopened"]
    for key in ("kind", "source", "lab", "solved", "sliders", "hue", "saturation", "path", "applied", "pixels"):
        assert reopened[key] == saved[key], key
    assert r["info"]["packed"] and r["info"]["surface_from"] == "PM Lookup BRDF" and r["info"]["pending"] == []
    assert r["edited_after"]["lab"] != reopened["lab"]
    assert not np.array_equal(pixels(r["edited_after"]), pixels(reopened))


def test_no_tracebacks_in_blender_output(ui):
    noisy = [line for line in ui["_stderr"].splitlines() if "Traceback" in line]
    assert not noisy, ui["_stderr"][-3000:]
