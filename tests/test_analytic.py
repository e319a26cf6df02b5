"""Tests of the analytic BRDF models (core.brdf.analytic): energy, symmetry, Fresnel, normalisation, tabulation."""

from __future__ import annotations

import numpy as np
import pytest

from core.brdf import analytic as A
from core.brdf.grid import SHAPE, cell_angles, flat_index, half_diff_to_io, lookup, merl_grid

VIEW_DEGREES = (0.0, 30.0, 60.0, 85.0)
QUADRATURE_TOL = 2e-3
N_FURNACE = 64 * 64  # ample for the samplers used (errors ~1e-4 there); keeps the suite fast


def direction(theta_deg: float, phi_deg: float = 0.0) -> np.ndarray:
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)])


def random_directions(rng, n: int, *, upper: bool = True, min_cos: float = 0.0) -> np.ndarray:
    v = rng.normal(size=(4 * n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    if upper:
        v[:, 2] = np.abs(v[:, 2])
        v = v[v[:, 2] > min_cos]
    return v[:n]


GOLD = A.Conductor.metal("gold")

FURNACE_MODELS = {
    "lambertian": A.Lambertian(1.0),
    **{
        f"{dist}-{alpha}": A.Microfacet(dist, alpha, A.Constant(1.0))
        for dist in ("ggx", "beckmann")
        for alpha in (0.05, 0.2, 0.5, 1.0)
    },
    "gold-ggx-0.1": A.Microfacet("ggx", 0.1, GOLD),
    "copper-beckmann-0.3": A.Microfacet("beckmann", 0.3, A.Conductor.metal("copper")),
    "dielectric-ggx-0.3": A.Microfacet("ggx", 0.3, A.Dielectric(1.5)),
    "schlick-ggx-0.2": A.Microfacet("ggx", 0.2, A.Schlick(0.9)),
    "sheen-0.3": A.Sheen(1.0, 0.3),
    "sheen-1.0": A.Sheen(1.0, 1.0),
    "plastic-ggx-0.05": A.plastic(1.0, 0.05),
    "plastic-beckmann-0.5": A.plastic(1.0, 0.5, distribution="beckmann"),
    "coated-sheen": A.Coated(A.Lambertian(1.0) + A.Sheen(0.0, 0.5), A.Microfacet("ggx", 0.2, A.Dielectric(1.6))),
}

SMOOTH_MODELS = {
    "lambertian": A.Lambertian((0.2, 0.5, 0.8)),
    "ggx-gold": A.Microfacet("ggx", 0.3, GOLD),
    "beckmann-dielectric": A.Microfacet("beckmann", 0.4, A.Dielectric(1.4), tint_rgb=(1.0, 0.5, 0.25)),
    "sheen": A.Sheen((0.9, 0.2, 0.1), 0.6),
    "plastic": A.plastic((0.7, 0.3, 0.1), 0.2),
    "sum": A.Lambertian(0.3) + A.Microfacet("ggx", 0.15, A.Dielectric(1.5)) + A.Sheen(0.4, 0.8),
}


# ----------------------------------------------------------------------------------------------
# Energy


@pytest.mark.parametrize("name", sorted(FURNACE_MODELS))
def test_white_furnace_bounded(name):
    brdf = FURNACE_MODELS[name]
    for theta in VIEW_DEGREES:
        albedo = A.directional_albedo(brdf, direction(theta, 40.0), n_samples=N_FURNACE)
        assert albedo.shape == (3,)
        assert np.all(albedo >= 0.0), (name, theta, albedo)
        assert np.all(albedo <= 1.0 + QUADRATURE_TOL), (name, theta, albedo)


def test_lambertian_furnace_is_one():
    for theta in (*VIEW_DEGREES, 89.0):
        albedo = A.directional_albedo(A.Lambertian(1.0), direction(theta))
        np.testing.assert_allclose(albedo, 1.0, atol=1e-3)
    np.testing.assert_allclose(A.directional_albedo(A.Lambertian((0.1, 0.5, 0.9)), direction(20)), [0.1, 0.5, 0.9])


@pytest.mark.parametrize("alpha, lower", [(0.01, 0.999), (0.05, 0.995), (0.2, 0.94)])
def test_ggx_furnace_near_one_for_small_alpha(alpha, lower):
    albedo = A.directional_albedo(A.Microfacet("ggx", alpha), direction(0.0))
    assert lower <= albedo[0] <= 1.0 + 1e-4


def test_ggx_alpha_one_normal_incidence_is_one_minus_ln2():
    # At alpha = 1, D = 1/pi and G2 = 2 cos_i / (1 + cos_i) for a normal view, so the single-scattering
    # albedo is int_0^1 mu / (1 + mu) d mu = 1 - ln 2: the energy lost by single scattering is ~70%.
    albedo = A.directional_albedo(A.Microfacet("ggx", 1.0), direction(0.0))
    np.testing.assert_allclose(albedo, 1.0 - np.log(2.0), atol=1e-3)


@pytest.mark.parametrize("alpha", [0.05, 0.3])
@pytest.mark.parametrize("theta", [0.0, 60.0, 85.0])
def test_ggx_samplers_agree(alpha, theta):
    """Visible-normal sampling and D cos sampling are independent quadratures of the same integral."""
    brdf = A.Microfacet("ggx", alpha, GOLD)
    wo = direction(theta)
    results = []
    for wi, weights in (A._rule_ggx_vndf(wo, 128 * 128, alpha), A._rule_ndf(wo, 256 * 256, alpha, "ggx")):
        f = brdf.evaluate(wi, np.broadcast_to(wo, wi.shape))
        results.append((weights * wi[:, 2]) @ f)
    np.testing.assert_allclose(results[0], results[1], atol=1e-3)


def test_product_rule_agrees_for_rough_lobe():
    brdf = A.Microfacet("beckmann", 0.6, A.Dielectric(1.5)) + A.Microfacet("ggx", 0.5)
    wo = direction(50.0)
    wi, weights = A._rule_product(wo, 256 * 256)
    reference = (weights * wi[:, 2]) @ brdf.evaluate(wi, np.broadcast_to(wo, wi.shape))
    np.testing.assert_allclose(A.directional_albedo(brdf, wo), reference, atol=1e-3)


def test_coated_plastic_conserves_energy_and_darkens_base():
    coat = A.Microfacet("ggx", 0.01, A.Dielectric(1.5))
    plastic = A.Coated(A.Lambertian(1.0), coat)
    np.testing.assert_allclose(plastic.coat_albedo(1.0), 0.04, atol=2e-3)
    for theta in (0.0, 45.0, 80.0, 89.0):
        total = A.directional_albedo(plastic, direction(theta))
        coat_only = A.directional_albedo(coat, direction(theta))
        assert np.all(total <= 1.0 + 1e-3)
        assert np.all(total > coat_only)
    # A plain sum of the same lobes breaks energy conservation; the coupling is what fixes it.
    assert A.directional_albedo(A.Lambertian(1.0) + coat, direction(0.0))[0] > 1.02


def test_sheen_reflects_more_at_grazing():
    sheen = A.Sheen(1.0, 0.5)
    albedos = [A.directional_albedo(sheen, direction(t))[0] for t in (0.0, 45.0, 70.0, 85.0)]
    assert np.all(np.diff(albedos) > 0), albedos
    # Retro-reflection at grazing view: light from near the view direction beats the mirror direction at normal.
    wo = direction(80.0)
    back = sheen.evaluate(direction(75.0)[None], wo[None])[0, 0]
    normal = sheen.evaluate(direction(0.0)[None], wo[None])[0, 0]
    assert back > normal


# ----------------------------------------------------------------------------------------------
# Symmetry, sign, horizon


@pytest.mark.parametrize("name", sorted(SMOOTH_MODELS))
def test_reciprocity_and_nonnegativity(name):
    brdf = SMOOTH_MODELS[name]
    rng = np.random.default_rng(1)
    wi = random_directions(rng, 2000)
    wo = random_directions(rng, 2000)
    f = brdf.evaluate(wi, wo)
    assert f.shape == (2000, 3)
    assert np.all(np.isfinite(f)) and np.all(f >= 0.0)
    assert np.any(f > 0.0)
    np.testing.assert_allclose(brdf.evaluate(wo, wi), f, rtol=1e-10, atol=1e-14 * f.max())


@pytest.mark.parametrize("name", sorted(SMOOTH_MODELS))
def test_zero_below_horizon(name):
    brdf = SMOOTH_MODELS[name]
    rng = np.random.default_rng(2)
    wi = random_directions(rng, 3000, upper=False)
    wo = random_directions(rng, 3000, upper=False)
    f = brdf.evaluate(wi, wo)
    below = (wi[:, 2] <= 0.0) | (wo[:, 2] <= 0.0)
    assert below.sum() > 1000 and (~below).sum() > 300
    assert np.all(f[below] == 0.0)
    assert np.all(f[~below] >= 0.0) and np.any(f[~below] > 0.0)
    np.testing.assert_array_equal(A.directional_albedo(brdf, direction(120.0)), 0.0)


# ----------------------------------------------------------------------------------------------
# Fresnel


def test_fresnel_dielectric_limits():
    for n in (1.0, 1.33, 1.5, 2.4):
        np.testing.assert_allclose(A.fresnel_dielectric(1.0, n), ((n - 1) / (n + 1)) ** 2, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(A.fresnel_dielectric(0.0, 1.5), 1.0)
    assert A.fresnel_dielectric(1e-4, 1.5) > 0.999
    cosines = np.linspace(0.0, 1.0, 501)
    f = A.fresnel_dielectric(cosines, 1.5)
    assert np.all(np.diff(f) <= 1e-15)  # monotone: more reflection towards grazing
    # At Brewster's angle the p-polarised reflectance vanishes, leaving Rs / 2 = ((n^2-1)/(n^2+1))^2 / 2.
    n = 1.5
    np.testing.assert_allclose(A.fresnel_dielectric(np.cos(np.arctan(n)), n), ((n * n - 1) / (n * n + 1)) ** 2 / 2)
    # From the dense side total internal reflection sets in beyond the critical angle.
    np.testing.assert_allclose(A.fresnel_dielectric(np.cos(np.radians(50.0)), 1 / 1.5), 1.0)


def test_fresnel_conductor_limits():
    eta, k = np.array(GOLD.eta_rgb), np.array(GOLD.k_rgb)
    expected = ((eta - 1) ** 2 + k**2) / ((eta + 1) ** 2 + k**2)
    np.testing.assert_allclose(A.fresnel_conductor(1.0, eta, k), expected, rtol=1e-12)
    np.testing.assert_allclose(GOLD(np.array([1.0]))[0], expected, rtol=1e-12)
    np.testing.assert_allclose(A.fresnel_conductor(0.0, eta, k), 1.0)
    # Gold is yellow: red reflects more than blue.
    assert expected[0] > expected[1] > expected[2]
    # With k = 0 the conductor formula must reduce to the dielectric one at every angle.
    cosines = np.linspace(0.0, 1.0, 101)
    np.testing.assert_allclose(A.fresnel_conductor(cosines, 1.5, 0.0), A.fresnel_dielectric(cosines, 1.5), atol=1e-12)


def test_fresnel_schlick_and_constant():
    np.testing.assert_allclose(A.Schlick((0.9, 0.6, 0.2))(np.array([1.0, 0.0])), [[0.9, 0.6, 0.2], [1.0, 1.0, 1.0]])
    np.testing.assert_array_equal(A.Constant(0.5)(np.zeros(4)), np.full((4, 3), 0.5))


# ----------------------------------------------------------------------------------------------
# Distributions


@pytest.mark.parametrize("distribution", ["ggx", "beckmann"])
@pytest.mark.parametrize("alpha", [0.05, 0.2, 0.5, 1.0])
def test_ndf_projected_area_is_one(distribution, alpha):
    from scipy.integrate import quad

    def integrand(theta):
        c = np.cos(theta)
        return 2.0 * np.pi * A.microfacet_d(c, alpha, distribution) * c * np.sin(theta)

    total, _ = quad(integrand, 0.0, np.pi / 2, points=[alpha / 4, alpha, 4 * alpha], limit=400)
    np.testing.assert_allclose(total, 1.0, atol=1e-6)


@pytest.mark.parametrize("distribution", ["ggx", "beckmann"])
@pytest.mark.parametrize("alpha", [0.3, 0.8])
@pytest.mark.parametrize("theta", [0.0, 50.0, 80.0])
def test_smith_visible_area_identity(distribution, alpha, theta):
    """int D(h) max(0, wo.h) G1(wo) d omega_h = cos(theta_o): Lambda must match D (Heitz 2014, eq. 18)."""
    wo = direction(theta)
    x, w = np.polynomial.legendre.leggauss(400)
    th = 0.25 * np.pi * (x + 1.0)
    w_th = 0.25 * np.pi * w
    ph = (np.arange(400) + 0.5) * (2 * np.pi / 400)
    TH, PH = np.meshgrid(th, ph, indexing="ij")
    h = np.stack([np.sin(TH) * np.cos(PH), np.sin(TH) * np.sin(PH), np.cos(TH)], axis=-1)
    integrand = A.microfacet_d(np.cos(TH), alpha, distribution) * np.maximum(h @ wo, 0.0) * np.sin(TH)
    visible = (w_th[:, None] * integrand).sum() * (2 * np.pi / 400) * A.smith_g1(wo[2], alpha, distribution)
    np.testing.assert_allclose(visible, wo[2], rtol=2e-3, atol=1e-4)


def test_smith_limits_and_erfc():
    for distribution in ("ggx", "beckmann"):
        np.testing.assert_allclose(A.smith_g1(1.0, 0.5, distribution), 1.0)
        assert A.smith_g1(0.0, 0.5, distribution) == 0.0
        g = A.smith_g1(np.linspace(0.01, 1.0, 100), 0.5, distribution)
        assert np.all(np.diff(g) >= 0)
    from scipy.special import erfc

    x = np.linspace(-3.0, 8.0, 1001)
    np.testing.assert_allclose(A.erfc(x), erfc(x), rtol=2e-7)


def test_alpha_from_roughness():
    np.testing.assert_allclose(A.alpha_from_roughness([0.0, 0.5, 1.0]), [0.0, 0.25, 1.0])


# ----------------------------------------------------------------------------------------------
# Tabulation


def test_tabulate_shape_horizon_and_fast_path():
    grid = merl_grid()
    brdf = A.Coated(A.Lambertian(0.5) + A.Sheen(0.4, 0.8)) + A.Microfacet("beckmann", 0.1, GOLD)
    table = A.tabulate(brdf)
    assert table.shape == SHAPE + (3,) and table.dtype == np.float64
    flat = table.reshape(-1, 3)
    below = (grid.wi[:, 2] <= 0.0) | (grid.wo[:, 2] <= 0.0)
    assert below.any() and np.all(flat[below] == 0.0)
    assert np.all(flat[~below] >= 0.0) and np.all(np.isfinite(flat))
    # The separable MERL fast paths must reproduce direct evaluation at the cell centres (every 7th
    # cell, coprime to the 180 x 90 strides, visits every theta_h, theta_d and phi_d index).
    cells = np.arange(0, flat.shape[0], 7)
    direct = brdf.evaluate(grid.wi[cells], grid.wo[cells])
    np.testing.assert_allclose(flat[cells], direct, rtol=1e-7, atol=1e-12 * direct.max())
    # A plain callable goes through the generic path.
    lambertian = A.Lambertian((0.1, 0.2, 0.3))
    np.testing.assert_array_equal(A.tabulate(lambda wi, wo: lambertian.evaluate(wi, wo)), A.tabulate(lambertian))


def test_merl_grid_is_half_diff_to_io_at_every_cell():
    # merl_grid takes each angle's sine and cosine on its own axis and broadcasts them: the directions
    # must be half_diff_to_io's at every cell, bit for bit, and the half and difference vectors too.
    grid = merl_grid()
    wi, wo = half_diff_to_io(grid.theta_h, grid.theta_d, grid.phi_d)
    np.testing.assert_array_equal(grid.wi, wi)
    np.testing.assert_array_equal(grid.wo, wo)
    th, td, pd = grid.theta_h, grid.theta_d, grid.phi_d
    np.testing.assert_array_equal(grid.half, np.stack([np.sin(th), np.zeros_like(th), np.cos(th)], axis=1))
    np.testing.assert_array_equal(grid.diff, np.stack([np.sin(td) * np.cos(pd), np.sin(td) * np.sin(pd),
                                                       np.cos(td)], axis=1))
    assert not grid.wi.flags.writeable and not grid.half.flags.writeable


def test_tabulate_lookup_at_cell_centres_is_exact():
    brdf = SMOOTH_MODELS["ggx-gold"] + SMOOTH_MODELS["sheen"]
    table = A.tabulate(brdf)
    rng = np.random.default_rng(3)
    ih, id_, ip = rng.integers(0, 90, 200), rng.integers(0, 90, 200), rng.integers(0, 180, 200)
    th, td, pd = cell_angles()
    wi, wo = half_diff_to_io(th[ih], td[id_], pd[ip])
    np.testing.assert_allclose(lookup(table, wi, wo), brdf.evaluate(wi, wo), rtol=1e-7, atol=1e-14)
    np.testing.assert_array_equal(table.reshape(-1, 3)[flat_index(ih, id_, ip)], lookup(table, wi, wo))


def test_tabulate_lookup_matches_random_pairs_for_smooth_lobes():
    brdf = A.Lambertian(0.7) + A.Microfacet("ggx", 0.5, A.Dielectric(1.5))
    table = A.tabulate(brdf)
    rng = np.random.default_rng(4)
    wi = random_directions(rng, 500, min_cos=0.3)
    wo = random_directions(rng, 500, min_cos=0.3)
    direct = brdf.evaluate(wi, wo)
    rel = np.abs(lookup(table, wi, wo) - direct) / direct
    assert rel.max() < 0.05 and np.median(rel) < 0.005


# ----------------------------------------------------------------------------------------------
# Validation


@pytest.mark.parametrize(
    "build, word",
    [
        (lambda: A.Microfacet("ggx", 0.0), "alpha"),
        (lambda: A.Microfacet("ggx", -0.1), "alpha"),
        (lambda: A.Microfacet("phong", 0.1), "distribution"),
        (lambda: A.Microfacet("ggx", 0.1, tint_rgb=(1.0, 2.0, 1.0)), "tint_rgb"),
        (lambda: A.Dielectric(0.0), "ior"),
        (lambda: A.Conductor((0.2, -1.0, 0.3), (3.0, 2.0, 1.0)), "eta_rgb"),
        (lambda: A.Conductor((0.2, 0.3, 0.3), (3.0, -2.0, 1.0)), "k_rgb"),
        (lambda: A.Lambertian(1.2), "albedo_rgb"),
        (lambda: A.Lambertian((0.5, 0.5)), "albedo_rgb"),
        (lambda: A.Sheen(0.5, 0.0), "roughness"),
        (lambda: A.Sheen(1.5, 0.5), "color_rgb"),
        (lambda: A.Constant(-0.1), "rgb"),
        (lambda: A.fresnel_dielectric(0.5, -1.5), "ior"),
        (lambda: A.fresnel_conductor(0.5, 1.0, -1.0), "k"),
        (lambda: A.directional_albedo(A.Lambertian(0.5), [0.0, 0.0, 0.0]), "wo"),
        (lambda: A.Conductor.metal("unobtainium"), "name"),
    ],
)
def test_validation_names_the_argument(build, word):
    with pytest.raises(ValueError, match=word):
        build()


def test_lobes_are_hashable_and_addable():
    a = A.Microfacet("GGX", 0.2, A.Dielectric(1.5))
    b = A.Microfacet("ggx", 0.2, A.Dielectric(1.5))
    assert a == b and hash(a) == hash(b)
    total = A.Lambertian(0.5) + a + A.Sheen(0.5, 0.5)
    assert isinstance(total, A.Sum) and len(total.lobes) == 3
    assert sum([A.Lambertian(0.5), a]) == A.Sum((A.Lambertian(0.5), a))
    assert isinstance(a, A.Lobe)
