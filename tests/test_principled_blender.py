# SPDX-License-Identifier: GPL-3.0-or-later
"""Perceptual sliders on an ordinary Principled BSDF (addon/principled/), through the real ``bpy`` wheel.

The parameter-space functionals are built here, in the pytest process, from the ``synthetic_space``
fixture (:func:`core.edit.analytic.build_from_space` on 300 fit cells, ~2 s) and saved to a file
that the bpy subprocess passes to ``appearance.principled_enable``. One subprocess installs the
extension zip and runs every step; the tests check one aspect each.
"""

from __future__ import annotations

import pytest

import blender_helpers

pytestmark = pytest.mark.blender

SCRIPT = r'''
import sys
import traceback
import types

import bpy
import addon_utils  # after bpy, which puts Blender's modules on the path

import blender_helpers as bh

zip_path, functionals_path, root, old_functionals_path = sys.argv[1:5]
recorder = bh.Steps()
result, step = recorder.result, recorder.step



def use(material):
    obj.active_material = material
    return material


def node_state(material):
    node = next(n for n in material.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    return {"name": node.name, "base": list(node.inputs["Base Color"].default_value)[:3],
            "metallic": node.inputs["Metallic"].default_value, "roughness": node.inputs["Roughness"].default_value,
            "specular": node.inputs["Specular IOR Level"].default_value}


def props_state(material):
    p = material.perceptual_principled
    return {"enabled": p.enabled, "node": p.node_name, "base": list(p.base_color), "metallic": p.metallic_input,
            "roughness": p.roughness_input, "specular": p.specular_input, "predicted": list(p.predicted),
            "sliders": {a: getattr(p, a) for a in ATTRIBUTES}, "status": p.status, "source": p.source_label}


def with_nodes(material):
    if material.node_tree is None:  # Blender 4.5 creates materials without a node tree
        material.use_nodes = True
    return material


def execute(**props):
    cls = bpy.types.APPEARANCE_OT_principled_enable
    reports = []
    stand_in = types.SimpleNamespace(**{"filepath": "", **props})
    stand_in.report = lambda kind, message: reports.append([sorted(kind)[0], message])
    return {"returned": sorted(cls.execute(stand_in, bpy.context)), "reports": reports}


try:
    module_name = bh.install_extension(zip_path, repo_module="pm_principled")
    principled = sys.modules[module_name + ".addon.principled.sliders"]  # the slider solve, timed
    ATTRIBUTES = sys.modules[module_name + ".core.perception.ratings"].ATTRIBUTES
    LABELS = sys.modules[module_name + ".core.perception.ratings"].ATTRIBUTE_LABELS
    mat = bpy.data.materials.new("PM Principled")  # Blender 5.0: a Principled BSDF wired to the output
    if mat.node_tree is None:  # Blender 4.5 creates materials without a node tree
        mat.use_nodes = True
    obj = bpy.data.objects.new("PM Object", bpy.data.meshes.new("PM Mesh"))
    obj.data.materials.append(mat)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
except Exception:
    result["errors"]["setup"] = traceback.format_exc()
    bh.emit(result)
    raise SystemExit(0)


@step("disabled_draw")
def _():
    return bh.draw_panel(bpy.types.APPEARANCE_PT_principled, bpy.context)


@step("enable")
def _():
    node = next(n for n in use(mat).node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    node.inputs["Base Color"].default_value = (0.5, 0.3, 0.2, 1.0)
    node.inputs["Metallic"].default_value = 0.2
    node.inputs["Roughness"].default_value = 0.4
    node.inputs["Specular IOR Level"].default_value = 0.6
    returned = bpy.ops.appearance.principled_enable(filepath=functionals_path)
    return {"returned": sorted(returned), "props": props_state(mat), "node": node_state(mat)}


@step("slider")
def _():
    p = mat.perceptual_principled
    before = {"props": props_state(mat), "node": node_state(mat)}
    target = min(1.0, p.predicted[ATTRIBUTES.index("metallic")] + 0.25)
    setattr(p, "metallic", target)  # the slider "Metallic" (attribute), not the node's Metallic input
    after = {"props": props_state(mat), "node": node_state(mat)}
    latencies = []
    for i in range(10):
        setattr(p, "glossy", 0.2 + 0.06 * i)
        latencies.append(principled.last_latency_s)
    return {"before": before, "after": after, "target": target, "latency": principled.last_latency_s,
            "latencies": latencies}


@step("back_and_forth")
def _():
    # Sliders set, then one moved back and forth: the same slider values give the same parameters.
    # Enable first: a new edit, started at the node's current values.
    use(mat)
    bpy.ops.appearance.principled_enable(filepath=functionals_path)
    p = mat.perceptual_principled
    start = props_state(mat)
    p.glossy = 0.6
    p.metallic = 0.3
    first = props_state(mat)
    for _ in range(20):
        p.metallic = 0.8
        p.metallic = 0.3
    again, targeted = props_state(mat), list(p.targeted)
    # A material enabled by a version that kept no start: its first slider move starts the edit there.
    p.has_start = False
    before_old = props_state(mat)
    p.rough = min(1.0, p.rough + 0.1)
    return {"start": start, "first": first, "again": again, "targeted": targeted,
            "before_old": before_old, "after_old": props_state(mat),
            "start_after_old": list(p.start),
            "targeted_after_old": list(p.targeted)}


@step("release")
def _():
    # Two sliders set, then released one by one with their pins.
    use(mat)
    bpy.ops.appearance.principled_enable(filepath=functionals_path)
    p = mat.perceptual_principled
    p.glossy = 0.6
    p.metallic = 0.3
    drawn = bh.draw_panel(bpy.types.APPEARANCE_PT_principled, bpy.context)
    start = principled.start_of(p)
    alone = principled.space_for(p).edit(start, {"metallic": p.metallic})  # metallic as if set alone
    returned = sorted(bpy.ops.appearance.principled_release(attribute="glossy"))
    released = {"props": props_state(mat), "node": node_state(mat), "targeted": list(p.targeted)}
    cls = bpy.types.APPEARANCE_OT_principled_release
    errors = {}
    for name in ("glossy", "shiny"):
        reports = []
        stand_in = types.SimpleNamespace(attribute=name, report=lambda kind, m: reports.append([sorted(kind)[0], m]))
        errors[name] = {"returned": sorted(cls.execute(stand_in, bpy.context)), "reports": reports}
    bpy.ops.appearance.principled_release(attribute="metallic")
    none_set = {"props": props_state(mat), "targeted": list(p.targeted)}
    # Two set again, then the node changed by hand: a pin starts the edit again at the node, keeping it.
    p.glossy, p.metallic = 0.6, 0.3
    node = next(n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    node.inputs["Roughness"].default_value = 0.85
    bpy.ops.appearance.principled_release(attribute="glossy")
    by_hand = {"targeted": list(p.targeted), "status": p.status, "roughness": node_state(mat)["roughness"]}
    # A release whose solve fails says so in one line and leaves the slider set.
    p.glossy, p.metallic = 0.6, 0.3
    space = principled.space_for(p)

    def broken(*args, **kwargs):
        raise ValueError("solver broke")

    space.edit = broken
    reports = []
    stand_in = types.SimpleNamespace(attribute="glossy", report=lambda kind, m: reports.append([sorted(kind)[0], m]))
    try:
        failed = {"returned": sorted(cls.execute(stand_in, bpy.context)), "reports": reports}
    finally:
        del space.edit
    failed["targeted"] = [a for a, flag in zip(ATTRIBUTES, p.targeted) if flag]
    return {"drawn": drawn, "start": start, "alone": alone, "returned": returned, "released": released,
            "errors": errors, "none_set": none_set, "by_hand": by_hand, "failed": failed}


@step("hand_edit")
def _():
    # The artist changes the node by hand, then moves a slider: the change is the new start, not undone.
    use(mat)
    p = mat.perceptual_principled
    p.metallic = 0.5
    node = next(n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    node.inputs["Roughness"].default_value = 0.9
    node.inputs["Base Color"].default_value = (0.1, 0.5, 0.2, 1.0)
    by_hand = node_state(mat)
    p.glossy = min(1.0, p.glossy + 0.05)
    return {"by_hand": by_hand, "start": list(p.start), "targeted": list(p.targeted), "status": p.status,
            "after": props_state(mat)}


@step("several_set")
def _():
    # Sliders set to far values: the status names every set slider the solve missed, not only the last.
    use(mat)
    bpy.ops.appearance.principled_enable(filepath=functionals_path)
    p = mat.perceptual_principled
    for name, value in (("glossy", 1.0), ("metallic", 0.0), ("rough", 1.0), ("bright", 0.0)):
        setattr(p, name, value)
    return {"props": props_state(mat), "labels": {a: LABELS[a] for a in ("glossy", "metallic", "rough", "bright")}}


@step("clipped_start")
def _():
    # A node at Roughness 0 starts at the model's least roughness: not a change by hand at the first move.
    use(mat)
    node = next(n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    node.inputs["Roughness"].default_value = 0.0
    bpy.ops.appearance.principled_enable(filepath=functionals_path)
    p = mat.perceptual_principled
    node.name = "PM Renamed"
    p.glossy = min(1.0, p.glossy + 0.05)
    return {"status": p.status, "node_name": p.node_name, "roughness": p.roughness_input}


@step("failed_solve")
def _():
    # A solve that fails says so in the status and leaves its slider unset (not a target later).
    use(mat)
    bpy.ops.appearance.principled_enable(filepath=functionals_path)
    p = mat.perceptual_principled
    space = principled.space_for(p)

    def broken(*args, **kwargs):
        raise ValueError("solver broke")

    space.edit = broken
    try:
        p.soft = 0.9
    finally:
        del space.edit
    return {"targeted": list(p.targeted), "status": p.status}


@step("enabled_draw")
def _():
    context = types.SimpleNamespace(material=mat, active_object=obj)
    return {"viewport": bh.draw_panel(bpy.types.APPEARANCE_PT_principled, bpy.context),
            "material": bh.draw_panel(bpy.types.APPEARANCE_PT_principled_material, context)}


@step("old_recipe_draw")
def _():
    # Functionals fitted by an earlier version's recipe still drive the sliders, and the panel says so.
    use(mat)
    returned = bpy.ops.appearance.principled_enable(filepath=old_functionals_path)
    drawn = bh.draw_panel(bpy.types.APPEARANCE_PT_principled, bpy.context)
    bpy.ops.appearance.principled_enable(filepath=functionals_path)
    return {"returned": sorted(returned), "drawn": drawn,
            "current": bh.draw_panel(bpy.types.APPEARANCE_PT_principled, bpy.context)}


@step("node_added")
def _():
    bare = use(with_nodes(bpy.data.materials.new("PM Bare")))
    for n in [n for n in bare.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled"]:
        bare.node_tree.nodes.remove(n)
    returned = bpy.ops.appearance.principled_enable(filepath=functionals_path)
    out = next(n for n in bare.node_tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    link = out.inputs["Surface"].links[0].from_node.bl_idname if out.inputs["Surface"].is_linked else None
    return {"returned": sorted(returned), "linked_from": link, "enabled": bare.perceptual_principled.enabled}


@step("other_shader")
def _():
    diffuse = use(with_nodes(bpy.data.materials.new("PM Diffuse")))
    tree = diffuse.node_tree
    for n in [n for n in tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled"]:
        tree.nodes.remove(n)
    shader = tree.nodes.new("ShaderNodeBsdfDiffuse")
    out = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    tree.links.new(shader.outputs["BSDF"], out.inputs["Surface"])
    try:
        bpy.ops.appearance.principled_enable(filepath=functionals_path)
        ops_error = None
    except RuntimeError as exc:
        ops_error = str(exc)
    return {"execute": execute(filepath=functionals_path), "ops_error": ops_error,
            "enabled": diffuse.perceptual_principled.enabled,
            "nodes": sorted(n.bl_idname for n in tree.nodes)}


@step("missing_file")
def _():
    use(mat)
    return execute(filepath=root + "/no-such-functionals.npz")


@step("disable_addon")
def _():
    addon_utils.disable(module_name, default_set=True)
    return {"pointer": hasattr(bpy.types.Material, "perceptual_principled"),
            "panel": hasattr(bpy.types, "APPEARANCE_PT_principled")}


bh.emit(result)
'''


@pytest.fixture(scope="module")
def functionals_file(synthetic_space, tmp_path_factory):
    """Principled functionals fitted to the synthetic space's library, saved for the subprocess."""
    from core.edit.analytic import build_from_space

    folder = tmp_path_factory.mktemp("principled")
    result = build_from_space(synthetic_space, n_cells=300)
    result.save(folder / "synthetic-principled.npz")
    del result.provenance["functionals"]  # as an earlier version wrote them: no recipe named
    result.save(folder / "synthetic-principled-old.npz")
    return folder / "synthetic-principled.npz"


@pytest.fixture(scope="module")
def run(extension_zip, functionals_file, tmp_path_factory):
    root = tmp_path_factory.mktemp("bpy_principled")
    old = functionals_file.with_name("synthetic-principled-old.npz")
    result = blender_helpers.run_bpy_script(SCRIPT, root, str(extension_zip), str(functionals_file), str(root),
                                            str(old), timeout=120)
    if "setup" in result["errors"]:
        pytest.fail("setup failed:\n" + result["errors"]["setup"] + result["_stderr"][-3000:], pytrace=False)
    return result


def outcome(run, name):
    if name in run["errors"]:
        pytest.fail(f"step {name!r} raised:\n{run['errors'][name]}", pytrace=False)
    return run["steps"][name]


def labels(calls):
    return [kwargs.get("text", args[0] if args else None) for _, m, args, kwargs in calls if m == "label"]


def test_enable_reads_the_node_params(run):
    s = outcome(run, "enable")
    assert s["returned"] == ["FINISHED"]
    p = s["props"]
    assert p["enabled"] and p["node"] == s["node"]["name"]
    assert p["base"] == pytest.approx([0.5, 0.3, 0.2], abs=1e-6)
    assert (p["metallic"], p["roughness"], p["specular"]) == pytest.approx((0.2, 0.4, 0.6), abs=1e-6)
    assert all(0.0 <= v <= 1.0 for v in p["predicted"]) and len(set(p["predicted"])) > 1
    # Sliders start at the predictions of the node's values; enabling leaves the node alone.
    assert [p["sliders"][a] for a in p["sliders"]] == pytest.approx(p["predicted"], abs=1e-6)
    assert s["node"]["metallic"] == pytest.approx(0.2)
    assert p["source"] == "synthetic test space (predicted)"  # not "library of ... library of ..."


def test_metallic_slider_moves_prediction_and_node(run):
    s = outcome(run, "slider")
    before, after = s["before"], s["after"]
    k = list(before["props"]["sliders"]).index("metallic")
    assert after["props"]["predicted"][k] > before["props"]["predicted"][k] + 0.05  # the readout follows
    assert after["props"]["sliders"]["metallic"] == pytest.approx(s["target"])
    # The node's inputs are the solved params (written back), and they changed.
    node, props = after["node"], after["props"]
    assert node["base"] == pytest.approx(props["base"], abs=1e-5)
    assert (node["metallic"], node["roughness"], node["specular"]) == pytest.approx(
        (props["metallic"], props["roughness"], props["specular"]), abs=1e-5)
    changed = [abs(after["node"][n] - before["node"][n]) for n in ("metallic", "roughness", "specular")]
    assert max(changed) > 1e-3
    # Other sliders follow the new predictions.
    assert [v for a, v in props["sliders"].items() if a != "metallic"] == pytest.approx(
        [v for i, v in enumerate(props["predicted"]) if i != k], abs=1e-6)


def test_a_slider_value_gives_one_set_of_parameters_whatever_the_path(run):
    s = outcome(run, "back_and_forth")
    first, again = s["first"], s["again"]
    # Solved in one process from the same start and targets, stored in float32 properties.
    for key in ("base", "metallic", "roughness", "specular", "predicted"):
        assert again[key] == pytest.approx(first[key], abs=1e-6), key
    assert first["sliders"]["glossy"] == pytest.approx(0.6)  # a slider set stays a target at its value
    names = list(first["sliders"])
    assert sorted(names[i] for i, flag in enumerate(s["targeted"]) if flag) == ["glossy", "metallic"]
    old = s["before_old"]
    assert s["start_after_old"] == pytest.approx([*old["base"], old["metallic"], old["roughness"], old["specular"]],
                                                 abs=1e-6)
    assert [names[i] for i, flag in enumerate(s["targeted_after_old"]) if flag] == ["rough"]


def test_a_pinned_slider_releases_and_the_others_are_solved_alone(run):
    s = outcome(run, "release")
    pins = [args[1] for _, m, args, _ in s["drawn"] if m == "operator_property" and args[0] == "attribute"]
    assert sorted(pins) == ["glossy", "metallic"]
    assert sum(kwargs.get("icon") == "UNPINNED" for _, m, _, kwargs in s["drawn"] if m == "label") == 12
    assert s["returned"] == ["FINISHED"]
    released, alone = s["released"], s["alone"]
    names = list(released["props"]["sliders"])
    assert [names[i] for i, flag in enumerate(released["targeted"]) if flag] == ["metallic"]
    # The node holds what metallic alone gives from the start (float32 sockets).
    assert released["node"]["base"] == pytest.approx(alone["base_color"], abs=1e-5)
    assert (released["node"]["metallic"], released["node"]["roughness"], released["node"]["specular"]) == \
        pytest.approx((alone["metallic"], alone["roughness"], alone["specular"]), abs=1e-5)
    assert released["props"]["status"].startswith("Glossy")
    assert s["errors"]["glossy"] == {"returned": ["CANCELLED"],
                                     "reports": [["WARNING", "The glossy slider is not set: nothing to release"]]}
    assert s["errors"]["shiny"]["returned"] == ["CANCELLED"] and s["errors"]["shiny"]["reports"][0][0] == "ERROR"
    # None left set: the node is back at the start.
    none_set, start = s["none_set"], s["start"]
    assert not any(none_set["targeted"]) and none_set["props"]["status"].endswith("released: the node is at its start")
    assert none_set["props"]["base"] == pytest.approx(start["base_color"], abs=1e-6)
    assert (none_set["props"]["metallic"], none_set["props"]["roughness"], none_set["props"]["specular"]) == \
        pytest.approx((start["metallic"], start["roughness"], start["specular"]), abs=1e-6)
    by_hand = s["by_hand"]
    assert not any(by_hand["targeted"]) and by_hand["status"].startswith("The node was changed by hand")
    assert by_hand["roughness"] == pytest.approx(0.85, abs=1e-6)
    assert s["failed"] == {"returned": ["CANCELLED"], "reports": [["ERROR", "solver broke"]],
                           "targeted": ["metallic", "glossy"]}


def test_a_change_to_the_node_by_hand_starts_the_edit_again_there(run):
    s = outcome(run, "hand_edit")
    hand = s["by_hand"]
    assert s["start"] == pytest.approx([*hand["base"], hand["metallic"], hand["roughness"], hand["specular"]],
                                       abs=1e-6)
    names = list(s["after"]["sliders"])
    assert [names[i] for i, flag in enumerate(s["targeted"]) if flag] == ["glossy"]  # the earlier targets went
    assert s["status"].startswith("The node was changed by hand")
    colour = s["after"]["base"]  # solved from the hand-made green: its chromaticity stays
    assert max(colour) == pytest.approx(colour[1]) and colour[1] > 2 * colour[0]


def test_the_status_names_every_set_slider_missed(run):
    s = outcome(run, "several_set")
    props = s["props"]
    names = list(props["sliders"])
    for name, label in s["labels"].items():
        predicted, target = props["predicted"][names.index(name)], props["sliders"][name]
        assert target in (0.0, 1.0)  # a set slider shows its target
        assert (f"{label} {predicted:.2f} (set {target:.2f})" in props["status"]) == (abs(predicted - target) >= 0.02)
    assert props["status"].startswith("As far as a Principled BSDF goes:\n")  # four far targets: some missed
    assert len(props["status"].splitlines()) <= 1 + 4  # short lines for the sidebar, the missed ones first


def test_a_value_clipped_on_enable_is_not_a_change_by_hand_and_a_rename_is_followed(run):
    s = outcome(run, "clipped_start")
    assert not s["status"].startswith("The node was changed by hand"), s["status"]
    assert s["node_name"] == "PM Renamed"


def test_a_failed_solve_leaves_its_slider_unset(run):
    s = outcome(run, "failed_solve")
    assert not any(s["targeted"]) and "solver broke" in s["status"]


def test_slider_is_fast_enough_to_be_synchronous(run):
    s = outcome(run, "slider")
    assert max(s["latencies"]) < 0.1, s["latencies"]


def test_panels_draw(run):
    disabled = outcome(run, "disabled_draw")
    assert any(m == "operator" and args[0] == "appearance.principled_enable" for _, m, args, _ in disabled)
    drawn = outcome(run, "enabled_draw")
    for calls in drawn.values():
        props = [args[1] for _, m, args, _ in calls if m == "prop"]
        assert {"metallic", "glossy", "reftint", "metallic_input", "roughness_input", "base_color"} <= set(props)
        assert "Attributes predicted from the active space's scores" in labels(calls)


def test_functionals_of_an_earlier_recipe_drive_the_sliders_and_are_named(run):
    s = outcome(run, "old_recipe_draw")
    assert s["returned"] == ["FINISHED"]
    assert any("earlier version" in str(text) for text in labels(s["drawn"]))
    assert not any("earlier version" in str(text) for text in labels(s["current"]))


def test_missing_principled_node_is_added(run):
    s = outcome(run, "node_added")
    assert s == {"returned": ["FINISHED"], "linked_from": "ShaderNodeBsdfPrincipled", "enabled": True}


def test_other_shader_is_an_error_not_a_traceback(run):
    s = outcome(run, "other_shader")
    assert s["execute"]["returned"] == ["CANCELLED"]
    assert s["execute"]["reports"][0][0] == "ERROR" and "Principled" in s["execute"]["reports"][0][1]
    assert s["ops_error"] and "Traceback" not in s["ops_error"]
    assert not s["enabled"] and "ShaderNodeBsdfPrincipled" not in s["nodes"]


def test_missing_functionals_file_is_an_error(run):
    s = outcome(run, "missing_file")
    assert s["returned"] == ["CANCELLED"] and s["reports"][0][0] == "ERROR"


def test_disable_detaches(run):
    assert outcome(run, "disable_addon") == {"pointer": False, "panel": False}
    assert "Traceback" not in run["_stderr"].replace(run["errors"].get("other_shader", ""), "")
