"""BRDF statistics and the predicted-attribute model (core.perception.predictor)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from core.brdf import analytic as A
from core.perception import predictor as P
from core.artifact import ArtifactError
from core.brdf.library import evaluate_at_cells
from core.perception.ratings import ATTRIBUTES
from core.upstream.layout import Upstream

CELLS = P.statistic_cells()
F = {name: i for i, name in enumerate(P.FEATURE_NAMES)}
REACH = math.log10(math.degrees(((73 / 90) ** 2) * math.pi / 2))  # the theta_h profile's last angle


def stats(*lobes) -> np.ndarray:
    """Statistics (n, F) of analytic lobes evaluated at the statistics' own cells."""
    return P.brdf_statistics(evaluate_at_cells(list(lobes), CELLS), CELLS)


def rubber(albedo=0.1, alpha=0.4):
    return A.plastic((albedo,) * 3, alpha, distribution="beckmann")


def fabric():
    return A.Lambertian((0.4, 0.12, 0.1)) + A.Sheen((0.45, 0.45, 0.45), 0.5)


# --------------------------------------------------------------------------------------------------
# Statistics


def test_statistic_cells_are_a_small_sorted_subset_of_the_grid():
    assert CELLS.ndim == 1 and CELLS.dtype == np.int64
    assert 2000 < len(CELLS) < 20000
    assert np.all(np.diff(CELLS) > 0)
    assert CELLS[0] >= 0 and CELLS[-1] < 90 * 90 * 180
    assert not CELLS.flags.writeable


def test_lambertian_has_no_lobe_and_the_lightness_of_its_albedo():
    s = stats(A.Lambertian(0.5))[0]
    # CIE L* of Y = 0.5 is 116 * 0.5^(1/3) - 16.
    assert s[F["diffuse_lightness"]] == pytest.approx(116 * 0.5 ** (1 / 3) - 16, abs=1e-4)  # float32 values
    assert s[F["total_lightness"]] == pytest.approx(s[F["diffuse_lightness"]], abs=1e-6)
    for name in ("diffuse_chroma", "specular_lightness", "specular_contrast", "lobe_tail", "fresnel_growth",
                 "specular_tint", "grazing_sheen"):
        assert s[F[name]] == pytest.approx(0.0, abs=1e-6), name
    # Lobe width is undefined without a lobe: it is floored to the "no lobe" value, the widest measurable.
    assert s[F["lobe_width"]] == pytest.approx(REACH, abs=1e-9)
    assert np.all(np.isfinite(s))


def test_lightness_ordering_follows_albedo():
    albedos = (0.05, 0.2, 0.4, 0.7, 0.9)
    lambert = stats(*(A.Lambertian(a) for a in albedos))[:, F["diffuse_lightness"]]
    coated = stats(*(A.plastic((a,) * 3, 0.05) for a in albedos))[:, F["diffuse_lightness"]]
    assert np.all(np.diff(lambert) > 0) and np.all(np.diff(coated) > 0)
    # Under a coat some light is lost to the coat's reflection: the body reads darker than bare.
    assert np.all(coated < lambert)


def test_chroma_follows_saturation():
    s = stats(A.Lambertian((0.3, 0.3, 0.3)), A.Lambertian((0.4, 0.25, 0.2)), A.Lambertian((0.6, 0.05, 0.05)))
    assert s[0, F["diffuse_chroma"]] < 1e-3 < s[1, F["diffuse_chroma"]] < s[2, F["diffuse_chroma"]]


@pytest.mark.parametrize("distribution, half_tan", [("ggx", math.sqrt(math.sqrt(2) - 1)),
                                                    ("beckmann", math.sqrt(math.log(2)))])
def test_lobe_width_grows_with_roughness_and_matches_the_distribution(distribution, half_tan):
    alphas = (0.01, 0.02, 0.05, 0.1, 0.2, 0.4)
    s = stats(*(A.Microfacet(distribution, a, A.Dielectric(1.5)) for a in alphas))
    assert np.all(np.diff(s[:, F["lobe_width"]]) > 0)
    assert np.all(np.diff(s[:, F["specular_contrast"]]) < 0)
    assert np.all(np.diff(s[:, F["lobe_tail"]]) > 0)
    # For narrow lobes the half width is that of D alone: D halves where tan(theta_h) = alpha * half_tan.
    for a, width in zip(alphas[:4], s[:4, F["lobe_width"]]):
        expected = math.degrees(math.atan(a * half_tan))
        assert 10**width == pytest.approx(expected, rel=0.05), a


def test_gold_has_tinted_reflections_and_a_dielectric_coat_does_not():
    s = stats(A.Microfacet("ggx", 0.05, A.Conductor.metal("gold")),
              A.Microfacet("ggx", 0.05, A.Conductor.metal("copper")),
              A.Microfacet("ggx", 0.05, A.Conductor.metal("silver")),
              A.plastic((0.6, 0.05, 0.05), 0.05))  # a red body under a clear coat: white highlights
    tint = s[:, F["specular_tint"]]
    assert tint[0] > 20 and tint[1] > 10
    assert tint[0] > 3 * tint[2] and tint[0] > 3 * tint[3]
    assert tint[3] < 5


def test_sheen_fabric_grows_toward_grazing_more_than_plastic():
    s = stats(fabric(), A.plastic((0.4, 0.12, 0.1), 0.1), rubber(), A.Lambertian(0.4))
    sheen = s[:, F["grazing_sheen"]]
    assert sheen[0] > 0.2
    assert sheen[0] > sheen[1] + 0.2 and sheen[0] > sheen[2] + 0.2
    assert sheen[3] == pytest.approx(0.0, abs=1e-6)


def test_fresnel_growth_separates_dielectrics_from_conductors():
    # At theta_h ~ 0 both lobes grow toward grazing by 1 / (cos_i cos_o); a dielectric's Fresnel adds ~ 10x.
    s = stats(A.Microfacet("ggx", 0.02, A.Dielectric(1.5)), A.Microfacet("ggx", 0.02, A.Conductor.metal("silver")))
    growth = s[:, F["fresnel_growth"]]
    assert growth[0] > growth[1] + 0.5 and growth[1] > 0.5


def test_statistics_are_vectorised_and_read_only_their_cells():
    from core.space.pca import basis_cells

    lobes = [A.plastic((0.5, 0.3, 0.1), 0.03), fabric(), A.Microfacet("beckmann", 0.1, A.Conductor.metal("copper"))]
    together = stats(*lobes)
    for lobe, row in zip(lobes, together):
        np.testing.assert_allclose(P.brdf_statistics(evaluate_at_cells([lobe], CELLS)[0], CELLS), row, rtol=1e-13)
    # Any superset of the cells, in any order, gives the same statistics: here the ~1M basis cells.
    cells = basis_cells()
    assert np.isin(CELLS, cells).all()
    order = np.random.default_rng(0).permutation(len(cells))
    full = evaluate_at_cells(lobes[:1], cells[order])
    np.testing.assert_allclose(P.brdf_statistics(full, cells[order]), together[:1], rtol=1e-12, atol=1e-12)


def test_statistics_refuse_bad_input():
    values = evaluate_at_cells([A.Lambertian(0.5)], CELLS)
    with pytest.raises(ValueError, match="shape"):
        P.brdf_statistics(values[:, :-1], CELLS)
    bad = values.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        P.brdf_statistics(bad, CELLS)
    with pytest.raises(ValueError, match="statistic_cells"):
        P.brdf_statistics(values[:, :100], CELLS[:100])
    with pytest.raises(ValueError, match="MERL indices"):
        P.brdf_statistics(values, CELLS.astype(float))


# --------------------------------------------------------------------------------------------------
# The model


def test_committed_coefficients_load_and_predict_in_unit_interval():
    model = P.load_default()
    assert model.attributes == ATTRIBUTES
    assert model.feature_names == P.FEATURE_NAMES
    assert model.weights_.shape == (14, len(P.FEATURE_NAMES))
    assert "predicted" in model.label and P.MODEL_NAME in model.label
    assert model.provenance["n_materials"] == 82
    doc = json.loads(P.DEFAULT_COEFFICIENTS.read_text())
    assert doc["kind"] == P.KIND and doc["format_version"] == P.FORMAT_VERSION
    assert "command" in doc["provenance"] and "fit_predictor.py" in doc["provenance"]["command"]
    s = stats(A.Lambertian(0.5), fabric(), A.Microfacet("ggx", 0.001, A.Conductor.metal("gold")))
    for x in (s, s * 1e3, -s * 1e3):  # far outside the calibration range the scores saturate, stay finite
        scores = model.predict(x)
        assert scores.shape == (3, 14)
        assert np.all((scores >= 0) & (scores <= 1))
    assert model.predict(s[0]).shape == (14,)
    direct = model.predict_brdf(evaluate_at_cells([fabric()], CELLS), CELLS)
    np.testing.assert_array_equal(direct, model.predict(s[1:2]))


def test_linear_scores_are_the_logits_of_the_scores_and_do_not_saturate():
    model = P.load_default()
    s = stats(A.Lambertian(0.5), fabric(), A.Microfacet("ggx", 0.001, A.Conductor.metal("gold")))
    z = model.linear_scores(s)
    # predict is the sigmoid of linear_scores: equal to float64 rounding of exp.
    np.testing.assert_allclose(model.predict(s), 1.0 / (1.0 + np.exp(-z)), rtol=1e-12, atol=1e-15)
    direct = model.linear_scores_brdf(evaluate_at_cells([fabric()], CELLS), CELLS)
    np.testing.assert_array_equal(direct, model.linear_scores(s[1:2]))
    # Linear inside the calibration range: a step along one statistic moves every logit by the same
    # amount wherever it starts, where the scores' own step shrinks with the sigmoid's slope.
    k = P.FEATURE_NAMES.index("specular_contrast")
    base = np.clip(s, model.lower_ + 0.05 * (model.upper_ - model.lower_), model.upper_ - 0.2 * (model.upper_ - model.lower_))
    step = np.zeros(len(P.FEATURE_NAMES))
    step[k] = 0.1 * (model.upper_[k] - model.lower_[k])
    dz = model.linear_scores(base + step) - model.linear_scores(base)
    np.testing.assert_allclose(dz, np.broadcast_to(dz[0], dz.shape), atol=1e-9)


def test_predicted_directions_on_analytic_materials():
    model = P.load_default()
    a = {name: i for i, name in enumerate(model.attributes)}
    gold, rubber_, chrome, cloth = model.predict(stats(
        A.Microfacet("ggx", 0.01, A.Conductor.metal("gold")), rubber(0.1, 0.4),
        A.Microfacet("ggx", 0.005, A.Conductor.metal("chromium")), fabric()))
    for attribute in ("metallic", "glossy", "refstrng", "refsharp", "hard"):
        assert gold[a[attribute]] > rubber_[a[attribute]] + 0.2, attribute
    for attribute in ("rubber", "matte", "rough", "soft"):
        assert rubber_[a[attribute]] > gold[a[attribute]] + 0.2, attribute
    for attribute in ("fabric", "matte", "soft"):
        assert cloth[a[attribute]] > chrome[a[attribute]] + 0.2, attribute
    assert chrome[a["metallic"]] > cloth[a["metallic"]] + 0.5


def test_json_round_trip_and_validation(tmp_path):
    model = P.load_default()
    path = tmp_path / "coefficients.json"
    model.to_json(path)
    again = P.AttributePredictor.from_json(path)
    x = stats(A.Lambertian(0.3), fabric())
    np.testing.assert_array_equal(again.predict(x), model.predict(x))
    assert again.provenance == model.provenance
    doc = json.loads(path.read_text())
    for key, value, message in (("format_version", 99, "format version"), ("kind", "pc-space", "not an"),
                                ("features", ["a", "b"], "differ")):
        broken = dict(doc, **{key: value})
        path.write_text(json.dumps(broken))
        with pytest.raises(ArtifactError, match=message):
            P.AttributePredictor.from_json(path)
    path.write_text(json.dumps(dict(doc, weights=doc["weights"][:3])))
    with pytest.raises(ArtifactError, match="malformed"):
        P.AttributePredictor.from_json(path)
    path.write_text("{not json")
    with pytest.raises(ArtifactError):
        P.AttributePredictor.from_json(path)


def test_fit_recovers_a_logistic_model_and_loo_is_exact():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(60, len(P.FEATURE_NAMES))) * rng.uniform(0.5, 20, size=len(P.FEATURE_NAMES))
    w = rng.normal(size=(2, len(P.FEATURE_NAMES)))
    z = (x - x.mean(axis=0)) / x.std(axis=0)
    logits = z @ w.T
    logits *= 2.5 / np.abs(logits).max()  # keep the scores inside the logit clip, so the targets are exact
    y = P._sigmoid(logits + np.array([0.2, -0.3]))
    assert y.min() > P.SCORE_CLIP and y.max() < 1 - P.SCORE_CLIP
    model = P.AttributePredictor.fit(x, y, attributes=("glossy", "matte"))
    np.testing.assert_allclose(model.predict(x), y, atol=2e-3)
    assert np.all(model.ridges_ <= 0.01)  # noise-free data: the weakest ridges win
    # The closed-form leave-one-out logits equal explicit refits.
    t, weights = P._working(y, P.SCORE_CLIP)
    ridge = 0.5
    fast = P._loo_logits(z, t, weights, [ridge])[0]
    a, penalty = P._design(z)
    for i in (0, 17, 59):
        keep = np.arange(len(z)) != i
        for j in range(2):
            aw = a[keep] * weights[keep, j, None]
            beta = np.linalg.solve(a[keep].T @ aw + ridge * penalty, aw.T @ t[keep, j])
            assert fast[i, j] == pytest.approx(a[i] @ beta, rel=1e-9, abs=1e-9)


def test_cross_validation_is_honest_on_noise():
    # Scores unrelated to the statistics: nested cross-validation must not report skill.
    rng = np.random.default_rng(5)
    x = rng.normal(size=(50, len(P.FEATURE_NAMES)))
    y = rng.uniform(0.1, 0.9, size=(50, 3))
    r2 = P.r2_per_attribute(y, P.cross_validated_predictions(x, y))
    assert np.all(r2 < 0.1)
    assert P.r2_per_attribute(y, np.repeat(y.mean(axis=0, keepdims=True), 50, axis=0)) == pytest.approx(0.0)


def test_fit_refuses_bad_input():
    x = np.zeros((5, len(P.FEATURE_NAMES)))
    with pytest.raises(ValueError, match="scores must have shape"):
        P.AttributePredictor.fit(x, np.zeros((5, 3)))
    with pytest.raises(ValueError, match="statistics must have shape"):
        P.AttributePredictor.fit(x[:, :3], np.zeros((5, 14)))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        P.AttributePredictor.fit(x, np.full((5, 14), 1.5))


# --------------------------------------------------------------------------------------------------
# Upstream: the committed coefficients are what the recipe gives


@pytest.mark.upstream
def test_refit_from_upstream_matches_committed_coefficients(merl_basis, upstream_dir):
    from core.perception.ratings import mos_from_surveys

    table = mos_from_surveys(Upstream(upstream_dir).surveys_dir)
    model, names, x, y = P.calibrate(merl_basis, table)
    committed = P.load_default()
    assert len(names) == 82 and list(names) == committed.provenance["materials"]
    # Each ridge is a choice from DEFAULT_RIDGES = np.logspace(-3, 3, 25), whose values come from pow() and
    # differ in the last bit between libm and CPU builds (8.9e-16 seen on another machine). A relative
    # tolerance of 1e-12 absorbs that and is still far finer than the grid's spacing (a factor of 1.78),
    # so a different choice of ridge fails.
    np.testing.assert_allclose(model.ridges_, committed.ridges_, rtol=1e-12, atol=0)
    # Closed-form solves on statistics of a float32 basis: agreement to rounding, with room for BLAS.
    for attr in ("mean_", "scale_", "lower_", "upper_", "weights_", "intercepts_"):
        np.testing.assert_allclose(getattr(model, attr), getattr(committed, attr), rtol=1e-4, atol=1e-5,
                                   err_msg=attr)
    np.testing.assert_allclose(committed.predict(x), model.predict(x), atol=1e-5)
    # The recipe's honest skill, as recorded in the file (nested leave-one-out).
    r2 = P.r2_per_attribute(y, P.cross_validated_predictions(x, y))
    recorded = committed.provenance["cross_validation"]["r2"]
    np.testing.assert_allclose(r2, [recorded[a] for a in committed.attributes], atol=2e-3)
    assert r2.mean() > 0.5 and min(r2[ATTRIBUTES.index(a)] for a in ("glossy", "matte", "metallic")) > 0.8
