"""Perceptual-attribute functionals (core.perception.functionals): RBF networks, their gradients, CV and storage.

Synthetic data everywhere except the ``upstream``-marked test, which fits the authors' published
coordinates and mean opinion scores (via MATERIAL_APPEARANCE_DATA) and checks the cross-validated error.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError
from scipy.spatial.distance import cdist
from scipy.special import softmax
from sklearn.model_selection import KFold, cross_val_score

from core.perception.functionals import (
    DEFAULT_N_CENTERS,
    SLIDER_RECIPE,
    AttributeFunctionals,
    RBFFunctional,
    StackedFunctionals,
    cv_mse_grid,
    nested_cv_mse,
    select_hyperparameters,
)

D = 5


def _smooth(X: np.ndarray) -> np.ndarray:
    """A smooth attribute-like surface on [-1, 1]^5 with values in about [0.2, 0.8]."""
    return 0.5 + 0.2 * np.tanh(X[:, 0] + 0.5 * X[:, 1]) - 0.1 * X[:, 2] ** 2 + 0.05 * X[:, 3] * X[:, 4]


@pytest.fixture
def data():
    rng = np.random.default_rng(1)
    X = rng.uniform(-1.0, 1.0, size=(300, D))
    return X, _smooth(X) + 0.01 * rng.standard_normal(300)


def _central_difference(f, X: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """d f / d x (n, d) of a vectorised f: (n, d) -> (n,), by central differences."""
    grad = np.empty_like(X)
    for j in range(X.shape[1]):
        step = np.zeros(X.shape[1])
        step[j] = h
        grad[:, j] = (f(X + step) - f(X - step)) / (2.0 * h)
    return grad


# ---------------------------------------------------------------------------------------------------------------
# RBFFunctional


def test_recovers_a_smooth_function_in_2d():
    rng = np.random.default_rng(1)
    X = rng.uniform(-1.0, 1.0, size=(300, 2))
    truth = lambda Z: 0.5 + 0.3 * np.sin(2.0 * Z[:, 0]) * np.cos(Z[:, 1])  # noqa: E731
    model = RBFFunctional(n_centers=20, beta=3.0, ridge=1e-4).fit(X, truth(X) + 0.01 * rng.standard_normal(300))
    X_new = np.random.default_rng(2).uniform(-0.9, 0.9, size=(500, 2))
    assert np.sqrt(np.mean((model.predict(X_new) - truth(X_new)) ** 2)) < 0.01  # below the noise; range 0.6
    assert model.score(X_new, truth(X_new)) > 0.99  # R^2, from RegressorMixin


def test_cv_chosen_network_recovers_a_smooth_function_in_5d(data):
    # Three hundred points in a 5-D cube are sparse; the CV-chosen network still explains most of it.
    X, y = data
    best, _ = select_hyperparameters(X, y, betas=(0.1, 0.3, 1.0, 3.0), ridges=(1e-4, 1e-2), n_centers=(10, 20, 30))
    best.pop("cv_mse")
    model = RBFFunctional(**best).fit(X, y)
    X_new = np.random.default_rng(2).uniform(-0.9, 0.9, size=(500, D))
    assert model.score(X_new, _smooth(X_new)) > 0.9


def test_learned_state_shapes_and_types(data):
    X, y = data
    model = RBFFunctional(n_centers=7).fit(X, y)
    assert model.centers_.shape == (7, D) and model.weights_.shape == (7,)
    assert isinstance(model.intercept_, float) and model.n_features_in_ == D
    assert model.predict(X[:4]).shape == (4,) and model.gradient(X[:4]).shape == (4, D)


@pytest.mark.parametrize("normalize", [True, False])
@pytest.mark.parametrize("beta", [0.3, 3.0, 30.0])
def test_gradient_matches_finite_differences(data, normalize, beta):
    X, y = data
    model = RBFFunctional(n_centers=10, beta=beta, ridge=1e-2, normalize=normalize).fit(X, y)
    # Points inside, at, and well beyond the data (where normalised activations saturate).
    X_test = np.vstack([X[:20], model.centers_[:3], np.random.default_rng(3).uniform(-2.0, 2.0, size=(20, D))])
    numeric = _central_difference(model.predict, X_test)
    analytic = model.gradient(X_test)
    assert np.allclose(analytic, numeric, rtol=1e-5, atol=1e-7 * max(1.0, np.abs(numeric).max()))


@pytest.mark.parametrize("normalize", [True, False])
def test_prediction_is_the_networks_formula(data, normalize):
    # phi(x) = sum_i w_i h_i(x) + b, with h = exp(-beta d^2) or its softmax, written out independently.
    X, y = data
    model = RBFFunctional(n_centers=9, beta=2.0, ridge=1e-2, normalize=normalize).fit(X, y)
    X_test = np.random.default_rng(4).uniform(-1.5, 1.5, size=(40, D))
    logits = -model.beta * cdist(X_test, model.centers_, "sqeuclidean")
    H = softmax(logits, axis=1) if normalize else np.exp(logits)
    np.testing.assert_allclose(model.predict(X_test), H @ model.weights_ + model.intercept_, rtol=1e-12, atol=1e-14)


def test_gradient_is_vectorised(data):
    X, y = data
    model = RBFFunctional().fit(X, y)
    one_by_one = np.vstack([model.gradient(x[None]) for x in X[:10]])
    assert np.allclose(model.gradient(X[:10]), one_by_one, rtol=1e-12, atol=1e-15)


def test_fit_is_deterministic_with_a_fixed_random_state(data):
    X, y = data
    a = RBFFunctional(random_state=5).fit(X, y).to_arrays()
    b = RBFFunctional(random_state=5).fit(X, y).to_arrays()
    for key in a:
        assert np.array_equal(a[key], b[key]), key


def test_bias_is_not_penalised(data):
    # An enormous ridge kills every weight but must leave the intercept at the mean score.
    X, y = data
    model = RBFFunctional(ridge=1e12).fit(X, y)
    assert np.abs(model.weights_).max() < 1e-9
    assert np.allclose(model.predict(X), y.mean(), atol=1e-9)


def test_without_bias_a_large_ridge_predicts_zero(data):
    X, y = data
    model = RBFFunctional(ridge=1e12, bias=False).fit(X, y)
    assert model.intercept_ == 0.0 and np.allclose(model.predict(X), 0.0, atol=1e-9)


def test_ridge_zero_with_collinear_normalised_activations_is_finite(data):
    # Normalised activations sum to one, so with a bias the unregularised system is rank-deficient;
    # the minimum-norm solution must still interpolate a function the model can represent.
    X, _ = data
    truth = RBFFunctional(n_centers=8, beta=2.0).fit(X, X[:, 0])
    y = truth.predict(X)
    model = RBFFunctional(n_centers=8, beta=2.0, ridge=0.0).fit(X, y)
    assert np.all(np.isfinite(model.weights_))
    assert np.allclose(model.predict(X), y, atol=1e-8)


def test_normalised_prediction_stays_finite_far_from_the_centres(data):
    X, y = data
    model = RBFFunctional(beta=50.0).fit(X, y)
    far = np.full((2, D), 100.0)
    far[1] *= -1
    assert np.all(np.isfinite(model.predict(far))) and np.all(np.isfinite(model.gradient(far)))
    # A normalised network is a convex combination of its weights plus the bias, everywhere.
    p = model.predict(np.random.default_rng(4).uniform(-50, 50, size=(200, D)))
    assert np.all(p >= model.weights_.min() + model.intercept_ - 1e-12)
    assert np.all(p <= model.weights_.max() + model.intercept_ + 1e-12)


def test_predict_and_gradient_before_fit_raise_not_fitted():
    model = RBFFunctional()
    with pytest.raises(NotFittedError):
        model.predict(np.zeros((1, D)))
    with pytest.raises(NotFittedError):
        model.gradient(np.zeros((1, D)))
    with pytest.raises(NotFittedError):
        model.to_arrays()


@pytest.mark.parametrize(
    ("X", "y", "match"),
    [
        (np.zeros(10), np.zeros(10), r"X must be a non-empty 2-D array of shape \(n, d\); got shape \(10,\)"),
        (np.zeros((0, D)), np.zeros(0), r"X must be a non-empty 2-D array"),
        (np.zeros((20, D)), np.zeros(19), r"y must be a 1-D array of shape \(20,\) matching X; got shape \(19,\)"),
        (np.zeros((20, D)), np.zeros((20, 1)), r"y must be a 1-D array of shape \(20,\)"),
        (np.full((20, D), np.nan), np.zeros(20), r"X contains NaN"),
        (np.zeros((20, D)), np.full(20, np.inf), r"y contains NaN or infinite"),
        (np.zeros((5, D)), np.zeros(5), r"n_centers=10 exceeds the number of training points 5"),
    ],
)
def test_fit_validates_its_inputs(X, y, match):
    with pytest.raises(ValueError, match=match):
        RBFFunctional().fit(X, y)


@pytest.mark.parametrize(
    ("params", "match"),
    [({"beta": 0.0}, "beta must be a positive"), ({"beta": np.nan}, "beta must be a positive"),
     ({"ridge": -1.0}, "ridge must be a non-negative"), ({"n_centers": 0}, "n_centers must be a positive integer"),
     ({"n_centers": 2.5}, "n_centers must be a positive integer")],
)
def test_fit_validates_its_parameters(data, params, match):
    X, y = data
    with pytest.raises(ValueError, match=match):
        RBFFunctional(**params).fit(X, y)


def test_predict_checks_the_number_of_features(data):
    X, y = data
    model = RBFFunctional().fit(X, y)
    with pytest.raises(ValueError, match=r"X must have shape \(n, 5\) \(fitted on 5 features\); got \(3, 4\)"):
        model.predict(np.zeros((3, 4)))
    with pytest.raises(ValueError, match=r"shape \(n, 5\)"):
        model.gradient(np.zeros(5))


def test_array_round_trip_through_npz_without_pickle(data, tmp_path: Path):
    X, y = data
    model = RBFFunctional(n_centers=6, beta=2.0, ridge=0.1, normalize=False).fit(X, y)
    arrays = model.to_arrays()
    assert all(isinstance(v, (np.ndarray, int, float, bool)) for v in arrays.values())
    np.savez(tmp_path / "f.npz", **arrays)
    with np.load(tmp_path / "f.npz", allow_pickle=False) as archive:
        loaded = RBFFunctional.from_arrays(dict(archive))
    assert loaded.get_params() == model.get_params()
    assert np.array_equal(loaded.predict(X), model.predict(X))
    assert np.array_equal(loaded.gradient(X), model.gradient(X))


def test_from_arrays_refuses_inconsistent_arrays(data):
    X, y = data
    arrays = RBFFunctional(n_centers=6).fit(X, y).to_arrays()
    with pytest.raises(ValueError, match=r"weights must have shape \(6,\)"):
        RBFFunctional.from_arrays({**arrays, "weights": np.zeros(5)})
    with pytest.raises(ValueError, match="lacks the keys"):
        RBFFunctional.from_arrays({k: v for k, v in arrays.items() if k != "intercept"})


def test_is_a_scikit_learn_estimator(data):
    X, y = data
    model = RBFFunctional(n_centers=8, beta=2.0)
    copy = clone(model)
    assert copy.get_params() == model.get_params() and not hasattr(copy, "weights_")
    scores = cross_val_score(model, X, y, cv=3, scoring="neg_mean_squared_error")
    assert scores.shape == (3,) and np.all(-scores < 0.01)


# ---------------------------------------------------------------------------------------------------------------
# Cross-validation


def test_cv_grid_matches_refitting_the_estimator_on_each_fold(data):
    # The grid search shares k-means centres across settings; it must equal plain refits per fold.
    X, y = data
    grid, mse = cv_mse_grid(X, y, betas=(0.5, 5.0), ridges=(0.0, 0.1), n_centers=(6, 9), cv=4, random_state=3)
    assert mse.shape == (2, 2, 2, 1)
    folds = list(KFold(4, shuffle=True, random_state=3).split(X))
    for a, n_c in enumerate(grid["n_centers"]):
        for i, beta in enumerate(grid["beta"]):
            for j, ridge in enumerate(grid["ridge"]):
                sse = 0.0
                for train, test in folds:
                    model = RBFFunctional(int(n_c), beta, ridge, random_state=3).fit(X[train], y[train])
                    sse += np.sum((model.predict(X[test]) - y[test]) ** 2)
                assert mse[a, i, j, 0] == pytest.approx(sse / len(y), rel=1e-10)


def test_select_hyperparameters_reports_the_best_cv_setting(data):
    X, y = data
    betas, ridges = (0.01, 1.0, 100.0), (1e-3, 1.0)
    best, table = select_hyperparameters(X, y, betas, ridges, n_centers=10, cv=5, random_state=0)
    assert len(table) == 6 and {row["beta"] for row in table} == set(betas)
    assert best["cv_mse"] == min(row["cv_mse"] for row in table)
    assert best["n_centers"] == 10 and best["beta"] == 1.0  # too flat and too narrow both lose
    # The chosen setting plugs straight into the estimator.
    params = {k: v for k, v in best.items() if k != "cv_mse"}
    assert RBFFunctional(**params).fit(X, y).predict(X).shape == y.shape


def test_select_hyperparameters_is_deterministic(data):
    X, y = data
    grids = ((0.5, 2.0), (0.01, 0.1))
    assert select_hyperparameters(X, y, *grids, random_state=4) == select_hyperparameters(X, y, *grids, random_state=4)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"betas": ()}, "betas must be"), ({"betas": (1.0, -1.0)}, "betas must be"), ({"ridges": (-0.1,)}, "ridges"),
     ({"n_centers": (10, 2.5)}, "n_centers must be"), ({"cv": 1}, r"cv must be an integer in \[2, n=300\]")],
)
def test_select_hyperparameters_validates(data, kwargs, match):
    X, y = data
    with pytest.raises(ValueError, match=match):
        select_hyperparameters(X, y, **kwargs)


def test_nested_cv_with_one_setting_equals_plain_cv(data):
    # With nothing to choose, the inner search is moot and the outer folds are the plain CV folds.
    X, y = data
    Y = np.stack([y, X[:, 0] ** 2], axis=1)
    _, plain = cv_mse_grid(X, Y, betas=(1.0,), ridges=(0.03,), n_centers=10, cv=5, random_state=2)
    nested = nested_cv_mse(X, Y, betas=(1.0,), ridges=(0.03,), n_centers=10, cv=5, random_state=2)
    assert nested.shape == (2,) and np.allclose(nested, plain[0, 0, 0], rtol=1e-10)


def test_one_standard_error_rule_takes_the_simplest_setting_the_folds_cannot_tell_from_the_best():
    from core.perception.functionals import _best

    grid = {"n_centers": np.array([10, 20]), "beta": np.array([0.5, 1.0, 2.0]), "ridge": np.array([0.01, 0.1, 1.0])}
    mse = np.full((2, 3, 3), 2.0)
    mse[1, 2, 0] = 1.0  # the least: most centres, narrowest kernels, least ridge
    spread = np.full(mse.shape, 1.0)
    spread[1, 2, 0] = 0.1  # its folds agree: a standard error of 0.1 sqrt(2.5 / 5) = 0.0707
    per_fold = mse[None] + np.array([-2.0, -1.0, 0.0, 1.0, 2.0])[:, None, None, None] * spread[None]
    assert _best(grid, mse)["cv_mse"] == 1.0
    assert _best(grid, mse, per_fold) == _best(grid, mse)  # nothing else within one standard error
    mse[0, 1, 0] = 1.05  # within, with fewer centres and wider kernels
    mse[0, 1, 2] = 1.06  # within too, and simpler still: the same but the largest ridge
    mse[0, 0, 2] = 1.08  # the simplest of all, but not within (1.08 > 1.0707)
    assert _best(grid, mse, per_fold) == {"n_centers": 10, "beta": 1.0, "ridge": 1.0, "cv_mse": 1.06}


def test_attribute_functionals_by_the_sliders_recipe(data):
    # Plain Gaussians, each setting within one standard error of the least CV MSE of its grid.
    X, y = data
    Y = np.stack([y, 0.5 + 0.3 * np.sin(2.0 * X[:, 1])], axis=1)
    grids = {"n_centers": (8, 12), "betas": (0.3, 1.0, 3.0), "ridges": (0.01, 0.1, 1.0), "cv": 4}
    model = AttributeFunctionals(**grids, **SLIDER_RECIPE).fit(X, Y, ["glossy", "metallic"])
    grid, mse, per_fold = cv_mse_grid(X, Y, grids["betas"], grids["ridges"], grids["n_centers"], 4, 0,
                                      normalize=False, fold_mse=True)
    assert per_fold.shape == (4,) + mse.shape
    np.testing.assert_allclose(per_fold.mean(axis=0), mse, rtol=1e-2)  # folds of 75 points each
    from core.perception.functionals import _best

    for k, network in enumerate(model.models_):
        chosen = _best(grid, mse[..., k], per_fold[..., k])
        assert not network.normalize and model.cv_mse_[k] == chosen.pop("cv_mse")
        assert {p: network.get_params()[p] for p in chosen} == chosen
        least = np.unravel_index(np.argmin(mse[..., k]), mse.shape[:3])
        se = np.std(per_fold[(slice(None), *least, k)], ddof=1) / 2.0
        assert mse[..., k].min() <= model.cv_mse_[k] <= mse[..., k].min() + se
    assert np.any(model.cv_mse_ > mse.min(axis=(0, 1, 2)))  # the rule chose otherwise than the least somewhere
    assert AttributeFunctionals.from_arrays(model.to_arrays()).normalize is False  # compare-paper's nested CV reads it
    with pytest.raises(ValueError, match="rule must be one of"):
        AttributeFunctionals(rule="best").fit(X, Y, ["glossy", "metallic"])


# ---------------------------------------------------------------------------------------------------------------
# AttributeFunctionals


@pytest.fixture
def two_attributes(data):
    X, y = data
    Y = np.stack([y, 0.5 + 0.3 * np.sin(2.0 * X[:, 1])], axis=1)
    model = AttributeFunctionals(n_centers=(8, 12), betas=(0.5, 2.0), ridges=(0.01, 0.1), cv=4).fit(
        X, Y, ["glossy", "metallic"])
    return X, Y, model


@pytest.mark.parametrize("n_jobs", [2, -1])
def test_folds_in_forked_processes_give_the_same_functionals(two_attributes, n_jobs):
    # cv_mse_grid's folds computed in forked processes are summed in fold order: the same CV MSE grid,
    # the same chosen settings and the same fitted functionals as in one process. Compared to 1e-12, as
    # floats from other processes are (their BLAS sums may round differently).
    X, Y, model = two_attributes
    grids = (0.5, 2.0), (0.01, 0.1), (8, 12), 4
    serial = cv_mse_grid(X, Y, *grids)[1]
    np.testing.assert_allclose(cv_mse_grid(X, Y, *grids, n_jobs=n_jobs)[1], serial, rtol=1e-12, atol=0)
    forked = AttributeFunctionals(n_centers=(8, 12), betas=(0.5, 2.0), ridges=(0.01, 0.1), cv=4,
                                  n_jobs=n_jobs).fit(X, Y, ["glossy", "metallic"])
    assert [m.get_params() for m in forked.models_] == [m.get_params() for m in model.models_]
    np.testing.assert_allclose(forked.cv_mse_, model.cv_mse_, rtol=1e-12, atol=0)
    np.testing.assert_allclose(forked.predict(X), model.predict(X), rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="n_jobs"):
        cv_mse_grid(X, Y, *grids, n_jobs=-3)


def test_attribute_functionals_fit_each_attribute_by_its_own_cv(two_attributes):
    X, Y, model = two_attributes
    assert model.attributes_ == ("glossy", "metallic") and model.cv_mse_.shape == (2,)
    for k in range(2):
        best, _ = select_hyperparameters(X, Y[:, k], (0.5, 2.0), (0.01, 0.1), n_centers=(8, 12), cv=4)
        single = RBFFunctional(**{p: v for p, v in best.items() if p != "cv_mse"}).fit(X, Y[:, k])
        assert model.cv_mse_[k] == pytest.approx(best["cv_mse"], rel=1e-12)
        assert np.allclose(model.predict(X)[:, k], single.predict(X), rtol=1e-10, atol=1e-12)
    assert model["metallic"] is model.models_[1]
    with pytest.raises(KeyError, match="unknown attribute"):
        model["shiny"]


def test_attribute_functionals_shapes_and_gradients(two_attributes):
    X, _, model = two_attributes
    assert model.predict(X[:7]).shape == (7, 2)
    grad = model.gradient(X[:7])
    assert grad.shape == (7, 2, D)
    for k in range(2):
        assert np.allclose(grad[:, k], _central_difference(lambda Z, k=k: model.predict(Z)[:, k], X[:7]),
                           rtol=1e-5, atol=1e-8)


def test_normalisation_range_and_its_gradient(two_attributes):
    X, _, model = two_attributes
    raw = model.predict(X)
    assert np.array_equal(model.predict_normalised(X), raw)  # identity until a range is set
    lo, hi = raw.min(axis=0), raw.max(axis=0)
    model.set_range(lo, hi)
    normalised = model.predict_normalised(X)
    assert np.allclose(normalised.min(axis=0), 0.0) and np.allclose(normalised.max(axis=0), 1.0)
    grad = model.gradient_normalised(X[:5])
    for k in range(2):
        assert np.allclose(grad[:, k], _central_difference(lambda Z, k=k: model.predict_normalised(Z)[:, k], X[:5]),
                           rtol=1e-5, atol=1e-8)
    with pytest.raises(ValueError, match=r"lo and hi must have shape \(2,\)"):
        model.set_range([0.0], [1.0])
    with pytest.raises(ValueError, match="hi > lo"):
        model.set_range([0.0, 1.0], [1.0, 1.0])


def test_stacked_evaluator_matches_each_network_in_batches_points_and_subsets(data):
    # Mixed plain and normalised networks with different numbers of centres (padding), a batch larger
    # than one evaluation block, single points and a subset of rows: all the same numbers as the
    # networks one by one, on the normalised scale.
    X, y = data
    model = AttributeFunctionals(n_centers=(6,), betas=(1.0,), ridges=(1e-2,)).fit(
        X, np.stack([y, 1.0 - y, 0.5 * y], axis=1), ["p", "q", "r"])
    model.models_[1] = RBFFunctional(n_centers=11, beta=0.7, ridge=1e-2, normalize=False).fit(X, 1.0 - y)
    model.set_range(np.array([0.1, -0.2, 0.0]), np.array([0.9, 1.1, 0.5]))
    scale = 1.0 / (model.hi_ - model.lo_)
    points = np.random.default_rng(5).uniform(-1.2, 1.2, size=(2500, D))
    values, jacobians = StackedFunctionals(model).evaluate(points)
    for k, network in enumerate(model.models_):
        np.testing.assert_allclose(values[:, k], (network.predict(points) - model.lo_[k]) * scale[k], rtol=1e-12,
                                   atol=1e-14)
        np.testing.assert_allclose(jacobians[:, k], network.gradient(points) * scale[k], rtol=1e-12, atol=1e-14)
    stacked = StackedFunctionals(model)
    for i in (0, 1234, 2499):
        one, jac = stacked.values_and_jacobian(points[i])
        np.testing.assert_allclose(one, values[i], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(jac, jacobians[i], rtol=1e-12, atol=1e-14)
        sub, sub_jac = stacked.values_and_jacobian(points[i], rows=np.array([2, 1]))
        np.testing.assert_allclose(sub, values[i, [2, 1]], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(sub_jac, jacobians[i, [2, 1]], rtol=1e-12, atol=1e-14)
    assert stacked.subset([1]).attributes == ("q",) and stacked.index("r") == 2
    with pytest.raises(KeyError, match="unknown attribute"):
        stacked.index("s")


def test_attribute_functionals_round_trip_through_npz(two_attributes, tmp_path: Path):
    X, _, model = two_attributes
    model.set_range([0.1, 0.2], [0.9, 0.7])
    np.savez(tmp_path / "a.npz", **model.to_arrays())
    with np.load(tmp_path / "a.npz", allow_pickle=False) as archive:
        loaded = AttributeFunctionals.from_arrays(dict(archive))
    assert loaded.attributes_ == model.attributes_
    assert np.array_equal(loaded.cv_mse_, model.cv_mse_)
    assert np.array_equal(loaded.predict_normalised(X), model.predict_normalised(X))
    assert np.array_equal(loaded.gradient_normalised(X), model.gradient_normalised(X))


def test_attribute_functionals_validate_and_need_fitting(data):
    X, y = data
    model = AttributeFunctionals(n_centers=8, betas=(1.0,), ridges=(0.1,))
    with pytest.raises(NotFittedError):
        model.predict(X)
    with pytest.raises(ValueError, match=r"Y must be a 2-D array of shape \(300, n_attributes\)"):
        model.fit(X, y, ["glossy"])
    with pytest.raises(ValueError, match="attributes must be 2 distinct names"):
        model.fit(X, np.stack([y, y], axis=1), ["glossy", "glossy"])


# ---------------------------------------------------------------------------------------------------------------
# The published data

# Paper, Table 1: MSE of the functionals in the authors' separate validation study.
PAPER_TABLE_1 = {
    "plastic": 0.0062, "rubber": 0.0127, "metallic": 0.0127, "fabric": 0.0161, "ceramic": 0.0133, "soft": 0.0224,
    "hard": 0.0271, "matte": 0.0125, "glossy": 0.0178, "bright": 0.0195, "rough": 0.0170, "refstrng": 0.0134,
    "refsharp": 0.0214, "reftint": 0.0149,
}


@pytest.mark.upstream
def test_functionals_of_the_published_data_cross_validate_well():
    root = os.environ.get("MATERIAL_APPEARANCE_DATA")
    if not root:
        pytest.skip("MATERIAL_APPEARANCE_DATA is not set")
    from core.upstream.layout import Upstream
    from core.upstream.published import load_published_L
    from core.perception.ratings import mos_from_surveys

    upstream = Upstream(Path(root).expanduser())
    ratings = mos_from_surveys(upstream.surveys_dir)
    assert ratings.scores.shape == (346, 14)
    published = load_published_L(upstream.serrano_dir)
    X = np.array([published[s] for s in ratings.stimuli]) / 100.0  # the functionals act on L / 100
    Y = ratings.scores

    # Per attribute, n_centers x beta x ridge chosen by 5-fold CV (default grids). That CV error is
    # optimistic, so the bar is checked on the nested-CV estimate of the whole recipe.
    model = AttributeFunctionals(n_centers=DEFAULT_N_CENTERS, cv=5, random_state=0).fit(X, Y, ratings.attributes)
    nested = nested_cv_mse(X, Y, n_centers=DEFAULT_N_CENTERS, cv=5, inner_cv=5, random_state=0)
    lines = [f"{'attribute':10s} {'centres':>7s} {'beta':>5s} {'ridge':>6s} {'CV':>7s} {'nested':>7s} {'Table1':>7s}"]
    for k, name in enumerate(ratings.attributes):
        m = model.models_[k]
        lines.append(f"{name:10s} {m.n_centers:7d} {m.beta:5.2g} {m.ridge:6.2g} {model.cv_mse_[k]:7.4f} "
                     f"{nested[k]:7.4f} {PAPER_TABLE_1[name]:7.4f}")
    lines.append(f"{'mean':10s} {'':7s} {'':5s} {'':6s} {model.cv_mse_.mean():7.4f} {nested.mean():7.4f} "
                 f"{np.mean(list(PAPER_TABLE_1.values())):7.4f}")
    table = "\n".join(lines)
    print(table)

    assert np.all(nested <= 0.03) and nested.mean() <= 0.018, table
    assert np.all(model.cv_mse_ <= nested + 1e-3), table  # selection CV cannot be far above the honest one
    # Regularised: every weight within a few score units (the released networks reached 4e4).
    assert max(np.abs(m.weights_).max() for m in model.models_) < 10.0, table
    # Fitted scores stay near the rating scale over the rated stimuli.
    fitted = model.predict(X)
    assert fitted.min() > -0.1 and fitted.max() < 1.1
