# SPDX-License-Identifier: GPL-3.0-or-later
"""Control spaces loaded in this Blender session, where they live on disk, and background jobs.

A control space is a ~40 MB file that takes a second or two to load (and the built-in one about a
minute to build the first time), so loaded spaces are cached here, keyed by their resolved path,
together with the :class:`core.bake.lobes.CoefficientBaker` that live editing needs.

Where spaces live: the built-in one under
``bpy.utils.extension_path_user(<extension>, path="spaces")`` (named by the code and predictor
versions it depends on, see :func:`core.space.build.default_space_path`), the human-rated one beside it
as ``human-space.npz``; a space from a file is used where it is.

Jobs: slow work (building the built-in space, downloading the public data and building the
human-rated space, loading a space) runs in a :class:`threading.Thread` that never touches ``bpy``.
A ``bpy.app.timers`` callback (:func:`poll`) checks them a few times a second, redraws the panels so
their progress bars move, and runs each finished job's ``on_done`` on the main thread, where Blender
data may be changed. Without an event loop (background mode, tests) :func:`wait` does the same.
"""

from __future__ import annotations

import json
import os
import threading
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from ..core.artifact import ArtifactError
from ..core.errors import CoreError
from ..core.space.control import KIND as SPACE_KIND
from ..core.space.control import ControlSpace, outdated_space
from . import guard

#: The extension's package (``bl_ext.<repo>.<id>``): this module is ``<package>.addon.session``.
_PACKAGE = __package__.rpartition(".")[0]
HUMAN_SPACE_FILE = "human-space.npz"
_POLL_S = 0.2
#: Where Blender's network switch is, named the same way in every message.
ONLINE_ACCESS = "Preferences > System > Network > Allow Online Access"
#: What a control-space file is, in a user's words (for messages about a wrong file).
SPACE_FILE_EXPECTED = ("a control space: a .npz file written by `python -m core build-space` or saved by this "
                       "add-on")


class SpaceError(CoreError):
    """A control space is missing or unreadable; the message says which and what to do."""


# ------------------------------------------------------------------------------------------------
# Locations


def user_dir(*parts: str) -> Path:
    """A per-user folder of the extension (created if missing), e.g. ``user_dir("presets")``.

    ``bpy.utils.extension_path_user`` only accepts an extension's package; when the add-on is loaded
    another way (a script importing the source tree) a folder in Blender's user config is used.
    """
    sub = os.path.join(*parts) if parts else ""
    try:
        path = bpy.utils.extension_path_user(_PACKAGE, path=sub, create=True)
    except ValueError:
        path = os.path.join(bpy.utils.user_resource('CONFIG'), "perceptual_materials", sub)
        os.makedirs(path, exist_ok=True)
    return Path(path)


_builtin_path: Path | None = None


def builtin_space_path() -> Path:
    """Where the built-in (predicted) space is cached; it may not exist yet.

    Computed once per session: the name hashes the predictor's coefficients file, and panels ask
    for it on every redraw.
    """
    global _builtin_path
    if _builtin_path is None:
        from ..core.space.build import default_space_path

        _builtin_path = default_space_path(user_dir("spaces"))
    return _builtin_path


def human_space_path() -> Path:
    """Where the human-rated space is stored once built; it may not exist yet."""
    return user_dir("spaces") / HUMAN_SPACE_FILE


def space_file(props) -> Path | None:
    """The file of the space a material's ``perceptual`` properties name, or None when none is chosen."""
    if props.space_kind == 'BUILTIN':
        return builtin_space_path()
    if props.space_kind == 'HUMAN':
        return human_space_path()
    if props.space_kind == 'FILE' and props.space_path:
        return Path(bpy.path.abspath(props.space_path))
    return None


# ------------------------------------------------------------------------------------------------
# Loaded spaces


@dataclass
class LoadedSpace:
    """A control space ready for live editing: the space, its baker, its file and fingerprint."""

    space: ControlSpace
    baker: object  # core.bake.lobes.CoefficientBaker
    path: Path
    fingerprint: str


_cache: dict[str, LoadedSpace] = {}
_load_lock = threading.Lock()  # a background load and a synchronous one must not both read the file


def _key(path) -> str:
    return os.path.normcase(os.path.realpath(os.fspath(path)))


def cached(path) -> LoadedSpace | None:
    """The loaded space of ``path`` if it is in the cache (no file access beyond resolving the path)."""
    return None if path is None else _cache.get(_key(path))


def load(path) -> LoadedSpace:
    """The space in ``path``, loaded (and its baker prepared) on first use; raises :class:`SpaceError`.

    Thread-safe, and called from job threads: it touches no ``bpy`` data.
    """
    from ..core.bake.lobes import CoefficientBaker

    path = Path(path)
    key = _key(path)
    with _load_lock:
        if key in _cache:
            return _cache[key]
        if not path.is_file():
            what = "is not a file" if path.exists() else "not found"
            raise SpaceError(f"control space file {what}: {path}; expected {SPACE_FILE_EXPECTED}")
        if not _is_zip(path):
            raise SpaceError(f"cannot read the control space {path.name}: it is not {SPACE_FILE_EXPECTED}")
        try:
            space = ControlSpace.load(path)
        except (ArtifactError, OSError, ValueError, KeyError) as exc:
            detail = guard.message(exc).removeprefix(f"{path}: ")
            raise SpaceError(f"cannot read the control space {path.name}: {detail}") from exc
        except MemoryError as exc:
            raise SpaceError(f"cannot read the control space {path.name}: not enough memory") from exc
        loaded = LoadedSpace(space, CoefficientBaker(space.basis), path, space.fingerprint())
        _cache[key] = loaded
        return loaded


def _is_zip(path: Path) -> bool:
    """Whether ``path`` starts like a zip archive (every .npz does); False when it cannot be read."""
    try:
        with open(path, "rb") as f:
            return f.read(4) in (b"PK\x03\x04", b"PK\x05\x06")
    except OSError:
        return False


#: Largest header member read by :func:`peek`: a space's header is a few hundred KB at most.
_MAX_HEADER_BYTES = 16 << 20


def peek(path) -> dict:
    """Label and score kind of the space in ``path`` from its header alone (no arrays are read).

    Returns ``{"label": str, "scores": "human" | "predicted" | "?", "error": str | None, "outdated": bool}``
    (``outdated``: :func:`~core.space.control.outdated_space`); a file that is not a control
    space gives its reason in ``error`` instead of raising. Cheap enough to
    list spaces in the preferences: one small zip member.
    """
    path = Path(path)
    if not path.is_file():
        return {"label": path.name, "scores": "?", "error": "not found" if not path.exists() else "not a file"}
    if not _is_zip(path):
        return {"label": path.name, "scores": "?", "error": f"not {SPACE_FILE_EXPECTED}"}
    try:
        with zipfile.ZipFile(path) as archive:
            info = archive.getinfo("__header__.npy")
            if info.file_size > _MAX_HEADER_BYTES:
                raise ValueError("its header is implausibly large")
            with archive.open(info) as f:
                raw = np.lib.format.read_array(f, allow_pickle=False)
        header = json.loads(raw.tobytes().decode("utf-8"))
        provenance = header["meta"]["provenance"]
        scores = provenance.get("scores", "?")
        name = str(provenance.get("name", path.stem))
    except (KeyError, OSError, ValueError, TypeError, zipfile.BadZipFile, UnicodeDecodeError, AttributeError) as exc:
        return {"label": path.name, "scores": "?", "error": f"not a readable control space ({guard.message(exc)})"}
    if header.get("kind") != SPACE_KIND:
        return {"label": path.name, "scores": "?", "error": f"holds a {header.get('kind')!r}, not a control space"}
    return {"label": name, "scores": scores if scores in ("human", "predicted") else "?", "error": None,
            "outdated": outdated_space(provenance)}


def add(space: ControlSpace, path) -> LoadedSpace:
    """Put an already built ``space`` (saved at ``path``) into the cache and return it."""
    from ..core.bake.lobes import CoefficientBaker

    loaded = LoadedSpace(space, CoefficientBaker(space.basis), Path(path), space.fingerprint())
    with _load_lock:
        _cache[_key(path)] = loaded
    return loaded


def for_material(props) -> LoadedSpace:
    """The loaded space a material's properties name (loading it now if needed); raises :class:`SpaceError`."""
    path = space_file(props)
    if path is None:
        raise SpaceError("no control space chosen for this material")
    loaded = cached(path)
    if loaded is not None:
        return loaded
    if props.space_kind == 'BUILTIN' and not path.is_file():
        raise SpaceError("the built-in space is not built yet: click 'Built-in Space' to build it")
    if props.space_kind == 'HUMAN' and not path.is_file():
        raise SpaceError("the human-rated space is not available: click 'Human-Rated Space' to get it")
    return load(path)


def clear() -> None:
    """Forget every loaded space (they are loaded again on demand)."""
    with _load_lock:
        _cache.clear()


# ------------------------------------------------------------------------------------------------
# The spaces known to the add-on (listed in its preferences)


def preferences():
    """The add-on's preferences (:class:`.preferences.PerceptualPreferences`), or None when not enabled."""
    addon = bpy.context.preferences.addons.get(_PACKAGE)
    return getattr(addon, "preferences", None) if addon is not None else None


def remember(path) -> None:
    """Add a space file to the list in the preferences (once per resolved path); no-op without them."""
    prefs = preferences()
    if prefs is None or path is None:
        return
    key = _key(path)
    if key in {_key(bpy.path.abspath(f.path)) for f in prefs.space_files} or key in (
            _key(builtin_space_path()), _key(human_space_path())):
        return
    prefs.space_files.add().path = str(path)


def forget(path) -> int:
    """Remove ``path`` from the preferences' list of space files; returns how many entries went."""
    prefs = preferences()
    if prefs is None:
        return 0
    key = _key(path)
    doomed = [i for i, f in enumerate(prefs.space_files) if _key(bpy.path.abspath(f.path)) == key]
    for i in reversed(doomed):
        prefs.space_files.remove(i)
    return len(doomed)


@dataclass
class KnownSpace:
    """One entry of the list of spaces: where it is, what it is, and whether it can be used now."""

    kind: str  # 'BUILTIN', 'HUMAN' or 'FILE' (the material's space_kind when chosen)
    path: Path
    label: str  # the space's name
    scores: str  # "human" (rated by people), "predicted" or "?" (unreadable)
    state: str  # "loaded", "on disk", or why it cannot be used yet
    note: str = ""  # what to know before using it (e.g. built by an earlier version), or ""

    @property
    def rated(self) -> str:
        """Rated or predicted, in words."""
        return {"human": "rated by people", "predicted": "predicted by a model"}.get(self.scores, "unknown")


_peeked: dict[tuple, dict] = {}


def _peek_cached(path: Path) -> dict:
    try:
        stat = path.stat()
        key = (_key(path), stat.st_mtime_ns, stat.st_size)
    except OSError:
        return peek(path)
    if key not in _peeked:
        _peeked[key] = peek(path)
    return _peeked[key]


def _describe(kind: str, path: Path, default_label: str, default_scores: str, missing: str) -> KnownSpace:
    loaded = cached(path)
    if loaded is not None:
        name = loaded.space.provenance.get("name", loaded.space.label.partition(" (")[0])
        return KnownSpace(kind, path, str(name), loaded.space.score_kind, "loaded",
                          _outdated_note(kind) if outdated_space(loaded.space.provenance) else "")
    if not path.is_file():
        return KnownSpace(kind, path, default_label, default_scores, missing)
    info = _peek_cached(path)
    if info["error"]:
        return KnownSpace(kind, path, info["label"], info["scores"], info["error"])
    return KnownSpace(kind, path, info["label"], info["scores"], "on disk",
                      _outdated_note(kind) if info["outdated"] else "")


def _outdated_note(kind: str) -> str:
    """The note on a space built by an earlier version (another recipe, or no slider scale). The file is
    kept, not rebuilt behind the artist's back, so materials edited in it stay editable; the built-in space
    never needs one (its file is named by the code that builds it)."""
    if kind == 'BUILTIN':
        return ""
    again = ("remove the file, then press Human to build it again" if kind == 'HUMAN' else
             "build it again with `python -m core build-space` (or `build-default`)")
    return f"Built by an earlier version, whose sliders differ from this version's: {again}"


def known_spaces() -> list[KnownSpace]:
    """Every space the add-on knows: the built-in one, the human-rated one, and the files loaded or listed.

    Files come from the preferences' list (files loaded in the panel, or added there, e.g. a space
    built with ``python -m core build-space``) and from the spaces loaded in this session.
    """
    out = [_describe('BUILTIN', builtin_space_path(), "Built-in library", "predicted",
                     "built on first use (under a minute, offline)"),
           _describe('HUMAN', human_space_path(), "Serrano et al. 2016", "human",
                     "not on this computer yet: download or build it")]
    seen = {_key(k.path) for k in out}
    prefs = preferences()
    files = [Path(bpy.path.abspath(f.path)) for f in prefs.space_files if f.path] if prefs is not None else []
    files += [loaded.path for loaded in list(_cache.values())]
    for path in files:
        if _key(path) not in seen:
            seen.add(_key(path))
            out.append(_describe('FILE', path, path.name, "?", "not found" if not path.exists() else "not a file"))
    return out


def human_rated_file() -> Path | None:
    """A usable human-rated space from a file (loaded or listed), for "Human" when none is built; or None."""
    for known in known_spaces()[2:]:
        if known.scores == "human" and known.state in ("loaded", "on disk"):
            return known.path
    return None


# ------------------------------------------------------------------------------------------------
# Background jobs


class JobCancelled(Exception):
    """Raised inside a job's work when its cancel event is set."""


class Job:
    """Slow work in a thread, reporting progress; ``on_done(job)`` runs on the main thread afterwards.

    ``work(job)`` returns the result; it may call :meth:`report` and should call :meth:`check` (or
    watch :attr:`cancel`) to stop early. Afterwards exactly one of :attr:`result` / :attr:`error` is
    set (``error`` is a one-line message; :attr:`cancelled` tells a cancellation apart).

    Progress: :meth:`report` sets a message and a fraction; :meth:`log` (the core builders' ``log``)
    counts steps, and with ``steps`` (the number of log lines the work is expected to write) each
    step moves the bar on. :attr:`text` adds the elapsed time, so the line changes while a long
    step runs.
    """

    def __init__(self, key: str, label: str, work, on_done=None, steps: int | None = None):
        self.key, self.label = key, label
        self.message = label
        self.fraction: float | None = None
        self.steps, self.done_steps = steps, 0
        self.started = time.monotonic()
        self.cancel = threading.Event()
        self.result = None
        self.error: str | None = None
        self.cancelled = False
        self._work, self._on_done = work, on_done
        self._thread = threading.Thread(target=self._run, name=f"perceptual-{key}", daemon=True)

    def report(self, message: str, fraction: float | None = None) -> None:
        """Set the progress text and fraction in [0, 1] (None: unknown), for display only.

        Two plain attribute writes: the panel reads them from the main thread, and a torn read
        would at worst show a stale message for one redraw.
        """
        self.message = message
        self.fraction = None if fraction is None else min(max(float(fraction), 0.0), 1.0)

    def log(self, message: str) -> None:
        """:meth:`report` a step and stop here if cancelled: the ``log`` callback for core builders.

        With ``steps`` set, the fraction is the share of steps finished (kept below 1 until the end).
        Indented lines are details of the step before and do not count.
        """
        if not message.startswith(" "):
            self.done_steps += 1
        fraction = None
        if self.steps:
            fraction = min(max(self.done_steps - 1, 0) / self.steps, 0.99)
        self.report(message.strip(), fraction if fraction is not None else self.fraction)
        self.check()

    @property
    def text(self) -> str:
        """The progress line: the message and the seconds since the job started."""
        return f"{self.message} ({time.monotonic() - self.started:.0f} s)"

    def check(self) -> None:
        """Raise :class:`JobCancelled` when the job was cancelled."""
        if self.cancel.is_set():
            raise JobCancelled(f"{self.label}: cancelled")

    def progress(self, fraction: float, message: str) -> None:
        """:meth:`report` and :meth:`check`: the ``progress`` callback for core builders, which call it
        for every chunk of cells, so a cancelled build stops within a fraction of a second."""
        self.report(message, fraction)
        self.check()

    @property
    def running(self) -> bool:
        """Whether the work is still running in its thread."""
        return self._thread.is_alive()

    def _run(self) -> None:
        try:
            self.result = self._work(self)
        except JobCancelled as exc:
            self.error, self.cancelled = str(exc), True
        except Exception as exc:  # shown in the panel (traceback in debug mode), never raised into Blender
            from ..core.upstream.store import DownloadCancelled

            self.cancelled = isinstance(exc, DownloadCancelled)
            self.error = f"{self.label}: {guard.message(exc, self.label)}"

    def finish(self) -> None:
        """Run ``on_done`` (main thread only); its errors become :attr:`error`."""
        if self._on_done is None:
            return
        try:
            self._on_done(self)
        except Exception as exc:
            self.error = f"{self.label}: {guard.message(exc, self.label)}"


_jobs: dict[str, Job] = {}
#: The add-on's status line (drawn under the material name): the last finished job's message, or a
#: guarded failure's (:func:`show_status`); shown in the panel until the next job starts.
last_message = ""


def show_status(text: str) -> None:
    """Show ``text`` on the add-on's status line and redraw (:func:`.guard.show_status` sends its lines here)."""
    global last_message
    last_message = text
    redraw()


guard.set_status_line(show_status)


def start(key: str, label: str, work, on_done=None, steps: int | None = None) -> Job:
    """Start ``work`` as job ``key`` (or return the one with that key already running); see :class:`Job`."""
    global last_message
    job = _jobs.get(key)
    if job is not None:
        return job
    job = Job(key, label, work, on_done, steps)
    _jobs[key] = job
    last_message = ""
    job._thread.start()
    if not bpy.app.timers.is_registered(poll):
        bpy.app.timers.register(poll, first_interval=_POLL_S)
    return job


def jobs() -> list[Job]:
    """The jobs not yet finished (running, or done but not yet polled)."""
    return list(_jobs.values())


def cancel(key: str | None = None) -> int:
    """Ask job ``key`` (or every job) to stop; returns how many were asked."""
    selected = [j for k, j in _jobs.items() if key is None or k == key]
    for job in selected:
        job.cancel.set()
    return len(selected)


def _poll_again() -> float | None:
    return _POLL_S if _jobs else None


@guard.guarded("checking the background jobs", fallback=_poll_again)
def poll() -> float | None:
    """Timer callback: finish the jobs whose threads ended and redraw; keeps running while jobs run."""
    global last_message
    for key, job in list(_jobs.items()):
        if job.running:
            continue
        del _jobs[key]
        job.finish()
        last_message = job.error or f"{job.label}: done"
        if job.error:
            print(f"Perceptual Materials: {job.error}")
    redraw()
    return _poll_again()


def wait(timeout: float | None = None) -> None:
    """Block until every job has finished and run their ``on_done`` (background mode and tests)."""
    for job in list(_jobs.values()):
        job._thread.join(timeout)
    poll()


def shutdown() -> None:
    """Cancel the jobs and stop polling (unregister); finished results are dropped."""
    cancel()
    for job in list(_jobs.values()):
        job._thread.join(2.0)
    _jobs.clear()
    if bpy.app.timers.is_registered(poll):
        bpy.app.timers.unregister(poll)


def redraw() -> None:
    """Tag the editors that show the add-on's panels for redraw (no-op without windows)."""
    wm = getattr(bpy.context, "window_manager", None)
    for window in getattr(wm, "windows", ()):
        for area in window.screen.areas if window.screen else ():
            if area.type in {'VIEW_3D', 'NODE_EDITOR', 'PROPERTIES'}:
                area.tag_redraw()
