"""The inverse problem of the control space (Serrano et al. 2016, Sec. 5.2): from attribute targets to coordinates.

Coordinates ``x`` are the five L values of a BRDF's PC coefficients divided by 100. Given a start
``x0`` and target values for one or more attributes (on the editor's normalised [0, 1] scale), find
coordinates near ``x0`` that reach the targets without leaving the convex hull of the measured
materials, optionally holding other attributes near their values at ``x0``.

The solver is a Levenberg-Marquardt iteration on the attribute residuals in its minimum-norm form
(each step is the smallest move that fixes the linearised residuals, so the path stays near ``x0``),
with the hull handled as an active set: a step is cut where it meets a facet, and later steps slide
along the facets they touch instead of stopping there; each step first tries the facets the last
one held, which is exact by a KKT check. A step that raises the cost is first cut back along its
line, then the damping rises. The paper's own editor stopped at the boundary; ``slide=False`` does
that. :func:`solve_slsqp` solves the same problem with scipy's SLSQP, as the authors' editor did, for
comparison.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Mapping

import numpy as np
from scipy.optimize import minimize, nnls

from ..perception.functionals import StackedFunctionals
from ..space.hull import Hull


# Weight of ||x - x0||^2: small against a target miss of 0.01 (1e-4), so targets win, but enough to
# pick the nearest of the many coordinates that reach a target and to keep every step well-posed.
PROXIMITY = 1e-4


@dataclass(frozen=True)
class EditResult:
    """Outcome of an inverse solve. Coordinates are L / 100 of the five PC coefficient triples."""

    x: np.ndarray  # (d,) the coordinates found
    values: np.ndarray  # (n_attr,) normalised attribute values there
    reached: bool  # every target met within the tolerance
    at_boundary: bool  # the solution lies on the hull boundary (the targets pushed against it)
    iterations: int
    max_target_error: float  # largest |value - target| over the targeted attributes
    distance: float  # ||x - x0||


def _start(x0, hull: Hull) -> np.ndarray:
    """``x0`` as (d,) float coordinates, checked: finite and as many as the hull has dimensions."""
    x0 = np.asarray(x0, dtype=np.float64).reshape(-1)
    if x0.shape != (hull.dim,) or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0 must be {hull.dim} finite coordinates, got shape {x0.shape}")
    return x0


def _relaxed_hull(hull: Hull, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # A start outside the hull (a user's own material) is allowed: the constraint set then grows just
    # enough to contain it, so the solve never moves further out than where it began.
    return hull.A_, np.maximum(hull.b_, hull.A_ @ x0)


class _DampedGaussNewton:
    """The damped Gauss-Newton model at one point: min ||J d + r||^2 + damping ||d||^2 over steps d.

    ``J'J = V diag(w) V'`` is factored once per point (one 5 x 5 ``eigh``); every damping the
    Levenberg-Marquardt loop tries and every facet set the active-set loop tries is then matrix
    products, an NNLS, or one k x k single right-hand-side solve for a guessed facet set. (LAPACK
    solves with many right-hand sides go through OpenBLAS's threaded path, which costs tens of
    microseconds for a 5 x 5 system; products and ``eigh`` cost a few.)
    """

    def __init__(self, J: np.ndarray, r: np.ndarray):
        self.w, self.V = np.linalg.eigh(J.T @ J)
        self.Vg = self.V.T @ (J.T @ r)
        self._damping = None

    def free_step(self, damping: float) -> np.ndarray:
        """The unconstrained minimiser ``-(J'J + damping I)^-1 J'r`` (cached per damping: read-only)."""
        if damping != self._damping:  # every QP of one step asks for the same damping
            self._damping = damping
            self._free = -self.V @ (self.Vg / (self.w + damping))
            self._whitening = self.V / np.sqrt(self.w + damping)
        return self._free

    def whitening(self, damping: float) -> np.ndarray:
        """``R^-1 = V diag(1 / sqrt(w + damping))``, where ``J'J + damping I = R'R``."""
        self.free_step(damping)
        return self._whitening

    def constrained_step(self, damping: float, G: np.ndarray, slack: np.ndarray):
        """The minimiser subject to ``G d <= slack``, with a mask of the rows it holds with equality
        (positive multipliers); (None, None) when the constraints admit no step.

        With ``H = J'J + damping I = R'R`` (``R = diag(sqrt(w + damping)) V'``) and
        ``z = R d + R^-T J'r`` the problem becomes a least-distance problem, min ||z|| subject to
        ``E z >= f``, which Lawson and Hanson reduce to one non-negative least squares problem
        (scipy's NNLS) -- the same reduction SLSQP uses inside, here on 5 unknowns and the few facets
        near the current point.
        """
        free = self.free_step(damping)
        R_inv = self.whitening(damping)
        E = -G @ R_inv
        f = G @ free - slack
        n = len(free)
        M = np.vstack([E.T, f[None, :]])
        target = np.zeros(n + 1)
        target[-1] = 1.0
        u, _ = nnls(M, target, maxiter=50 * len(f))
        residual = M @ u - target
        if abs(residual[-1]) < 1e-12:
            return None, None
        z = -residual[:n] / residual[-1]
        return R_inv @ z + free, u > 0.0

    def equality_step(self, damping: float, G: np.ndarray, slack: np.ndarray):
        """The minimiser subject to ``G d = slack``, and whether its multipliers are all non-negative
        (then it is also the minimiser subject to ``G d <= slack``); (None, False) for dependent rows.
        """
        R_inv = self.whitening(damping)
        GH = (G @ R_inv) @ R_inv.T  # G H^-1
        free = self.free_step(damping)
        try:
            multipliers = np.linalg.solve(GH @ G.T, G @ free - slack)
        except np.linalg.LinAlgError:
            return None, False
        return free - GH.T @ multipliers, bool(np.all(multipliers >= 0.0))


def _step_in_hull(model: _DampedGaussNewton, damping: float, A: np.ndarray, slack: np.ndarray,
                  guess: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The constrained step from a point with facet slacks ``slack``, the facets it holds (indices)
    and ``A @ step`` (which the caller needs for the next slacks).

    ``guess`` are the facets the previous step held. Sliding along a face, this step usually holds
    the same ones, and then one small linear solve gives it: the step that holds them is the QP's
    solution when its multipliers are non-negative and it crosses no other facet (the KKT
    conditions). Otherwise the QP starts from the guessed facets and those their step crosses, or
    with no guess from the facets the unconstrained step crosses; any facet a constrained step
    still crosses joins and the QP is solved again. A step that satisfies every facet and is optimal
    for the facets the QP saw is optimal for the hull, so the QP sees only a fraction of its facets.
    """
    free = model.free_step(damping)
    near = None
    if len(guess):
        step, optimal = model.equality_step(damping, A[guess], slack[guess])
        if step is not None:
            rate = A @ step
            near = rate > slack + 1e-12
            if optimal and not near.any():
                return step, guess, rate
            near[guess] = True
    if near is None:
        rate = A @ free
        near = rate > slack
    step = free
    none = np.empty(0, dtype=int)
    for _ in range(12):
        if not near.any():
            return step, none, rate
        step, held = model.constrained_step(damping, A[near], slack[near])
        if step is None:
            break
        rate = A @ step
        crossing = ~near & (rate > slack)
        if not crossing.any():
            return step, np.flatnonzero(near)[held], rate
        near |= crossing
    return np.zeros_like(free), none, np.zeros_like(slack)


def solve(
    functionals: StackedFunctionals,
    hull: Hull,
    x0: np.ndarray,
    targets: Mapping[str, float],
    hold: Mapping[str, float] | None = None,
    *,
    proximity: float = PROXIMITY,
    tol: float = 1e-3,
    max_iter: int = 50,
    slide: bool = True,
    init: np.ndarray | None = None,
) -> EditResult:
    """Coordinates near ``x0`` (d,) whose normalised attributes reach ``targets`` ({name: value in [0, 1]}).

    Minimises :func:`objective`: squared target misses, plus ``hold`` ({name: weight}) terms keeping
    other attributes at their values at ``x0``, plus ``proximity * ||x - x0||^2``, over the hull
    (never left; see :func:`_relaxed_hull` for starts outside it). With ``slide=False`` the solve stops
    where it first meets the boundary, as the paper's editor did. ``init`` (d,): where the iteration
    begins, a point of the hull grown to contain ``x0`` (default ``x0``; :func:`solve_continued` passes
    its last solution).
    """
    x0 = _start(x0, hull)
    residual, y, (values, r, J) = _residual_function(functionals, x0, targets, hold, proximity)
    A, b = _relaxed_hull(hull, x0)
    x = x0.copy()
    if init is not None:  # where the iteration begins; the objective still measures from x0
        x = np.asarray(init, dtype=np.float64).reshape(-1).copy()
        if x.shape != x0.shape or not np.all(np.isfinite(x)) or np.any(A @ x > b + 1e-9):
            raise ValueError(f"init must be {hull.dim} finite coordinates inside the hull (or as far out as x0)")
        values, r, J = residual(x)
    cost = r @ r
    damping = 1e-3
    it = 0
    model = _DampedGaussNewton(J, r)
    held = np.empty(0, dtype=int)  # the facets the last step held
    slack = np.maximum(b - A @ x, 0.0)
    for it in range(1, max_iter + 1):
        if slide:
            step, held, rate = _step_in_hull(model, damping, A, slack, held)
        else:
            # The paper's editor: an unconstrained step, cut where it meets the boundary, then stop.
            step = model.free_step(damping)
            rate = A @ step
            ahead = rate > 1e-12
            t = min(1.0, float(np.min(slack[ahead] / rate[ahead]))) if ahead.any() else 1.0
            step, rate = t * step, t * rate
        candidate = x + step
        c_values, c_r, c_J = residual(candidate)
        c_cost = c_r @ c_r
        if c_cost > cost:
            # Before raising the damping, cut the step back along its own line (every point of it
            # is in the hull, which is convex) to the minimum of the quadratic through the cost at
            # both ends and the slope at x: one evaluation, where a new damping costs a new QP.
            slope = 2.0 * (r @ (J @ step))
            curvature = c_cost - cost - slope
            t = min(max(-slope / (2.0 * curvature), 0.1), 0.5) if curvature > 0.0 else 0.5
            step, rate = t * step, t * rate
            candidate = x + step
            c_values, c_r, c_J = residual(candidate)
            c_cost = c_r @ c_r
            damping *= 10.0
        if c_cost <= cost:
            # Done when the cost stalls: the step gained under 4e-5 of it and the model promised no
            # more (as MINPACK's ftol test; a small gain alone can be a poor step, not the optimum).
            # The iteration converges linearly at worst, so what is left is of that order, far
            # inside the 1e-3 the benchmark compares objectives by. Also done when the targets are
            # met and the last move was tiny (1e-4 in L / 100 is 0.01 L units, invisible).
            met = np.max(np.abs(c_values - y)) < 0.1 * tol
            Jd = J @ step
            promised = -(2.0 * (r @ Jd) + Jd @ Jd)  # the Gauss-Newton model's gain
            stalled = max(cost - c_cost, promised) < 4e-5 * cost + 1e-12
            converged = stalled or (met and np.linalg.norm(step) < 1e-4)
            x, values, r, J, cost = candidate, c_values, c_r, c_J, c_cost
            model = _DampedGaussNewton(J, r)
            damping = max(damping * 0.5, 1e-9)
            slack = np.maximum(slack - rate, 0.0)  # b - A x at the new x
            if converged or (not slide and np.any(slack < 1e-9)):
                break
        else:
            damping *= 10.0
            if damping > 1e8:
                break
    error = float(np.max(np.abs(values - y)))
    return EditResult(
        x=x,
        values=functionals.values_and_jacobian(x)[0],
        reached=error < tol,
        at_boundary=bool(np.any(b - A @ x < 1e-7)),
        iterations=it,
        max_target_error=error,
        distance=float(np.linalg.norm(x - x0)),
    )


# Largest change of any target between the solves of solve_continued (normalised units). With 0.05 the
# share of even slider paths on the built-in space went from 87.6% to 89.4%, and the paths with a jump
# (a step over 4 times the median and over 0.4) from 49 to 9 (benchmarks/bench_uniformity.py --every 2);
# 0.025 gained nothing in a trial, at twice the solves.
CONTINUATION_STEP = 0.05
#: Most stages of one solve_continued: 20 cover the sliders' whole [0, 1]; targets far outside it (a
#: caller's, not a slider's) get coarser stages rather than thousands of solves.
MAX_STAGES = 100


def solve_continued(
    functionals: StackedFunctionals,
    hull: Hull,
    x0: np.ndarray,
    targets: Mapping[str, float],
    hold: Mapping[str, float] | None = None,
    *,
    step: float = CONTINUATION_STEP,
    slide: bool = True,
) -> EditResult:
    """:func:`solve` by continuation: the targets are approached from their values at ``x0`` in equal
    stages of at most ``step`` each (at most :data:`MAX_STAGES`), every stage's solve beginning where
    the last one ended.

    Every stage minimises the same objective as :func:`solve` (measured from ``x0``), so the result is
    one of its local minima, and it tends to be the one on the branch of solutions that leads from
    ``x0``. A solve that begins at ``x0`` for a far target can land in another basin instead (a slider
    move that turns a plastic into a metal and still misses); stages make that rarer, not impossible.
    The stages depend only on ``x0`` and ``targets``, so the result is still a function of its
    arguments. ``iterations`` counts every stage's. ``slide=False`` is the paper's editor, which
    stopped where it met the boundary: one :func:`solve`, since later stages would move on along it.
    """
    if not (np.isfinite(step) and step > 0):
        raise ValueError(f"step must be a positive number, got {step}")
    x0 = _start(x0, hull)
    if not slide:
        return solve(functionals, hull, x0, targets, hold, slide=False)
    names = list(targets)
    end = np.array([float(targets[a]) for a in names])
    if not np.all(np.isfinite(end)):
        raise ValueError(f"targets must be finite numbers, got {dict(targets)}")
    start = functionals.values_and_jacobian(x0, rows=np.array([functionals.index(a) for a in names]))[0] \
        if names else np.empty(0)
    stages = min(MAX_STAGES, max(1, int(np.ceil(np.max(np.abs(end - start), initial=0.0) / step - 1e-9))))
    result, iterations = None, 0
    for j in range(1, stages + 1):
        stage = dict(zip(names, (start + (end - start) * (j / stages)).tolist())) if j < stages else targets
        result = solve(functionals, hull, x0, stage, hold, init=None if result is None else result.x)
        iterations += result.iterations
    return replace(result, iterations=iterations)


def _residual_function(functionals, x0, targets, hold, proximity):
    """``(residual, y, start)``: the function ``x -> (values of the targeted attributes, r, J)`` whose
    ``r @ r`` is :func:`objective`, the target values ``y``, and that function's output at ``x0``
    (evaluated once, together with the held attributes' values there).
    """
    if not targets:
        raise ValueError("targets is empty: name at least one attribute and its value")
    t_idx = np.array([functionals.index(a) for a in targets])
    y = np.array([float(v) for v in targets.values()])
    hold = {a: w for a, w in (hold or {}).items() if a not in targets}
    h_idx = np.array([functionals.index(a) for a in hold], dtype=int)
    h_w = np.sqrt(np.array([float(w) for w in hold.values()]))
    rows = np.concatenate([t_idx, h_idx]).astype(int)
    n_t = len(t_idx)
    evaluator = functionals.subset(rows)
    values0, jac0 = evaluator.values_and_jacobian(x0)
    offset = np.concatenate([y, values0[n_t:]])
    weight = np.concatenate([np.ones(n_t), h_w])
    p = np.sqrt(proximity)
    proximity_rows = p * np.eye(len(x0))

    def assemble(x, values, jac):
        r = np.concatenate([weight * (values - offset), p * (x - x0)])
        return values[:n_t], r, np.concatenate([weight[:, None] * jac, proximity_rows])

    def residual(x):
        return assemble(x, *evaluator.values_and_jacobian(x))

    return residual, y, assemble(x0, values0, jac0)


def objective(functionals: StackedFunctionals, x, x0, targets, hold=None, proximity: float = PROXIMITY) -> float:
    """The objective both solvers minimise: squared target misses + weighted held drift + proximity."""
    residual, _, _ = _residual_function(functionals, np.asarray(x0, dtype=np.float64), targets, hold, proximity)
    r = residual(np.asarray(x, dtype=np.float64))[1]
    return float(r @ r)


def solve_slsqp(functionals, hull, x0, targets, hold=None, proximity: float = PROXIMITY, tol: float = 1e-3,
                start=None, ftol: float = 1e-12) -> EditResult:
    """The same problem with scipy's SLSQP (the hull as linear inequalities), as the authors' editor did.

    ``start`` (d,): where the iteration begins (default ``x0``; the objective always measures from ``x0``).
    ``ftol``: SLSQP's stopping tolerance on the objective; looser values stop it short of the optimum
    on many edits (``benchmarks/bench_inverse.py --ftol-sweep`` measures how many).
    """
    x0 = np.asarray(x0, dtype=np.float64).reshape(-1)
    residual, y, _ = _residual_function(functionals, x0, targets, hold, proximity)
    A, b = _relaxed_hull(hull, x0)

    def fun(x):
        _, r, J = residual(x)
        return r @ r, 2.0 * r @ J

    res = minimize(fun, x0 if start is None else np.asarray(start, dtype=np.float64), jac=True, method="SLSQP",
                   constraints=[{"type": "ineq", "fun": lambda x: b - A @ x, "jac": lambda x: -A}],
                   options={"maxiter": 200, "ftol": ftol})
    error = float(np.max(np.abs(residual(res.x)[0] - y)))
    return EditResult(res.x, functionals.values_and_jacobian(res.x)[0], reached=error < tol,
                      at_boundary=bool(np.any(np.abs(A @ res.x - b) < 1e-7)), iterations=int(res.nit),
                      max_target_error=error, distance=float(np.linalg.norm(res.x - x0)))
