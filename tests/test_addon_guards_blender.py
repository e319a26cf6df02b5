# SPDX-License-Identifier: GPL-3.0-or-later
"""The add-on's guards, through the real ``bpy`` wheel: bad state, bad files and failing callbacks.

One fresh ``bpy`` subprocess installs the extension zip and edits a material in the small synthetic
space (seeded as the cached built-in space, as in test_addon_ui_blender.py). Each step then feeds
the add-on something a user, a script or an old file can produce -- a FIFO in the presets folder,
NaN and far-away points in the slice plot's path, a stored Lab of the wrong length or type, a
callback that raises -- and records what the user would see (status line, report) and how long
it took. The tests check one thing each; the last one checks that nothing reached the console as
a traceback.
"""

from __future__ import annotations

import math

import pytest

import blender_helpers

pytestmark = pytest.mark.blender

SCRIPT = r'''
import json
import math
import os
import shutil
import sys
import time
import traceback
import types

import bpy
import numpy as np

import blender_helpers as bh

zip_path, space_path, human_space_path, root = sys.argv[1:5]
recorder = bh.Steps()
result, step = recorder.result, recorder.step



def execute(idname, **props):
    """Call an operator's execute() with a stand-in self, to see its return value and reports."""
    cls = getattr(bpy.types, "APPEARANCE_OT_" + idname)
    reports = []
    stand_in = types.SimpleNamespace(**props)
    stand_in.report = lambda kind, message: reports.append([sorted(kind)[0], message])
    returned = cls.execute(stand_in, bpy.context)
    return {"returned": sorted(returned), "reports": reports}


def new_material(name):
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:  # Blender 4.5 creates materials without a node tree
        mat.use_nodes = True
    return mat


def menu(mat):
    context = types.SimpleNamespace(material=mat, active_object=None)
    return bh.draw_panel(bpy.types.APPEARANCE_MT_presets, context)


try:
    module_name = bh.install_extension(zip_path, repo_module="pm_guard")
    addon = sys.modules[module_name + ".addon"]
    live, session, plot, operators = addon.live, addon.session, addon.plot, addon.operators
    ATTRIBUTES = sys.modules[module_name + ".core.perception.ratings"].ATTRIBUTES
    mat = new_material("PM Guard")
    obj = bpy.data.objects.new("PM Object", bpy.data.meshes.new("PM Mesh"))
    obj.data.materials.append(mat)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    shutil.copyfile(space_path, session.builtin_space_path())
    bpy.ops.appearance.use_builtin_space()
    session.wait(60)
    bpy.ops.appearance.choose_source(source="m03")
    props = mat.perceptual
    props.glossy = 0.3
    live.flush()
except Exception:
    result["errors"]["setup"] = traceback.format_exc()
    bh.emit(result)
    raise SystemExit(0)


@step("fifo_presets")
def _():
    folder = session.user_dir("presets")
    good = folder / "mine.json"
    bpy.ops.appearance.save_preset(name="Mine", description="test")
    os.mkfifo(folder / "fifo.json")  # opening it for reading would block until a writer comes
    (folder / "folder.json").mkdir()
    started = time.monotonic()
    files = [p.name for _, p in operators.preset_files()]
    calls = menu(mat)
    return {"files": files, "menu_seconds": time.monotonic() - started, "menu": calls,
            "good_exists": good.is_file(),
            "load_fifo": execute("load_preset", filepath=str(folder / "fifo.json")),
            "load_folder": execute("load_preset", filepath=str(folder / "folder.json"))}


@step("menu_fit")
def _():
    folder = session.user_dir("presets")
    mine = json.loads((folder / "mine.json").read_text())
    (folder / "for-human.json").write_text(json.dumps({**mine, "name": "For Humans", "space": "human",
                                                        "result": None}))
    own = {**mine, "format_version": 2, "source": "My Material (its Principled BSDF)", "result": None}
    (folder / "own-elsewhere.json").write_text(json.dumps(
        {**own, "name": "Own Elsewhere", "start": {"lab": mine["result"]["lab"], "space_fingerprint": "another"}}))
    (folder / "own-damaged.json").write_text(json.dumps(
        {**own, "name": "Own Damaged", "start": {"lab": mine["result"]["lab"], "space_fingerprint": None}}))
    (folder / "bad-values.json").write_text(json.dumps(  # valid JSON, a value loading refuses
        {**mine, "name": "Bad Values", "recipe": {**mine["recipe"], "targets": {"glossy": 7}}}))
    again = execute("save_preset", name="Mine", description="test")  # the same name: replaces mine.json
    return {"menu": menu(mat), "saved_again": again}


@step("plot_far_and_nan")
def _():
    lab = list(props.lab)
    x = list(props.path[-1].x)
    far = list(x); far[0] = 2e4          # a point far outside the plot (9 s per redraw before)
    nan = list(x); nan[1] = float("nan")
    for point in (far, x, nan, x, [-2e4] + x[1:], [float("inf")] * 5):
        props.path.add().x = point
    plot.schedule(mat)
    t0 = time.process_time()
    drawn = plot.flush()
    cpu = time.process_time() - t0
    image = plot.preview(mat)
    pixels = np.empty(plot.SIZE * plot.SIZE * 4, dtype=np.float32)
    image.image_pixels_float.foreach_get(pixels)
    # The plot's own timer function too (what Blender calls), with a far current point.
    props.lab = [2e4] + lab[1:]
    plot.schedule(mat)
    timer_returned = plot._tick()
    image.image_pixels_float.foreach_get(pixels)
    far_current_finite = bool(np.isfinite(pixels).all())
    # A NaN current point: one status line, nothing raised.
    props.lab = [float("nan")] + lab[1:]
    props.status = ""
    plot.schedule(mat)
    plot._tick()
    nan_status = props.status
    props.lab = lab
    return {"drawn": drawn, "cpu_s": cpu, "finite": bool(np.isfinite(pixels).all()),
            "timer_returned": timer_returned, "far_current_finite": far_current_finite,
            "nan_status": nan_status, "timer_left": bpy.app.timers.is_registered(plot._tick)}


@step("bad_stored_state")
def _():
    out = {}
    good_lab = list(props.lab)
    for case, key, value in (("short_lab", "lab", [1.0, 2.0]), ("int_lab", "lab", [1] * 15),
                             ("text_solved", "solved", "abc"), ("nan_lab", "lab", [float("nan")] * 15)):
        del props[key]
        props[key] = value
        props.status = ""
        props.rough = 0.9 if props.rough < 0.5 else 0.1  # a slider move: the live update must refuse
        live.flush()
        raw = props.get(key)
        out[case] = {"status": props.status,
                     "kept": None if raw is None else (raw if isinstance(raw, str) else list(raw)),
                     "plot": (plot.schedule(mat), plot.flush(), props.status)[2],
                     "apply": execute("apply"), "save": execute("save_preset", name="x", description="")}
        reset = bpy.ops.appearance.reset()
        out[case]["reset"] = sorted(reset)
        out[case]["after_reset"] = {"status": props.status, "lab_size": len(props.get("lab")),
                                    "solved_size": len(props.get("solved")),
                                    "lab_changed_from_zero": any(abs(v) > 1e-6 for v in props.lab)}
    return out


@step("guarded_callbacks")
def _():
    out = {}
    solve = live.update

    def broken(*args, **kwargs):
        raise RuntimeError("simulated bug in the solve")

    live.update = broken
    try:
        props.status = ""
        props.glossy = 0.6 if props.glossy < 0.5 else 0.4
        out["timer_returned"] = live._tick()  # what Blender's timer calls
        out["timer_status"] = props.status
    finally:
        live.update = solve
    changed = live.on_attribute_changed
    live.on_attribute_changed = broken
    try:
        props.status = ""
        props.matte = 0.6 if props.matte < 0.5 else 0.4  # the update callback must not raise
        out["update_status"] = props.status
    finally:
        live.on_attribute_changed = changed
    live.flush()

    def done_broken(job):
        raise KeyError("a job's on_done failed")

    session.start("guard-test", "Guard test", lambda job: 1, done_broken)
    session.wait(10)
    out["job_message"] = session.last_message
    return out


@step("progress")
def _():
    import threading

    release = threading.Event()

    def work(job):
        job.log("first step")
        job.log("  a detail")
        job.log("second step")
        release.wait(10)
        return 1

    job = session.start("progress-test", "Progress test", work, steps=4)
    deadline = time.monotonic() + 10
    while job.message != "second step" and time.monotonic() < deadline:
        time.sleep(0.01)
    draw = bh.draw_panel(bpy.types.APPEARANCE_PT_main, bpy.context)
    fraction = job.fraction
    release.set()
    session.wait(10)
    return {"draw": draw, "fraction": fraction}


@step("wrong_file")
def _():
    text = os.path.join(root, "notes.npz")
    with open(text, "w") as f:
        f.write("these are my notes, not a control space")
    pickled = os.path.join(root, "array.npz")  # a .npy holding a pickled object, renamed
    np.save(pickled + ".npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    os.replace(pickled + ".npy", pickled)
    folder = os.path.join(root, "a-folder.npz")
    os.mkdir(folder)
    return {"text": execute("load_space", filepath=text), "pickled": execute("load_space", filepath=pickled),
            "folder": execute("load_space", filepath=folder)}


@step("spaces")
def _():
    other = new_material("PM Rated File")
    with bpy.context.temp_override(material=other):
        loaded = bpy.ops.appearance.load_space(filepath=human_space_path)
    prefs = session.preferences()
    listed = [f.path for f in prefs.space_files]
    known = [[k.kind, k.label, k.scores, k.state] for k in session.known_spaces()]
    calls = []
    addon.preferences.draw_spaces(bh.RecordingLayout(calls))
    # The test spaces name no recipe and no slider scale in their provenance, as spaces built before
    # SLIDER_RECIPE did; naming the recipe alone still leaves the note (no scale), both clear it.
    SLIDER_RECIPE = sys.modules[module_name + ".core.perception.functionals"].SLIDER_RECIPE
    notes = {k.kind: k.note for k in session.known_spaces()}
    provenance = session.cached(human_space_path).space.provenance
    provenance["functionals"] = dict(SLIDER_RECIPE)
    notes_recipe_only = {k.kind: k.note for k in session.known_spaces()}
    provenance["slider_scale"] = {"knots": 20, "starts": 24}
    notes_current = {k.kind: k.note for k in session.known_spaces()}
    del provenance["functionals"], provenance["slider_scale"]
    third = new_material("PM Human Button")
    with bpy.context.temp_override(material=third):
        human = bpy.ops.appearance.use_human_space()  # no built human space: uses the loaded rated file
        session.wait(30)
    p = third.perceptual
    return {"loaded": sorted(loaded), "listed": listed, "known": known, "draw": calls, "notes": notes,
            "notes_current": notes_current, "notes_recipe_only": notes_recipe_only,
            "human": sorted(human), "human_kind": p.space_kind, "human_path": p.space_path,
            "human_label": p.space_label, "human_applied": p.applied}


@step("descriptions")
def _():
    missing, checked = [], []
    # The add-on's property groups, found from where they hang (material, preferences) and from each other.
    groups, todo = {}, [bpy.types.Material.bl_rna.properties[n].fixed_type
                        for n in ("perceptual", "perceptual_principled")] + [session.preferences().bl_rna]
    while todo:
        struct = todo.pop()
        if struct.identifier not in groups:
            groups[struct.identifier] = struct
            todo += [p.fixed_type for p in struct.properties if p.type in {'POINTER', 'COLLECTION'}
                     and p.fixed_type.identifier.startswith("Perceptual")]
    structs = list(groups.values())
    # An operator's own properties live on its properties struct, not on the operator type.
    structs += [getattr(bpy.ops.appearance, name).get_rna_type() for name in dir(bpy.ops.appearance)]
    for struct in structs:
        inherited = {p.identifier for p in struct.base.properties} if struct.base is not None else set()
        for prop in struct.properties:
            if prop.identifier in inherited or prop.identifier == "rna_type" or prop.is_hidden:
                continue
            checked.append(f"{struct.identifier}.{prop.identifier}")
            if not prop.description.strip():
                missing.append(f"{struct.identifier}.{prop.identifier}")
    hue = bpy.types.Material.bl_rna.properties["perceptual"].fixed_type.properties["hue_shift"]
    return {"missing": sorted(set(missing)), "checked": checked, "hue_subtype": hue.subtype, "hue_range": [hue.hard_min, hue.hard_max]}


@step("presets_folder_is_a_file")
def _():
    folder = session.user_dir("presets")
    aside = folder.with_name("presets-aside")
    shutil.move(str(folder), str(aside))
    folder.write_text("not a folder\n")
    try:
        saved = execute("save_preset", name="Blocked", description="")
        files = [p.name for _, p in operators.preset_files()]
        calls = menu(mat)
    finally:
        folder.unlink()
        shutil.move(str(aside), str(folder))
    return {"saved": saved, "files": files, "menu_calls": len(calls),
            "in_cwd": os.path.exists(os.path.join(os.getcwd(), "blocked.json"))}


# Last: it opens a file, which replaces every material the steps above use.
@step("old_hue_units")
def _():
    live.schedule(mat)  # "guarded_callbacks" left a slider change unsolved: solve it, so nothing is pending
    live.flush()
    old, new, saturated = mat.copy(), mat.copy(), mat.copy()
    old.name, new.name, saturated.name = "PM Old Hue", "PM New Hue", "PM Old Saturation"
    old.use_fake_user = new.use_fake_user = saturated.use_fake_user = True  # a material without users is not saved
    saturated.perceptual["saturation"] = 5.0  # allowed up to 10 before; RNA would read it back as it is
    # The old add-on's file: hue_shift a plain float in degrees, no units marker, an edit in a space.
    old.perceptual["hue_shift"] = 40.0
    if "units_version" in old.perceptual:
        del old.perceptual["units_version"]
    with live.writing():  # the new add-on's state: radians, marked (by the start it was copied from)
        new.perceptual.hue_shift = math.radians(40.0)
    before = {m.name: {"lab": list(m.perceptual.lab), "marker": m.perceptual.get("units_version")}
              for m in (old, new)}
    blend = os.path.join(root, "old-hue.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    bpy.ops.wm.open_mainfile(filepath=blend)
    after = {name: {"hue": bpy.data.materials[name].perceptual.hue_shift,
                    "lab": list(bpy.data.materials[name].perceptual.lab),
                    "marker": bpy.data.materials[name].perceptual.get("units_version"),
                    "pending": name in live.pending()} for name in before}
    loaded = bpy.data.materials["PM Old Saturation"]
    clamped = {"saturation": loaded.perceptual.saturation, "status": loaded.perceptual.status}
    loaded.perceptual.glossy = min(1.0, loaded.perceptual.glossy + 0.05)  # a slider move solves again
    live.flush()
    clamped["status_after_move"] = loaded.perceptual.status
    return {"before": before, "after": after, "clamped": clamped}


bh.emit(result)
'''


@pytest.fixture(scope="module")
def space_file(synthetic_space, tmp_path_factory):
    """The synthetic control space saved to a file the bpy subprocess can load."""
    path = tmp_path_factory.mktemp("guard_space") / "synthetic-space.npz"
    synthetic_space.save(path)
    return path


@pytest.fixture(scope="module")
def human_space_file(synthetic_space, tmp_path_factory):
    """A stand-in for a human-rated space built on the command line: the synthetic one, rated."""
    from core.space.control import ControlSpace

    s = synthetic_space
    stand_in = ControlSpace(s.basis, s.hull, s.functionals, s.library_names, s.library_coefficients,
                            {**s.provenance, "scores": "human", "name": "CLI rated space"})
    path = tmp_path_factory.mktemp("guard_human") / "cli-human.npz"
    stand_in.save(path)
    return path


@pytest.fixture(scope="module")
def guards(extension_zip, space_file, human_space_file, tmp_path_factory):
    """Run the whole scenario once; return its JSON result."""
    root = tmp_path_factory.mktemp("bpy_guards")
    result = blender_helpers.run_bpy_script(SCRIPT, root, str(extension_zip), str(space_file),
                                            str(human_space_file), str(root), timeout=150)
    if "setup" in result["errors"]:
        pytest.fail("setup failed:\n" + result["errors"]["setup"] + result["_stderr"][-3000:], pytrace=False)
    return result


steps = blender_helpers.step_outcome


def calls_of(calls, method):
    return [(path, args, kwargs) for path, m, args, kwargs in calls if m == method]


def texts(calls):
    return [kwargs.get("text", args[0] if args else None) for _, args, kwargs in calls_of(calls, "label")]


# ---------------------------------------------------------------------------------------------
# Presets folder


def test_a_fifo_or_folder_in_the_presets_folder_is_skipped_by_the_menu(guards):
    f = steps(guards, "fifo_presets")
    assert f["good_exists"] and "mine.json" in f["files"]
    assert "fifo.json" not in f["files"] and "folder.json" not in f["files"]
    # Reading the FIFO would block forever (the test would time out); a bound of seconds says it did not.
    assert f["menu_seconds"] < 10


def test_a_presets_folder_that_cannot_be_made_is_one_error_and_nothing_lands_elsewhere(guards):
    f = steps(guards, "presets_folder_is_a_file")
    # Blender answered "" for the folder, and the preset was once saved into the current folder.
    assert f["saved"]["returned"] == ["CANCELLED"] and not f["in_cwd"]
    assert f["saved"]["reports"][0][0] == "ERROR" and "presets folder could not be made" in f["saved"]["reports"][0][1]
    assert f["files"] and all(not name.startswith("blocked") for name in f["files"])  # the shipped ones still list
    assert f["menu_calls"] > 0


@pytest.mark.parametrize("case", ("load_fifo", "load_folder"))
def test_loading_a_fifo_or_folder_as_a_preset_is_one_error(guards, case):
    outcome = steps(guards, "fifo_presets")[case]
    assert outcome["returned"] == ["CANCELLED"]
    assert [kind for kind, _ in outcome["reports"]] == ["ERROR"]
    assert "not a file" in outcome["reports"][0][1]


def test_presets_menu_offers_only_presets_that_fit_the_space(guards):
    calls = steps(guards, "menu_fit")["menu"]
    enabled = [kwargs["text"] for _, args, kwargs in calls_of(calls, "operator") if args == ["appearance.load_preset"]
               and kwargs.get("text") != "From File..."]
    disabled_rows = {path for path, method, args, _ in calls if method == "set" and args == ["enabled", False]}
    greyed = [kwargs["text"] for path, args, kwargs in calls_of(calls, "label") if path in disabled_rows]
    assert enabled == ["Mine (predicted)"]  # the user's preset, made in this (predicted) space
    assert "For Humans (human-rated): for a human-rated space" in greyed
    assert "Own Elsewhere (predicted): made from an own start in another space" in greyed
    assert "Own Damaged (predicted): its 'start' is damaged (see presets/README.md)" in greyed
    # Listed as enabled once, though loading it refuses the value.
    assert any(t.startswith("Bad Values (predicted): ") and "recipe.targets.glossy" in t for t in greyed), greyed
    again = steps(guards, "menu_fit")["saved_again"]
    assert again["returned"] == ["FINISHED"] and again["reports"][0][0] == "WARNING"
    assert "replacing the preset saved there before" in again["reports"][0][1]
    # The shipped presets start from materials of the built-in library, which this library lacks.
    # The shipped presets: 6 start from materials of the built-in library, which this library lacks;
    # 4 are for the human-rated space.
    shipped = [t for t in greyed if not t.startswith(("For Humans", "Own "))]
    assert sum("(predicted): needs " in t and "not in this library" in t for t in shipped) == 6, shipped
    assert sum("(human-rated): for a human-rated space" in t for t in shipped) == 4, shipped


# ---------------------------------------------------------------------------------------------
# Slice plot


def test_slice_plot_draws_far_and_nan_path_points_quickly(guards):
    p = steps(guards, "plot_far_and_nan")
    assert p["drawn"] == 1 and p["finite"]
    # 5.8 s of CPU before the fix (a Python loop over every pixel of a 2e4-long segment); now
    # the path is clipped to the plot. 1 s leaves room for a loaded machine (it takes ~0.01 s).
    assert p["cpu_s"] < 1.0


def test_slice_plot_timer_survives_far_and_nan_current_points(guards):
    p = steps(guards, "plot_far_and_nan")
    assert p["timer_returned"] is None and not p["timer_left"]
    assert p["far_current_finite"]
    assert p["nan_status"].startswith("slice plot: ") and "Reset" in p["nan_status"]


# ---------------------------------------------------------------------------------------------
# Stored state


@pytest.mark.parametrize("case, words", (("short_lab", "has 2 values instead of 15"),
                                         ("int_lab", "holds integers"),
                                         ("text_solved", "is a str"),
                                         ("nan_lab", "NaN")))
def test_a_damaged_stored_state_is_reported_and_not_edited_from_zero(guards, case, words):
    s = steps(guards, "bad_stored_state")[case]
    assert words in s["status"] and "press Reset" in s["status"], s["status"]
    assert "target reached" not in s["status"]
    assert s["kept"] is not None  # refused before anything read it (an RNA read would drop it)
    assert "Reset" in s["plot"]
    for op in ("apply", "save"):
        assert s[op]["returned"] == ["CANCELLED"] and s[op]["reports"][0][0] == "ERROR", s[op]


@pytest.mark.parametrize("case", ("short_lab", "int_lab", "text_solved", "nan_lab"))
def test_reset_repairs_a_damaged_stored_state(guards, case):
    s = steps(guards, "bad_stored_state")[case]
    assert s["reset"] == ["FINISHED"]
    after = s["after_reset"]
    assert after["status"] == "started from m03"
    assert after["lab_size"] == 15 and after["solved_size"] == 14 and after["lab_changed_from_zero"]


# ---------------------------------------------------------------------------------------------
# Callbacks


def test_failures_in_timers_updates_and_jobs_become_status_lines(guards):
    g = steps(guards, "guarded_callbacks")
    assert g["timer_returned"] is None
    assert "failed (RuntimeError: simulated bug in the solve)" in g["timer_status"]
    assert "failed (RuntimeError: simulated bug in the solve)" in g["update_status"]
    assert g["job_message"] == "Guard test: a job's on_done failed"


def test_long_jobs_show_a_bar_that_moves_with_their_steps(guards):
    p = steps(guards, "progress")
    assert p["fraction"] == pytest.approx(1 / 4)  # one of four steps done; the detail line is not a step
    bars = [kwargs for _, _, kwargs in calls_of(p["draw"], "progress")]
    assert bars and bars[0]["factor"] == pytest.approx(0.25) and bars[0]["text"].startswith("second step (")


# ---------------------------------------------------------------------------------------------
# Wrong files, spaces, descriptions


@pytest.mark.parametrize("case", ("text", "pickled", "folder"))
def test_a_wrong_space_file_says_what_was_expected(guards, case):
    outcome = steps(guards, "wrong_file")[case]
    assert outcome["returned"] == ["CANCELLED"]
    kind, message = outcome["reports"][0]
    assert kind == "ERROR" and "python -m core build-space" in message, message
    assert "pickle" not in message.lower()


def test_preferences_list_every_known_space_with_rated_or_predicted(guards):
    s = steps(guards, "spaces")
    assert s["loaded"] == ["FINISHED"] and len(s["listed"]) == 1 and s["listed"][0].endswith("cli-human.npz")
    kinds = {k[0]: k for k in s["known"]}
    assert kinds["BUILTIN"][2] == "predicted" and kinds["BUILTIN"][3] == "loaded"
    assert kinds["HUMAN"][2] == "human" and "download" in kinds["HUMAN"][3]
    assert kinds["FILE"][1:] == ["CLI rated space", "human", "loaded"]
    shown = " | ".join(t for t in texts(s["draw"]) if t)
    assert "CLI rated space: attributes rated by people" in shown
    assert "attributes predicted by a model" in shown
    assert "Preferences > System > Network > Allow Online Access" in shown
    # A space built by an earlier version (another recipe, or no slider scale) says so, and how to rebuild
    # it; not once current.
    assert "earlier version" in s["notes"]["FILE"] and "build-space" in s["notes"]["FILE"], s["notes"]
    assert "earlier version" in shown and s["notes"]["BUILTIN"] == ""  # the built-in one is rebuilt by itself
    assert "earlier version" in s["notes_recipe_only"]["FILE"] and s["notes_current"]["FILE"] == ""


def test_the_human_button_uses_a_loaded_human_rated_file(guards):
    s = steps(guards, "spaces")
    # Bound to the file; the material keeps its own Principled BSDF until a start is chosen (addon/start.py).
    assert s["human"] == ["FINISHED"] and s["human_kind"] == "FILE" and not s["human_applied"]
    assert s["human_path"].endswith("cli-human.npz") and "learned from human ratings" in s["human_label"]


def test_every_property_has_a_description_and_hue_is_an_angle(guards):
    d = steps(guards, "descriptions")
    # The ones the issue named, to show the check reaches material, operator and preferences properties.
    assert {"PerceptualMaterialProperties.space_kind", "PerceptualMaterialProperties.plot_x",
            "PerceptualMaterialProperties.node_group", "APPEARANCE_OT_cancel_job.key",
            "APPEARANCE_OT_save_preset.name", "APPEARANCE_OT_choose_source.source",
            "APPEARANCE_OT_save_asset.thumbnail", "PerceptualPreferences.space_files"} <= set(d["checked"])
    assert d["missing"] == []
    assert d["hue_subtype"] == "ANGLE"
    assert d["hue_range"] == pytest.approx([-3.14159265, 3.14159265], abs=1e-6)  # +-180 degrees in radians


# ---------------------------------------------------------------------------------------------
# Old files


def test_a_hue_shift_saved_in_degrees_is_read_as_radians_once(guards):
    s = steps(guards, "old_hue_units")
    old, new = s["after"]["PM Old Hue"], s["after"]["PM New Hue"]
    assert s["before"]["PM Old Hue"]["marker"] is None and s["before"]["PM New Hue"]["marker"] == 2
    # hue_shift is a float32 property: radians(40) = 0.698 holds to ~4e-8, so 1e-6 says "the same angle".
    assert old["hue"] == pytest.approx(math.radians(40.0), abs=1e-6) and old["marker"] == 2
    assert new["hue"] == pytest.approx(math.radians(40.0), abs=1e-6) and new["marker"] == 2  # not converted again
    for name, state in s["after"].items():  # nothing else moved, nothing to solve
        assert state["lab"] == pytest.approx(s["before"][name]["lab"], abs=1e-6) and not state["pending"], name


def test_a_saturation_saved_beyond_its_limit_is_lowered_on_load_and_edits_go_on(guards):
    c = steps(guards, "old_hue_units")["clamped"]
    assert c["saturation"] == pytest.approx(2.0) and c["status"] == "saturation 5 lowered to 2, its limit now"
    assert c["status_after_move"].startswith(("target reached", "not reached")), c["status_after_move"]


def test_no_tracebacks_in_blender_output(guards):
    noisy = [line for line in guards["_stderr"].splitlines() if "Traceback" in line]
    assert not noisy, guards["_stderr"][-3000:]
