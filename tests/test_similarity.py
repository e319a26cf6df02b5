"""Per-attribute similarity and the cosine-weighted RMSE (Fig. 13), on the synthetic space."""

import json

import numpy as np
import pytest

from core.edit import similarity
from core.cli import main
from core.brdf.grid import merl_grid
from core.space.pca import basis_cells


def run(argv, capsys):
    """Run a sub-command through core.cli.main: exit code and everything it printed."""
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out + captured.err


@pytest.fixture(scope="module")
def space_file(synthetic_space, tmp_path_factory):
    path = tmp_path_factory.mktemp("similarity") / "space.npz"
    synthetic_space.save(path)
    return path


def test_rmse_of_a_constant_offset_is_the_rms_cosine_weight():
    cells = basis_cells()[::5000]
    c = merl_grid().cos_product[cells]
    a = np.random.default_rng(0).uniform(0, 2, (len(cells), 3))
    expected = 0.3 * np.sqrt(np.mean(c[c > 0] ** 2))
    assert similarity.cosine_weighted_rmse(a, a, cells) == 0.0
    assert similarity.cosine_weighted_rmse(a + 0.3, a, cells) == pytest.approx(expected)
    # A grey offset has the same luminance offset (the luminance weights sum to 1).
    assert similarity.cosine_weighted_rmse(a + 0.3, a, cells, luminance=True) == pytest.approx(expected)
    with pytest.raises(ValueError, match="shape"):
        similarity.cosine_weighted_rmse(a[:-1], a, cells)


def test_cells_below_the_horizon_do_not_count():
    g = merl_grid()
    below = np.flatnonzero(g.cos_product <= 0)[:50]
    above = basis_cells()[:50]
    cells = np.concatenate([above, below])
    a = np.zeros((100, 3))
    b = a.copy()
    b[50:] = 1e6  # huge differences where a direction is below the horizon
    assert similarity.cosine_weighted_rmse(a, b, cells) == 0.0


def test_attribute_distance(synthetic_space):
    lab = synthetic_space.basis.to_lab(synthetic_space.library_coefficients[:2])
    d = similarity.attribute_distance(synthetic_space, lab[0], lab[1])
    assert set(d) == set(synthetic_space.attributes)
    assert all(v >= 0 for v in d.values())
    assert d == similarity.attribute_distance(synthetic_space, lab[1], lab[0])
    assert all(v == 0 for v in similarity.attribute_distance(synthetic_space, lab[0], lab[0]).values())


def test_pairwise_matches_the_direct_metric(synthetic_space):
    basis, coefficients = synthetic_space.basis, synthetic_space.library_coefficients[:4]
    pairwise = similarity.pairwise_cosine_weighted_rmse(basis, coefficients)
    values = [basis.reconstruct_cells(c) for c in coefficients]
    direct = similarity.cosine_weighted_rmse(values[1], values[3], basis.cells_)
    assert pairwise[1, 3] == pytest.approx(direct, rel=1e-5)
    assert np.allclose(pairwise, pairwise.T) and np.all(np.diag(pairwise) == 0)


def test_find_example_has_equal_rmse_and_different_brightness(synthetic_space):
    ex = similarity.find_example(synthetic_space, "bright", tolerance=0.01)
    assert len({ex.a, ex.b, ex.c}) == 3
    assert abs(ex.rmse_ab - ex.rmse_ac) <= 0.02 * max(ex.rmse_ab, ex.rmse_ac)
    assert ex.distance_ac - ex.distance_ab > 0.3
    assert similarity.find_example(synthetic_space, "bright") == ex  # deterministic
    # At tolerance 0 only a pair against itself has equal RMSEs: that is no example (it once was one).
    with pytest.raises(ValueError, match="no two pairs have RMSEs within 0% of each other"):
        similarity.find_example(synthetic_space, "bright", tolerance=0.0)


def test_cli_pair_json_and_errors(space_file, capsys):
    code, out = run(["similarity", str(space_file), "m00", "m07", "--json"], capsys)
    assert code == 0
    result = json.loads(out)
    assert result["a"] == "m00" and result["cosine_weighted_rmse"] > 0 and len(result["attribute_distance"]) == 14
    code, out = run(["similarity", str(space_file), "m00", "nope"], capsys)
    assert code == 1 and out.startswith("error:") and len(out.strip().splitlines()) == 1
    code, out = run(["similarity", str(space_file), "m00"], capsys)
    assert code == 1 and "two materials" in out


def test_cli_find_example(space_file, capsys):
    code, out = run(["similarity", str(space_file), "--find-example"], capsys)
    assert code == 0 and "A-B" in out and "A-C" in out and "bright distance" in out
