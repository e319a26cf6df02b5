# SPDX-License-Identifier: GPL-3.0-or-later
"""core/render/validate/ without Blender or upstream data: the reference quadrature, comparisons, the report.

Analytic materials and small synthetic environments only; the Cycles side is replaced by
:class:`core.render.validate.NumpyRenderer` (the bake and the Principled model rendered by the same
quadrature as the reference), so these tests check the pipeline's logic, not Blender.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from core.brdf import analytic
from core.render import hdri
from core.render import imagediff
from core.render import reference as render
from core.render import validate as v
from core.render.validate import quadrature, renderers, sweep
from core.bake.lobes import Bake, BakeBasis, fit, fit_principled
from core.brdf.grid import merl_grid
from core.errors import CoreError, UsageError
from core.bake.lut import read_lut

SMALL = render.Camera(12, 12)


def sky(height: int = 64) -> np.ndarray:
    """A smooth but lopsided sky: brighter up and towards +x, bluish, with a warm blob (H, 2H, 3)."""
    d = hdri.pixel_directions(height, 2 * height)
    blob = np.exp(-((d - np.array([0.6, -0.5, 0.6]) / np.linalg.norm([0.6, -0.5, 0.6])) ** 2).sum(-1) / 0.05)
    base = 0.3 + 0.5 * np.clip(d[..., 2], 0, None)[..., None] * np.array([0.6, 0.8, 1.0]) + 0.2 * (d[..., :1] > 0)
    return base + 4.0 * blob[..., None] * np.array([1.0, 0.7, 0.4])


@pytest.fixture(scope="module")
def env() -> np.ndarray:
    return sky(64)


def mean_de(a: render.Render, b: render.Render) -> float:
    mask = imagediff.erode(a.mask, 1)
    return imagediff.summary(imagediff.ciede2000(a.image, b.image, mask), mask)["mean"]


# ---------------------------------------------------------------------------------------------
# The adaptive reference quadrature


@pytest.mark.parametrize(
    "lobe, uniform_height, finest",
    [
        (analytic.Lambertian((0.8, 0.5, 0.3)), 64, 64),
        (analytic.Microfacet("ggx", 0.6**2, analytic.Constant((0.9, 0.6, 0.3))), 64, 128),
        (analytic.Microfacet("ggx", 0.3**2, analytic.Constant((0.9, 0.6, 0.3))), 64, 256),
    ],
    ids=["lambert", "ggx0.6", "ggx0.3"],
)
def test_adaptive_quadrature_matches_the_uniform_one(env, lobe, uniform_height, finest):
    """Where a uniform quadrature of the whole environment converges, the adaptive one agrees with it."""
    uniform = render.render(lobe, env, SMALL, lighting_height=uniform_height)
    adaptive = v.render_reference(lobe, env, SMALL, finest_height=finest)
    assert adaptive.image.shape == (12, 12, 3) and adaptive.image.dtype == np.float32
    np.testing.assert_array_equal(adaptive.mask, uniform.mask)
    np.testing.assert_allclose(adaptive.image[~adaptive.mask], uniform.image[~uniform.mask])  # the same background
    assert mean_de(uniform, adaptive) < 0.1


def test_white_furnace_lambertian_reflects_its_albedo():
    """Under a constant environment of radiance 1 a Lambertian sphere shows its albedo everywhere."""
    ones = np.ones((64, 128, 3))
    out = v.render_reference(analytic.Lambertian((0.8, 0.5, 0.3)), ones, SMALL, finest_height=256)
    inside = out.image[imagediff.erode(out.mask, 1)]
    np.testing.assert_allclose(inside, np.broadcast_to([0.8, 0.5, 0.3], inside.shape), rtol=0.01)


def test_a_sharp_lobe_is_resolved_where_a_uniform_quadrature_aliases(env):
    """GGX alpha = 0.0025 (roughness 0.05) is nearly a mirror: it must show the sky in the mirror direction.

    A uniform 64-row quadrature point-samples a lobe narrower than its pixels (~3 degrees) and gets
    the radiance wrong by a wide margin; the adaptive one subdivides down to 2048 rows around the
    mirror direction and lands within a few per cent of the mirror image (the lobe's shadowing and
    its small blur of the sky account for the rest).
    """
    lobe = analytic.Microfacet("ggx", 0.05**2, analytic.Constant(1.0))
    mirror = render.render_mirror(env, SMALL)
    mask = imagediff.erode(mirror.mask, 1)
    adaptive = v.render_reference(lobe, env, SMALL, finest_height=2048)
    uniform = render.render(lobe, env, SMALL, lighting_height=64)

    def relative(img):
        return np.abs(img[mask] - mirror.image[mask]).mean() / mirror.image[mask].mean()

    assert relative(adaptive.image) < 0.05
    assert relative(uniform.image) > 3 * relative(adaptive.image)


def test_render_reference_rejects_bad_levels(env):
    with pytest.raises(ValueError, match="power-of-two"):
        v.render_reference(analytic.Lambertian(0.5), env, SMALL, finest_height=96)
    with pytest.raises(ValueError, match="equirectangular"):
        v.render_reference(analytic.Lambertian(0.5), np.ones((8, 8, 3)), SMALL)


def _bake_with(columns: dict[int, float]) -> Bake:
    """A bake of the default lobe set whose weights are ``columns`` {column: weight} in every bin."""
    roughness = (0.05, 0.075, 0.112, 0.168, 0.252, 0.378, 0.567, 0.85)
    weights = np.zeros((16, 9, 3), dtype=np.float32)
    for column, w in columns.items():
        weights[:, column] = w
    return Bake(roughness, (np.arange(16) + 0.5) / 16, weights, np.zeros(16))


def test_reference_height_follows_the_sharpest_significant_lobe():
    assert v.reference_height(_bake_with({0: 0.8})) == 64  # diffuse only: the floor
    assert v.reference_height(_bake_with({0: 0.5, 7: 0.5})) == 64  # roughness 0.85: pi / 0.72 < 64
    assert v.reference_height(_bake_with({0: 0.5, 3: 0.3})) == 256  # roughness 0.112: pi / 0.0125 = 251
    assert v.reference_height(_bake_with({0: 0.5, 1: 0.3})) == v.MAX_REFERENCE_HEIGHT  # 0.05: 1257 -> 2048
    assert v.reference_height(_bake_with({0: 0.5, 1: 0.3}), cap=512) == 512
    # A lobe below the weight fraction does not count: 0.005 of ~1.2 is under 1 %; 0.05 is not.
    assert v.reference_height(_bake_with({0: 0.9, 1: 0.005, 6: 0.3})) == 64
    assert v.reference_height(_bake_with({0: 0.9, 4: 0.05, 6: 0.3})) == 128  # roughness 0.168: pi / 0.028


# ---------------------------------------------------------------------------------------------
# Comparison and summary


def test_compare_is_zero_for_identical_images_and_sees_a_brightness_change(env):
    ref = v.render_reference(analytic.Lambertian((0.6, 0.4, 0.2)), env, SMALL, finest_height=64)
    same, de = v.compare(ref, ref.image)
    assert same["mean"] == pytest.approx(0.0, abs=1e-9) and same["max"] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(same["radiance_ratio"], 1.0, rtol=1e-6)
    eroded = imagediff.erode(ref.mask, 1)
    assert same["n"] == int(eroded.sum()) and np.isnan(de[~eroded]).all()  # only the eroded sphere counts
    brighter, _ = v.compare(ref, ref.image * 1.1)
    assert brighter["mean"] > 1.0
    np.testing.assert_allclose(brighter["radiance_ratio"], 1.1, rtol=1e-5)


def test_summarise_applies_the_thresholds():
    bake = [0.5, 1.0, 1.5, 2.0, 3.0]
    good = v.summarise(bake, [3 * b for b in bake])
    assert good["bake"]["median"] == 1.5 and good["baseline"]["median"] == 4.5
    assert good["bake"]["p90"] == pytest.approx(np.percentile(bake, 90))
    assert good["ratio"] == pytest.approx(3.0) and good["per_material_ratio_median"] == pytest.approx(3.0)
    assert good["checks"] == {"median": True, "p90": True, "ratio": True} and good["passed"]
    assert v.summarise(bake, [1.5 * b for b in bake])["checks"]["ratio"] is False  # not 2x better
    worse = [2.5, 2.5, 2.6, 3.0, 3.5]
    assert v.summarise(worse, [10.0] * 5)["checks"] == {"median": False, "p90": True, "ratio": True}
    tail = [1.0, 1.0, 1.0, 1.0, 9.0]
    assert v.summarise(tail, [10.0] * 5)["checks"]["p90"] is False
    assert v.summarise([1.0], [1.0], {"median": 2, "p90": 4, "ratio": 1})["passed"]
    with pytest.raises(ValueError):
        v.summarise([1.0, 2.0], [1.0])


def test_select_materials():
    names = [f"m{i}" for i in range(10)]
    assert v.select_materials(names, "all") == names and v.select_materials(names, None) == names
    assert v.select_materials(names, "3") == ["m0", "m4", "m9"]  # spread over the list
    assert v.select_materials(names, 1) == ["m0"] and v.select_materials(names, "20") == names
    assert v.select_materials(names, "m7, m2") == ["m7", "m2"]
    with pytest.raises(ValueError, match="unknown material.*nope"):
        v.select_materials(names, "m1,nope")
    with pytest.raises(ValueError):
        v.select_materials(names, "0")


# ---------------------------------------------------------------------------------------------
# The pipeline end to end, with the numpy stand-in for Cycles


@pytest.fixture(scope="module")
def analytic_cases():
    """A plastic and a gold: reference = the analytic lobe, bake and baseline fitted to it."""
    g = merl_grid()
    basis = BakeBasis(stride=199)
    lobes = {
        "plastic": analytic.plastic((0.7, 0.3, 0.1), 0.05),
        "gold": analytic.Microfacet("ggx", 0.1, analytic.Conductor.metal("gold")),
    }
    cases = []
    for name, lobe in lobes.items():
        values = lobe.evaluate(g.wi[basis.cells], g.wo[basis.cells])
        cases.append(v.MaterialCase(name, lobe.evaluate, fit(values, basis), fit_principled(values, basis, 4000),
                                    {"kind": "analytic"}))
    return cases


@pytest.fixture(scope="module")
def pipeline(analytic_cases, tmp_path_factory):
    """validate() on the two cases under a synthetic HDRI file, at 16 x 16, numpy stand-in renderer."""
    root = tmp_path_factory.mktemp("validate")
    hdri_path = root / "sky.exr"
    hdri.write_exr(hdri_path, sky(64).astype(np.float32))
    seen = {}

    class Recording(v.NumpyRenderer):
        def __call__(self, manifest, jobs_path):
            seen["manifest"] = manifest
            return super().__call__(manifest, jobs_path)

    out = root / "out"
    messages = []
    report = v.validate(analytic_cases, [str(hdri_path)], out, resolution=16, renderer=Recording(analytic_cases),
                        noise_materials=1, log=messages.append)
    return {"report": report, "out": out, "manifest": seen["manifest"], "log": messages, "cases": analytic_cases}


def test_pipeline_writes_luts_params_renders_and_a_versioned_report(pipeline):
    out, report = pipeline["out"], pipeline["report"]
    assert json.loads((out / "report.json").read_text()) == json.loads(json.dumps(report))
    assert report["kind"] == v.KIND and report["format_version"] == v.FORMAT_VERSION
    assert report["settings"]["resolution"] == [16, 16] and report["settings"]["renderer"] == "numpy"
    for case in pipeline["cases"]:
        back = read_lut(out / "luts" / f"{case.name}.exr")
        np.testing.assert_array_equal(back.weights, case.bake.weights)
        params = json.loads((out / "params" / f"{case.name}.json").read_text())
        assert params["roughness"] == pytest.approx(case.principled["roughness"])
        assert (out / "reference" / "sky" / f"{case.name}.exr").is_file()
    assert [m["material"] for m in report["materials"]] == ["plastic", "gold"]
    assert report["materials"][0]["kind"] == "analytic"  # the case's info is carried over
    sheet = out / "contact_sheet_sky.png"
    assert sheet.read_bytes()[:4] == b"\x89PNG" and report["contact_sheets"]["sky"]["path"] == str(sheet)


def test_jobs_cover_both_kinds_and_a_second_seed_for_the_noise_materials(pipeline):
    manifest = pipeline["manifest"]
    assert manifest["kind"] == v.JOBS_KIND and manifest["camera"]["width"] == 16
    ids = sorted(job["id"] for job in manifest["jobs"])
    # noise_materials=1 picks the first material: both kinds twice; the other once each.
    assert ids == sorted(["sky/plastic/bake/s0", "sky/plastic/principled/s0", "sky/plastic/bake/s1",
                          "sky/plastic/principled/s1", "sky/gold/bake/s0", "sky/gold/principled/s0"])
    for job in manifest["jobs"]:
        assert ("lut" in job) == (job["kind"] == "bake") and ("params" in job) == (job["kind"] == "principled")
    results = {r["material"]: r for r in pipeline["report"]["results"]}
    assert "noise" in results["plastic"] and "noise" not in results["gold"]
    assert results["plastic"]["noise"]["bake"]["mean"] == pytest.approx(0.0, abs=1e-9)  # the stand-in has no noise


def test_the_numbers_add_up(pipeline):
    """Scores recomputed from the written EXRs match the report; the summary follows from the scores.

    On these analytic materials the Principled model is nearly exact for the gold (Schlick Fresnel
    from the base colour approximates a conductor's well), so the baseline beats the bake there;
    the bake wins on the plastic. (The gold bake's ~11 % excess brightness is the fit's: see the
    validation notes in the reply.)
    """
    report, out = pipeline["report"], pipeline["out"]
    results = {r["material"]: r for r in report["results"]}
    for name, r in results.items():
        assert r["quadrature"]["mean"] == pytest.approx(0.0, abs=1e-6)  # same renderer for both: exact
        reference = render.Render(hdri.read_exr(out / "reference" / "sky" / f"{name}.exr"),
                                  *render.trace(render.Camera(16, 16))[:2])
        for kind, key in (("bake", "bake"), ("principled", "baseline")):
            stats, _ = v.compare(reference, hdri.read_exr(out / "renders" / "sky" / f"{name}.{kind}.s0.exr"))
            assert stats["mean"] == pytest.approx(r[key]["mean"], rel=1e-6)
    assert results["plastic"]["bake"]["mean"] < 0.5 * results["plastic"]["baseline"]["mean"]
    assert results["gold"]["baseline"]["mean"] < results["gold"]["bake"]["mean"] < 4.0
    overall = report["summary"]["overall"]
    scores = [m["bake_mean"] for m in report["materials"]]
    assert overall["bake"]["median"] == pytest.approx(np.median(scores))
    assert overall["ratio"] == pytest.approx(overall["baseline"]["median"] / overall["bake"]["median"])
    assert report["passed"] == overall["passed"] == all(overall["checks"].values())
    assert set(report["summary"]["per_hdri"]) == {"sky"}
    text = v.format_summary(report)
    assert "ratio" in text and ("PASSED" in text or "FAILED" in text)


def test_a_regressed_bake_fails_the_thresholds(analytic_cases, tmp_path):
    """The comparison catches a broken bake: lookup rows reversed (the v = cos(theta_o) mapping flipped)."""
    hdri_path = tmp_path / "sky.exr"
    hdri.write_exr(hdri_path, sky(64).astype(np.float32))
    broken = []
    for case in analytic_cases:
        b = case.bake
        flipped = Bake(b.roughness, b.cos_theta_o, b.weights[::-1].copy(), b.relative_error)
        broken.append(v.MaterialCase(case.name, case.brdf, flipped, case.principled))
    report = v.validate(broken, [str(hdri_path)], tmp_path / "out", resolution=16, renderer=v.NumpyRenderer(broken),
                        noise_materials=0)
    assert not report["passed"]
    assert report["summary"]["overall"]["bake"]["median"] > 2.0


def test_cli_reports_a_bad_hdri_without_a_traceback(tmp_path, capsys):
    from core import cli

    assert cli.main(["validate", "--hdri", str(tmp_path / "missing.exr"), "--out", str(tmp_path)]) == 1
    assert "error: no HDRI" in capsys.readouterr().err


def test_cycles_renderer_runs_the_runner_it_is_given(tmp_path):
    """The core names no Blender-side script: CyclesRenderer runs the command it is given, jobs file appended."""
    fake = tmp_path / "fake_runner.py"
    fake.write_text(
        "import json, sys\n"
        "jobs = json.load(open(sys.argv[1]))\n"
        f"print({v.PROGRESS_MARKER!r} + '[1/1] rendered')\n"
        f"print({v.RESULT_MARKER!r} + json.dumps({{'jobs': len(jobs['jobs']), 'argv': sys.argv[1:]}}))\n")
    progress = []
    renderer = v.CyclesRenderer(1, runner=(sys.executable, fake), log=progress.append)
    result = renderer({"jobs": [{"id": "a"}]}, tmp_path / "jobs.json")
    assert result["jobs"] == 1 and result["argv"] == [str(tmp_path / "jobs.json")]
    assert progress == ["[1/1] rendered"]
    broken = tmp_path / "broken_runner.py"
    broken.write_text("import sys\nsys.exit(3)\n")
    with pytest.raises(v.RenderError, match=r"broken_runner\.py failed \(exit code 3\): no result line"):
        v.CyclesRenderer(1, runner=(sys.executable, broken))({"jobs": []}, tmp_path / "jobs2.json")
    with pytest.raises(TypeError, match="runner"):
        v.CyclesRenderer(1)  # required: the core does not find one itself


def test_the_command_line_gives_validate_the_blender_side():
    from core.cli.validate import blender_runner

    python, script = blender_runner()
    assert python == sys.executable and Path(script).is_file() and Path(script).name == "validate_blender.py"


def test_find_hdri(tmp_path):
    path = tmp_path / "x.exr"
    hdri.write_exr(path, np.ones((4, 8, 3), dtype=np.float32))
    assert v.find_hdri(str(path)) == path
    with pytest.raises(ValueError, match="no HDRI 'nowhere'"):
        v.find_hdri("nowhere")
    (tmp_path / "sky.hdr").write_bytes(b"#?RADIANCE")  # a file, but not an EXR: says so
    with pytest.raises(ValueError, match="is not an OpenEXR"):
        v.find_hdri(str(tmp_path / "sky.hdr"))


def test_reuse_renders_renders_only_what_changed(analytic_cases, tmp_path):
    """With reuse_renders a second run renders nothing; a changed baseline re-renders its jobs only."""
    hdri_path = tmp_path / "sky.exr"
    hdri.write_exr(hdri_path, sky(64).astype(np.float32))
    rendered = []

    class Counting(v.NumpyRenderer):
        def __call__(self, manifest, jobs_path):
            rendered.append(sorted(job["id"] for job in manifest["jobs"]))
            return super().__call__(manifest, jobs_path)

    def run(cases, reuse):
        return v.validate(cases, [str(hdri_path)], tmp_path / "out", resolution=12, renderer=Counting(cases),
                          noise_materials=0, reuse_renders=reuse)

    first = run(analytic_cases, False)
    again = run(analytic_cases, True)
    assert len(rendered) == 1 and again["timings"]["reused_renders"] == 4 and again["timings"]["renders"] == 0
    for key in ("bake", "baseline"):  # the same images compared again
        assert again["summary"]["overall"][key]["mean"] == pytest.approx(first["summary"]["overall"][key]["mean"])
    changed = dict(analytic_cases[1].principled, roughness=0.9)
    cases = [analytic_cases[0], v.MaterialCase("gold", analytic_cases[1].brdf, analytic_cases[1].bake, changed)]
    run(cases, True)
    assert rendered[-1] == ["sky/gold/principled/s0"]
    run(cases, False)  # without reuse everything is rendered again
    assert len(rendered[-1]) == 4


def test_a_relative_output_folder_reaches_the_renderer_as_absolute_paths(analytic_cases, tmp_path, monkeypatch):
    """Cycles renders in a separate process started in another folder, so every path it gets is absolute."""
    hdri.write_exr(tmp_path / "sky.exr", sky(32).astype(np.float32))
    monkeypatch.chdir(tmp_path)
    seen = {}

    class Recording(v.NumpyRenderer):
        def __call__(self, manifest, jobs_path):
            seen["manifest"], seen["jobs_path"] = manifest, Path(jobs_path)
            return super().__call__(manifest, jobs_path)

    v.validate(analytic_cases[:1], ["sky.exr"], "relative-out", resolution=8, renderer=Recording(analytic_cases),
               noise_materials=0)
    jobs = seen["manifest"]["jobs"]
    paths = [seen["jobs_path"], *(Path(p) for p in seen["manifest"]["hdris"].values())]
    paths += [Path(job[key]) for job in jobs for key in ("out", "lut") if key in job]
    assert len(paths) == 5 and all(p.is_absolute() for p in paths), paths  # jobs, HDRI, 2 renders, LUT


# ---------------------------------------------------------------------------------------------
# The lean sweep: one set of nodes for several BRDFs, the bake's separable kernel, the MERL lookup


def _rel(a: render.Render, b: render.Render) -> float:
    x, y = a.image[a.mask].astype(np.float64), b.image[b.mask].astype(np.float64)
    return float(np.max(np.abs(x - y)) / np.max(np.abs(x)))


def test_the_bake_kernel_and_shared_nodes_equal_one_brdf_at_a_time(analytic_cases, env):
    """render_references sums each BRDF as render_reference does with a plain callable.

    The bake's kernel (weights per point, zero lobes skipped, lobes summed before the weights) reorders
    float64 sums only, and the images are float32: 1e-5 relative is ~100 float32 steps, far below
    anything CIEDE2000 sees and far above reordering error (~1e-13).
    """
    case = analytic_cases[0]
    bake = case.bake
    plain = lambda wi, wo: bake.evaluate(wi, wo)  # noqa: E731  (not recognised as a bake: the generic sum)
    assert isinstance(quadrature._kernel(bake.evaluate), quadrature._BakeKernel)
    assert isinstance(quadrature._kernel(plain), quadrature._GenericKernel)
    both = v.render_references([bake.evaluate, plain, case.brdf], env, SMALL, finest_height=256)
    alone = v.render_reference(case.brdf, env, SMALL, finest_height=256)
    assert _rel(both[1], both[0]) < 1e-5
    np.testing.assert_array_equal(both[2].image, alone.image)  # the same code and order: the same floats
    # A bake with lobes of zero weight: the skipped columns change nothing.
    w = bake.weights.copy()
    w[:, 2:4] = 0.0
    sparse = Bake(bake.roughness, bake.cos_theta_o, w, bake.relative_error)
    fast, slow = v.render_references([sparse.evaluate, lambda wi, wo: sparse.evaluate(wi, wo)], env, SMALL,
                                     finest_height=128)
    np.testing.assert_array_equal(quadrature._BakeKernel(sparse).lobes, np.flatnonzero(w.max(axis=(0, 2)) > 0))
    assert len(quadrature._BakeKernel(sparse).lobes) <= w.shape[1] - 2
    assert _rel(slow, fast) < 1e-5


def test_merl_brdf_picks_the_cells_of_grid_lookup():
    """The dot-product Rusinkiewicz angles pick grid.lookup's cells except within rounding of an edge."""
    from core.brdf.grid import lookup

    rng = np.random.default_rng(3)
    table = rng.random((90, 90, 180, 3))

    def hemisphere(n):
        d = rng.normal(size=(n, 3))
        d[:, 2] = np.abs(d[:, 2])
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    wi, wo = hemisphere(200_000), hemisphere(200_000)
    wi[:1000] = wo[:1000] * np.array([-1.0, -1.0, 1.0])  # exact mirror pairs: theta_d = theta_o, phi_h = phi_o
    wi[1000:1100] = wo[1000:1100] = np.array([0.0, 0.0, 1.0])  # both on the normal: h on the normal
    fast = render.merl_brdf(table)(wi, wo)
    slow = lookup(table, wi, wo)
    same = np.all(fast == slow, axis=1)
    assert same[1000:1100].all()
    assert same.mean() > 0.9999  # cells differ only where an angle is within ~1e-15 of an edge


def test_reference_results_in_a_pool_equal_those_in_process(analytic_cases, env):
    """Two worker processes give the images one process gives (same code; 1e-6: float32 output)."""
    cases = analytic_cases[:2]
    heights = {c.name: 64 for c in cases}
    envs = {"sky": env, "dim": 0.5 * env[:, ::-1]}
    tasks = [(("sky", "dim"), 0), (("sky", "dim"), 1)]
    serial = {t: imgs for t, imgs, _ in sweep._reference_results(cases, envs, SMALL, heights, tasks, 1)}
    pooled = {t: imgs for t, imgs, _ in sweep._reference_results(cases, envs, SMALL, heights, tasks, 2)}
    assert set(pooled) == set(tasks) and not sweep._WORKER_STATE
    for t in tasks:
        for per_serial, per_pooled in zip(serial[t], pooled[t]):
            for a, b in zip(per_serial, per_pooled):
                np.testing.assert_allclose(b, a, rtol=1e-6, atol=1e-7)
    # Each HDRI of a group gets what rendering it alone gives (the BRDF values are shared, not the light).
    alone = v.render_references([cases[1].brdf, cases[1].bake.evaluate], envs["dim"], SMALL, finest_height=64)
    for a, b in zip(alone, pooled[tasks[1]][1]):
        np.testing.assert_allclose(b, a.image, rtol=1e-6, atol=1e-7)


def test_progress_lines_carry_an_eta():
    lines = []
    p = sweep._Progress(lines.append)
    p.begin("references", 4)
    relay = p.relay("renders", 10)
    p.step("references", "a")
    relay("[3/10] studio/x/bake/s0: 1.0 s")
    relay("a line without a count")
    assert lines[0].startswith("references [1/4] a; elapsed ") and "ETA " in lines[0] and "(all: " in lines[0]
    assert lines[1].startswith("renders [3/10] studio/x/bake/s0: 1.0 s; elapsed ") and "ETA" in lines[1]
    assert lines[2] == "a line without a count"
    assert p.remaining("renders") == 7 and p.remaining("references") == 3


# ---------------------------------------------------------------------------------------------
# Bad input: one line, non-zero exit, no traceback, nothing on disk changed


def _snapshot(root: Path) -> dict:
    return {str(p.relative_to(root)): (p.is_dir(), p.read_bytes() if p.is_file() else None)
            for p in sorted(root.rglob("*"))}


def test_each_job_carries_its_kinds_samples_and_a_new_baseline_count_rerenders_the_baseline_only(
        analytic_cases, tmp_path):
    """The baseline renders at its own sample count; changing it invalidates its renders, not the bake's."""
    hdri_path = tmp_path / "sky.exr"
    hdri.write_exr(hdri_path, sky(64).astype(np.float32))
    rendered = []

    class Counting(v.NumpyRenderer):
        samples = 8

        def __init__(self, cases, baseline_samples):
            super().__init__(cases)
            self.baseline_samples = baseline_samples

        def samples_for(self, kind):
            return self.baseline_samples if kind == "principled" else self.samples

        def __call__(self, manifest, jobs_path):
            rendered.append(sorted((job["id"], job["samples"]) for job in manifest["jobs"]))
            return super().__call__(manifest, jobs_path)

    def run(baseline_samples):
        return v.validate(analytic_cases, [str(hdri_path)], tmp_path / "out", resolution=12, noise_materials=0,
                          renderer=Counting(analytic_cases, baseline_samples), reuse_renders=True)

    report = run(2)
    assert report["settings"]["samples"] == 8 and report["settings"]["baseline_samples"] == 2
    counts = {kind: {n for job, n in rendered[0] if f"/{kind}/" in job} for kind in ("bake", "principled")}
    assert counts == {"bake": {8}, "principled": {2}}
    run(4)
    assert rendered[-1] == [("sky/gold/principled/s0", 4), ("sky/plastic/principled/s0", 4)]
    with pytest.raises(UsageError, match="--baseline-samples"):
        run(0)


def test_reuse_compares_each_jobs_own_samples_and_reads_job_lists_from_before_per_job_counts(
        analytic_cases, tmp_path, monkeypatch):
    """A job list written before jobs carried ``samples`` rendered every job at the list's count: renders
    at the count asked for now stand; a new bake count re-renders the bake only."""
    hdri_path = tmp_path / "sky.exr"
    hdri.write_exr(hdri_path, sky(64).astype(np.float32))
    rendered = []

    class Counting(v.NumpyRenderer):
        def __init__(self, cases, samples, baseline_samples):
            super().__init__(cases)
            self.samples, self.baseline_samples = samples, baseline_samples

        def samples_for(self, kind):
            return self.baseline_samples if kind == "principled" else self.samples

        def __call__(self, manifest, jobs_path):
            rendered.append(sorted(job["id"] for job in manifest["jobs"]))
            return super().__call__(manifest, jobs_path)

    def run(samples, baseline_samples):
        return v.validate(analytic_cases, [str(hdri_path)], tmp_path / "out", resolution=12, noise_materials=0,
                          renderer=Counting(analytic_cases, samples, baseline_samples), reuse_renders=True)

    run(8, 8)
    jobs_path = tmp_path / "out" / "jobs.json"
    old = json.loads(jobs_path.read_text())
    for job in old["jobs"]:
        del job["samples"]  # as written before each job carried its count
    jobs_path.write_text(json.dumps(old))
    assert run(8, 8)["timings"]["renders"] == 0
    sheet_labels = []
    draw = imagediff.contact_sheet
    monkeypatch.setattr(imagediff, "contact_sheet", lambda images, labels, *a, **k: (
        sheet_labels.append(labels), draw(images, labels, *a, **k))[1])
    run(8, 2)
    assert rendered[-1] == ["sky/gold/principled/s0", "sky/plastic/principled/s0"]
    # The sheet says which column has fewer samples (it shows as grain).
    assert sheet_labels[-1][0][1:3] == ["bake (numpy stand-in, 8 spp)", "Principled (numpy stand-in, 2 spp)"]
    run(16, 2)
    assert rendered[-1] == ["sky/gold/bake/s0", "sky/plastic/bake/s0"]


def test_fits_in_worker_processes_equal_those_in_one(synthetic_space):
    """merl_cases fits in a pool what it fits in this process (each fit depends on its material alone)."""
    names = list(synthetic_space.basis.training_names_[:3])
    serial = v.merl_cases(synthetic_space.basis, names, workers=1)
    pooled = v.merl_cases(synthetic_space.basis, names, workers=2)
    assert [c.name for c in pooled] == names and not v.cases._FIT_STATE
    for a, b in zip(serial, pooled):
        np.testing.assert_array_equal(a.bake.weights, b.bake.weights)
        assert a.principled.keys() == b.principled.keys() and a.info["index"] == b.info["index"]
        for key in a.principled:
            np.testing.assert_array_equal(a.principled[key], b.principled[key])
        wi, wo = np.array([[0.0, 0.6, 0.8]]), np.array([[0.0, -0.6, 0.8]])
        np.testing.assert_array_equal(a.brdf(wi, wo), b.brdf(wi, wo))


def _deep(n: int) -> str:
    return "[" * n + "]" * n


@pytest.mark.parametrize("argv", [
    ["--resolution", "0"], ["--resolution", "-3"], ["--resolution", "100000"],
    ["--samples", "0"], ["--samples", "-1"], ["--samples", "1000000000"],
    ["--threads", "-1"], ["--noise-materials", "-1"], ["--reference-workers", "-2"],
    ["--baseline-samples", "0"], ["--baseline-samples", "1000000000"],
], ids=lambda a: " ".join(a))
def test_cli_refuses_bad_numbers_in_one_line_before_any_work(tmp_path, capsys, argv):
    from core import cli

    (tmp_path / "keep.txt").write_text("x")
    before = _snapshot(tmp_path)
    out = tmp_path / "out"
    assert cli.main(["validate", "--out", str(out), *argv]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and argv[0] in err[0], err
    assert _snapshot(tmp_path) == before and not out.exists()


@pytest.mark.parametrize("kind", ["under-a-file", "is-a-file"])
def test_cli_refuses_an_unwritable_out_before_any_work(tmp_path, capsys, kind):
    from core import cli

    (tmp_path / "file.txt").write_text("not a folder")
    out = tmp_path / "file.txt" / "sub" if kind == "under-a-file" else tmp_path / "file.txt"
    before = _snapshot(tmp_path)
    # No --basis: the 5 GB basis build would come next; the folder check must stop the run before it.
    assert cli.main(["validate", "--out", str(out), "--materials", "2"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "file.txt" in err[0], err
    assert _snapshot(tmp_path) == before


@pytest.mark.parametrize("content", [
    "[1, 2, 3]", '{"kind": "perceptual-materials-validation-jobs", "format_version": 1, "jobs": 5}',
    '{"kind": "perceptual-materials-validation-jobs", "format_version": 1, "camera": {}, "hdris": {}, "jobs": [1]}',
    '{"kind": "perceptual-materials-validation-jobs", "format_version": 99}', '{"kind": "other"}',
    "{not json", b"\\xff\\xfe", _deep(100_000), '{"a": ' * 100_000 + "1" + "}" * 100_000,
], ids=["list", "jobs-not-a-list", "job-not-an-object", "future-version", "wrong-kind", "not-json",
        "not-utf8", "deep-list", "deep-object"])
def test_a_damaged_jobs_file_is_one_line_and_changes_nothing(tmp_path, capsys, content):
    from core import cli

    out = tmp_path / "out"
    out.mkdir()
    (out / "jobs.json").write_bytes(content if isinstance(content, bytes) else content.encode("utf-8"))
    before = _snapshot(tmp_path)
    assert cli.main(["validate", "--out", str(out), "--reuse-renders"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "jobs.json" in err[0], err
    assert _snapshot(tmp_path) == before
    with pytest.raises(CoreError, match="jobs.json"):
        v.read_jobs(out / "jobs.json")


def test_the_cli_misuse_exits_without_a_traceback_in_a_real_process(tmp_path):
    """The same refusal through ``python -m core`` itself: exit code 1, one line, no traceback."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "core", "validate", "--resolution", "0", "--out",
                           str(tmp_path / "out")], capture_output=True, text=True, timeout=300,
                          cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and proc.stderr.startswith("error: --resolution")
    assert not (tmp_path / "out").exists()


def test_validate_api_refuses_bad_settings_before_writing(analytic_cases, tmp_path):
    with pytest.raises(UsageError, match="--resolution"):
        v.validate(analytic_cases[:1], ["courtyard"], tmp_path / "out", resolution=0,
                   renderer=v.NumpyRenderer(analytic_cases[:1]))
    assert not (tmp_path / "out").exists()


def test_reports_params_and_jobs_go_through_the_atomic_writer(analytic_cases, tmp_path, monkeypatch):
    written = []
    real = sweep.write_text_atomic

    def spy(path, text):
        written.append(Path(path).relative_to(tmp_path).as_posix())
        real(path, text)

    # The pipeline writes the report, the jobs and the params; the renderer its own jobs file.
    for module in (sweep, renderers):
        monkeypatch.setattr(module, "write_text_atomic", spy)
    cases = analytic_cases[:1]
    v.validate(cases, ["courtyard"], tmp_path, resolution=8, renderer=v.NumpyRenderer(cases), noise_materials=0)
    assert {"report.json", "jobs.json", "render_jobs.json",
            f"params/{sweep._safe(cases[0].name)}.json"} <= set(written)
    assert not list(tmp_path.rglob("*.tmp"))
