# SPDX-License-Identifier: GPL-3.0-or-later
"""A space of another study in the real ``bpy`` wheel: its own three sliders, labels, groups and plot.

The space (the ``custom_space`` fixture: attributes ``warm``, ``wet``, ``dusty`` under the headings
"Feel" and "Surface") is saved and loaded with "Load Space from File". The script draws the panel
against a recording layout (``blender_helpers.RecordingLayout``) before and after the sliders are
stored, moves one, draws the slice plot for it, and saves and reopens the .blend. It also checks the
per-component vectors of :mod:`addon.stored` for a space of three components.
"""

from __future__ import annotations

import numpy as np
import pytest

import blender_helpers

pytestmark = pytest.mark.blender

SCRIPT = r'''
import sys
import traceback
import types

import bpy
import numpy as np

import blender_helpers as bh

zip_path, space_path, root = sys.argv[1:4]
recorder = bh.Steps()
result, step = recorder.result, recorder.step



def draw():
    """The Attributes section of the material panel: its sliders (data, property, text), labels, greyed rows."""
    context = types.SimpleNamespace(material=bpy.data.materials["PM Study"], active_object=None)
    calls = bh.draw_panel(bpy.types.APPEARANCE_PT_material, context)
    i = next(i for i, c in enumerate(calls) if c[1] == "panel" and tuple(c[2]) == ("appearance_attributes",))
    parent, index = calls[i + 1][0].rsplit(".panel_header[", 1)  # the next call is header.label(...)
    body = "{}.panel_body[{}]".format(parent, int(index.rstrip("]")) + 1)  # layout.panel's second child
    inside = [c for c in calls if c[0].startswith(body)]
    return {
        "sliders": [[c[2][0], c[2][1], c[3].get("text")] for c in inside if c[1] == "prop"],
        "labels": [c[3].get("text") for c in inside if c[1] == "label" and c[3].get("text")],  # not icons
        "pins": [c[3].get("icon") for c in inside if c[1] in ("label", "operator") and c[3].get("icon")],
        "all_props": [c[2][1] for c in calls if c[1] == "prop"],
        "disabled": sum(1 for c in inside if c[1] == "set" and tuple(c[2]) == ("enabled", False)),
    }


try:
    module_name = bh.install_extension(zip_path, repo_module="pm_vocab")
    addon = sys.modules[module_name + ".addon"]
    live, plot, session, stored = addon.live, addon.plot, addon.session, addon.stored
    mat = bpy.data.materials.new("PM Study")
    if mat.node_tree is None:
        mat.use_nodes = True
    obj = bpy.data.objects.new("PM Object", bpy.data.meshes.new("PM Mesh"))
    obj.data.materials.append(mat)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    props = mat.perceptual
except Exception:
    result["errors"]["setup"] = traceback.format_exc()
    bh.emit(result)
    raise SystemExit(0)


@step("loaded")
def _():
    returned = bpy.ops.appearance.load_space(filepath=space_path)
    unstarted = draw()  # a space chosen, no material to start from yet: nothing stored
    bpy.ops.appearance.choose_source(source="m03")
    loaded = session.cached(session.space_file(props))
    enum = {}
    for key in ("dusty", "glossy"):  # one of the space's attributes, and one it lacks
        try:
            props.active_attribute = key
            enum[key] = [props.active_attribute, props.get("active_attribute")]
        except TypeError as exc:
            enum[key] = str(exc)[:300]
    return {"returned": sorted(returned), "attributes": list(loaded.space.attributes), "unstarted": unstarted,
            "draw": draw(), "enum": enum}


@step("stored")
def _():
    # What the live update stores on every start and solve (addon.stored.set_slider), inside live.writing()
    # as it does, so nothing is scheduled by these writes.
    space = session.cached(session.space_file(props)).space
    from_space = dict(zip(space.attributes, space.attribute_values(
        space.hull.vertex_points_[:1])[0].tolist()))
    with live.writing():
        for name, value in from_space.items():
            stored.set_slider(props, name, min(max(value, 0.0), 1.0))
            stored.set_solved(props, name, stored.slider_value(props, name))
    return {"draw": draw(), "values": {n: stored.slider_value(props, n) for n in space.attributes},
            "pending": sorted(live.pending())}


@step("moved")
def _():
    props.status = ""
    stored.set_slider(props, "wet", 0.9)  # as the user drags it: its update callback runs
    out = {"pending": sorted(live.pending()), "active": props.active_attribute, "status": props.status,
           "value": stored.slider_value(props, "wet"), "targeted": stored.is_targeted(props, "wet")}
    stored.set_targeted(props, "wet", True)
    out["targeted_after"] = stored.is_targeted(props, "wet")
    stored.clear_targeted(props)
    out["cleared"] = stored.is_targeted(props, "wet")
    n = session.cached(session.space_file(props)).space.n_components
    lab_before = stored.stored_lab(props, n)
    live.flush(with_plot=False)  # the debounced solve, as the timer runs it
    out.update({"lab_moved": float(np.abs(stored.stored_lab(props, n) - lab_before).max()),
                "solve_status": props.status, "pending_after": sorted(live.pending()),
                "value_solved": [stored.slider_value(props, "wet"), stored.solved_value(props, "wet")],
                "targeted_solved": stored.is_targeted(props, "wet")})
    drawn = plot.flush()
    image = plot.preview(mat)
    pixels = np.empty(plot.SIZE * plot.SIZE * 4, dtype=np.float32)
    image.image_pixels_float.foreach_get(pixels)
    out.update({"plot_drawn": drawn, "plot_finite": bool(np.isfinite(pixels).all()),
                "plot_spread": float(pixels.reshape(-1, 4)[:, :3].std()), "status_after": props.status})
    return out


@step("reopen")
def _():
    path = root + "/study.blend"
    before = {n: stored.slider_value(props, n) for n in ("warm", "wet", "dusty")}
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    p = bpy.data.materials["PM Study"].perceptual
    return {"before": before, "after": {n: stored.slider_value(p, n) for n in ("warm", "wet", "dusty")},
            "items": [i.name for i in p.sliders], "active": p.active_attribute}


@step("release")
def _():
    mat = bpy.data.materials["PM Study"]  # the file was reopened: new Python objects
    p = mat.perceptual
    obj = bpy.data.objects.new("PM Study Object", bpy.data.meshes.new("PM Study Mesh"))
    obj.data.materials.append(mat)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    pins_before = draw()["pins"]
    returned = sorted(bpy.ops.appearance.release_slider(attribute="wet"))
    loaded = session.cached(session.space_file(p))
    start = live.start_lab(mat, loaded)
    n = loaded.space.n_components
    return {"pins_before": pins_before, "returned": returned, "targeted": stored.is_targeted(p, "wet"),
            "pins_after": draw()["pins"], "lab_error": float(np.abs(stored.stored_lab(p, n) - start).max()),
            "status": p.status}


@step("three_components")
def _():
    other = bpy.data.materials.new("PM Three").perceptual
    lab = np.arange(9, dtype=np.float64).reshape(3, 3) + 1.0
    stored.store_lab(other, lab)
    for x in ([0.1, 0.2, 0.3], [0.4, 0.5, 0.6]):
        stored.add_path_point(other, x)
    try:
        stored.check_components(6)
        refused = None
    except ValueError as exc:
        refused = str(exc)
    return {"lab": stored.stored_lab(other, 3).tolist(), "raw_lab": list(other.lab),
            "path": stored.path_points(other, 3).tolist(), "refused": refused}


bh.emit(result)
'''


@pytest.fixture(scope="module")
def study(extension_zip, custom_space, tmp_path_factory):
    root = tmp_path_factory.mktemp("vocab_blender")
    space_path = root / "study.npz"
    custom_space.save(space_path)
    result = blender_helpers.run_bpy_script(SCRIPT, root, str(extension_zip), str(space_path), str(root),
                                            timeout=300)
    return result


steps = blender_helpers.step_outcome


def test_a_space_of_three_attributes_gets_three_sliders_under_its_headings(study):
    loaded = steps(study, "loaded")
    assert loaded["returned"] == ["FINISHED"] and loaded["attributes"] == ["warm", "wet", "dusty"]
    # Before a start is chosen the panel lists the three by their labels, greyed out; no paper slider.
    before = loaded["unstarted"]
    assert before["sliders"] == [] and before["disabled"] == 3
    assert before["labels"] == ["Feel", "WAR", "Wet-looking", "Surface", "Dusty-looking"]
    assert not {"glossy", "metallic", "plastic"} & set(before["all_props"])
    # Choosing the start stores its three values (the live edit's write), and they are sliders from then on.
    for after in (loaded["draw"], steps(study, "stored")["draw"]):
        assert [s[1:] for s in after["sliders"]] == [["value", "WAR"], ["value", "Wet-looking"],
                                                     ["value", "Dusty-looking"]]
        assert [s[0] for s in after["sliders"]] == ["<PerceptualSlider 'warm'>", "<PerceptualSlider 'wet'>",
                                                    "<PerceptualSlider 'dusty'>"]
        assert after["labels"] == ["Feel", "Surface"] and after["disabled"] == 0
        assert after["pins"] == ["UNPINNED"] * 3  # none set yet


def test_the_plotted_attribute_is_one_of_the_space_vocabulary(study):
    enum = steps(study, "loaded")["enum"]
    assert enum["dusty"] == ["dusty", 1002]  # stored as a number past the paper's 0..13
    assert isinstance(enum["glossy"], str) and "glossy" in enum["glossy"]  # not an attribute of this space


def test_moving_a_study_slider_solves_the_edit_and_plots_that_attribute(study):
    m = steps(study, "moved")
    assert m["pending"] == ["PM Study"] and m["active"] == "wet" and m["status"] == ""
    assert m["value"] == pytest.approx(0.9) and not m["targeted"]
    assert m["targeted_after"] and not m["cleared"]
    # The flush solves it, from the start, with the study's slider as the target it keeps.
    assert m["lab_moved"] > 1e-4 and m["pending_after"] == [] and m["targeted_solved"]
    assert m["solve_status"].startswith(("target reached", "not reached")), m["solve_status"]
    assert m["value_solved"][0] == pytest.approx(m["value_solved"][1])
    assert m["plot_drawn"] == 1 and m["plot_finite"] and m["plot_spread"] > 0.01
    assert "slice plot" not in m["status_after"]


def test_a_study_slider_set_shows_a_pin_that_releases_it(study):
    r = steps(study, "release")
    assert r["pins_before"] == ["UNPINNED", "PINNED", "UNPINNED"]  # warm, wet, dusty: wet was moved
    assert r["returned"] == ["FINISHED"] and not r["targeted"] and r["pins_after"] == ["UNPINNED"] * 3
    assert r["lab_error"] < 1e-3 and r["status"] == "Wet-looking released; no slider is set"  # back at the start


def test_study_sliders_are_saved_in_the_blend_file(study):
    r = steps(study, "reopen")
    assert r["items"] == ["warm", "wet", "dusty"]
    solved = steps(study, "moved")["value_solved"][0]  # the slider shows what the solve reached
    assert r["after"] == pytest.approx(r["before"]) and r["after"]["wet"] == pytest.approx(solved)


def test_a_space_of_three_components_uses_the_first_values_of_the_vectors(study):
    t = steps(study, "three_components")
    assert t["lab"] == [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]]
    assert t["raw_lab"][9:] == [0.0] * 6
    np.testing.assert_allclose(t["path"], [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]], rtol=1e-6)
    assert "6 principal components" in t["refused"] and "\n" not in t["refused"]


def test_no_tracebacks_in_blender_output(study):
    noisy = [line for line in study["_stderr"].splitlines() if "Traceback" in line]
    assert not noisy, study["_stderr"][-3000:]
