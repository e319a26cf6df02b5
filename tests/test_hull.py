"""Tests of core.space.hull: the hull as inequalities, ray steps, projection, Gibbs sampling, database extension."""

from __future__ import annotations

import io

import numpy as np
import pytest
from scipy.spatial import Delaunay
from threadpoolctl import threadpool_limits  # installed with scikit-learn

from core.space.hull import Hull, combine_tables, convex_combination_of_nearest, gibbs_sample

SQUARE = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0], [0.3, 0.6]], float)  # with an edge and an inner point
CUBE = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
DIAMOND = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], float)  # |x| + |y| <= 1: Gibbs is not trivially exact


def simplex(d: int) -> np.ndarray:
    """Vertices of the standard simplex {x >= 0, sum x <= 1} in d dimensions, (d + 1, d)."""
    return np.vstack([np.zeros(d), np.eye(d)])


def cloud(d: int = 5, n: int = 60, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((n, d))


SHAPES = {"square": SQUARE, "cube": CUBE, "simplex5": simplex(5), "cloud5": cloud()}


# ---------------------------------------------------------------- the inequalities


@pytest.mark.parametrize("name", SHAPES)
def test_inequalities_contain_points_and_vertices_on_boundary(name):
    points = SHAPES[name]
    hull = Hull(points)
    assert np.allclose(np.linalg.norm(hull.A_, axis=1), 1.0)
    assert hull.contains(points).all()
    assert np.abs(hull.signed_distance(hull.vertex_points_)).max() < 1e-12
    # each facet plane touches the point set (it is a supporting plane, not just any bound)
    assert np.abs((points @ hull.A_.T - hull.b_).max(axis=0)).max() < 1e-12


def test_square_and_cube_facets_are_merged_to_the_true_faces():
    square, cube = Hull(SQUARE), Hull(CUBE)
    assert len(square.A_) == 4 and len(cube.A_) == 6  # Qhull's triangulation repeats each face plane
    assert sorted(square.vertices_.tolist()) == [0, 1, 2, 3]
    assert np.allclose(np.sort(cube.b_), [0, 0, 0, 1, 1, 1])


def test_contains_agrees_with_delaunay():
    points = cloud(n=30)  # Delaunay.find_simplex slows down sharply with more points in 5-D
    hull, tri = Hull(points), Delaunay(points)
    X = np.random.default_rng(2).standard_normal((1000, 5)) * 0.6
    s = hull.signed_distance(X)
    clear = np.abs(s) > 1e-7  # Delaunay's own tolerance may decide points on the boundary either way
    # Delaunay's per-simplex transforms are thousands of tiny BLAS calls: threads only add overhead
    # (seconds instead of milliseconds on a busy machine).
    with threadpool_limits(1):
        inside = tri.find_simplex(X) >= 0
    assert 0.05 < inside.mean() < 0.95  # the check is meaningful: both outcomes occur
    np.testing.assert_array_equal(hull.contains(X)[clear], inside[clear])
    assert hull.contains(X[0]) == bool(inside[0])


def test_signed_distance_inside_is_distance_to_boundary():
    hull = Hull(CUBE)
    assert hull.signed_distance([0.5, 0.5, 0.5]) == pytest.approx(-0.5)
    assert hull.signed_distance([0.1, 0.5, 0.7]) == pytest.approx(-0.1)
    assert hull.signed_distance([1.5, 0.5, 0.5]) == pytest.approx(0.5)


@pytest.mark.parametrize(
    "points, match",
    [
        (np.zeros((3, 3)), "at least 4"),
        (np.array([[0, 0], [1, 0], [0, np.nan]]), "NaN"),
        (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0.3, 0.2, 0]]), "hyperplane"),
        (np.arange(5.0)[:, None], "at least 2 coordinates"),
        (np.arange(5.0), "shape"),
        (np.zeros((2, 2, 2)), "shape"),
    ],
)
def test_bad_points_are_refused_with_a_clear_message(points, match):
    with pytest.raises(ValueError, match=match) as err:
        Hull(points)
    assert "points" in str(err.value)


def test_wrong_dimension_queries_are_refused():
    hull = Hull(CUBE)
    with pytest.raises(ValueError, match="X has 2 coordinates"):
        hull.contains(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="direction"):
        hull.max_step(np.full(3, 0.5), np.zeros(2))


# ---------------------------------------------------------------- ray steps


def test_max_step_lands_on_the_boundary():
    hull = Hull(cloud())
    rng = np.random.default_rng(3)
    x = hull.vertex_points_.mean(axis=0)
    D = rng.standard_normal((200, 5)) * rng.uniform(0.1, 3.0, size=(200, 1))
    t, facet = hull.max_step(x, D)
    assert np.all(t > 0) and np.all(np.isfinite(t))
    Y = x + t[:, None] * D
    assert np.abs(hull.signed_distance(Y)).max() < 1e-12
    assert np.abs(np.einsum("kd,kd->k", Y, hull.A_[facet]) - hull.b_[facet]).max() < 1e-12
    assert not hull.contains(x + (t[:, None] * 1.001) * D, tol=1e-9).any()
    t0, f0 = hull.max_step(x, D[0])  # single direction gives scalars equal to the batch entry
    assert t0 == pytest.approx(t[0]) and f0 == facet[0]


def test_max_step_from_boundary():
    hull = Hull(CUBE)
    y = np.array([1.0, 0.3, 0.6])  # on the face x = 1
    t, facet = hull.max_step(y, [1.0, 0.2, 0.0])
    assert t == 0.0 and np.allclose(hull.A_[facet], [1, 0, 0])
    t, facet = hull.max_step(y, [-0.5, 0.0, 0.0])  # inward: crosses the cube (length 1 = 2 steps)
    assert t == pytest.approx(2.0) and np.allclose(hull.A_[facet], [-1, 0, 0])
    t, facet = hull.max_step(y, [0.0, 0.0, 0.0])
    assert t == np.inf and facet == -1
    with pytest.raises(ValueError, match="outside"):
        hull.max_step([2.0, 0.5, 0.5], [1.0, 0.0, 0.0])


# ---------------------------------------------------------------- projection


def nearest_on_polygon(vertices: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Brute force: the nearest point over every edge segment of a convex polygon (all vertex pairs)."""
    best, best_d = None, np.inf
    for i in range(len(vertices)):
        for j in range(len(vertices)):
            p, q = vertices[i], vertices[j]
            s = np.clip(np.dot(x - p, q - p) / max(np.dot(q - p, q - p), 1e-300), 0, 1)
            y = p + s * (q - p)
            if np.linalg.norm(x - y) < best_d:
                best, best_d = y, np.linalg.norm(x - y)
    return best


def test_project_inside_leaves_inner_points_alone():
    hull = Hull(cloud())
    X = hull.vertex_points_[:10] * 0.5 + 0.5 * hull.vertex_points_.mean(axis=0)
    np.testing.assert_array_equal(hull.project_inside(X), X)
    np.testing.assert_array_equal(hull.project_inside(X[0]), X[0])


def test_project_inside_matches_brute_force_in_2d():
    rng = np.random.default_rng(4)
    polygon = rng.standard_normal((12, 2))
    hull = Hull(polygon)
    X = rng.uniform(-4, 4, size=(60, 2))
    X = X[~hull.contains(X)]
    Y = hull.project_inside(X)
    brute = np.array([nearest_on_polygon(hull.vertex_points_, x) for x in X])
    assert np.abs(Y - brute).max() < 1e-9
    assert np.abs(hull.signed_distance(Y)).max() < 1e-12


def test_project_inside_is_the_euclidean_projection_in_5d():
    # y is the projection of x onto a convex set iff (x - y) . (v - y) <= 0 for every point v of it
    hull = Hull(cloud())
    X = np.random.default_rng(5).standard_normal((20, 5)) * 4
    X = X[~hull.contains(X)]
    Y = hull.project_inside(X)
    assert np.abs(hull.signed_distance(Y)).max() < 1e-10
    for x, y in zip(X, Y):
        assert ((hull.vertex_points_ - y) @ (x - y)).max() < 1e-9 * np.dot(x - y, x - y) ** 0.5 + 1e-12


def test_project_inside_scale_invariant():
    hull, big = Hull(SQUARE), Hull(SQUARE * 1000.0)
    x = np.array([2.0, 0.4])
    np.testing.assert_allclose(big.project_inside(x * 1000.0), hull.project_inside(x) * 1000.0)
    np.testing.assert_allclose(hull.project_inside(x), [1.0, 0.4])


# ---------------------------------------------------------------- artefacts


def test_arrays_round_trip_through_npz_without_pickle():
    hull = Hull(cloud())
    buffer = io.BytesIO()
    np.savez(buffer, **hull.to_arrays())
    buffer.seek(0)
    with np.load(buffer, allow_pickle=False) as archive:
        again = Hull.from_arrays(dict(archive))
    for attr in ("points_", "vertices_", "vertex_points_", "A_", "b_"):
        np.testing.assert_array_equal(getattr(again, attr), getattr(hull, attr))
    x = np.random.default_rng(6).standard_normal((50, 5))
    np.testing.assert_array_equal(again.contains(x), hull.contains(x))


def test_from_arrays_rejects_inconsistent_arrays():
    arrays = Hull(CUBE).to_arrays()
    with pytest.raises(ValueError, match="'b'"):
        Hull.from_arrays({k: v for k, v in arrays.items() if k != "b"})
    with pytest.raises(ValueError, match="excludes a stored point"):
        Hull.from_arrays({**arrays, "b": arrays["b"] - 0.1})
    with pytest.raises(ValueError, match="unit rows"):
        Hull.from_arrays({**arrays, "A": arrays["A"] * 2})
    with pytest.raises(ValueError, match="vertices"):
        Hull.from_arrays({**arrays, "vertices": arrays["vertices"] + 100})
    with pytest.raises(ValueError, match="A has 2 coordinates"):
        Hull.from_arrays({**arrays, "A": arrays["A"][:, :2]})


# ---------------------------------------------------------------- Gibbs sampling


@pytest.mark.parametrize("method", ["gibbs", "hit_and_run"])
def test_samples_stay_inside_and_are_deterministic(method):
    hull = Hull(cloud())
    a = gibbs_sample(hull, 500, np.random.default_rng(7), burn_in=20, thin=2, method=method)
    b = gibbs_sample(hull, 500, np.random.default_rng(7), burn_in=20, thin=2, method=method)
    c = gibbs_sample(hull, 500, np.random.default_rng(8), burn_in=20, thin=2, method=method)
    assert a.shape == (500, 5)
    assert hull.signed_distance(a).max() <= 1e-12
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert len(np.unique(a, axis=0)) == 500


def ks_distance(samples: np.ndarray, cdf) -> float:
    """Kolmogorov-Smirnov distance between the empirical CDF of 1-D ``samples`` and ``cdf``."""
    x = np.sort(samples)
    F = cdf(x)
    n = len(x)
    return float(max((np.arange(1, n + 1) / n - F).max(), (F - np.arange(n) / n).max()))


# Independent draws of this size give KS distances ~0.006 (0.014 at p = 0.001). Chains are correlated:
# over 10 seeds these settings gave at most 0.010 (Gibbs) and 0.019 (hit-and-run), means within 0.006
# of the centroid. Wrong samplers land far above: a chord shortened by 20% on one side, 0.07-0.10;
# Dirichlet weights of the vertices, 0.08-0.15; t uniform in [0, hi], 0.5.
N_SAMPLES, KS_TOL = 20000, 0.03


@pytest.mark.parametrize("method", ["gibbs", "hit_and_run"])
def test_simplex_marginal_and_mean(method):
    d = 5
    hull = Hull(simplex(d))
    X = gibbs_sample(hull, N_SAMPLES, np.random.default_rng(9), burn_in=50, thin=2, chains=40, method=method)
    # uniform on the standard simplex: each coordinate ~ Beta(1, d), CDF 1 - (1 - x)^d, mean 1 / (d + 1)
    np.testing.assert_allclose(X.mean(axis=0), 1.0 / (d + 1), atol=0.0125)
    for j in range(d):
        assert ks_distance(X[:, j], lambda x: 1 - (1 - x) ** d) < KS_TOL
    assert ks_distance(1 - X.sum(axis=1), lambda x: 1 - (1 - x) ** d) < KS_TOL  # the hidden barycentric one


@pytest.mark.parametrize("method", ["gibbs", "hit_and_run"])
def test_diamond_and_square_marginals(method):
    rng = np.random.default_rng(10)
    X = gibbs_sample(Hull(DIAMOND), N_SAMPLES, rng, burn_in=50, thin=2, chains=40, method=method)
    triangular = lambda x: np.where(x < 0, (1 + x) ** 2 / 2, 1 - (1 - x) ** 2 / 2)  # noqa: E731
    assert ks_distance(X[:, 0], triangular) < KS_TOL and ks_distance(X[:, 1], triangular) < KS_TOL
    rotated = X @ np.array([[1, 1], [-1, 1]]) / 2  # the diamond is a rotated square: uniform in [-1/2, 1/2]
    assert ks_distance(rotated[:, 0], lambda x: x + 0.5) < KS_TOL
    Y = gibbs_sample(Hull(SQUARE), N_SAMPLES, rng, burn_in=50, thin=2, chains=40, method=method)
    assert ks_distance(Y[:, 0], lambda x: x) < KS_TOL and ks_distance(Y[:, 1], lambda x: x) < KS_TOL


def _gibbs_masked(hull, n, rng, burn_in, thin, chains):
    """The Gibbs sampler as first written: every facet divided, the parallel ones masked out (the reference)."""
    A, b, d = hull.A_, hull.b_, hull.dim
    V = hull.vertex_points_
    weights = rng.dirichlet(np.ones(len(V)), size=chains)
    mix = rng.uniform(0.0, 0.5, size=(chains, 1))
    X = (1 - mix) * V.mean(axis=0) + mix * (weights @ V)
    n_records = -(-n // chains)
    out = np.empty((n_records, chains, d))
    eye = np.eye(d)
    for sweep in range(burn_in + n_records * thin):
        slack = b - X @ A.T
        for j in range(d):
            rate = A[:, j]
            clipped = np.maximum(slack, 0.0)
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = clipped / rate
            hi = np.where(rate > 1e-12, ratio, np.inf).min(axis=-1)
            lo = np.where(rate < -1e-12, ratio, -np.inf).max(axis=-1)
            t = rng.uniform(lo, hi)
            X += t[:, None] * eye[j]
            slack -= t[:, None] * rate
        done = sweep + 1 - burn_in
        if done > 0 and done % thin == 0:
            out[done // thin - 1] = X
    return out.reshape(-1, d)[:n]


@pytest.mark.parametrize("name", SHAPES)
def test_gibbs_samples_equal_the_masked_reference_bit_for_bit(name):
    # The sampler divides only the facets each axis can reach; its samples, and so the library and
    # the normalisation built on them, must be exactly those of the masked form. The cube and the
    # square have facets parallel to the axes (zero rates), the cloud and the simplex slanted ones.
    hull = Hull(SHAPES[name])
    for chains, thin in ((8, 10), (3, 1)):
        ours = gibbs_sample(hull, 97, np.random.default_rng(5), burn_in=30, thin=thin, chains=chains)
        reference = _gibbs_masked(hull, 97, np.random.default_rng(5), burn_in=30, thin=thin, chains=chains)
        np.testing.assert_array_equal(ours, reference)


def test_gibbs_start_and_arguments_are_checked():
    hull = Hull(CUBE)
    rng = np.random.default_rng(11)
    X = gibbs_sample(hull, 4, rng, burn_in=0, thin=1, start=[0.5, 0.5, 0.5], chains=4)
    assert X.shape == (4, 3) and hull.contains(X).all()
    with pytest.raises(ValueError, match="outside"):
        gibbs_sample(hull, 4, rng, start=[1.5, 0.5, 0.5])
    with pytest.raises(TypeError, match="Generator"):
        gibbs_sample(hull, 4, 0)
    with pytest.raises(ValueError, match="thin"):
        gibbs_sample(hull, 4, rng, thin=0)
    with pytest.raises(ValueError, match="method"):
        gibbs_sample(hull, 4, rng, method="metropolis")


# ---------------------------------------------------------------- database extension


def test_nearest_combination_reproduces_a_target_inside_its_neighbours():
    rng = np.random.default_rng(12)
    near = np.array([[0, 0, 0, 0, 0], [1, 0, 0, 0, 0], [0, 1, 0, 0, 0]], float)
    far = rng.standard_normal((40, 5)) + 10.0  # every other material is far away
    known = np.vstack([far[:20], near, far[20:]])
    bary = rng.dirichlet(np.ones(3), size=25)
    targets = bary @ near
    idx, w = convex_combination_of_nearest(known, targets, k=3)
    assert idx.shape == w.shape == (25, 3)
    assert np.all(np.sort(idx, axis=1) == [20, 21, 22])
    assert w.min() >= 0 and np.allclose(w.sum(axis=1), 1.0)
    reproduced = np.einsum("mk,mkd->md", w, known[idx])
    assert np.abs(reproduced - targets).max() < 1e-10
    # the three neighbours are affinely independent, so the weights are the barycentric coordinates
    order = np.argsort(idx, axis=1)
    np.testing.assert_allclose(np.take_along_axis(w, order, axis=1), bary, atol=1e-10)


def test_nearest_combination_is_the_best_convex_fit_and_neighbours_are_nearest():
    rng = np.random.default_rng(13)
    known = rng.standard_normal((94, 5))
    targets = rng.standard_normal((100, 5)) * 0.8
    idx, w = convex_combination_of_nearest(known, targets, k=3)
    brute = np.argsort(np.linalg.norm(known[None] - targets[:, None], axis=2), axis=1)[:, :3]
    np.testing.assert_array_equal(idx, brute)
    assert w.min() >= 0 and np.allclose(w.sum(axis=1), 1.0)
    residual = np.linalg.norm(np.einsum("mk,mkd->md", w, known[idx]) - targets, axis=1)
    # no random convex weights on the same neighbours do better
    trials = rng.dirichlet(np.ones(3), size=(200, 1))  # (200, 1, 3), broadcast over targets
    other = np.linalg.norm(np.einsum("tmk,mkd->tmd", np.broadcast_to(trials, (200, 100, 3)), known[idx])
                           - targets, axis=2)
    assert np.all(residual <= other.min(axis=0) + 1e-9)


def test_inverse_distance_weights():
    known = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 4.0], [9.0, 9.0]])
    idx, w = convex_combination_of_nearest(known, [0.0, 1.0], k=3, method="inverse_distance")
    np.testing.assert_array_equal(idx, [0, 1, 2])
    d = np.array([1.0, np.sqrt(5.0), 3.0])
    np.testing.assert_allclose(w, (1 / d) / (1 / d).sum())
    idx, w = convex_combination_of_nearest(known, [2.0, 0.0], k=3, method="inverse_distance")
    assert idx[0] == 1 and w[0] == 1.0 and w[1:].sum() == 0.0
    with pytest.raises(ValueError, match="k must"):
        convex_combination_of_nearest(known, [0.0, 1.0], k=5)


def test_combine_tables():
    rng = np.random.default_rng(14)
    tables = rng.uniform(size=(6, 4, 3)).astype(np.float32)
    idx = np.array([[0, 3, 5], [2, 2, 1]])
    w = np.array([[0.2, 0.3, 0.5], [0.5, 0.25, 0.25]])
    out = combine_tables(tables, idx, w)
    assert out.shape == (2, 4, 3) and out.dtype == np.float32
    expected = np.stack([sum(w[i, j] * tables[idx[i, j]].astype(float) for j in range(3)) for i in range(2)])
    np.testing.assert_allclose(out, expected, rtol=1e-6)
    np.testing.assert_array_equal(combine_tables(tables, idx, w, batch=1), out)  # batches change nothing
    assert combine_tables(tables, idx[:0], w[:0]).shape == (0, 4, 3)
    for batch in (0, -1, 2.5, 2.0, float('nan')):
        with pytest.raises(ValueError, match="batch"):
            combine_tables(tables, idx, w, batch=batch)
    coeffs = rng.standard_normal((6, 15))  # works the same on coefficient vectors
    np.testing.assert_allclose(combine_tables(coeffs, idx, w)[0], w[0] @ coeffs[idx[0]])
    with pytest.raises(ValueError, match="convex"):
        combine_tables(tables, idx, w * 1.1)
    with pytest.raises(ValueError, match="convex"):
        combine_tables(tables, idx, np.array([[1.5, -0.5, 0.0], [1, 0, 0]]))
    with pytest.raises(ValueError, match="indices"):
        combine_tables(tables, idx + 3, w)
