# SPDX-License-Identifier: GPL-3.0-or-later
"""The extension, end to end through the real ``bpy`` wheel.

The zip is built with Blender's own CLI (``extension_zip`` fixture), then a fresh ``bpy``
subprocess installs it from disk into a temporary local user repository, enables it the way
*Install from Disk* does, and exercises it: registration, ``Material.perceptual``, the panels'
``draw()`` against a recording layout with and without an active material, disable, and enable
again.  The subprocess reports one JSON document; the tests below check one aspect each.
"""

from __future__ import annotations

import tomllib
import zipfile

import pytest

import blender_helpers

pytestmark = pytest.mark.blender

PANELS = ("APPEARANCE_PT_main", "APPEARANCE_PT_shader_editor", "APPEARANCE_PT_material")

# Runs inside ``import bpy``. Every step is recorded in ``result`` and the document is emitted
# even when a step raises, so the pytest side can say which step broke and why.
LIFECYCLE_SCRIPT = r'''
import sys
import traceback
import types

import bpy
# Only importable after ``import bpy``: the bpy module puts Blender's scripts/modules on sys.path.
import addon_utils

import blender_helpers as bh

PANELS = ("APPEARANCE_PT_main", "APPEARANCE_PT_shader_editor", "APPEARANCE_PT_material")
result = {"blender": bpy.app.version_string, "steps": {}, "errors": []}


def addon_errors(step):
    """addon_utils swallows exceptions by default; collect them instead."""
    def handle_error(ex):
        result["errors"].append("{:s}: {:s}".format(step, "".join(
            traceback.format_exception(type(ex), ex, ex.__traceback__))))
    return handle_error


def state():
    """Everything the add-on registers, as seen by Blender."""
    return {
        "panels": {name: hasattr(bpy.types, name) for name in PANELS},
        "material_perceptual": hasattr(bpy.types.Material, "perceptual"),
        # Registered PropertyGroups are not exposed as ``bpy.types.<name>``; ask the class itself
        # (from sys.modules, as a re-enable may have reloaded the module).
        "property_group": property_group_registered(),
        "pointer_type": pointer_type(),
        "enabled_in_prefs": module_name in bpy.context.preferences.addons,
        "addon_utils_check": list(addon_utils.check(module_name)),
        # undo_post, redo_post and load_post: installed once, removed on disable.
        "handlers": sum(getattr(h, "__module__", "").startswith(module_name)
                        for hs in (bpy.app.handlers.undo_post, bpy.app.handlers.redo_post,
                                   bpy.app.handlers.load_post) for h in hs),
    }


def property_group_registered():
    module = sys.modules.get(module_name + ".addon.properties")
    return bool(module and module.PerceptualMaterialProperties.is_registered)


def pointer_type():
    prop = bpy.types.Material.bl_rna.properties.get("perceptual")
    return prop.fixed_type.identifier if prop is not None else None


def draw_cases():
    """Draw every panel with a material, without one, and without an active object."""
    scene = bpy.context.scene
    view_layer = bpy.context.view_layer

    # Created once and reused on the second call, so names stay stable (no ".001" suffix).
    with_mat = bpy.data.objects.get("PM With Material")
    if with_mat is None:
        mat = bpy.data.materials.new("PM Test Material")
        with_mat = bpy.data.objects.new("PM With Material", bpy.data.meshes.new("PM Mesh A"))
        with_mat.data.materials.append(mat)
        without_mat = bpy.data.objects.new("PM Without Material", bpy.data.meshes.new("PM Mesh B"))
        scene.collection.objects.link(with_mat)
        scene.collection.objects.link(without_mat)
    mat = bpy.data.materials["PM Test Material"]
    without_mat = bpy.data.objects["PM Without Material"]

    cases = {}
    for case, active in (("material", with_mat), ("no_material", without_mat), ("no_object", None)):
        view_layer.objects.active = active
        for name in PANELS:
            cases[case + ":" + name] = bh.draw_panel(getattr(bpy.types, name), bpy.context)
    # A context without an ``active_object`` member at all (the stand-in has no attributes).
    for name in PANELS:
        cases["bare_context:" + name] = bh.draw_panel(getattr(bpy.types, name), types.SimpleNamespace())

    # Poll of the Shader Editor panel: only shader node trees.
    poll = bpy.types.APPEARANCE_PT_shader_editor.poll
    cases["poll"] = {
        "shader": poll(types.SimpleNamespace(space_data=types.SimpleNamespace(tree_type="ShaderNodeTree"))),
        "geometry": poll(types.SimpleNamespace(space_data=types.SimpleNamespace(tree_type="GeometryNodeTree"))),
        "no_space": poll(types.SimpleNamespace()),
    }

    # The property group is usable on real data.
    mat.perceptual.space_path = "//spaces/test.npz"
    cases["property_values"] = {
        "space_path": mat.perceptual.space_path,
        "space_kind": mat.perceptual.space_kind,
        "glossy": mat.perceptual.glossy,
        "lab_size": len(mat.perceptual.lab),
    }
    return cases


step = "install"
module_name = None
try:
    module_name = bh.install_extension(sys.argv[1], repo_module="pm_test")
    result["module_name"] = module_name
    package = sys.modules[module_name]
    result["steps"]["installed"] = state()
    result["steps"]["installed"]["package_file"] = package.__file__

    step = "draw"
    result["steps"]["draw"] = draw_cases()

    step = "register_twice"
    package.register()
    result["steps"]["register_twice"] = state()

    step = "disable"
    addon_utils.disable(module_name, default_set=True, handle_error=addon_errors("disable"))
    result["steps"]["disabled"] = state()

    step = "unregister_twice"
    package.unregister()
    result["steps"]["unregister_twice"] = state()

    step = "enable_again"
    addon_utils.enable(module_name, default_set=True, handle_error=addon_errors("enable_again"))
    result["steps"]["enabled_again"] = state()
    result["steps"]["draw_again"] = draw_cases()

    step = "disable_again"
    addon_utils.disable(module_name, default_set=True, handle_error=addon_errors("disable_again"))
    result["steps"]["disabled_again"] = state()
    step = "done"
except Exception:
    result["errors"].append("{:s}: {:s}".format(step, traceback.format_exc()))
result["failed_step"] = None if step == "done" else step
bh.emit(result)
'''


@pytest.fixture(scope="module")
def lifecycle(extension_zip, tmp_path_factory):
    """Run the install/enable/draw/disable/enable cycle once; return its JSON result."""
    root = tmp_path_factory.mktemp("bpy_lifecycle")
    result = blender_helpers.run_bpy_script(LIFECYCLE_SCRIPT, root, str(extension_zip), timeout=120)
    if result["failed_step"] is not None or result["errors"]:
        pytest.fail("bpy lifecycle failed at step {!r}:\n{:s}\n--- stderr tail ---\n{:s}".format(
            result["failed_step"], "\n".join(result["errors"]), result["_stderr"][-3000:]), pytrace=False)
    return result


def registered(state, expected):
    """Assert every piece of add-on registration is ``expected`` (True/False)."""
    flags = {**{"panel " + k: v for k, v in state["panels"].items()},
             "Material.perceptual": state["material_perceptual"],
             "PerceptualMaterialProperties": state["property_group"],
             "enabled in preferences": state["enabled_in_prefs"]}
    wrong = [name for name, value in flags.items() if value is not expected]
    assert not wrong, "expected registered={!r}, but not so for: {:s}".format(expected, ", ".join(wrong))
    assert state["handlers"] == (3 if expected else 0), "handlers installed: {:d}".format(state["handlers"])


def label_texts(calls):
    return [kwargs.get("text", args[0] if args else None) for _, method, args, kwargs in calls if method == "label"]


def props(calls):
    return [args[1] for _, method, args, _ in calls if method == "prop"]


# ---------------------------------------------------------------------------------------------
# The archive


def test_zip_holds_the_extension_and_nothing_else(extension_zip):
    with zipfile.ZipFile(extension_zip) as zf:
        names = set(zf.namelist())
    for required in ("blender_manifest.toml", "__init__.py", "addon/__init__.py", "addon/panels.py",
                     "addon/operators.py", "addon/live.py", "addon/session.py", "addon/plot.py",
                     "presets/builtin-black-rubber-glossy.json",
                     "addon/properties.py", "core/__init__.py"):
        assert required in names, "{:s} missing from {:s}".format(required, extension_zip.name)
    excluded = ("tests/", "tools/", "benchmarks/", ".ci/", ".venv/", "dist/", ".git", "pyproject.toml")
    leaked = sorted(n for n in names if n.startswith(excluded) or "__pycache__/" in n or n.endswith(".pyc"))
    assert not leaked, "development files shipped in the zip: {!r}".format(leaked[:20])


def test_zip_manifest(extension_zip):
    with zipfile.ZipFile(extension_zip) as zf:
        manifest = tomllib.loads(zf.read("blender_manifest.toml").decode("utf-8"))
    assert manifest["id"] == blender_helpers.EXTENSION_ID
    assert manifest["type"] == "add-on"
    assert manifest["blender_version_min"] == "4.5.0"
    assert manifest["license"] == ["SPDX:GPL-3.0-or-later"]
    assert set(manifest["permissions"]) == {"files", "network"}
    # The development zip (no bundled wheels) carries a suffix so it is never mistaken for a release.
    assert extension_zip.name == "{:s}-{:s}-dev-no-wheels.zip".format(manifest["id"], manifest["version"])


# ---------------------------------------------------------------------------------------------
# Installed in Blender


def test_install_enables_and_registers(lifecycle):
    assert lifecycle["module_name"] == "bl_ext.pm_test.perceptual_materials"
    state = lifecycle["steps"]["installed"]
    registered(state, True)
    assert state["addon_utils_check"] == [True, True]
    assert state["pointer_type"] == "PerceptualMaterialProperties"
    # Loaded from the installed copy in the temporary repository, not from the source tree.
    assert "/pm_test/perceptual_materials/__init__.py" in state["package_file"].replace("\\", "/")
    assert not state["package_file"].startswith(str(blender_helpers.REPO_ROOT) + "/__init__")


def operators(calls):
    return [args[0] for _, method, args, _ in calls if method == "operator"]


@pytest.mark.parametrize("panel", PANELS)
def test_draw_with_active_material(lifecycle, panel):
    # A material without a control space yet: the panel offers the spaces (tests/test_addon_ui_blender.py
    # draws the editing panels once a space is chosen).
    calls = lifecycle["steps"]["draw"]["material:" + panel]
    texts = label_texts(calls)
    assert "PM Test Material" in texts, texts
    assert not any(t and t.startswith("Core ") for t in texts), texts  # no version label (issue 14)
    assert {"appearance.use_builtin_space", "appearance.use_human_space", "appearance.load_space"} <= set(
        operators(calls))


@pytest.mark.parametrize("case", ("no_material", "no_object", "bare_context"))
@pytest.mark.parametrize("panel", PANELS)
def test_draw_without_active_material(lifecycle, panel, case):
    calls = lifecycle["steps"]["draw"][case + ":" + panel]
    texts = label_texts(calls)
    assert "No active material" in texts, texts
    assert not any(t and t.startswith("Core ") for t in texts), texts
    assert props(calls) == []


def test_shader_editor_panel_polls_shader_trees_only(lifecycle):
    assert lifecycle["steps"]["draw"]["poll"] == {"shader": True, "geometry": False, "no_space": False}


def test_material_property_group_values(lifecycle):
    values = lifecycle["steps"]["draw"]["property_values"]
    assert values["space_path"] == "//spaces/test.npz"
    assert values["space_kind"] == "NONE"
    assert values["glossy"] == pytest.approx(0.5)
    assert values["lab_size"] == 15


def test_register_twice_is_harmless(lifecycle):
    registered(lifecycle["steps"]["register_twice"], True)


def test_disable_unregisters_everything(lifecycle):
    registered(lifecycle["steps"]["disabled"], False)
    # Calling unregister() again when nothing is registered must not raise (the script would
    # have failed at that step) and must leave nothing behind.
    registered(lifecycle["steps"]["unregister_twice"], False)


def test_no_tracebacks_or_warnings_about_the_extension(lifecycle):
    # e.g. RNA warnings at registration or on property access, which do not raise.
    noisy = [line for line in lifecycle["_stderr"].splitlines()
             if "Traceback" in line or "perceptual" in line.lower() or "APPEARANCE_" in line]
    assert not noisy, "Blender printed:\n" + "\n".join(noisy[:20])


def test_enable_again(lifecycle):
    registered(lifecycle["steps"]["enabled_again"], True)
    calls = lifecycle["steps"]["draw_again"]["material:APPEARANCE_PT_main"]
    assert "PM Test Material" in label_texts(calls)
    registered(lifecycle["steps"]["disabled_again"], False)


# ---------------------------------------------------------------------------------------------
# Same slider value, same state (issue 13, item 4)

DRIFT_SCRIPT = r'''
import shutil
import sys
import traceback

import bpy
import numpy as np

import blender_helpers as bh

zip_path, space_path = sys.argv[1:3]
result = {"errors": []}
try:
    module_name = bh.install_extension(zip_path, repo_module="pm_drift")
    addon = sys.modules[module_name + ".addon"]
    live, session = addon.live, addon.session
    mat = bpy.data.materials.new("PM Drift")
    if mat.node_tree is None:
        mat.use_nodes = True
    shutil.copyfile(space_path, session.builtin_space_path())  # the small space stands in for the built-in
    obj = bpy.data.objects.new("PM Object", bpy.data.meshes.new("PM Mesh"))
    obj.data.materials.append(mat)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.appearance.use_builtin_space()
    session.wait(60)
    bpy.ops.appearance.choose_source(source="m04")
    p = mat.perceptual
    labs = []
    for cycle in range(100):
        for value in (0.2, 0.8):
            p.metallic = value
            live.flush(with_plot=False)
            labs.append(list(p.lab))
    result["labs"] = labs
    result["targeted"] = [bool(t) for t in p.targeted]
    p.glossy = float(p.glossy) + 0.05  # a second slider: both are targets of the next solve
    live.flush(with_plot=False)
    p.metallic = 0.2
    live.flush(with_plot=False)
    result["after_second"] = list(p.lab)
except Exception:
    result["errors"].append(traceback.format_exc())
bh.emit(result)
'''


@pytest.fixture(scope="module")
def drift(extension_zip, synthetic_space, tmp_path_factory):
    root = tmp_path_factory.mktemp("bpy_drift")
    space = root / "space.npz"
    synthetic_space.save(space)
    result = blender_helpers.run_bpy_script(DRIFT_SCRIPT, root, str(extension_zip), str(space), timeout=300)
    if result["errors"]:
        pytest.fail("\n".join(result["errors"]) + result["_stderr"][-3000:], pytrace=False)
    return result


def test_slider_cycles_end_where_they_started(drift):
    import numpy as np

    labs = np.asarray(drift["labs"])
    # 100 cycles of metallic 0.2 <-> 0.8, each flushed: every solve starts from the starting material,
    # so every visit to a value stores the same Lab. The Lab is a float32 property: 1e-4 L units is a
    # few float32 ulps at L ~ 100 (solving from the last state drifted by whole L units on the built-in).
    np.testing.assert_allclose(labs[-2], labs[0], atol=1e-4)
    np.testing.assert_allclose(labs[-1], labs[1], atol=1e-4)
    assert drift["targeted"][2] and sum(drift["targeted"]) == 1  # only metallic was set
    # With a second slider set, metallic 0.2 is a different state: the glossy target is kept.
    assert np.abs(np.asarray(drift["after_second"]) - labs[0]).max() > 1e-3
