"""Baking tabulated BRDFs into diffuse + GGX closures, and the lookup-texture file (numpy only)."""

import json

import numpy as np
import pytest

from core.brdf import analytic
from core.artifact import ArtifactError
from core.bake.lobes import (
    DEFAULT_ROUGHNESS,
    Bake,
    BakeBasis,
    CoefficientBaker,
    bake_error,
    cell_measure,
    fit,
    fit_principled,
    ggx_lobes,
    nnls_gram,
    restrict_space,
)
from core.brdf.grid import N_CELLS, N_PHI_D, N_THETA_D, merl_grid
from core.bake.lut import FORMAT_VERSION, KIND, PREFIX, LutError, lut_rgba, read_lut, write_lut
from core.space.pca import PCSpace, basis_cells


@pytest.fixture(scope="module")
def basis():
    return BakeBasis()


def _values(lobe, basis):
    g = merl_grid()
    return lobe.evaluate(g.wi[basis.cells], g.wo[basis.cells])


# --------------------------------------------------------------------------------------------------
# Geometry and solver


def test_cell_measure_sums_to_the_measure_of_the_parametrisation():
    # Integrated exactly per cell, the Rusinkiewicz measure of the whole grid is
    # 2 pi (phi_h) * 1 (theta_h) * 2 (theta_d) * pi (phi_d).
    total = cell_measure(np.arange(N_CELLS)).sum()
    np.testing.assert_allclose(total, 4 * np.pi**2, rtol=1e-12)
    # The specular cell theta_h = 0 gets a positive weight (its lower-edge Jacobian would be 0).
    assert np.all(cell_measure(np.arange(N_THETA_D * N_PHI_D)) > 0)


def test_ggx_lobes_match_the_analytic_microfacet():
    g = merl_grid()
    cells = np.arange(0, N_CELLS, 997)
    lobes = ggx_lobes(g.cos_i[cells], g.cos_o[cells], g.half[cells, 2], (0.1, 0.5))
    for j, r in enumerate((0.1, 0.5)):
        expected = analytic.Microfacet("ggx", r * r).evaluate(g.wi[cells], g.wo[cells])[:, 0]
        np.testing.assert_allclose(lobes[:, j], expected, rtol=1e-9, atol=1e-12)


def test_nnls_gram_matches_scipy():
    from scipy.optimize import nnls

    rng = np.random.default_rng(3)
    a = rng.normal(size=(40, 30, 7)) * np.geomspace(1, 1e3, 7)  # badly scaled columns, like the lobes
    a[:, :, 3] = a[:, :, 2] * 0.99 + 0.01 * a[:, :, 3]  # and nearly collinear ones
    b = rng.normal(size=(40, 30)) + a[:, :, 0] * 2.0
    gram = np.einsum("bsi,bsj->bij", a, a)
    rhs = np.einsum("bsi,bs->bi", a, b)
    x = nnls_gram(gram, rhs)
    assert np.all(x >= 0)
    for i in range(len(b)):
        expected, _ = nnls(a[i], b[i])
        cost = np.sum((a[i] @ x[i] - b[i]) ** 2)
        best = np.sum((a[i] @ expected - b[i]) ** 2)
        assert cost <= best * (1 + 1e-7) + 1e-9


# --------------------------------------------------------------------------------------------------
# Fitting


def test_exactly_representable_table_is_recovered(basis):
    j = 4  # one of the basis lobes
    r = basis.roughness[j - 1]
    lobe = analytic.Lambertian((0.3, 0.2, 0.1)) + analytic.Microfacet("ggx", r * r, analytic.Constant((0.7, 0.5, 0.9)))
    bake = fit(_values(lobe, basis), basis)
    expected = np.zeros((1 + basis.n_lobes, 3))
    expected[0] = (0.3, 0.2, 0.1)
    expected[j] = (0.7, 0.5, 0.9)
    np.testing.assert_allclose(bake.weights, np.broadcast_to(expected, bake.weights.shape), atol=1e-5)
    assert np.nanmax(bake.relative_error) < 1e-5
    overall, per_bin = bake_error(bake, _values(lobe, basis), basis)
    assert overall < 1e-5 and np.nanmax(per_bin) < 1e-5


def test_full_tables_cell_values_and_masks_agree(basis):
    lobe = analytic.plastic((0.5, 0.3, 0.2), 0.05)
    values = _values(lobe, basis)
    table = np.zeros((N_CELLS, 3))
    table[basis.cells] = values
    from_table = fit(table.reshape(90, 90, 180, 3), basis)
    from_values = fit(values, basis)
    np.testing.assert_array_equal(from_table.weights, from_values.weights)
    # Marking every cell measured changes nothing; dropping half still fits (slower path).
    measured = np.ones(N_CELLS, dtype=bool)
    np.testing.assert_array_equal(fit(table, basis, measured=measured).weights, from_values.weights)
    half = np.arange(basis.n_cells) % 2 == 0
    assert np.nanmax(fit(values, basis, measured=half).relative_error) < 0.5
    with pytest.raises(ValueError, match="no measured cell"):
        fit(values, basis, measured=np.zeros(basis.n_cells, dtype=bool))
    with pytest.raises(ValueError, match="NaN"):
        fit(np.full_like(values, np.nan), basis)


@pytest.mark.parametrize(
    "lobe",
    [
        analytic.plastic((0.6, 0.2, 0.1), 0.01),
        analytic.Microfacet("ggx", 0.05, analytic.Conductor.metal("gold")),
        analytic.Lambertian((0.5, 0.1, 0.1)) + analytic.Sheen((0.5, 0.3, 0.3), 0.6),
    ],
    ids=["plastic", "gold", "fabric"],
)
def test_weights_are_non_negative_and_finite(basis, lobe):
    bake = fit(_values(lobe, basis), basis)
    assert bake.weights.dtype == np.float32
    assert np.all(np.isfinite(bake.weights)) and np.all(bake.weights >= 0)
    noisy = _values(lobe, basis) * np.random.default_rng(0).uniform(0.5, 1.5, (basis.n_cells, 1))
    assert np.all(fit(noisy, basis).weights >= 0)


def test_plastic_is_baked_with_a_small_weighted_error(basis, record_property):
    # A MERL-like plastic: Lambertian under a dielectric GGX coat. What the bake cannot express is the
    # Fresnel rise with theta_d at grazing light (its weights depend on the view only), hence ~0.13.
    lobe = analytic.plastic((0.2, 0.4, 0.6), 0.05)
    values = _values(lobe, basis)
    bake = fit(values, basis)
    overall, per_bin = bake_error(bake, values, basis)
    record_property("plastic_bake_relative_error", overall)
    print(f"plastic (alpha 0.05) weighted relative error of the bake: {overall:.4f}")
    assert overall < 0.2
    assert per_bin[-1] < 0.1  # near-normal views, where most pixels of a sphere are, fit best
    # The evaluation agrees with the fit's own residual where weights do not vary between bins.
    assert np.all(np.isfinite(bake.relative_error))


def test_bake_beats_principled_where_a_single_lobe_cannot_fit():
    # Two specular lobes of very different width (a hazy gloss) and no Fresnel rise: no single
    # Principled BSDF matches both the sharp core and the wide halo; the bake's lobes add up to it.
    basis = BakeBasis(stride=199)
    lobe = (
        analytic.Lambertian(0.2)
        + analytic.Microfacet("ggx", 0.003, analytic.Constant(0.3))
        + analytic.Microfacet("ggx", 0.3, analytic.Constant(0.4))
    )
    values = _values(lobe, basis)
    bake_err, _ = bake_error(fit(values, basis), values, basis)
    principled = fit_principled(values, basis, max_cells=4000)
    assert set(principled) >= {"base_color", "metallic", "roughness", "specular_ior_level", "relative_error"}
    assert 0 <= principled["metallic"] <= 1 and 0 < principled["roughness"] <= 1
    print(f"hazy gloss: bake {bake_err:.4f}, best Principled {principled['relative_error']:.4f}")
    assert bake_err < 0.5 * principled["relative_error"]


def test_weights_are_interpolated_like_the_texture():
    weights = np.zeros((4, 2, 3), dtype=np.float32)
    weights[:, 0, 0] = [1, 2, 3, 4]
    bake = Bake([0.5], (np.arange(4) + 0.5) / 4, weights, np.zeros(4))
    w = bake.weights_at(np.array([0.0, 0.125, 0.25, 0.375, 0.9, 1.0]))[:, 0, 0]
    # Constant beyond the first and last centres (Extend), linear in between.
    np.testing.assert_allclose(w, [1, 1, 1.5, 2, 4, 4])


def test_evaluate_matches_the_baked_lobes(basis):
    r = basis.roughness[1]
    lobe = analytic.Lambertian(0.25) + analytic.Microfacet("ggx", r * r, analytic.Constant(0.5))
    bake = fit(_values(lobe, basis), basis)
    rng = np.random.default_rng(1)
    wi = rng.normal(size=(500, 3))
    wo = rng.normal(size=(500, 3))
    wi[:, 2] = np.abs(wi[:, 2])
    wo[:, 2] = np.abs(wo[:, 2])
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    np.testing.assert_allclose(bake.evaluate(wi, wo), lobe.evaluate(wi, wo), rtol=1e-4, atol=1e-6)
    below = wi * np.array([1, 1, -1])
    assert np.all(bake.evaluate(below, wo) == 0)


def test_bake_validates_its_arrays():
    good = dict(roughness=[0.1, 0.3], cos_theta_o=[0.25, 0.75], weights=np.zeros((2, 3, 3)), relative_error=[0, 0])
    Bake(**good)
    for key, value, match in [
        ("weights", np.zeros((2, 2, 3)), "shape"),
        ("weights", -np.ones((2, 3, 3)), "non-negative"),
        ("weights", np.full((2, 3, 3), np.nan), "NaN"),
        ("roughness", [0.3, 0.1], "increasing"),
        ("cos_theta_o", [0.75, 0.25], "increasing"),
    ]:
        with pytest.raises(ValueError, match=match):
            Bake(**{**good, key: value})


# --------------------------------------------------------------------------------------------------
# From PC coefficients


def test_coefficient_baker_fits_the_reconstruction_at_the_subsampled_cells():
    g = merl_grid()
    cells = basis_cells()[::61]
    rng = np.random.default_rng(0)
    lobes = [analytic.plastic(rng.uniform(0.05, 0.8, 3), rng.uniform(0.02, 0.4)) for _ in range(8)]
    lobes += [analytic.Microfacet("ggx", rng.uniform(0.02, 0.3), analytic.Conductor.metal("gold")) for _ in range(4)]
    space = PCSpace(n_components=5).fit(np.stack([lobe.evaluate(g.wi[cells], g.wo[cells]) for lobe in lobes]), cells)
    baker = CoefficientBaker(space, stride=7)
    assert len(baker.basis.cells) == len(cells[::7])
    # The restricted space reconstructs exactly what the full one does at those cells.
    coefficients = space.training_coefficients_[0]
    full = space.reconstruct_cells(coefficients)
    rows = np.searchsorted(space.cells_, baker.basis.cells)
    np.testing.assert_array_equal(baker.space.reconstruct_cells(coefficients), full[rows])
    bake = baker(coefficients)
    np.testing.assert_array_equal(bake.weights, fit(full[rows], baker.basis).weights)
    pixels = baker.lut(coefficients)
    assert pixels.shape == (baker.basis.n_theta_o, 1 + baker.basis.n_lobes, 4)
    with pytest.raises(ValueError, match="not cells"):
        restrict_space(space, np.array([cells[0] + 1]))


# --------------------------------------------------------------------------------------------------
# The lookup texture


@pytest.fixture(scope="module")
def bake(basis):
    return fit(_values(analytic.plastic((0.6, 0.3, 0.1), 0.03), basis), basis, provenance={"material": "plastic"})


def test_lut_pixels_layout(bake):
    pixels = lut_rgba(bake)
    assert pixels.shape == (16, 1 + len(DEFAULT_ROUGHNESS), 4) and pixels.dtype == np.float32
    np.testing.assert_array_equal(pixels[..., :3], bake.weights)  # row 0 = bin 0 (grazing), bottom row
    assert np.all(pixels[..., 3] == 1)


def test_lut_round_trips_exactly(tmp_path, bake):
    import OpenEXR

    bake = Bake(bake.roughness, bake.cos_theta_o, bake.weights, bake.relative_error.copy(), bake.provenance)
    bake.relative_error[3] = np.nan  # as for a bin filled from its neighbour
    path = tmp_path / "lut.exr"
    write_lut(path, bake, provenance={"source": "test"})
    back = read_lut(path)
    np.testing.assert_array_equal(back.weights, bake.weights)
    np.testing.assert_array_equal(back.roughness, bake.roughness)
    np.testing.assert_array_equal(back.cos_theta_o, bake.cos_theta_o)
    np.testing.assert_array_equal(back.relative_error, bake.relative_error)  # NaN included
    assert back.provenance["source"] == "test" and back.provenance["material"] == "plastic"
    with OpenEXR.File(str(path)) as exr:  # (the File's header and pixels do not outlive the context)
        header = dict(exr.header())
        rgb = np.array(exr.channels()["RGB"].pixels)
    assert header[PREFIX + "kind"] == KIND and header[PREFIX + "format_version"] == FORMAT_VERSION
    np.testing.assert_array_equal(rgb[0], bake.weights[-1])  # scanline 0 (top) is the last bin
    assert not list(tmp_path.glob(".*.tmp"))  # the atomic write left nothing behind


def _write_raw(path, bake, rgb=None, **overrides):
    """An EXR laid out like write_lut's, with header attributes or pixels replaced."""
    import OpenEXR

    header = {
        "compression": OpenEXR.ZIP_COMPRESSION,
        "type": OpenEXR.scanlineimage,
        PREFIX + "kind": KIND,
        PREFIX + "format_version": FORMAT_VERSION,
        PREFIX + "roughness": json.dumps(list(bake.roughness)),
        PREFIX + "cos_theta_o": json.dumps(list(bake.cos_theta_o)),
        PREFIX + "relative_error": json.dumps([0.0] * len(bake.cos_theta_o)),
        PREFIX + "provenance": "{}",
    }
    header.update({PREFIX + k: v for k, v in overrides.items()})
    pixels = np.ascontiguousarray(bake.weights[::-1]) if rgb is None else rgb
    OpenEXR.File(header, {"RGB": pixels}).write(str(path))


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(kind="pc-space"), "not a 'brdf-lut'"),
        (dict(format_version=FORMAT_VERSION + 1), "format version"),
        (dict(roughness=json.dumps([0.1, 0.2])), "header lists 2 lobes"),
        (dict(cos_theta_o=json.dumps([0.5])), "1 bins"),
        (dict(roughness="[0.1, oops"), "JSON list"),
        ("nan", "NaN"),
        ("negative", "negative"),
        ("half", "32-bit float"),
    ],
)
def test_corrupted_luts_are_rejected(tmp_path, bake, change, match):
    path = tmp_path / "bad.exr"
    rgb = np.ascontiguousarray(bake.weights[::-1])
    if change == "nan":
        rgb[2, 1, 0] = np.nan
        _write_raw(path, bake, rgb)
    elif change == "negative":
        rgb[2, 1, 0] = -0.5
        _write_raw(path, bake, rgb)
    elif change == "half":
        _write_raw(path, bake, rgb.astype(np.float16))
    else:
        _write_raw(path, bake, **change)
    with pytest.raises(LutError, match=match):
        read_lut(path)


def test_unreadable_luts_are_rejected(tmp_path):
    with pytest.raises(LutError, match="no such file"):
        read_lut(tmp_path / "missing.exr")
    garbage = tmp_path / "garbage.exr"
    garbage.write_bytes(b"not an exr at all")
    with pytest.raises(LutError, match="not a readable OpenEXR"):
        read_lut(garbage)
    assert issubclass(LutError, ArtifactError) and issubclass(LutError, ValueError)
