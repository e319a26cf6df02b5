"""Functionals over analytic BRDF parameters (Sec. 7): model consistency, fit recovery, the artefact, edits."""

import argparse

import numpy as np
import pytest

from core.brdf import analytic as an
from core.cli import analytic as analytic_cli
from core.edit import analytic as A
from core.errors import CoreError
from core.perception.functionals import SLIDER_RECIPE
from core.brdf.grid import merl_grid
from core.space.pca import basis_cells
from core.perception.ratings import ATTRIBUTES


@pytest.fixture(scope="module")
def geom():
    return A.CellGeometry.from_cells(A.fit_cells(basis_cells(), 2000))


def _lobes(geom, lobe):
    g = merl_grid()
    return lobe.evaluate(g.wi[geom.cells], g.wo[geom.cells])


def test_fit_cells_are_a_fixed_subsample():
    cells = A.fit_cells(basis_cells(), 2000)
    assert len(cells) == 2000 and np.all(np.diff(cells) > 0)
    assert np.array_equal(cells, A.fit_cells(basis_cells(), 2000))
    assert np.isin(cells, basis_cells()).all() and merl_grid().cos_product[cells].min() >= A.MIN_COS_WEIGHT


def test_models_agree_with_core_analytic(geom):
    p = np.array([0.3, 0.2, 0.1, 0.6, 0.08])
    beckmann = an.Lambertian(p[:3]) + an.Microfacet("beckmann", p[4], an.Constant(1.0), tint_rgb=(p[3],) * 3)
    assert np.allclose(A.MODELS["beckmann"].evaluate(p, geom), _lobes(geom, beckmann), rtol=1e-9, atol=1e-12)
    base, m, r, s = np.array([0.7, 0.4, 0.2]), 0.3, 0.45, 0.6
    f0 = (1 - m) * 0.08 * s + m * base
    principled = an.Lambertian((1 - m) * base) + an.Microfacet("ggx", r * r, an.Schlick(f0))
    q = np.array([*base, m, r, s])
    assert np.allclose(A.MODELS["principled"].evaluate(q, geom), _lobes(geom, principled), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("truth", [[0.3, 0.2, 0.1, 0.6, 0.08], [0.05, 0.05, 0.05, 0.9, 0.01],
                                   [0.7, 0.6, 0.5, 0.1, 0.4]])
def test_beckmann_fit_recovers_known_parameters(geom, truth):
    truth = np.array(truth)
    fit = A.fit_material("beckmann", A.MODELS["beckmann"].evaluate(truth, geom), geom)
    assert np.allclose(fit.params, truth, atol=2e-3) and fit.rms < 1e-3


@pytest.mark.parametrize("truth", [[0.5, 0.3, 0.2, 0.0, 0.3, 0.5], [0.9, 0.6, 0.3, 1.0, 0.2, 0.5],
                                   [0.1, 0.4, 0.2, 0.3, 0.6, 0.8]])
def test_principled_fit_recovers_known_parameters(geom, truth):
    truth = np.array(truth)
    fit = A.fit_material("principled", A.MODELS["principled"].evaluate(truth, geom), geom)
    # A pure metal ignores the specular level: compare only what the BRDF determines.
    known = slice(0, 5) if truth[3] == 1.0 else slice(0, 6)
    assert np.allclose(fit.params[known], truth[known], atol=2e-3) and fit.rms < 1e-3


def test_cosine_metric_and_bad_input(geom):
    truth = np.array([0.4, 0.3, 0.2, 0.5, 0.1])
    fit = A.fit_material("beckmann", A.MODELS["beckmann"].evaluate(truth, geom), geom, metric="cosine")
    assert np.allclose(fit.params, truth, atol=5e-3)
    with pytest.raises(ValueError, match="metric"):
        A.fit_material("beckmann", A.MODELS["beckmann"].evaluate(truth, geom), geom, metric="l1")
    with pytest.raises(ValueError, match="shape"):
        A.fit_material("beckmann", np.zeros((3, 3)), geom)
    with pytest.raises(ValueError, match="unknown model"):
        A.fit_material("phong", np.zeros((len(geom.cells), 3)), geom)


def test_features_keep_chromaticity():
    model = A.MODELS["principled"]
    p = np.array([0.6, 0.3, 0.15, 0.2, 0.5, 0.5])
    x = model.features(p)[0]
    assert x.shape == (4,) and 0 < x[0] < 1
    brighter = model.from_features(np.array([x[0] + 0.1, *x[1:]]), p)
    assert model.features(brighter)[0][0] == pytest.approx(x[0] + 0.1)
    assert np.allclose(brighter[:3] / brighter[:3].sum(), p[:3] / p[:3].sum())
    assert model.to_dict(p)["base_color"] == pytest.approx(p[:3].tolist())
    assert np.allclose(model.from_dict(model.to_dict(p)), p)


@pytest.fixture(scope="module")
def from_space(synthetic_space):
    return A.build_from_space(synthetic_space, n_cells=1500)


def test_build_from_space_and_round_trip(from_space, synthetic_space, tmp_path):
    assert set(from_space.cv_table) == set(ATTRIBUTES)
    assert all(set(row) == {"pc", "beckmann", "principled"} for row in from_space.cv_table.values())
    assert from_space.provenance["scores"] == synthetic_space.score_kind
    # Fitted as the sliders need (the panel solves with them), and said so.
    assert from_space.provenance["functionals"] == dict(SLIDER_RECIPE)
    path = tmp_path / "analytic.npz"
    from_space.save(path)
    loaded = A.AnalyticFunctionals.load(path)
    assert loaded.stimuli == from_space.stimuli and loaded.cv_table == from_space.cv_table
    for name, space in from_space.spaces.items():
        other = loaded.spaces[name]
        assert np.array_equal(other.params, space.params) and np.array_equal(other.box_hi, space.box_hi)
        x = space.model.features(space.params)
        assert np.allclose(other.functionals.predict_normalised(x), space.functionals.predict_normalised(x))
        assert other.functionals.normalize is space.functionals.normalize is SLIDER_RECIPE["normalize"]
    assert isinstance(A.PrincipledSpace.load(path), A.PrincipledSpace)


def test_principled_edit_reaches_targets_inside_the_box(from_space):
    ps = from_space.principled
    p = {"base_color": [0.6, 0.2, 0.1], "metallic": 0.1, "roughness": 0.5, "specular": 0.5}
    before = ps.attributes(p)
    assert set(before) == set(ATTRIBUTES)
    target = float(np.clip(before["glossy"] + 0.15, 0.05, 0.95))
    edited = ps.edit(p, {"glossy": target})
    assert set(edited) == set(p)
    x = ps.model.features(ps.model.from_dict(edited))[0]
    assert np.all(x >= ps.box_lo - 1e-6) and np.all(x <= ps.box_hi + 1e-6)
    assert abs(ps.attributes(edited)["glossy"] - target) < 0.02 or np.any(np.isclose(x, ps.box_lo, atol=1e-4)
                                                                         | np.isclose(x, ps.box_hi, atol=1e-4))
    colour = np.array(edited["base_color"])
    assert np.allclose(colour / colour.sum(), np.array(p["base_color"]) / sum(p["base_color"]), atol=1e-6)
    vector = ps.edit(ps.model.from_dict(p), {"glossy": target})
    assert np.allclose(vector, ps.model.from_dict(edited))
    inputs = ps.node_inputs(edited)
    assert inputs["Base Color"][3] == 1.0 and inputs["Roughness"] == edited["roughness"]


def test_cli_from_a_space(synthetic_space, tmp_path, capsys):
    space_path, out = tmp_path / "space.npz", tmp_path / "analytic.npz"
    synthetic_space.save(space_path)
    parser = argparse.ArgumentParser()
    analytic_cli.add_cli(parser.add_subparsers())
    args = parser.parse_args(["analytic-functionals", "--library-space", str(space_path), "--out", str(out),
                              "--cells", "800"])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "PC space" in text and "principled" in text and out.is_file()
    args = parser.parse_args(["analytic-functionals", "--library-space", str(tmp_path / "missing.npz")])
    with pytest.raises(CoreError, match="missing.npz: no such file"):  # printed by cli.main as one line
        args.func(args)


@pytest.mark.upstream
def test_upstream_cv_table(upstream_dir, merl_basis, tmp_path):
    result = A.build_from_upstream(upstream_dir, merl_basis, log=lambda message: None)
    assert len(result.stimuli) == 346 and set(result.cv_table) == set(ATTRIBUTES)
    table = np.array([[row["pc"], row["beckmann"], row["principled"]] for row in result.cv_table.values()])
    assert np.all(table < 0.05), table
    assert np.all((table[:, 0] > 0.008) & (table[:, 0] < 0.032)) and table[:, 0].mean() < 0.02, table[:, 0]
    # The analytic spaces lose a little against the PC space, not a lot.
    assert table[:, 1:].mean() < table[:, 0].mean() + 0.006
    result.save(tmp_path / "analytic.npz")
    ps = A.PrincipledSpace.load(tmp_path / "analytic.npz")
    p = {"base_color": [0.6, 0.1, 0.1], "metallic": 0.0, "roughness": 0.4, "specular": 0.5}
    edited = ps.edit(p, {"metallic": 0.8})
    assert ps.attributes(edited)["metallic"] == pytest.approx(0.8, abs=0.02)
