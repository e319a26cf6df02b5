"""Benchmark: our inverse solve against scipy's SLSQP on the same edits of a control space.

    python benchmarks/bench_inverse.py SPACE.npz [--problems 300] [--seed 0] [--repeats 3] [--ftol-sweep]

Each problem starts at a library material, sets one attribute to its current value +-0.2 (clipped
to [0.05, 0.95]) and holds two others. Both solvers minimise the same objective over the same hull;
the script prints time per edit, the speed ratio, and how often each objective is lower (and the same
for the sliders' solve by continuation, :func:`core.space.inverse.solve_continued`); where SLSQP is
lower, it restarts SLSQP from our solution to tell a different local optimum from an unfinished solve.
SLSQP runs with ftol 1e-12; --ftol-sweep shows what looser tolerances cost it in objective.
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.space.control import ControlSpace  # noqa: E402
from core.space.inverse import objective, solve, solve_continued, solve_slsqp  # noqa: E402


def problems(space: ControlSpace, n: int, seed: int = 0):
    """``n`` edit problems ``(x0, targets, hold)`` drawn from the space's library."""
    rng = np.random.default_rng(seed)
    x_all = space.library_coordinates
    inside = x_all[space.hull.contains(x_all, tol=1e-9)]
    attributes = space.attributes
    for _ in range(n):
        x0 = inside[rng.integers(len(inside))]
        edited, *held = rng.choice(len(attributes), size=3, replace=False)
        value = space.attribute_values(x0)[edited] + rng.choice([-0.2, 0.2])
        yield x0, {attributes[edited]: float(np.clip(value, 0.05, 0.95))}, {attributes[h]: 1.0 for h in held}


def timed_pass(solver, space: ControlSpace, cases, times: np.ndarray) -> list:
    """Solve every edit once; ``times`` (s, one per edit) keeps the best time seen. Returns the results."""
    found = []
    for i, (x0, targets, hold) in enumerate(cases):
        t = time.perf_counter()
        found.append(solver(space.stacked, space.hull, x0, targets, hold))
        times[i] = min(times[i], time.perf_counter() - t)
    return found


def objectives(space: ControlSpace, found, cases) -> np.ndarray:
    """The objective both solvers minimise, at each result."""
    return np.array([objective(space.stacked, r.x, *c) for r, c in zip(found, cases)])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("space", type=Path)
    parser.add_argument("--problems", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0, help="which random edits")
    parser.add_argument("--repeats", type=int, default=3, help="time each edit as the best of this many runs")
    parser.add_argument("--ftol-sweep", action="store_true",
                        help="also time SLSQP at looser tolerances and count its near-best objectives")
    args = parser.parse_args()
    if args.problems < 1 or args.repeats < 1:
        parser.error("--problems and --repeats must be at least 1")
    space = ControlSpace.load(args.space)
    cases = list(problems(space, args.problems, args.seed))
    # Each solver runs its own loop over the edits (interleaving single solves lets one's BLAS threads
    # slow the other down), and the loops alternate, so a slow spell of a busy machine falls on both.
    # Each edit is timed as the best of --repeats runs, as timeit does; the solves are deterministic.
    solvers = {"ours": solve, "slsqp": solve_slsqp, "staged": solve_continued}
    times = {name: np.full(len(cases), np.inf) for name in solvers}
    found = {}
    for _ in range(args.repeats):
        for name, solver in solvers.items():
            found[name] = timed_pass(solver, space, cases, times[name])
    t_ours, ours = times["ours"], found["ours"]
    t_theirs, theirs = times["slsqp"], found["slsqp"]
    f_ours = objectives(space, ours, cases)
    f_theirs = objectives(space, theirs, cases)
    r_ours = np.array([r.reached for r in ours])
    r_theirs = np.array([r.reached for r in theirs])
    inside = np.array([space.hull.contains(r.x, tol=1e-9) for r in ours])
    rows = cases
    tol = 1e-3 * f_theirs + 1e-8
    print(f"space: {space.label}; {len(rows)} edits (one target, two held attributes; seed {args.seed})")
    print(f"ours   median {np.median(t_ours) * 1e3:7.3f} ms  p95 {np.percentile(t_ours, 95) * 1e3:7.3f} ms  "
          f"targets reached {r_ours.mean():6.1%}  inside hull {inside.mean():6.1%}")
    print(f"SLSQP  median {np.median(t_theirs) * 1e3:7.3f} ms  p95 {np.percentile(t_theirs, 95) * 1e3:7.3f} ms  "
          f"targets reached {r_theirs.mean():6.1%}")
    print(f"speed-up (median SLSQP / median ours)         {np.median(t_theirs) / np.median(t_ours):7.1f} x")
    # What the sliders run (core.edit.state.edit): ours in stages of at most 0.05 from the start's values.
    t_staged, staged = times["staged"], found["staged"]
    f_staged = objectives(space, staged, cases)
    print(f"ours by continuation (the sliders' solve) median {np.median(t_staged) * 1e3:7.3f} ms  p95 "
          f"{np.percentile(t_staged, 95) * 1e3:7.3f} ms  targets reached {np.mean([r.reached for r in staged]):6.1%}; "
          f"objective within 0.1% of ours or lower {np.mean(f_staged <= 1.001 * f_ours + 1e-8):6.1%}")
    print(f"objective: ours equal or lower {np.mean(f_ours <= f_theirs + tol):6.1%} "
          f"(strictly lower {np.mean(f_ours < f_theirs - tol):6.1%}), higher {np.mean(f_ours > f_theirs + tol):6.1%}; "
          f"mean objective ours {f_ours.mean():.5f} vs SLSQP {f_theirs.mean():.5f}; "
          f"median ratio ours/SLSQP {np.median((f_ours + 1e-12) / (f_theirs + 1e-12)):.4f}, "
          f"worst {np.max((f_ours + 1e-12) / (f_theirs + 1e-12)):.3f}")
    # Where SLSQP found a lower objective, is ours a local optimum? Restart SLSQP from our solution.
    higher = np.flatnonzero(f_ours > f_theirs + tol)
    gains = []
    for i in higher:
        x0, targets, hold = cases[i]
        again = solve_slsqp(space.stacked, space.hull, x0, targets, hold, start=ours[i].x)
        gains.append((f_ours[i] - objective(space.stacked, again.x, x0, targets, hold)) / f_ours[i])
    if len(higher):
        gains = np.array(gains)
        print(f"the {len(higher)} higher ones, SLSQP restarted from our solution: lowers it by < 0.1% in "
              f"{np.mean(gains < 1e-3):6.1%} (largest {gains.max():.2%}): other local optima, not unfinished solves")
    if args.ftol_sweep:
        # Is ftol 1e-12 fair to SLSQP? Looser tolerances are faster but stop short of the optimum.
        best = np.minimum(f_ours, f_theirs)
        print(f"share within 0.1% of the best objective found: ours {np.mean(f_ours <= 1.001 * best + 1e-12):6.1%}, "
              f"SLSQP ftol 1e-12 {np.mean(f_theirs <= 1.001 * best + 1e-12):6.1%}")
        for ftol in (1e-10, 1e-8, 1e-6):
            t_loose = np.full(len(cases), np.inf)
            for _ in range(args.repeats):
                loose = timed_pass(functools.partial(solve_slsqp, ftol=ftol), space, cases, t_loose)
            near_best = np.mean(objectives(space, loose, cases) <= 1.001 * best + 1e-12)
            print(f"SLSQP ftol {ftol:.0e}: median {np.median(t_loose) * 1e3:7.3f} ms "
                  f"({np.median(t_loose) / np.median(t_ours):.1f} x ours), within 0.1% of the best {near_best:6.1%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
