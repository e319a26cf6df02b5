"""Benchmark: wall time, CPU time and peak memory of each build step, old code beside new, and what changed.

    MATERIAL_APPEARANCE_DATA=../shared/upstream python benchmarks/bench_build.py [--old REF] [--steps ...]

Each step (``build-basis``, ``build-space``, ``build-default``) runs ``python -m core STEP --out ...`` in a
fresh subprocess, so its peak resident memory (``resource.getrusage(...).ru_maxrss``, which the child
reads of itself as it exits) is that step's alone: the processes a build forks (the coat tables, the
cross-validation, the Gibbs samples) share its pages copy-on-write, so their resident sets are not added;
their CPU time is. ``--old REF`` also runs the same steps with the core
of git revision REF (exported with ``git archive`` into a temporary folder) and then compares the two
artefacts of each step: coordinates of the library, basis arrays, functionals, library names, hull, the
agreement figures (``python -m core agreement``), and how many arrays of the two files are equal bit for
bit. CPU time is user + system of the step's process and its threads; it is less sensitive than wall time
to other processes sharing the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

STEPS = ("build-basis", "build-space", "build-default")

# Runs one CLI command in the child and prints its own resource usage as the last line of stdout.
_CHILD = """
import json, resource, sys
from core.cli import main
code = main(sys.argv[1:])
r = resource.getrusage(resource.RUSAGE_SELF)
c = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"rc": code, "maxrss_kib": r.ru_maxrss, "user_s": r.ru_utime + c.ru_utime,
                  "sys_s": r.ru_stime + c.ru_stime}))
"""


def run_step(root: Path, step: str, out: Path) -> dict:
    """Run ``python -m core STEP --out OUT`` from the core at ``root``; wall, CPU seconds and peak RSS (MiB)."""
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _CHILD, step, "--out", str(out)], cwd=root,
                          capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(root)})
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"{step} failed in {root}:\n{proc.stderr[-2000:]}")
    usage = json.loads(proc.stdout.strip().splitlines()[-1])
    return {"wall_s": wall, "cpu_s": usage["user_s"] + usage["sys_s"], "peak_rss_mib": usage["maxrss_kib"] / 1024}


def agreement_r2(root: Path, artefact: Path) -> list[float]:
    """The affine R^2 per component of ``python -m core agreement ARTEFACT --json``, run with the core at ``root``."""
    proc = subprocess.run([sys.executable, "-m", "core", "agreement", str(artefact), "--json"], cwd=root,
                          capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(root)}, check=True)
    return json.loads(proc.stdout)["r2"]


def export_revision(ref: str, folder: Path) -> Path:
    """The files of git revision ``ref`` of this repository, exported into ``folder``."""
    archive = subprocess.run(["git", "-C", str(REPO), "archive", ref], capture_output=True, check=True).stdout
    folder.mkdir(parents=True, exist_ok=True)
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return folder


def _load(path: Path):
    from core.artifact import peek_kind
    from core.space.control import KIND, ControlSpace
    from core.space.pca import PCSpace

    return ControlSpace.load(path) if peek_kind(path) == KIND else PCSpace.load(path)


def compare(old_path: Path, new_path: Path) -> dict:
    """Largest differences between two artefacts of the same step (absolute, in each quantity's units)."""
    from core.space.control import coordinates

    old, new = _load(old_path), _load(new_path)
    ob, nb = getattr(old, "basis", old), getattr(new, "basis", new)
    out = {
        "median, mean (1/sr, mapped)": max(np.abs(ob.median_ - nb.median_).max(), np.abs(ob.mean_ - nb.mean_).max()),
        "components / max|component|": np.abs(ob.components_ - nb.components_).max() / np.abs(ob.components_).max(),
        "singular values (relative)": np.abs(nb.singular_values_ / ob.singular_values_ - 1).max(),
        "training coordinates x": np.abs(coordinates(ob.to_lab(ob.training_coefficients_))
                                         - coordinates(nb.to_lab(nb.training_coefficients_))).max(),
    }
    if hasattr(old, "basis"):
        xo = old.library_coordinates
        xn = new.library_coordinates
        out["library names equal"] = old.library_names == new.library_names
        out["library coordinates x"] = np.abs(xo - xn).max()
        out["library coefficients / max|coefficient|"] = (np.abs(old.library_coefficients - new.library_coefficients).max()
                                                          / np.abs(old.library_coefficients).max())
        out["CV MSE"] = np.abs(old.functionals.cv_mse_ - new.functionals.cv_mse_).max()
        out["raw functionals at library x"] = np.abs(old.mos_values(xo) - new.mos_values(xo)).max()
        out["normalised attributes at library x"] = np.abs(old.attribute_values(xo) - new.attribute_values(xo)).max()
        out["library outside own hull (old, new)"] = (int(np.sum(~old.hull.contains(xo, tol=1e-7))),
                                                      int(np.sum(~new.hull.contains(xn, tol=1e-7))))
        out["hull facets (old, new)"] = (len(old.hull.b_), len(new.hull.b_))
    return out


def bitwise(old_path: Path, new_path: Path) -> tuple[int, int, list[str]]:
    """How many arrays two ``.npz`` files share, how many of those are equal bit for bit, and the others' names.

    The header (``__header__``: kind, version, JSON metadata) counts as one array; ``build-basis``
    records its seconds there, so its header differs whenever the timing does.
    """
    with np.load(old_path, allow_pickle=False) as old, np.load(new_path, allow_pickle=False) as new:
        names = sorted(set(old.files) | set(new.files))
        differ = [name for name in names if name not in old.files or name not in new.files
                  or old[name].dtype != new[name].dtype or old[name].shape != new[name].shape
                  or old[name].tobytes() != new[name].tobytes()]
    return len(names), len(names) - len(differ), differ


def _fmt(value) -> str:
    if isinstance(value, (bool, np.bool_, tuple)):
        return str(value)
    return f"{float(value):.3g}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--old", metavar="REF", help="also run the steps with the core of git revision REF and compare")
    parser.add_argument("--steps", nargs="+", choices=STEPS, default=list(STEPS))
    parser.add_argument("--keep", type=Path, help="write the artefacts into this folder instead of a temporary one")
    args = parser.parse_args()
    if "MATERIAL_APPEARANCE_DATA" not in os.environ and set(args.steps) & {"build-basis", "build-space"}:
        print("note: MATERIAL_APPEARANCE_DATA is unset; the upstream steps need it (or the user cache)", file=sys.stderr)

    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        roots = {"new": REPO}
        if args.old:
            roots["old"] = export_revision(args.old, Path(tmp) / "old")
        rows = []
        for step in args.steps:
            for variant, root in roots.items():
                out = folder / f"{step}-{variant}.npz"
                figures = run_step(root, step, out)
                rows.append((step, variant, figures))
                print(f"{step:<14} {variant:<4} wall {figures['wall_s']:7.1f} s   cpu {figures['cpu_s']:7.1f} s   "
                      f"peak RSS {figures['peak_rss_mib']:7.0f} MiB", flush=True)
        for step in args.steps:
            if step in ("build-basis", "build-space"):
                for variant, root in roots.items():
                    r2 = agreement_r2(root, folder / f"{step}-{variant}.npz")
                    print(f"{step:<14} {variant:<4} agreement R^2 " + " ".join(f"{r:.4f}" for r in r2))
            if args.old:
                print(f"{step}: largest differences, old against new")
                for name, value in compare(folder / f"{step}-old.npz", folder / f"{step}-new.npz").items():
                    print(f"    {name:<44} {_fmt(value)}")
                total, equal, differ = bitwise(folder / f"{step}-old.npz", folder / f"{step}-new.npz")
                print(f"    {'arrays equal bit for bit':<44} {equal} of {total}"
                      + (f" (differ: {', '.join(differ)})" if differ else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
