"""Tests of the procedural material library (core.brdf.library): determinism, coverage, plausibility, evaluation."""

from __future__ import annotations

import hashlib
import json
from collections import Counter

import numpy as np
import pytest

from core.brdf import analytic as A
from core.brdf import library as L
from core.brdf.grid import merl_grid
from core.space.pca import basis_cells

# Every 97th basis cell: about 11k cells spread over the whole grid, enough to see any difference.
SAMPLE_STRIDE = 97


@pytest.fixture(scope="module")
def library():
    return L.procedural_library()


@pytest.fixture(scope="module")
def cells():
    return basis_cells()[::SAMPLE_STRIDE]


@pytest.fixture(scope="module")
def values(library, cells):
    return L.evaluate_at_cells(library, cells)


def _digest(values: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(values).tobytes()).hexdigest()


def _one_per_family(library):
    return [next(m for m in library if m.family == f) for f in L.FAMILIES]


def test_deterministic_bit_for_bit(library, cells, values):
    again = L.procedural_library(seed=2016)
    assert [m.name for m in again] == [m.name for m in library]
    assert [m.params for m in again] == [m.params for m in library]
    assert [m.brdf for m in again] == [m.brdf for m in library]  # frozen dataclasses compare by value
    assert _digest(L.evaluate_at_cells(again, cells)) == _digest(values)


def test_other_seed_gives_other_library(library, cells, values):
    other = L.procedural_library(seed=7)
    assert _digest(L.evaluate_at_cells(other, cells)) != _digest(values)


def test_about_one_hundred_unique_readable_names(library):
    names = [m.name for m in library]
    assert 90 <= len(names) <= 110
    assert len(set(names)) == len(names)
    for name in names:
        assert name == name.lower() and " " not in name and name.replace("-", "").isalnum()
    assert {"gold-polished", "silver-polished", "copper-rough", "white-ceramic", "black-rubber"} <= set(names)
    assert any(n.endswith("-plastic-glossy") for n in names)
    assert any(n.endswith("-fabric") for n in names)


def test_every_family_present_with_default_counts(library):
    assert set(L.FAMILIES) == set(L.FAMILY_COUNTS)
    counts = Counter(m.family for m in library)
    assert counts == L.FAMILY_COUNTS
    # Grouped by family, in FAMILIES order.
    order = [m.family for m in library]
    assert sorted(order, key=L.FAMILIES.index) == order
    metals = {m.params["metal"] for m in library if m.family == "metal"}
    assert metals == set(A.METALS)


def test_n_per_family_and_unique_names_beyond_the_palette():
    small = L.procedural_library(n_per_family=3)
    assert Counter(m.family for m in small) == {f: 3 for f in L.FAMILIES}
    big = L.procedural_library(n_per_family=20)
    names = [m.name for m in big]
    assert len(names) == 20 * len(L.FAMILIES) and len(set(names)) == len(names)
    with pytest.raises(ValueError):
        L.procedural_library(n_per_family=0)


def test_values_finite_and_non_negative(values, library, cells):
    assert values.shape == (len(library), len(cells), 3)
    assert values.dtype == np.float32
    assert np.all(np.isfinite(values))
    assert np.all(values >= 0)
    assert np.all(values.max(axis=(1, 2)) > 0)


def test_params_are_json_and_rebuild_the_lobe(library):
    for m in library:
        params = json.loads(json.dumps(m.params))
        assert params == m.params
        assert L.make_brdf(m.family, params) == m.brdf
        for key in ("albedo_rgb", "sheen_rgb", "flake_tint_rgb"):
            if key in params:
                assert all(0.0 <= c <= 0.9 for c in params[key]), (m.name, key)
    with pytest.raises(ValueError):
        L.make_brdf("wood", {})


def test_alpha_ranges_per_family(library):
    by_family = {f: [m for m in library if m.family == f] for f in L.FAMILIES}
    assert all(m.params["alpha"] < 0.02 for m in by_family["metal"] if m.name.endswith("-polished"))
    assert all(m.params["coat_alpha"] <= 0.008 for m in by_family["acrylic"])
    assert all(m.params["coat_alpha"] >= 0.18 for m in by_family["paint"] + by_family["rubber"])
    assert all(max(m.params["albedo_rgb"]) < 0.4 for m in by_family["phenolic"] + by_family["rubber"])
    assert all(max(m.params["albedo_rgb"]) > 0.5 for m in by_family["ceramic"])


def test_matches_lobe_evaluate_at_the_cells(library, cells, values):
    g = merl_grid()
    wi, wo = g.wi[cells], g.wo[cells]
    for m in _one_per_family(library):
        expected = m.brdf.evaluate(wi, wo)
        got = values[library.index(m)]
        np.testing.assert_allclose(got, expected, rtol=2e-6, atol=1e-12, err_msg=m.name)


def test_matches_tabulate_exactly_for_a_coated_material(library):
    m = next(m for m in library if m.family == "metallic-paint")
    cells = basis_cells()[::13]
    table = A.tabulate(m.brdf).reshape(-1, 3)[cells].astype(np.float32)
    np.testing.assert_array_equal(L.evaluate_at_cells([m], cells)[0], table)


def test_materials_sharing_a_coat_evaluate_as_each_alone(library):
    # The coats' values and weights are computed once per chunk for every material that shares them
    # (30 coats under 70 materials): each material must still get exactly its own values.
    cells = basis_cells()[::97]
    coated = [m for m in library if isinstance(m.brdf, A.Coated)]
    assert len({m.brdf.coat for m in coated}) < len(coated)  # some coats are shared
    together = L.evaluate_at_cells(coated, cells)
    for i, m in enumerate(coated):
        np.testing.assert_array_equal(together[i], L.evaluate_at_cells([m], cells)[0], err_msg=m.name)


def test_coat_tables_from_forked_workers_are_those_computed_here(library, monkeypatch):
    # tabulate_coats computes the missing coat tables in forked processes while ``meanwhile`` runs here,
    # and keeps them: the same tables as computed in this process, for each coat. Compared to 1e-12: the
    # tables' BLAS sums can round differently in another process (other alignment, other thread count).
    coats = list(dict.fromkeys(m.brdf.coat for m in library if isinstance(m.brdf, A.Coated)))[:5]
    here = {coat: A.coat_albedo_table(coat) for coat in coats}
    monkeypatch.setattr(A, "_COAT_TABLES", {})
    assert not any(A.has_coat_albedo_table(coat) for coat in coats)
    materials = [A.Coated(A.Lambertian(0.5), coat) for coat in coats]
    assert L.tabulate_coats(materials, workers=2, meanwhile=lambda: "done") == "done"
    for coat in coats:
        assert A.has_coat_albedo_table(coat)
        np.testing.assert_allclose(A.coat_albedo_table(coat), here[coat], rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="coat albedo table"):
        A.remember_coat_albedo_tables({coats[0]: np.zeros((3, 3))})


def test_grazing_cells_are_zero_and_bare_lobes_work():
    g = merl_grid()
    below = np.flatnonzero((g.cos_i <= 0) | (g.cos_o <= 0))[:50]
    above = basis_cells()[:50]
    cells = np.concatenate([below, above])

    class Custom:  # a lobe the fast paths do not know: evaluated through evaluate(wi, wo)
        def evaluate(self, wi, wo):
            return np.ones((len(wi), 3))

    out = L.evaluate_at_cells([A.Lambertian(0.5), Custom()], cells)
    assert np.all(out[:, : len(below)] == 0)
    np.testing.assert_allclose(out[0, len(below) :], 0.5 / np.pi, rtol=1e-6)
    assert np.all(out[1, len(below) :] == 1)
    with pytest.raises(ValueError):
        L.evaluate_at_cells([A.Lambertian(0.5)], [-1])


@pytest.mark.parametrize("theta_deg", [0.0, 45.0, 80.0])
def test_directional_albedo_at_most_one(library, theta_deg):
    # White-furnace-style check: no material reflects more than it receives (quadrature tolerance 1%).
    t = np.radians(theta_deg)
    wo = np.array([np.sin(t), 0.0, np.cos(t)])
    sample = _one_per_family(library) + [m for m in library if m.family in ("fabric", "metallic-paint")][1:4]
    for m in sample:
        albedo = A.directional_albedo(m.brdf, wo, n_samples=64 * 64)
        assert np.all(albedo <= 1.01), (m.name, albedo)
        assert np.all(albedo > 0), (m.name, albedo)
