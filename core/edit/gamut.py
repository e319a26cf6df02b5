"""Gamut-mapping guidance (Serrano et al. 2016, Fig. 15): into a reproducible set along an attribute's iso-contour.

A device (a printer, a renderer with a restricted shader) reproduces only some appearances. Given the
set of reproducible coordinates -- a box in the control space, or the convex hull of materials known
to be reproducible -- a material outside it is moved to the *nearest* point of the set that keeps one
chosen attribute unchanged: ``min ||x - x0||`` subject to ``phi_k(x) = phi_k(x0)`` (an equality), ``x``
in the target set and in the space's hull (where the functionals are trained). Coordinates are the
control space's: L / 100 of the five PC coefficient triples.

The equality-constrained problem is solved with SLSQP from a few starts (the material, its projection
into the set, the set's centre, and the set's corner whose value is nearest the held one). When the
iso-contour does not meet the set, the fallback starts inside the set and minimises the attribute's
drift there with :func:`core.space.inverse.solve`; the result says how far the held attribute moved.

Never imports bpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from ..space.control import ControlSpace
from ..space.hull import Hull
from ..space.inverse import solve

# Distance kept from the target set's facets (coordinate units, L / 100): results stay strictly inside.
MARGIN = 1e-4
_FEASIBLE = 1e-7
_ISO_TOL = 1e-4


@dataclass(frozen=True)
class Box:
    """An axis-aligned box ``lo <= x <= hi`` (each (d,)) in control-space coordinates, as ``A x <= b``."""

    lo: np.ndarray
    hi: np.ndarray

    def __post_init__(self):
        lo, hi = np.asarray(self.lo, dtype=np.float64), np.asarray(self.hi, dtype=np.float64)
        if lo.shape != hi.shape or lo.ndim != 1:
            raise ValueError(f"box bounds must be two vectors of one length, got shapes {lo.shape} and {hi.shape}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError(f"box bounds must be finite numbers, got {lo.tolist()} and {hi.tolist()}")
        if np.any(hi <= lo):
            raise ValueError(f"box upper bounds must exceed the lower ones (axes {np.flatnonzero(hi <= lo) + 1})")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    @property
    def dim(self) -> int:
        return len(self.lo)

    @property
    def A_(self) -> np.ndarray:
        return np.vstack([np.eye(self.dim), -np.eye(self.dim)])

    @property
    def b_(self) -> np.ndarray:
        return np.concatenate([self.hi, -self.lo])

    def contains(self, x, tol: float = 1e-9) -> bool:
        """Whether the point ``x`` (d,) lies in the box (within ``tol``)."""
        x = np.asarray(x, dtype=np.float64)
        return bool(np.all(x >= self.lo - tol) and np.all(x <= self.hi + tol))


@dataclass(frozen=True)
class _Polytope:
    """``A x <= b``: what :func:`core.space.inverse.solve` needs of a hull."""

    A_: np.ndarray
    b_: np.ndarray
    dim: int


@dataclass(frozen=True)
class GamutResult:
    """Outcome of :func:`gamut_map`. Coordinates are L / 100 of the five PC triples."""

    x: np.ndarray  # (d,) mapped coordinates
    inside: bool  # x lies in the target set (and the space's hull)
    attribute: str
    before: float  # normalised value of the held attribute at x0
    after: float  # and at x
    distance: float  # ||x - x0||
    method: str  # "already inside", "iso-contour" (exact equality) or "least drift" (fallback)
    was_inside: bool

    @property
    def drift(self) -> float:
        """How much the held attribute changed, ``after - before`` (normalised [0, 1] scale)."""
        return self.after - self.before

    def to_dict(self) -> dict:
        return {"x": self.x.tolist(), "inside": self.inside, "attribute": self.attribute, "before": self.before,
                "after": self.after, "drift": self.drift, "distance": self.distance, "method": self.method,
                "was_inside": self.was_inside}


def _constraints(space: ControlSpace, target) -> tuple[np.ndarray, np.ndarray]:
    """Target set intersected with the space's hull, with the margin applied to the target's facets."""
    A = np.vstack([target.A_, space.hull.A_])
    b = np.concatenate([target.b_ - MARGIN, space.hull.b_])
    return A, b


def _corners(target) -> np.ndarray:
    """Vertices of a target set: a hull's vertex points, or the 2^d corners of a box."""
    if isinstance(target, Hull):
        return target.vertex_points_
    return np.array(np.meshgrid(*zip(target.lo, target.hi), indexing="ij")).reshape(target.dim, -1).T


def _project(A, b, x0, start=None) -> np.ndarray | None:
    """Nearest point to ``x0`` of ``A x <= b`` (SLSQP on the quadratic), or None when it finds none."""
    res = minimize(lambda x: (np.sum((x - x0) ** 2), 2.0 * (x - x0)), x0 if start is None else start, jac=True,
                   method="SLSQP", constraints=[{"type": "ineq", "fun": lambda x: b - A @ x, "jac": lambda x: -A}],
                   options={"maxiter": 200, "ftol": 1e-14})
    return res.x if np.max(A @ res.x - b) < _FEASIBLE else None


def gamut_map(space: ControlSpace, x0, attribute: str, target_set) -> GamutResult:
    """Move coordinates ``x0`` (5,) into ``target_set`` keeping ``attribute`` fixed (module docstring).

    ``target_set``: a :class:`Box` or a :class:`core.space.hull.Hull` of reproducible materials' coordinates, in
    control-space coordinates (L / 100). Returns a :class:`GamutResult`: the mapped ``x``, whether it is
    inside, the held attribute before and after (normalised [0, 1] scale, ``drift = after - before``).
    Raises ``ValueError`` when the target set does not meet the space's hull.
    """
    x0 = np.asarray(x0, dtype=np.float64).reshape(-1)
    if x0.shape != (space.hull.dim,) or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0 must be {space.hull.dim} finite coordinates, got shape {x0.shape}")
    if getattr(target_set, "dim", None) != space.hull.dim:
        raise ValueError(f"the target set must be {space.hull.dim}-dimensional like the space")
    k = space.stacked.index(attribute)
    row = space.stacked.subset([k])

    def phi(x):
        return row.values_and_jacobian(x)[0][0]

    before = float(phi(x0))
    A, b = _constraints(space, target_set)
    was_inside = bool(np.all(target_set.A_ @ x0 <= target_set.b_ + 1e-9)) and bool(space.hull.contains(x0))
    if was_inside:
        return GamutResult(x0, True, attribute, before, before, 0.0, "already inside", True)

    projected = _project(A, b, x0)
    if projected is None:
        raise ValueError("the target set does not overlap the space's hull: no reproducible appearance to map to")
    centre = _project(A, b, np.mean(_corners(target_set), axis=0), projected)
    # The corner of the set whose value is nearest the held one: where the iso-contour most likely enters.
    corners = [c for c in (_project(A, b, c, centre) for c in _corners(target_set)) if c is not None]
    nearest = min(corners, key=lambda c: abs(phi(c) - before)) if corners else None
    if nearest is not None and centre is not None:
        nearest = 0.99 * nearest + 0.01 * centre  # strictly inside, so SLSQP starts feasible
    iso = {"type": "eq", "fun": lambda x: np.array([phi(x) - before]),
           "jac": lambda x: row.values_and_jacobian(x)[1]}
    lin = {"type": "ineq", "fun": lambda x: b - A @ x, "jac": lambda x: -A}
    starts = [s for s in (x0, projected, centre, nearest) if s is not None]
    best = None
    for start in starts:
        res = minimize(lambda x: (np.sum((x - x0) ** 2), 2.0 * (x - x0)), start, jac=True, method="SLSQP",
                       constraints=[iso, lin], options={"maxiter": 300, "ftol": 1e-12})
        x = res.x
        feasible = np.max(A @ x - b) < _FEASIBLE and abs(phi(x) - before) < _ISO_TOL
        if feasible and (best is None or np.linalg.norm(x - x0) < np.linalg.norm(best - x0)):
            best = x
    method = "iso-contour"
    if best is None:
        # The iso-contour misses the set: stay inside it and get the attribute as close as it allows.
        method = "least drift"
        polytope = _Polytope(A, b, space.hull.dim)
        tries = [solve(space.stacked, polytope, start, {attribute: before}).x for start in starts[1:]]
        best = min(tries, key=lambda x: (round(abs(phi(x) - before), 6), np.linalg.norm(x - x0)))
    inside = bool(np.all(A @ best <= b + _FEASIBLE))
    return GamutResult(best, inside, attribute, before, float(phi(best)), float(np.linalg.norm(best - x0)), method,
                       False)
