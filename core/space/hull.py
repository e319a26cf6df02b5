"""The convex hull of the measured materials, uniform sampling inside it, and the database extension.

Serrano et al. 2016, Sec. 3.2: the 94 MERL materials are points in the 5-D principal-component space;
novel materials are drawn (approximately) uniformly inside their convex hull by Gibbs sampling, and each
sample becomes a convex combination of its three nearest MERL materials (convex combinations of valid
BRDFs are valid BRDFs). The editor (Sec. 5.2) keeps every edit inside the same hull.

Everything here works in whatever coordinates the caller passes (for the project: the 5 ``L``
coordinates of the materials); nothing assumes a dimension beyond ``d >= 2``.

- :class:`Hull`: the hull as inequalities ``A x <= b`` (unit rows of ``A``), with membership, signed
  facet distance, ray stepping and nearest-point projection.
- :func:`gibbs_sample`: Gibbs (or hit-and-run) sampling of the uniform distribution inside a :class:`Hull`.
- :func:`convex_combination_of_nearest`: nearest known materials and convex weights for sampled points.
- :func:`combine_tables`: the same convex combination applied to per-material tables (BRDFs, coefficients).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np
from scipy.optimize import nnls
from scipy.spatial import ConvexHull, QhullError, cKDTree

# A facet whose normal has a component this small along a direction is treated as parallel to it.
_PARALLEL = 1e-12


def _as_matrix(X, d: int | None, name: str, single_ok: bool = True) -> tuple[np.ndarray, bool]:
    """``X`` as a finite float (m, d) array, and whether it came in as a single point (d,)."""
    X = np.asarray(X, dtype=float)
    single = X.ndim == 1 and single_ok
    if single:
        X = X[None, :]
    if X.ndim != 2:
        raise ValueError(f"{name} must have shape (m, d){' or (d,)' if single_ok else ''}, got shape {X.shape}")
    if d is not None and X.shape[1] != d:
        raise ValueError(f"{name} has {X.shape[1]} coordinates per point but the hull has d = {d}")
    if not np.all(np.isfinite(X)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return X, single


def _simplex_least_squares(P: np.ndarray) -> np.ndarray:
    """Weights ``w`` (k,) on the probability simplex minimising ``||P.T @ w||`` for ``P`` (k, d).

    With ``P = points - target`` this is the convex combination of ``points`` nearest to ``target``.
    Solved exactly by one NNLS: minimise ``||P.T u||^2 + (sum(u) - 1)^2`` over ``u >= 0``. Writing
    ``u = s w`` with ``w`` on the simplex, the best ``s`` for a given ``w`` is ``1 / (1 + ||P.T w||^2)``
    and the objective becomes ``q / (1 + q)`` with ``q = ||P.T w||^2``, increasing in ``q``, so
    ``u / sum(u)`` is the exact minimiser (no penalty weight to tune). ``P`` is rescaled first, which
    leaves the minimiser unchanged and keeps NNLS well conditioned whatever the coordinate units.
    """
    scale = np.abs(P).max()
    if scale == 0.0:  # every point equals the target
        return np.full(len(P), 1.0 / len(P))
    E = np.vstack([P.T / scale, np.ones(len(P))])
    f = np.zeros(E.shape[0])
    f[-1] = 1.0
    u, _ = nnls(E, f, maxiter=50 * E.shape[1])
    return u / u.sum()


class Hull:
    """Convex hull of ``points`` (n, d) as ``A x <= b``, with ``A`` (F, d) unit rows and ``b`` (F,).

    Attributes (all in the coordinates of ``points``):

    - ``points_`` (n, d): the input points;
    - ``vertices_`` (nv,) int: indices into ``points_`` of the hull's vertices;
    - ``vertex_points_`` (nv, d): their coordinates;
    - ``A_`` (F, d), ``b_`` (F,): one row per distinct facet (outward unit normal, offset), so
      ``A_ @ x - b_`` is the signed Euclidean distance of ``x`` to each facet's plane.

    Built with Qhull (``scipy.spatial.ConvexHull``); its triangulated output repeats the plane of a
    non-simplicial facet once per simplex, and those duplicates are merged.
    """

    def __init__(self, points):
        points, _ = _as_matrix(points, None, "points", single_ok=False)
        n, d = points.shape
        if d < 2:
            raise ValueError(f"points must have at least 2 coordinates (Qhull needs d >= 2), got d = {d}")
        if n < d + 1:
            raise ValueError(f"points has {n} points; a full-dimensional hull in d = {d} needs at least {d + 1}")
        # Qhull's own failure message for flat input is cryptic; check the affine rank first.
        centred = points - points.mean(axis=0)
        sv = np.linalg.svd(centred, compute_uv=False)
        if sv[-1] <= 1e-10 * sv[0]:
            raise ValueError(
                f"points span fewer than d = {d} dimensions (they lie in a hyperplane); "
                "drop redundant coordinates or add points so the hull is full-dimensional"
            )
        try:
            qhull = ConvexHull(points)
        except QhullError as exc:  # pragma: no cover - rank check above catches the usual cause
            raise ValueError(f"points: Qhull could not build the hull: {exc}") from exc
        A = qhull.equations[:, :-1]
        b = -qhull.equations[:, -1]
        norms = np.linalg.norm(A, axis=1)
        A, b = A / norms[:, None], b / norms
        self._set(points, np.sort(qhull.vertices), *self._merge_facets(A, b, sv[0]))

    @staticmethod
    def _merge_facets(A: np.ndarray, b: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
        """Drop repeated planes (same normal and offset up to rounding); extra rows are harmless, just slower."""
        key = np.round(np.column_stack([A, b / scale]), 9)
        _, first = np.unique(key, axis=0, return_index=True)
        first = np.sort(first)
        return A[first], b[first]

    def _set(self, points, vertices, A, b) -> None:
        self.points_ = points
        self.vertices_ = vertices
        self.vertex_points_ = points[vertices]
        self.A_ = A
        self.b_ = b
        self.dim = points.shape[1]

    # ---------------------------------------------------------------- queries

    def signed_distance(self, X) -> np.ndarray | float:
        """``max_f (A_f x - b_f)`` for ``X`` (m, d) or (d,): negative inside, 0 on the boundary.

        Inside it is exactly minus the Euclidean distance to the boundary; outside it is a lower
        bound on the distance to the hull (use :meth:`project_inside` for the exact distance).
        """
        X, single = _as_matrix(X, self.dim, "X")
        s = (X @ self.A_.T - self.b_).max(axis=1)
        return float(s[0]) if single else s

    def contains(self, X, tol: float = 1e-9) -> np.ndarray | bool:
        """Whether each point of ``X`` (m, d) or (d,) satisfies ``A x <= b + tol`` (bool (m,) or bool)."""
        s = self.signed_distance(X)
        return bool(s <= tol) if np.ndim(s) == 0 else s <= tol

    def max_step(self, x, direction, tol: float = 1e-9):
        """Largest ``t >= 0`` with ``x + t * direction`` inside the hull, and the facet it then reaches.

        ``x`` (d,) must be inside (within ``tol``); ``direction`` (d,) or (k, d), any length (``t`` is in
        units of ``direction``). Returns ``(t, facet)``: floats/ints, or arrays (k,) for a batch. ``t``
        is 0 when ``x`` is on a facet and ``direction`` points out through it; ``t = inf`` and
        ``facet = -1`` for a zero direction.
        """
        x, _ = _as_matrix(x, self.dim, "x")
        if x.shape[0] != 1:
            raise ValueError(f"x must be a single point of shape ({self.dim},), got {x.shape}")
        D, single = _as_matrix(direction, self.dim, "direction")
        slack = self.b_ - self.A_ @ x[0]
        if slack.min() < -tol:
            raise ValueError(f"x is outside the hull by {-slack.min():.3g}; call project_inside first")
        # Only facets the ray approaches can stop it; a point a rounding error outside one of them
        # (negative slack) is clipped to t = 0 rather than stepping backwards.
        rate = D @ self.A_.T  # (k, F) speed towards each facet
        ahead = rate > _PARALLEL * np.linalg.norm(D, axis=1, keepdims=True)
        t_all = np.where(ahead, np.maximum(slack, 0.0) / np.where(ahead, rate, 1.0), np.inf)
        facet = t_all.argmin(axis=1)
        t = t_all[np.arange(len(D)), facet]
        facet = np.where(np.isfinite(t), facet, -1)
        return (float(t[0]), int(facet[0])) if single else (t, facet)

    def project_inside(self, X) -> np.ndarray:
        """Nearest point of the hull (Euclidean, in the hull's coordinates) to each point of ``X``.

        ``X`` (m, d) or (d,); returns the same shape. Points already inside (``contains``) come back
        unchanged. For the others the nearest point is the convex combination of the vertices closest
        to ``x``, found exactly by one NNLS per point (see ``_simplex_least_squares``); it lies on the
        boundary. A few ms per point for the 94 MERL materials in 5-D.
        """
        X, single = _as_matrix(X, self.dim, "X")
        out = X.copy()
        V = self.vertex_points_
        for i in np.flatnonzero(~self.contains(X, tol=0.0)):
            out[i] = _simplex_least_squares(V - X[i]) @ V
        return out[0] if single else out

    # ---------------------------------------------------------------- artefacts

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays (``points``, ``vertices``, ``A``, ``b``) for a versioned ``.npz`` (no pickle)."""
        return {"points": self.points_.copy(), "vertices": self.vertices_.astype(np.int64),
                "A": self.A_.copy(), "b": self.b_.copy()}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], tol: float = 1e-7) -> "Hull":
        """Rebuild a hull saved by :meth:`to_arrays` without re-running Qhull, checking consistency.

        Raises ``ValueError`` naming the offending array when one is missing, of the wrong shape,
        non-finite, or when the inequalities do not contain the stored points (within ``tol``).
        """
        for key in ("points", "vertices", "A", "b"):
            if key not in arrays:
                raise ValueError(f"hull arrays lack {key!r} (expected points, vertices, A, b)")
        points, _ = _as_matrix(arrays["points"], None, "points", single_ok=False)
        n, d = points.shape
        A, _ = _as_matrix(arrays["A"], d, "A")
        b = np.asarray(arrays["b"], dtype=float)
        vertices = np.asarray(arrays["vertices"])
        if b.shape != (len(A),) or not np.all(np.isfinite(b)):
            raise ValueError(f"b must be finite with shape ({len(A)},) to match A, got {b.shape}")
        if vertices.ndim != 1 or vertices.dtype.kind not in "iu" or len(vertices) < d + 1:
            raise ValueError(f"vertices must be a 1-D integer array of at least {d + 1} indices")
        if vertices.min() < 0 or vertices.max() >= n:
            raise ValueError(f"vertices must index points (0..{n - 1}), got range {vertices.min()}..{vertices.max()}")
        with np.errstate(over="ignore", invalid="ignore"):  # a damaged A overflows: refused just below
            norms = np.linalg.norm(A, axis=1)
        if not np.allclose(norms, 1.0, atol=1e-9):
            raise ValueError("A must have unit rows (outward facet normals)")
        worst = -np.inf
        step = max(1, (1 << 22) // max(len(A), 1))  # bounds the (points x facets) block to 32 MB
        with np.errstate(over="ignore", invalid="ignore"):  # huge damaged values: refused just below
            for start in range(0, n, step):
                worst = max(worst, (points[start:start + step] @ A.T - b).max(initial=-np.inf))
        if not worst <= tol:  # NaN from an overflow is refused too
            raise ValueError(f"A x <= b excludes a stored point by {worst:.3g}: arrays do not describe one hull")
        hull = cls.__new__(cls)
        hull._set(points, vertices.astype(np.intp), A, b)
        return hull


# -------------------------------------------------------------------- sampling


def _chord(slack: np.ndarray, rate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Feasible ``[lo, hi]`` of ``t`` with ``rate * t <= slack`` for each chain; slack (C, F), rate (C, F) or (F,)."""
    slack = np.maximum(slack, 0.0)  # rounding drift must not make the current point infeasible
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = slack / rate
    hi = np.where(rate > _PARALLEL, ratio, np.inf).min(axis=-1)
    lo = np.where(rate < -_PARALLEL, ratio, -np.inf).max(axis=-1)
    return lo, hi


def _axis_facets(rate: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The facets that bound a chord along a fixed ``rate`` (F,): indices, their rates, how many bound it above.

    Those approached (``rate > _PARALLEL``) come first and bound ``t`` above, those left behind
    (``rate < -_PARALLEL``) bound it below; the others cannot stop the chord.
    """
    above, below = np.flatnonzero(rate > _PARALLEL), np.flatnonzero(rate < -_PARALLEL)
    facets = np.concatenate([above, below])
    return facets, rate[facets], len(above)


def gibbs_sample(hull: Hull, n: int, rng: np.random.Generator, burn_in: int = 200, thin: int = 10,
                 start=None, method: str = "gibbs", chains: int = 8) -> np.ndarray:
    """Draw ``n`` points (n, d), approximately uniform inside ``hull``, by Gibbs sampling (Sec. 3.2).

    Each sweep updates every coordinate in turn: the feasible interval along that axis follows from
    ``A x <= b`` given the other coordinates, and the new value is uniform in it, which leaves the
    uniform distribution on the polytope invariant. ``method="hit_and_run"`` instead draws ``d``
    uniformly random directions per sweep (mixes better in thin, slanted polytopes).

    ``chains`` independent chains run side by side (vectorised); after ``burn_in`` sweeps each chain
    records its state every ``thin`` sweeps, and records are interleaved chain by chain. ``start`` is
    (d,) or (chains, d) inside the hull; by default each chain starts at a random point between the
    vertex centroid and a random convex combination of vertices. Deterministic for a given ``rng``
    state. Samples lie inside the hull up to rounding (~1e-12 in the hull's units).
    """
    if not isinstance(hull, Hull):
        raise TypeError(f"hull must be a Hull, got {type(hull).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator (e.g. np.random.default_rng(seed))")
    for name, value, least in (("n", n, 1), ("burn_in", burn_in, 0), ("thin", thin, 1), ("chains", chains, 1)):
        if int(value) != value or value < least:
            raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
    if method not in ("gibbs", "hit_and_run"):
        raise ValueError(f"method must be 'gibbs' or 'hit_and_run', got {method!r}")
    A, b, d = hull.A_, hull.b_, hull.dim

    if start is None:
        V = hull.vertex_points_
        weights = rng.dirichlet(np.ones(len(V)), size=chains)
        mix = rng.uniform(0.0, 0.5, size=(chains, 1))  # stay strictly inside: part of the way from the centroid
        X = (1 - mix) * V.mean(axis=0) + mix * (weights @ V)
    else:
        X, _ = _as_matrix(start, d, "start")
        X = np.broadcast_to(X, (chains, d)).copy() if len(X) == 1 else X.copy()
        if len(X) != chains:
            raise ValueError(f"start must have shape ({d},) or ({chains}, {d}), got {X.shape}")
        if not np.all(hull.contains(X)):
            raise ValueError("start has points outside the hull; use hull.project_inside or a vertex mean")

    n_records = -(-n // chains)
    out = np.empty((n_records, chains, d))
    if method == "gibbs":
        # Along axis j the rate towards each facet is the fixed column A[:, j]: only the facets it
        # approaches or leaves can bound the chord, so dividing just those gives _chord's quotients,
        # and its min and max, bit for bit, without its masks. Each axis's facets are gathered
        # contiguously (np.take) so the reductions run along memory.
        columns = [np.ascontiguousarray(A[:, j]) for j in range(d)]
        axes = [_axis_facets(column) for column in columns]
        for sweep in range(burn_in + n_records * thin):
            slack = b - X @ A.T  # recomputed every sweep so incremental updates cannot drift
            for j, (facets, rate, n_above) in enumerate(axes):
                ratio = np.take(slack, facets, axis=1)
                np.maximum(ratio, 0.0, out=ratio)  # rounding drift must not make the point infeasible
                ratio /= rate
                hi = ratio[:, :n_above].min(axis=1, initial=np.inf)
                lo = ratio[:, n_above:].max(axis=1, initial=-np.inf)
                t = rng.uniform(lo, hi)
                X[:, j] += t
                if j + 1 < d:  # after the last axis the next sweep recomputes the slack anyway
                    slack -= t[:, None] * columns[j]
            done = sweep + 1 - burn_in
            if done > 0 and done % thin == 0:
                out[done // thin - 1] = X
        return out.reshape(-1, d)[:n]
    for sweep in range(burn_in + n_records * thin):
        slack = b - X @ A.T  # recomputed every sweep so incremental updates cannot drift
        for j in range(d):
            direction = rng.standard_normal((chains, d))
            direction /= np.linalg.norm(direction, axis=1, keepdims=True)
            rate = direction @ A.T
            lo, hi = _chord(slack, rate)
            t = rng.uniform(lo, hi)
            X += t[:, None] * direction
            slack -= t[:, None] * rate
        done = sweep + 1 - burn_in
        if done > 0 and done % thin == 0:
            out[done // thin - 1] = X
    return out.reshape(-1, d)[:n]


# -------------------------------------------------------------------- database extension


def convex_combination_of_nearest(points_k, target, k: int = 3, method: str = "nnls") -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` nearest known materials of each target and convex weights combining them (Sec. 3.2).

    ``points_k`` (n, D): coordinates of the n known materials in the frame used for the neighbour
    search and the fit; ``target`` (m, D) or (D,): the sampled positions in the same frame. The paper
    samples in the 5-D PC space and measures distances there too, then applies the weights per colour
    channel to the 15-D coefficients; since a sample drawn in 5-D has no 15-D position of its own,
    pass the 5-D coordinates of both here and apply the weights elsewhere with :func:`combine_tables`.

    Weights are non-negative and sum to 1. ``method="nnls"``: the convex combination of the
    neighbours nearest to the target (exact if the target lies in their hull); ``"inverse_distance"``:
    weights proportional to 1 / distance (the paper's wording; a target on a known point gets it alone).
    Returns ``indices`` (m, k) int (nearest first) and ``weights`` (m, k), or (k,) each for one target.
    """
    P, _ = _as_matrix(points_k, None, "points_k", single_ok=False)
    T, single = _as_matrix(target, P.shape[1], "target")
    if int(k) != k or not 1 <= k <= len(P):
        raise ValueError(f"k must be an integer in 1..{len(P)} (the number of known points), got {k!r}")
    if method not in ("nnls", "inverse_distance"):
        raise ValueError(f"method must be 'nnls' or 'inverse_distance', got {method!r}")
    dist, idx = cKDTree(P).query(T, k=k)
    dist, idx = dist.reshape(len(T), k), idx.reshape(len(T), k)
    if method == "nnls":
        weights = np.stack([_simplex_least_squares(P[i] - t) for i, t in zip(idx, T)])
    else:
        with np.errstate(divide="ignore"):
            inv = 1.0 / dist
        exact = np.isinf(inv)
        inv = np.where(exact.any(axis=1, keepdims=True), exact.astype(float), inv)
        weights = inv / inv.sum(axis=1, keepdims=True)
    return (idx[0], weights[0]) if single else (idx, weights)


def combine_tables(tables, indices, weights, tol: float = 1e-6, batch: int = 20) -> np.ndarray:
    """Convex combinations of per-material tables: ``out[i] = sum_j weights[i, j] * tables[indices[i, j]]``.

    ``tables`` (n, ...) (e.g. BRDF values (n, N, 3) in 1/sr, or coefficients (n, 15)); ``indices`` and
    ``weights`` (m, k) as returned by :func:`convex_combination_of_nearest`. Returns (m, ...) in the
    tables' float dtype, the weights rounded to it first (float32 BRDF values mix in float32). Weights
    must be convex (>= 0, rows summing to 1 within ``tol``): only then is a combination of valid BRDFs
    a valid BRDF. Tables must hold real values everywhere (mask unmeasured MERL cells first: their
    negative markers would otherwise be mixed in). Memory is the output array; chunk over m for full
    MERL tables.
    """
    tables = np.asarray(tables)
    indices = np.asarray(indices)
    weights = np.asarray(weights, dtype=float)
    if indices.ndim != 2 or weights.shape != indices.shape:
        raise ValueError(f"indices and weights must both have shape (m, k), got {indices.shape} and {weights.shape}")
    if indices.size and (indices.dtype.kind not in "iu" or indices.min() < 0 or indices.max() >= len(tables)):
        raise ValueError(f"indices must be integers in 0..{len(tables) - 1} (rows of tables)")
    if not np.all(np.isfinite(weights)) or np.any(weights < -tol) or np.any(np.abs(weights.sum(axis=1) - 1) > tol):
        raise ValueError("weights must be convex: non-negative and each row summing to 1")
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
        raise ValueError(f"batch must be a positive integer (rows mixed at a time), got {batch!r}")
    dtype = tables.dtype if tables.dtype.kind == "f" else np.float64
    w = weights.astype(dtype).reshape(*weights.shape, *(1,) * (tables.ndim - 1))
    out = np.empty((len(indices), *tables.shape[1:]), dtype=dtype)
    # ``batch`` rows at a time keep the gathered temporaries in cache (8x faster for 600 mixtures of
    # 9,247 cells than all at once); k is small (3): loop over it, vectorise over the rows and the table.
    for start in range(0, len(indices), batch):
        idx, wb, rows = indices[start : start + batch], w[start : start + batch], out[start : start + batch]
        np.multiply(tables[idx[:, 0]], wb[:, 0], out=rows)
        for j in range(1, idx.shape[1]):
            rows += tables[idx[:, j]] * wb[:, j]
    return out
