"""The inverse solve on synthetic functionals whose answers are known."""

import numpy as np
import pytest

from core.perception.functionals import AttributeFunctionals, RBFFunctional
from core.space.hull import Hull
from core.perception.functionals import StackedFunctionals
from core.space.inverse import _DampedGaussNewton, _step_in_hull, objective, solve, solve_continued, solve_slsqp


@pytest.fixture(scope="module")
def problem():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(300, 5)) * 0.4
    # "a" grows along axis 0 only, "b" along axes 1 + 2, "c" is a bump: independent, smooth, bounded.
    Y = np.stack([1 / (1 + np.exp(-3 * X[:, 0])), 1 / (1 + np.exp(-2 * (X[:, 1] + X[:, 2]))),
                  np.exp(-np.sum(X**2, axis=1))], axis=1)
    functionals = AttributeFunctionals(betas=(1.0,), ridges=(1e-3,)).fit(X, Y, ["a", "b", "c"])
    predicted = functionals.predict(X)
    functionals.set_range(predicted.min(axis=0), predicted.max(axis=0))
    hull = Hull(X[:120])
    inside = X[120:][hull.contains(X[120:])]
    return StackedFunctionals(functionals), functionals, hull, inside


def _assert_stacked_matches(functionals, points):
    stacked = StackedFunctionals(functionals)
    for x in points:
        values, jac = stacked.values_and_jacobian(x)
        np.testing.assert_allclose(values, functionals.predict_normalised(x[None])[0], rtol=1e-12)
        np.testing.assert_allclose(jac, functionals.gradient_normalised(x[None])[0], rtol=1e-9, atol=1e-12)


def test_stacked_matches_the_estimators(problem):
    _, functionals, _, inside = problem
    _assert_stacked_matches(functionals, inside[:5])


def test_stacked_matches_plain_gaussians_and_padding(problem):
    # Plain (unnormalised) activations and attributes with fewer centres than the widest one.
    inside = problem[3]
    rng = np.random.default_rng(3)
    X = rng.normal(size=(200, 5)) * 0.4
    mixed = AttributeFunctionals(betas=(1.0,), ridges=(1e-3,)).fit(X, np.exp(-X[:, :2] ** 2), ["p", "q"])
    mixed.models_[0] = RBFFunctional(n_centers=4, beta=1.5, ridge=1e-2, normalize=False).fit(X, np.exp(-X[:, 0] ** 2))
    mixed.set_range(np.array([0.1, 0.2]), np.array([0.9, 1.1]))
    _assert_stacked_matches(mixed, inside[:5])


def test_step_from_the_previous_facets_is_the_qp_step(problem):
    # Guessing the facets a step holds is a shortcut only: whatever the guess, the step is the QP's.
    _, _, hull, inside = problem
    rng = np.random.default_rng(5)
    A, b = hull.A_, hull.b_
    checked = 0
    for x in inside[:20]:
        J, r = rng.normal(size=(7, 5)), rng.normal(size=7) * 3.0
        model = _DampedGaussNewton(J, r)
        slack = b - A @ x
        step, held, rate = _step_in_hull(model, 1e-3, A, slack, np.empty(0, dtype=int))
        assert np.all(A @ step <= slack + 1e-9)
        for guess in (held, held[:1], np.argsort(slack)[:3]):
            again, _, rate = _step_in_hull(model, 1e-3, A, slack, guess)
            np.testing.assert_allclose(again, step, atol=1e-9)
            np.testing.assert_allclose(rate, A @ again, atol=1e-12)
        checked += len(held) > 0
    assert checked >= 10  # most of these steps are stopped by facets


def test_reaches_a_reachable_target_near_the_start(problem):
    stacked, _, hull, inside = problem
    x0 = inside[0]
    v0 = stacked.values_and_jacobian(x0)[0][0]
    target = float(np.clip(v0 + 0.1, 0.05, 0.95))
    result = solve(stacked, hull, x0, {"a": target})
    assert result.reached and abs(result.values[0] - target) < 1e-3
    assert hull.contains(result.x, tol=1e-9)
    # "a" depends on axis 0 alone, so the nearest solution moves (almost) only along axis 0.
    move = result.x - x0
    assert abs(move[0]) > 0.9 * np.linalg.norm(move)


def test_a_solve_may_begin_elsewhere_and_still_measures_from_the_start(problem):
    stacked, _, hull, inside = problem
    x0 = inside[0]
    target = float(np.clip(stacked.values_and_jacobian(x0)[0][0] + 0.1, 0.05, 0.95))
    cold = solve(stacked, hull, x0, {"a": target})
    same = solve(stacked, hull, x0, {"a": target}, init=x0)
    np.testing.assert_array_equal(same.x, cold.x)
    warm = solve(stacked, hull, x0, {"a": target}, init=inside[3])  # the same nearest solution, from afar
    assert warm.reached and np.linalg.norm(warm.x - cold.x) < 1e-3 and warm.distance == pytest.approx(cold.distance, abs=1e-3)
    assert cold.iterations > 2 and solve(stacked, hull, x0, {"a": target}, init=cold.x).iterations <= 2  # it is used
    for bad in (x0[:3], np.full(5, np.nan), x0 + 10.0):
        with pytest.raises(ValueError, match="init must be 5 finite coordinates inside the hull"):
            solve(stacked, hull, x0, {"a": target}, init=bad)


def test_continuation_reaches_what_one_solve_reaches_in_stages(problem):
    stacked, _, hull, inside = problem
    x0 = inside[0]
    v0 = stacked.values_and_jacobian(x0)[0]
    targets = {"a": float(np.clip(v0[0] + 0.3, 0.05, 0.95)), "b": float(np.clip(v0[1] - 0.12, 0.05, 0.95))}
    one = solve(stacked, hull, x0, targets)
    staged = solve_continued(stacked, hull, x0, targets)  # 6 stages of at most 0.05
    assert staged.reached and np.linalg.norm(staged.x - one.x) < 1e-3
    assert staged.iterations > one.iterations and hull.contains(staged.x, tol=1e-9)
    np.testing.assert_array_equal(solve_continued(stacked, hull, x0, targets).x, staged.x)  # one state per input
    # A target at the start's own value is one stage, as one solve.
    here = solve_continued(stacked, hull, x0, {"a": float(v0[0])})
    np.testing.assert_array_equal(here.x, solve(stacked, hull, x0, {"a": float(v0[0])}).x)
    with pytest.raises(ValueError, match="step must be a positive number"):
        solve_continued(stacked, hull, x0, targets, step=0.0)
    with pytest.raises(ValueError, match="targets must be finite"):
        solve_continued(stacked, hull, x0, {"a": float("nan")})
    # The paper's editor stops where it meets the boundary: one solve, not stages that move on along it.
    far = {"a": 0.99}
    np.testing.assert_array_equal(solve_continued(stacked, hull, x0, far, slide=False).x,
                                  solve(stacked, hull, x0, far, slide=False).x)


def test_holding_an_attribute_keeps_it(problem):
    stacked, _, hull, inside = problem
    x0 = inside[1]
    v0 = stacked.values_and_jacobian(x0)[0]
    free = solve(stacked, hull, x0, {"c": min(v0[2] + 0.15, 0.95)})
    held = solve(stacked, hull, x0, {"c": min(v0[2] + 0.15, 0.95)}, hold={"b": 10.0})
    assert abs(held.values[1] - v0[1]) <= abs(free.values[1] - v0[1]) + 1e-9
    assert abs(held.values[1] - v0[1]) < 0.02


def test_unreachable_target_stops_on_the_boundary(problem):
    stacked, _, hull, inside = problem
    result = solve(stacked, hull, inside[2], {"a": 5.0})  # far beyond the normalised range
    assert not result.reached and result.at_boundary
    assert hull.signed_distance(result.x) <= 1e-9


def test_no_slide_stops_where_the_boundary_is_met(problem):
    stacked, _, hull, inside = problem
    sliding = solve(stacked, hull, inside[2], {"a": 5.0})
    stopping = solve(stacked, hull, inside[2], {"a": 5.0}, slide=False)
    assert stopping.at_boundary
    assert stopping.values[0] <= sliding.values[0] + 1e-9


def test_start_outside_the_hull_never_moves_further_out(problem):
    stacked, _, hull, inside = problem
    outside = hull.vertex_points_.mean(axis=0) + 3.0 * (hull.vertex_points_[0] - hull.vertex_points_.mean(axis=0))
    assert not hull.contains(outside)
    result = solve(stacked, hull, outside, {"b": 0.5})
    assert np.all(hull.A_ @ result.x - np.maximum(hull.b_, hull.A_ @ outside) <= 1e-9)


def test_at_least_as_good_as_slsqp(problem):
    stacked, _, hull, inside = problem
    worse = 0
    for x0 in inside[:15]:
        for target in (0.2, 0.8):
            ours = solve(stacked, hull, x0, {"a": target}, hold={"b": 1.0})
            theirs = solve_slsqp(stacked, hull, x0, {"a": target}, hold={"b": 1.0})
            f_ours = objective(stacked, ours.x, x0, {"a": target}, {"b": 1.0})
            f_theirs = objective(stacked, theirs.x, x0, {"a": target}, {"b": 1.0})
            worse += f_ours > 1.01 * f_theirs + 1e-6
            assert hull.contains(ours.x, tol=1e-9)
    assert worse <= 1  # 30 problems; local optima may differ on one


def test_bad_inputs(problem):
    stacked, _, hull, inside = problem
    with pytest.raises(KeyError, match="unknown attribute 'shiny'"):
        solve(stacked, hull, inside[0], {"shiny": 0.5})
    with pytest.raises(ValueError, match="targets is empty"):
        solve(stacked, hull, inside[0], {})
    with pytest.raises(ValueError, match="x0 must be 5 finite"):
        solve(stacked, hull, np.full(5, np.nan), {"a": 0.5})
