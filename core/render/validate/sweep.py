"""The validation's pipeline: :func:`validate` and its settings, files read back, parallel references, progress.

Per material and HDRI: the bake's lookup texture and the baseline's parameters are written, the renderer
renders both (in the background when it can), the references are computed meanwhile in one process per
core (:mod:`.quadrature`), the images are compared (:mod:`.scores`) and the report and contact sheets
written (:mod:`.report`).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .. import hdri
from .. import imagediff
from .. import reference as render_mod
from ...artifact import write_text_atomic
from ...errors import CoreError, UsageError
from ..hdri import find_hdri
from .cases import MaterialCase, select_materials
from ...forked import forked_map, worker_count
from .quadrature import reference_height, render_references
from .renderers import RENDERER_LABELS
from .report import _camera_dict, _principled_params, make_report, write_contact_sheet
from .scores import compare

#: ``kind`` of the job list handed to the Blender side (``addon/validate_scene.py``).
JOBS_KIND = "perceptual-materials-validation-jobs"
JOBS_VERSION = 1

#: Two contrasting bundled HDRIs: an overcast courtyard (broad sky, soft light, moderate range) and a
#: studio (a few bright softboxes on a near-black surround: sharp, high-contrast highlights).
DEFAULT_HDRIS = ("courtyard", "studio")
DEFAULT_RESOLUTION = 64


# --------------------------------------------------------------------------------------------------
# The pipeline


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)


def validate(
    cases: list[MaterialCase],
    hdris,
    out_dir: str | os.PathLike,
    *,
    resolution: int = DEFAULT_RESOLUTION,
    renderer,
    noise_materials: int = 2,
    sheet_rows: int = 12,
    thresholds: dict | None = None,
    log: Callable[[str], None] | None = None,
    extra: dict | None = None,
    reuse_renders: bool = False,
    reference_workers: int = 0,
) -> dict:
    """Render, compare and report: the bake and the Principled baseline of every case against its reference.

    ``hdris``: names or paths (:func:`find_hdri`). In ``out_dir``: ``luts/<material>.exr`` (the bakes'
    lookup textures, :func:`.lut.write_lut`), ``params/<material>.json`` (the baseline's parameters),
    ``reference/<hdri>/<material>.exr`` (numpy), ``renders/<hdri>/<material>.<bake|principled>.s<seed>.exr``
    (by ``renderer``: a :class:`CyclesRenderer` given its runner, or :class:`NumpyRenderer`), ``jobs.json``
    (every job), ``render_jobs.json`` (the jobs rendered by this run), ``contact_sheet_<hdri>.png`` and
    ``report.json`` (versioned: ``kind`` :data:`KIND`, ``format_version`` :data:`FORMAT_VERSION`). The
    camera is :class:`.render.Camera` at ``resolution`` x ``resolution`` for all three images.

    Every material is also checked for what is not the bake's fault: ``quadrature`` is the bake's numpy
    render (same quadrature as the reference) against its Cycles render, and for ``noise_materials``
    materials (spread over the list) a second seed of both Cycles renders gives the seed-to-seed
    difference (``noise``). Returns the report (a dict, as written).

    ``reuse_renders``: keep the renders of an earlier run in ``out_dir`` whose job is unchanged (same
    camera, HDRI file, the job's sample count, kind, seed and material, and the same Principled
    parameters or a lookup texture whose weights equal the new bake's), and render only the others:
    for re-running the references and comparisons without Cycles; a damaged ``jobs.json`` there stops
    the run before anything is written (:func:`read_jobs`).

    Parallel work: a renderer with ``start`` (:class:`CyclesRenderer`) renders in its subprocess while
    the references are computed here, in ``reference_workers`` processes (0: one per CPU core; the
    ``fork`` start method, else in this process). Progress lines with ETAs go to ``log``. Settings out
    of range (:func:`check_settings`) and an unwritable ``out_dir`` fail before any work.
    """
    from ...bake.lut import LutError, read_lut, write_lut

    log = _locked(log or (lambda message: None))
    check_settings(resolution=resolution, noise_materials=noise_materials,
                   samples=getattr(renderer, "samples", None), threads=getattr(renderer, "threads", None),
                   reference_workers=reference_workers,
                   baseline_samples=getattr(renderer, "baseline_samples", None))
    samples_for = getattr(renderer, "samples_for", None)
    sheet_samples = None if samples_for is None else (samples_for("bake"), samples_for("principled"))
    out = Path(out_dir).resolve()  # the renderer runs in another process, from another folder
    hdri_paths = {}
    for h in hdris:
        path = find_hdri(h)
        hdri_paths[path.stem] = str(path)
    # Read back before anything is written, so a damaged file stops the run with nothing changed.
    previous = read_jobs(out / "jobs.json") if reuse_renders and (out / "jobs.json").is_file() else None
    check_output_folder(out)
    for sub in ("luts", "params", "reference", "renders"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    camera = render_mod.Camera(int(resolution), int(resolution))
    timings = {}
    start_all = time.perf_counter()

    # 1. Lookup textures, baseline parameters and per-material quadrature levels.
    heights, lut_paths, same_bake = {}, {}, {}
    for case in cases:
        lut_paths[case.name] = out / "luts" / f"{_safe(case.name)}.exr"
        if reuse_renders and lut_paths[case.name].is_file():
            try:
                old = read_lut(lut_paths[case.name])
                same_bake[case.name] = (old.weights.shape == case.bake.weights.shape
                                        and np.array_equal(old.weights, case.bake.weights)
                                        and np.array_equal(old.roughness, case.bake.roughness))
            except LutError:
                same_bake[case.name] = False
        write_lut(lut_paths[case.name], case.bake)
        write_text_atomic(out / "params" / f"{_safe(case.name)}.json", json.dumps(_principled_params(case.principled)))
        heights[case.name] = reference_height(case.bake)

    # 2. Cycles (or the stand-in) renders the bake and the baseline.
    noisy = set(select_materials([c.name for c in cases], str(noise_materials))) if noise_materials > 0 else set()
    jobs = []
    for h in hdri_paths:
        (out / "renders" / h).mkdir(parents=True, exist_ok=True)
        for case in cases:
            for seed in (0, 1) if case.name in noisy else (0,):
                for kind in ("bake", "principled"):
                    job = {
                        "id": f"{h}/{case.name}/{kind}/s{seed}",
                        "hdri": h,
                        "material": case.name,
                        "kind": kind,
                        "seed": seed,
                        "out": str(out / "renders" / h / f"{_safe(case.name)}.{kind}.s{seed}.exr"),
                        "height": heights[case.name],  # the reference's quadrature level (NumpyRenderer)
                    }
                    if samples_for is not None:
                        job["samples"] = samples_for(kind)
                    if kind == "bake":
                        job["lut"] = str(lut_paths[case.name])
                    else:
                        job["params"] = _principled_params(case.principled)
                    jobs.append(job)
    manifest = {
        "kind": JOBS_KIND,
        "format_version": JOBS_VERSION,
        "camera": _camera_dict(camera),
        "hdris": hdri_paths,
        "samples": getattr(renderer, "samples", None),
        "jobs": jobs,
    }
    pending = [j for j in jobs if not _reusable(j, manifest, previous, same_bake)]
    write_text_atomic(out / "jobs.json", json.dumps(manifest, indent=1))  # every job, rendered now or reused
    progress = _Progress(log)
    start = time.perf_counter()
    run = None
    render_result = {}
    if pending:
        log(f"rendering {len(pending)} images with {getattr(renderer, 'name', 'a renderer')}"
            + (f" ({len(jobs) - len(pending)} reused)" if len(pending) < len(jobs) else ""))
        if hasattr(renderer, "start"):  # in the background, while the references are computed here
            run = renderer.start(dict(manifest, jobs=pending), out / "render_jobs.json",
                                 log=progress.relay("renders", len(pending)))
        else:
            render_result = renderer(dict(manifest, jobs=pending), out / "render_jobs.json")
            timings["render_seconds"] = round(time.perf_counter() - start, 1)
    else:
        log(f"reusing all {len(jobs)} renders")

    # 3. References (numpy): the tabulated BRDF and the bake on one set of nodes, one process per core.
    ref_start = time.perf_counter()
    envs = {h: hdri.read_exr(path) for h, path in hdri_paths.items()}
    # HDRIs of one size share the BRDF values: one task per material and group of such HDRIs.
    groups = {}
    for h, e in envs.items():
        groups.setdefault(e.shape, []).append(h)
    tasks = [(tuple(g), i) for g in groups.values() for i in range(len(cases))]
    mask, normals, _ = render_mod.trace(camera)
    refs, reference_cpu = {}, 0.0
    cost = {c.name: _reference_cost(heights[c.name]) for c in cases}
    progress.begin("references", len(tasks), sum(cost[cases[i].name] for _, i in tasks))
    for (group, i), images, cpu in _reference_results(cases, envs, camera, heights, tasks, reference_workers):
        name = cases[i].name
        for h, pair in zip(group, images):
            refs[h, name] = tuple(render_mod.Render(img, mask, normals) for img in pair)
            (out / "reference" / h).mkdir(parents=True, exist_ok=True)
            hdri.write_exr(out / "reference" / h / f"{_safe(name)}.exr", pair[0])
        reference_cpu += cpu
        progress.step("references", f"{name} under {', '.join(group)} (H {heights[name]}, {cpu:.1f} CPU s)",
                      weight=cost[name])
    timings["reference_seconds"] = round(time.perf_counter() - ref_start, 1)
    timings["reference_cpu_seconds"] = round(reference_cpu, 1)
    timings["reference_workers"] = worker_count(reference_workers, len(tasks))
    if run is not None:
        if progress.remaining("renders"):
            log("references done; waiting for the renders")
        render_result = run.result()
        timings["render_seconds"] = round(time.perf_counter() - start, 1)
        timings["render_cpu_seconds"] = render_result.get("cpu_seconds")
    timings.setdefault("render_seconds", 0.0)
    timings["renders"] = len(pending)
    timings["reused_renders"] = len(jobs) - len(pending)

    # 4. Comparisons.
    start = time.perf_counter()
    results, sheets = [], {}
    for h in hdri_paths:
        rows = []
        for case in cases:
            ref, baked_numpy = refs[h, case.name]
            images = {
                (kind, seed): hdri.read_exr(out / "renders" / h / f"{_safe(case.name)}.{kind}.s{seed}.exr")
                for kind in ("bake", "principled")
                for seed in ((0, 1) if case.name in noisy else (0,))
            }
            bake_stats, bake_de = compare(ref, images["bake", 0])
            base_stats, base_de = compare(ref, images["principled", 0])
            quad_stats, _ = compare(baked_numpy, images["bake", 0])
            entry = {
                "material": case.name,
                "hdri": h,
                "reference_height": heights[case.name],
                "bake": bake_stats,
                "baseline": base_stats,
                "quadrature": {k: quad_stats[k] for k in ("mean", "p95", "max", "radiance_ratio")},
            }
            if case.name in noisy:
                noise = {}
                for kind in ("bake", "principled"):
                    eroded = imagediff.erode(ref.mask, 1)
                    de = imagediff.ciede2000(images[kind, 0], images[kind, 1], eroded)
                    noise[kind] = {k: v for k, v in imagediff.summary(de, eroded).items() if k in ("mean", "p95", "max")}
                entry["noise"] = noise
            results.append(entry)
            rows.append((case.name, ref, images["bake", 0], images["principled", 0], bake_de, base_de,
                         bake_stats["mean"], base_stats["mean"]))
            log(f"{h:>10} {case.name:<28} dE bake {bake_stats['mean']:5.2f}  Principled {base_stats['mean']:5.2f}"
                f"  (quadrature {quad_stats['mean']:.2f}, H {heights[case.name]})")
        sheets[h] = write_contact_sheet(rows, out / f"contact_sheet_{_safe(h)}.png", h, max_rows=sheet_rows,
                                        renderer=RENDERER_LABELS.get(getattr(renderer, "name", ""), "renderer"),
                                        samples=sheet_samples)
    timings["compare_seconds"] = round(time.perf_counter() - start, 1)
    timings["total_seconds"] = round(time.perf_counter() - start_all, 1)

    report = make_report(cases, results, hdri_paths, camera, renderer, render_result, timings, sheets,
                         thresholds=thresholds, extra=extra)
    write_text_atomic(out / "report.json", json.dumps(report, indent=1, allow_nan=True))
    return report


# --------------------------------------------------------------------------------------------------
# The pipeline's helpers: settings, files read back, parallel references, progress


#: Largest image side validate accepts: references cost ~pixels x 5,000 BRDF evaluations (a 512 x 512
#: sweep would take days), and Cycles' time grows the same way.
MAX_RESOLUTION = 1024
MAX_SAMPLES = 1 << 16
#: Largest jobs file read back (``--reuse-renders``); the full sweep's is ~0.3 MB.
MAX_JOBS_BYTES = 64 << 20


def check_settings(*, resolution=DEFAULT_RESOLUTION, noise_materials=0, samples=None, threads=None,
                   reference_workers=None, baseline_samples=None) -> None:
    """Refuse out-of-range settings in one line (:class:`.errors.UsageError`) before any work starts."""

    def need(name, value, lo, hi):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= int(value) <= hi:
            raise UsageError(f"{name} must be an integer from {lo} to {hi}, got {value!r}")

    need("--resolution", resolution, 1, MAX_RESOLUTION)
    need("--noise-materials", noise_materials, 0, 10_000)
    if samples is not None:
        need("--samples", samples, 1, MAX_SAMPLES)
    if baseline_samples is not None:
        need("--baseline-samples", baseline_samples, 1, MAX_SAMPLES)
    if threads is not None:
        need("--threads", threads, 0, 1024)
    if reference_workers is not None:
        need("--reference-workers", reference_workers, 0, 1024)


def check_output_folder(out: Path) -> None:
    """Create ``out`` if needed and check that a file can be written there; one-line :class:`.errors.CoreError`.

    Run before any long step, so an unwritable folder fails at once rather than after the renders.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CoreError(f"--out {out} exists and is not a folder; give a folder path")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test.", suffix=".tmp", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise CoreError(f"cannot write to the output folder {out}: {exc.strerror or exc}; "
                        "give a writable --out") from None


def read_jobs(path: Path) -> dict:
    """An earlier run's jobs file (:data:`JOBS_KIND`), checked; :class:`.errors.CoreError` in one line.

    Checked: a regular file of at most :data:`MAX_JOBS_BYTES`, JSON (any nesting depth is caught), the
    kind and version, and the structure :func:`_reusable` reads (``camera``, ``hdris`` objects and
    ``jobs`` a list of objects).
    """
    path = Path(path)
    fix = "delete it or run without --reuse-renders"
    if not path.is_file():
        raise CoreError(f"{path} is not a regular file; {fix}")
    size = path.stat().st_size
    if size > MAX_JOBS_BYTES:
        raise CoreError(f"{path} is {size} bytes, more than a jobs file's {MAX_JOBS_BYTES}; {fix}")
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise CoreError(f"{path} is not valid JSON ({str(exc).splitlines()[0]}); {fix}") from None
    except RecursionError:
        raise CoreError(f"{path} is nested too deeply to be a jobs file; {fix}") from None
    if not isinstance(data, dict) or data.get("kind") != JOBS_KIND:
        raise CoreError(f"{path} is not a {JOBS_KIND} file; {fix}")
    if data.get("format_version") != JOBS_VERSION:
        raise CoreError(f"{path} has format version {data.get('format_version')!r}, not {JOBS_VERSION}; {fix}")
    if not (isinstance(data.get("camera"), dict) and isinstance(data.get("hdris"), dict)
            and isinstance(data.get("jobs"), list) and all(isinstance(j, dict) for j in data["jobs"])):
        raise CoreError(f"{path} lacks the camera, hdris or jobs of a jobs file (wrong structure); {fix}")
    return data


def _locked(log: Callable[[str], None]) -> Callable[[str], None]:
    """``log`` made safe to call from the Cycles reader thread and the main thread at once."""
    lock = threading.Lock()

    def locked(message: str) -> None:
        with lock:
            log(message)

    return locked


def _clock(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}" if seconds >= 3600 \
        else f"{seconds // 60}:{seconds % 60:02d}"


class _Progress:
    """Progress lines with an ETA per stream (renders, references) and for the whole, on ``log`` (stderr).

    Each stream's ETA is its elapsed time over the work done times the work left, work being the items
    or, where given, their estimated costs (``weight``); the streams run at once, so the whole finishes
    with the slowest: ``all`` is the largest stream ETA.
    """

    def __init__(self, log):
        self.log = log
        self.streams = {}
        self.lock = threading.Lock()

    def begin(self, name: str, total: int, total_weight: float | None = None) -> None:
        with self.lock:
            # start, items done, items, work done, work
            self.streams.setdefault(name, [time.perf_counter(), 0, int(total), 0.0,
                                           float(total if total_weight is None else total_weight)])

    def remaining(self, name: str) -> int:
        s = self.streams.get(name)
        return 0 if s is None else s[2] - s[1]

    def _eta(self, s) -> float:
        start, _, _, work_done, work = s
        return (time.perf_counter() - start) / work_done * max(work - work_done, 0.0) if work_done else float("inf")

    def step(self, name: str, message: str, done: int | None = None, weight: float = 1.0) -> None:
        with self.lock:
            s = self.streams[name]
            before = s[1]
            s[1] = s[1] + 1 if done is None else int(done)
            s[3] += weight * (s[1] - before)
            etas = [self._eta(v) for v in self.streams.values() if v[1] < v[2]]
            overall = max(etas) if etas else 0.0
            line = (f"{name} [{s[1]}/{s[2]}] {message}; elapsed {_clock(time.perf_counter() - s[0])}, "
                    f"ETA {_clock(self._eta(s)) if s[1] else '?'}"
                    f" (all: {_clock(overall) if np.isfinite(overall) else '?'})")
        self.log(line)

    def relay(self, name: str, total: int):
        """A log callback for the renderer: its ``[k/n] ...`` lines become progress steps of ``name``."""
        self.begin(name, total)

        def relay(message: str) -> None:
            head, _, rest = message.partition("] ")
            if head.startswith("[") and "/" in head and head[1:].split("/")[0].isdigit():
                self.step(name, rest, done=int(head[1:].split("/")[0]))
            else:
                self.log(message)

        return relay


def _reference_cost(height: int) -> float:
    """Relative cost of a reference at ``height`` rows, for the ETA: each level adds ~0.5 of the base's.

    Measured (64 x 64, both HDRIs, two shared cores): ~2.4 CPU s at 64 rows, ~5.1 at 256, ~8.7 at 2048.
    """
    return 1.0 + 0.5 * max(math.log2(max(int(height), 64) / 64), 0.0)


#: What the forked reference workers inherit (set just before the pool starts, cleared after).
_WORKER_STATE: dict = {}


def _reference_task(task):
    """One material's references under a group of HDRIs of one size.

    Returns ``(task, images, CPU seconds of this process)``: per HDRI of the group, the (reference, bake)
    float32 images.
    """
    s = _WORKER_STATE
    group, i = task
    case = s["cases"][i]
    t0 = time.process_time()
    per_env = render_references([case.brdf, case.bake.evaluate], [s["envs"][h] for h in group], s["camera"],
                                finest_height=s["heights"][case.name])
    return task, tuple(tuple(r.image for r in renders) for renders in per_env), time.process_time() - t0


def _reference_results(cases, envs, camera, heights, tasks, workers):
    """Yield ``((hdris, case index), per HDRI (reference image, bake image), CPU seconds)`` for every task.

    In :func:`core.forked.forked_map`'s worker processes, which inherit the cases (MERL tables are not
    re-sent), the largest levels first, so that no long task starts last. The results do not depend on
    the order or the process (each image is computed alone, by the same code).
    """
    order = sorted(tasks, key=lambda t: -heights[cases[t[1]].name])
    yield from forked_map(_reference_task, order, workers, _WORKER_STATE,
                          cases=cases, envs=envs, camera=camera, heights=heights)


def _reusable(job: dict, manifest: dict, previous: dict | None, same_bake: dict) -> bool:
    """Whether an earlier run's render of ``job`` (see :func:`validate`'s ``reuse_renders``) can stand."""
    if not previous or not Path(job["out"]).is_file():
        return False
    if previous.get("camera") != manifest["camera"]:
        return False
    if (previous.get("hdris") or {}).get(job["hdri"]) != manifest["hdris"][job["hdri"]]:
        return False
    before = next((j for j in previous.get("jobs", []) if j.get("out") == job["out"]), None)
    if before is None or any(before.get(k) != job.get(k) for k in ("kind", "seed", "material", "hdri", "params")):
        return False
    if _job_samples(before, previous) != _job_samples(job, manifest):
        return False
    return job["kind"] != "bake" or bool(same_bake.get(job["material"]))


def _job_samples(job: dict, manifest: dict):
    """The samples per pixel a job renders at: its own, else the list's (all a list's jobs before jobs
    carried their own count, as ``render_jobs`` of ``addon/validate_scene.py`` reads them)."""
    return job.get("samples", manifest.get("samples"))
