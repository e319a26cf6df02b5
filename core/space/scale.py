"""The sliders' scale, measured: how far the material moves per unit of each attribute, along the sliders' solves.

On the linear scale ``u = (phi - lo) / (hi - lo)`` a slider step near an attribute's least or most over
the hull moved the material up to six times as far in the control space as the same step mid-range:
there the functional flattens towards its extreme, and the hull's boundary cuts the direction the solve
may move in. :func:`calibrate` walks every attribute of a sample of library materials from the
material's own value to 0 and to 1 as :func:`core.space.inverse.solve_continued` does (stages of at most
:data:`core.space.inverse.CONTINUATION_STEP`, each solve beginning where the last ended), measures
the distance moved per unit of ``u`` in each of :data:`KNOTS` intervals of [0, 1], and returns the
:class:`~core.perception.functionals.SliderScale` whose slope follows the median of it. Equal slider
steps then move the material about equally far wherever the slider is, in the median over the walks
(not on every path: a path's own unevenness where it starts is not a function of the slider's value).

Distances are Euclidean in control-space coordinates (L / 100 of the five PC coefficient triples).
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import closing

import numpy as np

from ..forked import forked_map
from ..perception.functionals import AttributeFunctionals, SliderScale, StackedFunctionals
from .hull import Hull
from .inverse import CONTINUATION_STEP, solve

#: Intervals of [0, 1] the scale's slope is measured on, as wide as the solve's stages at most (each stage
#: counts in the interval of its midpoint).
KNOTS = 20
#: Stages shorter than this (on the linear scale) are not measured: a walk that starts within it of 0 or 1
#: moves by about the solve's tolerance (1e-3), and its speed would be that noise over a tiny step.
MIN_STAGE = 0.2 * CONTINUATION_STEP
#: Library materials the walks start from, at most (spread evenly over the library).
STARTS = 24
#: The slope of the scale stays within this factor of its median: a few walks cannot make it extreme.
MAX_STRETCH = 8.0

_STATE: dict = {}  # the walks' inputs, inherited by forked workers (core.forked)


def walk_speeds(functionals: StackedFunctionals, hull: Hull, x0: np.ndarray, row: int) -> tuple[np.ndarray, np.ndarray]:
    """Distance moved per unit of the linear scale along one attribute's walks from ``x0`` (d,) to 0 and to 1.

    ``functionals``: the linear scale's evaluator. Returns the midpoints (n,) of the stages of both walks
    whose two ends met their targets, and the speeds there (n,), control-space units per unit of ``u``.
    """
    name = functionals.attributes[row]
    v0 = float(functionals.values_and_jacobian(x0, rows=np.array([row]))[0][0])
    mids, speeds = [], []
    for end in (0.0, 1.0):
        stages = int(np.ceil(abs(end - v0) / CONTINUATION_STEP - 1e-9))
        x, value, init = x0, v0, None
        for j in range(1, stages + 1):
            target = v0 + (end - v0) * j / stages
            result = solve(functionals, hull, x0, {name: target}, init=init)
            if not result.reached:  # the walk stalled: what follows it would measure the stall
                break
            if abs(target - value) >= MIN_STAGE:  # a shorter one is mostly the solve's tolerance
                mids.append(0.5 * (value + target))
                speeds.append(np.linalg.norm(result.x - x) / abs(target - value))
            x, value, init = result.x, target, result.x
    return np.array(mids), np.array(speeds)


def _walk_task(index: int):
    functionals, hull, starts = _STATE["functionals"], _STATE["hull"], _STATE["starts"]
    return [walk_speeds(functionals, hull, starts[index], row) for row in range(len(functionals.attributes))]


def calibrate(functionals: AttributeFunctionals, hull: Hull, starts: np.ndarray, knots: int = KNOTS,
              max_starts: int = STARTS, workers: int | None = None,
              progress: Callable[[float], None] | None = None) -> SliderScale:
    """The slider scale of ``functionals`` (fitted, with its range set) from walks of the library ``starts`` (n, d).

    At most ``max_starts`` starts, spread evenly over the rows of ``starts``, walked in forked workers
    (``workers``; None: one per core, 1: none forked). An interval no walk measured takes the
    attribute's median speed. ``progress(fraction)``, when given, is called as each start's walks end.
    The result does not depend on the order the walks end in, so neither on ``workers``.
    """
    starts = np.asarray(starts, dtype=np.float64)
    if starts.ndim != 2 or len(starts) == 0 or starts.shape[1] != hull.dim:
        raise ValueError(f"starts must be a non-empty (n, {hull.dim}) array of coordinates; got shape {starts.shape}")
    if int(knots) != knots or knots < 1 or int(max_starts) != max_starts or max_starts < 1:
        raise ValueError(f"knots and max_starts must be positive integers; got {knots} and {max_starts}")
    knots, max_starts = int(knots), int(max_starts)
    chosen = starts[np.unique(np.linspace(0, len(starts) - 1, min(max_starts, len(starts))).round().astype(int))]
    linear = StackedFunctionals(functionals, scaled=False)
    m = len(linear.attributes)
    mids: list[list[np.ndarray]] = [[] for _ in range(m)]
    speeds: list[list[np.ndarray]] = [[] for _ in range(m)]
    with closing(forked_map(_walk_task, range(len(chosen)), workers, _STATE, functionals=linear, hull=hull,
                            starts=chosen)) as walks:
        for done, per_attribute in enumerate(walks, 1):
            if progress is not None:
                progress(done / len(chosen))
            for k, (mid, speed) in enumerate(per_attribute):
                mids[k].append(mid)
                speeds[k].append(speed)
    slopes = np.empty((m, knots + 1))
    for k in range(m):
        mid, speed = np.concatenate(mids[k]), np.concatenate(speeds[k])
        interval = np.clip((mid * knots).astype(int), 0, knots - 1)
        median = float(np.median(speed)) if len(speed) else 1.0
        per_interval = np.array([np.median(speed[interval == i]) if np.any(interval == i) else median
                                 for i in range(knots)])
        per_interval = np.clip(per_interval, median / MAX_STRETCH, median * MAX_STRETCH)
        # Knots between intervals take their mean; the end knots their interval's own speed.
        slopes[k] = np.concatenate([per_interval[:1], 0.5 * (per_interval[1:] + per_interval[:-1]), per_interval[-1:]])
    return SliderScale(slopes)
