"""Renderers of the bake and the baseline: Cycles in a subprocess, or a numpy stand-in.

Cycles is driven in a subprocess, by the runner :class:`CyclesRenderer` is given (``python -m core
validate`` gives it the bpy wheel's Python and ``tools/validate_blender.py``): this module never imports
bpy and names no script of its own. :class:`NumpyRenderer` renders the same jobs by the reference's
quadrature, for tests and dry runs without Blender.
"""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from .. import hdri
from .. import reference as render_mod
from ...artifact import atomic_path, write_text_atomic
from ...bake.lobes import principled_brdf
from ...errors import CoreError, UsageError
from .cases import MaterialCase
from .quadrature import render_reference

#: Cycles samples per pixel of the bake's renders. At 64 x 64 the seed-to-seed mean CIEDE2000 is ~0.2-0.5
#: at 512 spp (see the report's ``noise``), well below the thresholds; a render then takes ~2 s on two cores.
DEFAULT_SAMPLES = 512
#: Samples per pixel of the Principled baseline's renders. Its error is 2-13 CIEDE2000, so a quarter of
#: the bake's samples (seed-to-seed noise ~0.75 instead of ~0.3, measured in the report's ``noise``)
#: changes its score little (4 renders measured both ways moved 0.00-0.11, at most 2.28 -> 2.39), at a
#: quarter of the cost: at 512 spp the baseline took 42 % of Cycles' time.
DEFAULT_BASELINE_SAMPLES = 128


# --------------------------------------------------------------------------------------------------
# Renderers of the bake and the baseline


class RenderError(CoreError, RuntimeError):
    """Rendering the bake or the baseline failed (Blender missing or crashed, a timeout, a bad result)."""


class _CyclesRun:
    """A Cycles subprocess rendering a job list, read by a thread so the caller can work meanwhile.

    :meth:`result` waits for it and returns the Blender side's result dict, or raises
    :class:`RenderError` (one line; Blender's output goes to ``blender.log`` beside the jobs file).
    """

    def __init__(self, renderer: "CyclesRenderer", manifest: dict, jobs_path: Path, log=None):
        self.renderer = renderer
        self.log = log
        self.jobs_path = Path(jobs_path)
        self.log_path = self.jobs_path.with_name("blender.log")
        self.result_data = None
        self.error = None
        self.cpu_seconds = None
        self.total = len(manifest.get("jobs", []))
        self.root = tempfile.TemporaryDirectory(prefix="pm-validate-blender-")
        env = dict(os.environ)
        for var, sub in (("BLENDER_USER_RESOURCES", "resources"), ("BLENDER_USER_CONFIG", "config"),
                         ("BLENDER_USER_SCRIPTS", "scripts"), ("BLENDER_USER_EXTENSIONS", "extensions"),
                         ("BLENDER_USER_DATAFILES", "datafiles"), ("XDG_CACHE_HOME", "cache")):
            env[var] = str(Path(self.root.name) / sub)
            Path(env[var]).mkdir(parents=True, exist_ok=True)
        self.proc = subprocess.Popen(
            [*renderer.runner, str(self.jobs_path)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, env=env, cwd=self.root.name,
        )
        self.fired = threading.Event()
        # A timer, not a check per line: a hung Blender prints nothing.
        self.timer = threading.Timer(renderer.timeout, self._stop)
        self.timer.start()
        self.thread = threading.Thread(target=self._read, name="cycles-reader", daemon=True)
        self.thread.start()

    def _stop(self):
        self.fired.set()
        self.proc.kill()

    def _read(self):
        proc, log = self.proc, self.log
        try:
            with atomic_path(self.log_path) as tmp, open(tmp, "w", encoding="utf-8") as blender_log:
                for line in proc.stdout:  # Blender's own messages interleave: they go to the log
                    if line.startswith(RESULT_MARKER):
                        try:
                            data = json.loads(line[len(RESULT_MARKER):])
                        except (ValueError, RecursionError):
                            data = None
                        self.result_data = data if isinstance(data, dict) else {"error": "a malformed result line"}
                    elif line.startswith(PROGRESS_MARKER):
                        if log:
                            log(line[len(PROGRESS_MARKER):].rstrip())
                    else:
                        blender_log.write(line)
                if hasattr(os, "wait4"):  # the subprocess's own CPU time, for the report
                    _, status, usage = os.wait4(proc.pid, 0)
                    proc.returncode = os.waitstatus_to_exitcode(status)
                    self.cpu_seconds = round(usage.ru_utime + usage.ru_stime, 1)
                else:
                    proc.wait()
        except Exception as exc:  # reported by result(), in the caller's thread
            self.error = exc
        finally:
            self.timer.cancel()
            if proc.poll() is None:
                proc.kill()
                proc.wait()

    def result(self) -> dict:
        """Wait for the subprocess; its result dict (``timings``, ``n_renders``, ``blender``, ``cpu_seconds``)."""
        self.thread.join()
        self.root.cleanup()
        if self.fired.is_set():
            raise RenderError(f"Cycles rendering was stopped after {self.renderer.timeout:.0f} s (timeout); "
                              f"Blender's output is in {self.log_path}")
        if self.error is not None:
            raise RenderError(f"reading the Cycles subprocess failed: {self.error}")
        result = self.result_data
        if not isinstance(result, dict) or result.get("error"):
            detail = str((result or {}).get("error") or "no result line").strip().splitlines() or ["?"]
            script = Path(self.renderer.runner[-1]).name  # the Blender side's script, by the last argument
            raise RenderError(f"{script} failed (exit code {self.proc.returncode}): {detail[-1]}; "
                              f"Blender's output is in {self.log_path}")
        return dict(result, cpu_seconds=self.cpu_seconds)


class CyclesRenderer:
    """Renders jobs with Cycles by running the Blender-side ``runner`` in a subprocess.

    ``runner``: the command that renders a job list, as a sequence of arguments to which the jobs file's
    path is appended: a Python that has the bpy wheel and the script it runs (``python -m core validate``
    gives ``(sys.executable, "<repository>/tools/validate_blender.py")``). The runner prints progress and
    result lines prefixed :data:`PROGRESS_MARKER` and :data:`RESULT_MARKER`. ``samples`` per pixel (no
    adaptive sampling, no denoising), ``threads`` (0: all cores), ``timeout`` in seconds for the whole
    subprocess. :meth:`start` writes the job list (see :func:`validate`) to ``jobs_path`` and runs
    ``runner JOBS.json`` in the background (it writes one 32-bit float EXR per job); calling the renderer
    waits for the result. ``baseline_samples``: samples per pixel of the Principled baseline's jobs
    (default: ``samples``); every job carries its own count (:meth:`samples_for`). Blender's user folders
    are redirected to a temporary folder, so no user preference or add-on changes what is rendered.
    """

    name = "cycles"

    def __init__(self, samples: int = DEFAULT_SAMPLES, threads: int = 0, timeout: float = 6 * 3600, log=None, *,
                 runner: Sequence[str | os.PathLike], baseline_samples: int | None = None):
        self.samples = int(samples)
        self.baseline_samples = self.samples if baseline_samples is None else int(baseline_samples)
        self.threads = int(threads)
        self.timeout = float(timeout)
        self.log = log
        self.runner = tuple(os.fspath(part) for part in runner)
        if not self.runner:
            raise UsageError("CyclesRenderer needs a runner: the bpy Python and the script that renders a job list")

    def samples_for(self, kind: str) -> int:
        """Samples per pixel of a job of ``kind`` ("bake" or "principled")."""
        return self.baseline_samples if kind == "principled" else self.samples

    def start(self, manifest: dict, jobs_path: Path, log=None) -> _CyclesRun:
        """Write the jobs file and start rendering; returns a handle whose ``result()`` waits.

        ``log``: where the Blender side's progress lines go (default: the renderer's ``log``).
        """
        manifest = dict(manifest, samples=self.samples, threads=self.threads)
        write_text_atomic(jobs_path, json.dumps(manifest, indent=1))
        return _CyclesRun(self, manifest, jobs_path, log if log is not None else self.log)

    def __call__(self, manifest: dict, jobs_path: Path) -> dict:
        """Render every job of ``manifest`` (written to ``jobs_path``); return the Blender side's result."""
        return self.start(manifest, jobs_path).result()


#: How the contact sheets name the renderers.
RENDERER_LABELS = {"cycles": "Cycles", "numpy": "numpy stand-in"}
#: Line prefixes of the Blender side's output (the runner's; see :class:`CyclesRenderer`).
RESULT_MARKER = "@@VALIDATE_RESULT@@ "
PROGRESS_MARKER = "@@VALIDATE_PROGRESS@@ "


class NumpyRenderer:
    """A noise-free stand-in for Cycles: renders the bake and the Principled model with :func:`render_reference`.

    What Cycles would render if it integrated exactly: :meth:`.bake.Bake.evaluate` (the node group's
    BRDF) and :func:`.bake.principled_brdf` (the baseline's model, an approximation of Blender's
    Principled BSDF). For tests and dry runs of the pipeline without bpy; it validates nothing about
    Blender. Each job is rendered at its ``height`` (the reference's quadrature level; default 512).
    """

    name = "numpy"

    def __init__(self, cases: list[MaterialCase]):
        self.cases = {c.name: c for c in cases}

    def __call__(self, manifest: dict, jobs_path: Path) -> dict:
        """Render every job of ``manifest`` to its EXR; ``jobs_path`` is written for the record."""
        write_text_atomic(jobs_path, json.dumps(manifest, indent=1))
        camera = render_mod.Camera(**manifest["camera"])
        envs = {name: hdri.read_exr(path) for name, path in manifest["hdris"].items()}
        start = time.perf_counter()
        for job in manifest["jobs"]:
            case = self.cases[job["material"]]
            if job["kind"] == "bake":
                brdf = case.bake.evaluate
            else:
                params = job["params"]
                brdf = lambda wi, wo, p=params: principled_brdf(p, wi, wo)  # noqa: E731
            img = render_reference(brdf, envs[job["hdri"]], camera, finest_height=int(job.get("height", 512)))
            hdri.write_exr(job["out"], img.image)
        return {"renderer": "numpy", "timings": {"total": time.perf_counter() - start}}
