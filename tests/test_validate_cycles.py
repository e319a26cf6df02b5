# SPDX-License-Identifier: GPL-3.0-or-later
"""``python -m core validate`` on a representative subset: the bake in Cycles against the tabulated BRDFs.

Four 5-component MERL reconstructions of different kinds (a diffuse, a plastic, a metal and a fabric)
under the two default HDRIs (overcast courtyard, high-contrast studio), 32 x 32 pixels, Cycles at 512
samples: the baked node group and the Principled baseline, each against the numpy reference of the
tabulated BRDF (:func:`core.render.validate.render_reference`). The same thresholds as the full sweep hold on
the subset: median per-material mean CIEDE2000 of the bake <= 2, 90th percentile <= 4, and the
baseline's median at least twice the bake's.

The subset still fails when the bake regresses: the same bakes with their lookup rows reversed (what a
broken ``v = cos(theta_o)`` mapping renders) are rendered too, and must fail the thresholds. Checks that
keep the numbers honest: the numpy reference's quadrature (the bake rendered by it, against the bake
rendered by Cycles) and Cycles' seed-to-seed noise must both stay well below the thresholds.

Set ``PM_CONTACT_SHEET=/path/sheet.png`` to keep the studio contact sheet.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

import blender_helpers
from core.cli.validate import blender_runner
from core.render import validate as v
from core.bake.lobes import Bake

#: A diffuse, a plastic, a metal and a fabric.
CI_MATERIALS = ("white-diffuse-bball", "red-plastic", "aluminium", "white-fabric")
RESOLUTION = 32
SAMPLES = 512
BASELINE_SAMPLES = v.DEFAULT_BASELINE_SAMPLES


@pytest.fixture(scope="module")
def cases(merl_basis):
    return v.merl_cases(merl_basis, CI_MATERIALS)


@pytest.fixture(scope="module")
def report(bpy_available, cases, tmp_path_factory):
    out = tmp_path_factory.mktemp("validate_cycles")
    report = v.validate(cases, v.DEFAULT_HDRIS, out, resolution=RESOLUTION,
                        renderer=v.CyclesRenderer(SAMPLES, timeout=1200, runner=blender_runner(),
                                                          baseline_samples=BASELINE_SAMPLES),
                        noise_materials=2)
    print(v.format_summary(report))
    print("timings (s):", report["timings"])
    if os.environ.get("PM_CONTACT_SHEET"):
        shutil.copyfile(report["contact_sheets"]["studio"]["path"], os.environ["PM_CONTACT_SHEET"])
    return report


@pytest.fixture(scope="module")
def regressed(bpy_available, cases, tmp_path_factory):
    broken = []
    for case in cases:
        b = case.bake
        flipped = Bake(b.roughness, b.cos_theta_o, b.weights[::-1].copy(), b.relative_error)
        broken.append(v.MaterialCase(case.name, case.brdf, flipped, case.principled))
    out = tmp_path_factory.mktemp("validate_cycles_regressed")
    return v.validate(broken, v.DEFAULT_HDRIS, out, resolution=RESOLUTION,
                      renderer=v.CyclesRenderer(SAMPLES, timeout=1200, runner=blender_runner()), noise_materials=0)


def _table(report):
    return "\n".join(f"  {r['hdri']:>10} {r['material']:<22} bake {r['bake']['mean']:.2f}  Principled "
                     f"{r['baseline']['mean']:.2f}  quadrature {r['quadrature']['mean']:.2f}"
                     for r in report["results"])


@pytest.mark.upstream
@pytest.mark.blender
def test_bake_meets_the_thresholds_on_the_subset(report):
    overall = report["summary"]["overall"]
    print(_table(report))
    assert overall["bake"]["n"] == len(CI_MATERIALS)
    assert overall["bake"]["median"] <= v.THRESHOLDS["median"], _table(report)
    assert overall["bake"]["p90"] <= v.THRESHOLDS["p90"], _table(report)
    assert overall["ratio"] >= v.THRESHOLDS["ratio"], _table(report)
    assert report["passed"]
    for h, s in report["summary"]["per_hdri"].items():  # not carried by one of the two lightings
        assert s["bake"]["median"] <= v.THRESHOLDS["median"], (h, s)


@pytest.mark.upstream
@pytest.mark.blender
def test_a_regressed_bake_fails(report, regressed):
    print(_table(regressed))
    assert not regressed["passed"]
    assert regressed["summary"]["overall"]["bake"]["median"] > 1.5 * report["summary"]["overall"]["bake"]["median"]


@pytest.mark.upstream
@pytest.mark.blender
def test_noise_and_quadrature_are_well_below_the_thresholds(report):
    """What separates the bake's Cycles render from the reference is the bake, not noise or quadrature."""
    noise = report["summary"]["noise"]
    print("seed-to-seed:", noise, "quadrature:", report["summary"]["quadrature"])
    assert noise["bake"]["n"] == 2 * len(v.DEFAULT_HDRIS)
    # Monte Carlo noise falls as 1 / sqrt(samples): the baseline's bound scales with its fewer samples.
    assert noise["bake"]["max"] <= 0.8
    assert noise["principled"]["max"] <= 0.8 * (SAMPLES / BASELINE_SAMPLES) ** 0.5
    for r in report["results"]:
        # Exact vs noisy is ~1/sqrt(2) of noisy vs noisy: at most the noise, plus a little quadrature.
        assert r["quadrature"]["mean"] <= 0.8, r
        if "noise" in r:
            assert r["quadrature"]["mean"] <= r["noise"]["bake"]["mean"] + 0.1, r
        # Mean radiance of the bake's Cycles render within 3 % of its numpy render: no systematic
        # difference between Cycles and the reference renderer.
        np.testing.assert_allclose(r["quadrature"]["radiance_ratio"], 1.0, atol=0.03)


@pytest.mark.upstream
@pytest.mark.blender
def test_report_and_contact_sheets(report):
    assert report["kind"] == v.KIND and report["format_version"] == v.FORMAT_VERSION
    assert report["settings"]["renderer"] == "cycles" and report["settings"]["samples"] == SAMPLES
    assert report["settings"]["baseline_samples"] == BASELINE_SAMPLES
    jobs = json.loads((Path(report["contact_sheets"]["studio"]["path"]).parent / "jobs.json").read_text())["jobs"]
    assert {(j["kind"], j["samples"]) for j in jobs} == {("bake", SAMPLES), ("principled", BASELINE_SAMPLES)}
    assert [m["material"] for m in report["materials"]] == list(CI_MATERIALS)
    for h in v.DEFAULT_HDRIS:
        sheet = report["contact_sheets"][h]
        assert sorted(sheet["materials"]) == sorted(CI_MATERIALS)
        with open(sheet["path"], "rb") as f:
            assert f.read(4) == b"\x89PNG"
    assert report["timings"]["renderer"]["bake"]["n"] == len(CI_MATERIALS) * 2 + 2 * 2


PRINCIPLED_SCRIPT = r'''
import importlib.util
import os
import sys
import traceback

import blender_helpers as bh

repo, root = sys.argv[1], sys.argv[2]
result = {}
try:
    spec = importlib.util.spec_from_file_location(
        "perceptual_materials", os.path.join(repo, "__init__.py"), submodule_search_locations=[repo])
    package = importlib.util.module_from_spec(spec)
    sys.modules["perceptual_materials"] = package
    spec.loader.exec_module(package)
    from perceptual_materials.addon import validate_scene as vs

    params = {"base_color": [0.7, 0.2, 0.1], "metallic": 0.25, "roughness": 0.3, "specular_ior_level": 0.6}
    material = vs.principled_material(params, "Probe")
    nodes = material.node_tree.nodes
    bsdf = next(n for n in nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    output = next(n for n in nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    def value(s):
        v = bsdf.inputs[s].default_value
        return list(v) if hasattr(v, "__len__") else float(v)
    result = {
        "distribution": bsdf.distribution,
        "n_nodes": len(nodes),
        "surface_from": output.inputs["Surface"].links[0].from_node.bl_idname,
        "sockets": {s: value(s) for s in ["Base Color", "Metallic", "Roughness", "Specular IOR Level", "IOR",
                                          "Subsurface Weight", "Coat Weight", "Sheen Weight", "Transmission Weight",
                                          "Emission Strength", "Thin Film Thickness", "Diffuse Roughness",
                                          "Anisotropic", "Alpha"]},
    }
except Exception:
    result["error"] = traceback.format_exc()
bh.emit(result)
'''


@pytest.mark.blender
def test_principled_material_sockets(bpy_available, tmp_path):
    """Blender 5.0's Principled sockets get the fitted values; GGX; subsurface, coat, sheen... off."""
    result = blender_helpers.run_bpy_script(PRINCIPLED_SCRIPT, tmp_path, str(blender_helpers.REPO_ROOT), str(tmp_path))
    assert "error" not in result, result["error"]
    assert result["distribution"] == "GGX" and result["n_nodes"] == 2
    assert result["surface_from"] == "ShaderNodeBsdfPrincipled"
    s = result["sockets"]
    np.testing.assert_allclose(s["Base Color"], [0.7, 0.2, 0.1, 1.0], rtol=1e-6)
    np.testing.assert_allclose([s["Metallic"], s["Roughness"], s["Specular IOR Level"], s["IOR"]],
                               [0.25, 0.3, 0.6, 1.5], rtol=1e-6)
    for off in ("Subsurface Weight", "Coat Weight", "Sheen Weight", "Transmission Weight", "Emission Strength",
                "Thin Film Thickness", "Diffuse Roughness", "Anisotropic"):
        assert s[off] == 0.0, off
    assert s["Alpha"] == 1.0
