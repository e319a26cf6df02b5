"""The log-relative PC space on small synthetic training sets (analytic materials on a subset of cells)."""

import json

import numpy as np
import pytest

from core.brdf import analytic
from core.brdf import merl
from core.artifact import ArtifactError, save_npz
from core.cli import main
from core.brdf.grid import merl_grid
from core.space.pca import FORMAT_VERSION, KIND, PAPER_AXIS_SIGNS, PCSpace, basis_cells


def _materials(rng, n=14):
    lobes = []
    for i in range(n):
        albedo = rng.uniform(0.05, 0.8, 3)
        alpha = rng.uniform(0.03, 0.6)
        if i % 3 == 0:
            lobes.append(analytic.Microfacet("ggx", alpha, analytic.Conductor.metal("gold" if i % 2 else "silver")))
        elif i % 3 == 1:
            lobes.append(analytic.plastic(albedo, alpha))
        else:
            lobes.append(analytic.Lambertian(albedo) + analytic.Sheen(albedo, rng.uniform(0.3, 0.9)))
    return lobes


@pytest.fixture(scope="module")
def cells():
    g = merl_grid()
    all_cells = basis_cells()
    # Every 61st cell keeps tests small; cells with c >= 0.01 round-trip exactly (no clipping of c).
    sub = all_cells[::61]
    return sub[g.cos_product[sub] >= 0.01]


@pytest.fixture(scope="module")
def training(cells):
    g = merl_grid()
    lobes = _materials(np.random.default_rng(0))
    return np.stack([lobe.evaluate(g.wi[cells], g.wo[cells]) for lobe in lobes])


@pytest.fixture(scope="module")
def space(training, cells):
    return PCSpace(n_components=5).fit(training, cells, names=[f"m{i}" for i in range(len(training))])


def test_fit_shapes_and_scaled_components(space, cells):
    assert space.components_.shape == (len(cells), 5)
    # Scaled eigenvectors: column norms are the singular values, in decreasing order.
    norms = np.linalg.norm(space.components_.astype(np.float64), axis=0)
    np.testing.assert_allclose(norms, space.singular_values_, rtol=1e-4)
    assert np.all(np.diff(space.singular_values_) <= 0)
    assert 0 < space.explained_variance_ratio_.sum() <= 1


def test_components_are_orthogonal(space):
    q = space.components_.astype(np.float64)
    gram = q.T @ q / np.outer(space.singular_values_, space.singular_values_)
    np.testing.assert_allclose(gram, np.eye(5), atol=1e-4)


def test_fit_is_deterministic_signs_included(training, cells):
    a = PCSpace().fit(training, cells)
    b = PCSpace().fit(training.copy(), cells)
    np.testing.assert_array_equal(a.components_, b.components_)
    # The orientation rule: loading sums positive, then the committed paper orientation.
    assert np.sign(a.components_.sum(axis=0)).tolist() == list(PAPER_AXIS_SIGNS)


def test_training_coefficients_equal_projection(space, training):
    np.testing.assert_allclose(space.project(training), space.training_coefficients_, rtol=1e-4, atol=1e-5)


def test_reconstruct_then_project_recovers_coefficients(space):
    rng = np.random.default_rng(3)
    alpha = rng.normal(scale=0.05, size=(5, 3))
    shrink = (space.singular_values_**2 / (space.singular_values_**2 + space.eta))[:, None]
    back = space.project(space.reconstruct_cells(alpha))
    np.testing.assert_allclose(back, alpha * shrink, rtol=2e-3, atol=1e-5)


def test_projection_from_partial_data(space):
    alpha = np.random.default_rng(4).normal(scale=0.05, size=(5, 3))
    values = space.reconstruct_cells(alpha)
    known = np.random.default_rng(5).random(len(space.cells_)) < 0.6
    values_with_holes = values.copy()
    values_with_holes[~known] = 0.0  # what an unmeasured cell reads as
    np.testing.assert_allclose(space.project(values_with_holes, known=known), alpha, rtol=0.02, atol=1e-4)
    # Without the mask, the zeros are taken as data and the answer is wrong.
    assert not np.allclose(space.project(values_with_holes), alpha, rtol=0.02, atol=1e-4)


def test_reconstruct_full_table_marks_missing_cells(space):
    table, measured = space.reconstruct(np.zeros((5, 3)))
    assert table.shape == (90, 90, 180, 3) and measured.shape == (90, 90, 180)
    assert measured.sum() == len(space.cells_)
    assert np.all(table.reshape(-1, 3)[~measured.reshape(-1)] == 0)
    assert np.all(table >= 0)


def test_reconstruction_is_finite_and_nonnegative_for_extreme_coefficients(space):
    for value in (-50.0, 50.0):
        values = space.reconstruct_cells(np.full((5, 3), value))
        assert np.all(np.isfinite(values)) and np.all(values >= 0)


def test_bad_inputs_name_the_problem(space, cells, training):
    with pytest.raises(ValueError, match="shape"):
        PCSpace().fit(training[:, :-1], cells)
    bad = training.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        PCSpace().fit(bad, cells)
    with pytest.raises(ValueError, match=r"coefficients must have shape \(5, 3\)"):
        space.reconstruct_cells(np.zeros(5))
    with pytest.raises(RuntimeError, match="not fitted"):
        PCSpace().project(training)


def test_save_load_round_trip(space, tmp_path):
    path = tmp_path / "basis.npz"
    space.save(path)
    loaded = PCSpace.load(path)
    np.testing.assert_array_equal(loaded.components_, space.components_)
    np.testing.assert_array_equal(loaded.cells_, space.cells_)
    assert loaded.training_names_ == space.training_names_
    assert loaded.fingerprint() == space.fingerprint()
    alpha = np.full((5, 3), 0.01)
    np.testing.assert_array_equal(loaded.reconstruct_cells(alpha), space.reconstruct_cells(alpha))


def test_load_rejects_wrong_kind_version_and_tampering(space, tmp_path):
    path = tmp_path / "basis.npz"
    space.save(path)
    with np.load(path, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files if k != "__header__"}
        header = json.loads(f["__header__"].tobytes())
    save_npz(tmp_path / "kind.npz", "control-space", FORMAT_VERSION, header["meta"], arrays)
    with pytest.raises(ArtifactError, match="holds a control space, not a PC basis; pass a file holding a PC"):
        PCSpace.load(tmp_path / "kind.npz")
    save_npz(tmp_path / "version.npz", KIND, FORMAT_VERSION + 1, header["meta"], arrays)
    with pytest.raises(ArtifactError, match="format version"):
        PCSpace.load(tmp_path / "version.npz")
    tampered = dict(arrays, mean=arrays["mean"] + 1)
    save_npz(tmp_path / "tampered.npz", KIND, FORMAT_VERSION, header["meta"], tampered)
    with pytest.raises(ArtifactError, match="fingerprint"):
        PCSpace.load(tmp_path / "tampered.npz")
    (tmp_path / "garbage.npz").write_bytes(b"not a zip")
    with pytest.raises(ArtifactError, match="not a readable"):
        PCSpace.load(tmp_path / "garbage.npz")


def test_fingerprint_covers_parameters_and_every_array(space, tmp_path):
    """eps, eta and the arrays fingerprint v1 left out (cos_weight, singular values, ...) are covered now."""
    path = tmp_path / "basis.npz"
    space.save(path)
    with np.load(path, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files if k != "__header__"}
        meta = json.loads(f["__header__"].tobytes())["meta"]
    for key, value in (("eps", meta["eps"] * 2), ("eta", meta["eta"] + 1)):
        save_npz(path, KIND, FORMAT_VERSION, {**meta, key: value}, arrays)
        with pytest.raises(ArtifactError, match="fingerprint"):
            PCSpace.load(path)
    for name in ("singular_values", "explained_variance_ratio", "training_coefficients"):
        changed = dict(arrays, **{name: arrays[name] * 0.5})  # still in range, so only the fingerprint can tell
        save_npz(path, KIND, FORMAT_VERSION, meta, changed)
        with pytest.raises(ArtifactError, match="fingerprint"):
            PCSpace.load(path)
    # A file whose header holds a version-1 fingerprint is asked to be rebuilt, not called corrupt.
    save_npz(path, KIND, FORMAT_VERSION, {**meta, "fingerprint": space._legacy_fingerprint()}, arrays)
    with pytest.raises(ArtifactError, match="older version.*rebuild"):
        PCSpace.load(path)


def test_cli_project_binary_json(space, tmp_path, capsys):
    basis = tmp_path / "basis.npz"
    space.save(basis)
    lobe = analytic.plastic([0.6, 0.2, 0.1], 0.1)
    table = analytic.tabulate(lobe)
    measured = np.ones((90, 90, 180), dtype=bool)
    measured[:, -3:, :] = False  # a few unmeasured cells, as in real MERL files
    merl.write_binary(tmp_path / "red.binary", table, measured)
    assert main(["project", str(basis), str(tmp_path / "red.binary"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"red"} and all(len(out["red"][k]) == 5 for k in "Lab")
    stored = merl.read_binary(tmp_path / "red.binary")
    known = stored.measured.reshape(-1)[space.cells_]
    expected = space.to_lab(space.project(space.cell_values(stored.values), known=known))
    np.testing.assert_allclose(out["red"]["L"], expected[:, 0], rtol=1e-6)
    # Chromaticity lives in a and b: a grey version of the same material has far less of it.
    grey = analytic.tabulate(analytic.plastic([0.3, 0.3, 0.3], 0.1))
    grey_lab = space.to_lab(space.project(space.cell_values(grey)))
    assert np.hypot(*grey_lab[0, 1:]) < 0.2 * np.hypot(out["red"]["a"][0], out["red"]["b"][0])


def test_cli_errors_are_one_line(space, tmp_path, capsys):
    basis = tmp_path / "basis.npz"
    space.save(basis)
    (tmp_path / "x.txt").write_text("hello")
    assert main(["project", str(basis), str(tmp_path / "x.txt")]) == 1
    assert "unsupported file type" in capsys.readouterr().err
    assert main(["project", str(tmp_path / "missing.npz"), str(tmp_path / "x.txt")]) == 1
    assert "no such file" in capsys.readouterr().err
    (tmp_path / "short.binary").write_bytes(b"\x00" * 20)
    assert main(["project", str(basis), str(tmp_path / "short.binary")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error:") and "Traceback" not in err
