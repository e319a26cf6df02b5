#!/usr/bin/env python3
"""Set up the project's environments (if needed) and run its main job or its tests.

    python3 tools/run.py demo [ARGS...]   # Fig. 1 in Blender on the embedded default, no network needed
    python3 tools/run.py test [PYTEST ARGS...]

``demo`` runs ``tools/demo_blender.py`` (see its ``--help``) with the project's Python, whose ``bpy``
wheel is Blender 5.0; outputs go to ``out/demo/``.

``test`` runs pytest twice, side by side: the whole suite in ``.venv`` (Blender 5.0.1), and the
Blender tests (``-m blender``) again in ``.venv45`` (Blender 4.5 LTS), the oldest Blender the manifest
supports, so the add-on is checked against both APIs. ``PM_BLENDER45=0`` skips the second pass,
``PM_SEQUENTIAL=1`` runs it after the first. The exit code is non-zero when either pass fails.

Both virtual environments live beside this checkout and are (re)built when the dependency list in
``pyproject.toml`` changes: ``.venv`` gets the dependencies plus the ``test`` extra, ``.venv45`` the
same with the ``blender45`` extra's bpy instead of the ``test`` extra's. Only the standard library is
used here, so a bare Python 3.11 works.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import time
import tomllib
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VENV = ROOT / ".venv"
VENV45 = ROOT / ".venv45"


def _requirements(blender: str) -> list[str]:
    """Pinned ranges for one environment: ``blender`` is ``"5.0"`` (the ``test`` extra) or ``"4.5"``."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    if blender == "5.0":
        return list(project["dependencies"]) + list(extras["test"])
    # The test extra minus its bpy pin, plus the 4.5 LTS wheel.
    test = [r for r in extras["test"] if not r.replace(" ", "").lower().startswith("bpy")]
    return list(project["dependencies"]) + test + list(extras["blender45"])


def _python(env: Path) -> Path:
    return env / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def ensure_environment(env: Path = VENV, blender: str = "5.0") -> Path:
    """Create or refresh ``env`` with the pinned dependency ranges; return its Python."""
    requirements = _requirements(blender)
    stamp = env / ".requirements.sha256"
    digest = hashlib.sha256("\n".join(requirements).encode()).hexdigest()
    if _python(env).exists() and stamp.exists() and stamp.read_text() == digest:
        return _python(env)
    if sys.version_info[:2] != (3, 11):
        sys.exit(f"error: Python 3.11 is required (the bpy wheels are built for it); this is {sys.version.split()[0]}")
    print(f"setting up {env} ({len(requirements)} packages) ...", file=sys.stderr, flush=True)
    if not _python(env).exists():
        venv.create(env, with_pip=True)
    subprocess.run([_python(env), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", *requirements],
                   check=True)
    stamp.write_text(digest)
    return _python(env)


def _pytest(python: Path, args: list[str], label: str, log: Path | None = None) -> subprocess.Popen:
    """Start one pytest pass; its output goes to the terminal, or to ``log`` when given."""
    print(f"==> {label}: {python.relative_to(ROOT)} -m pytest {' '.join(args)}", file=sys.stderr, flush=True)
    out = None if log is None else log.open("wb")
    try:
        return subprocess.Popen([python, "-m", "pytest", *args], cwd=ROOT, stdout=out, stderr=subprocess.STDOUT if out else None)
    finally:
        if out is not None:
            out.close()  # the child holds its own descriptor


def _finish(proc: subprocess.Popen, label: str, started: float, log: Path | None = None) -> int:
    """Wait for a pass, replay its log (when it had one) and report its exit code and wall time."""
    code = proc.wait()
    if log is not None:
        sys.stdout.flush()
        sys.stdout.buffer.write(log.read_bytes())
        sys.stdout.flush()
        log.unlink()
    print(f"==> {label}: exit code {code} in {time.perf_counter() - started:.0f} s", file=sys.stderr, flush=True)
    return code


def run_tests(rest: list[str]) -> int:
    """The whole suite on Blender 5.0 and the Blender tests again on 4.5 LTS, side by side.

    The two passes are separate processes with separate environments and temporary folders, so they run
    at the same time (``PM_SEQUENTIAL=1`` runs them one after the other): most tests are single-threaded,
    and on CI's two cores the 4.5 pass then costs little wall time beside the 5.0 one. The 4.5 pass's
    output is held in a log and printed when the 5.0 pass is done, so the two never interleave.
    """
    python50 = ensure_environment(VENV, "5.0")
    blender45 = os.environ.get("PM_BLENDER45", "1") != "0"
    python45 = ensure_environment(VENV45, "4.5") if blender45 else None
    sequential = os.environ.get("PM_SEQUENTIAL", "0") == "1"
    # `-m blender` goes last: it keeps the caller's paths and -k, and replaces any -m they gave.
    args45 = [*(rest or ["tests/"]), "-m", "blender"]
    label50, label45 = "Blender 5.0, all tests", "Blender 4.5 LTS, -m blender"
    log45 = ROOT / ".pytest-blender45.log"
    started = time.perf_counter()
    proc45 = _pytest(python45, args45, label45, log45) if blender45 and not sequential else None
    code = _finish(_pytest(python50, rest, label50), label50, started)
    if not blender45:
        return code
    if proc45 is None:
        started = time.perf_counter()
        code45 = _finish(_pytest(python45, args45, label45), label45, started)
    else:
        code45 = _finish(proc45, label45, started, log45)
    if code45 == 5:  # pytest's "no tests collected": the caller selected no Blender test
        code45 = 0
    return code or code45


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("demo", "test"):
        print(__doc__, file=sys.stderr)
        return 2
    command, rest = argv[0], argv[1:]
    if command == "demo":
        python = ensure_environment(VENV, "5.0")
        return subprocess.run([python, str(ROOT / "tools" / "demo_blender.py"), *rest], cwd=ROOT).returncode
    return run_tests(rest)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
