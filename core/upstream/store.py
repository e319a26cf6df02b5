"""Locating, downloading and verifying the public upstream data the project is built on.

Two datasets, each a folder below one *data root*:

- ``merl_nbrdf/``: neural reconstructions of the 100 MERL BRDFs (Sztrajman et al. 2021), published as one zip.
- ``serrano2016/``: the perceptual ratings and published coordinates of Serrano et al. 2016, one URL per file.

The data is never shipped with the project. ``manifest.json`` (written by ``tools/make_data_manifest.py``)
lists every file's path inside its dataset folder, size in bytes, SHA-256 and whether the project needs it;
for a zip dataset ``url`` is the zip, for a per-file dataset ``url`` is a base URL and each file's ``remote``
is its path below it. Downloads happen only through :func:`fetch`, i.e. when a user asks for them
(``python -m core fetch-data``, or an add-on button with Blender's online access on).

Stdlib only; never imports bpy.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import stat
import sys
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
import zipfile
import zlib
from collections.abc import Callable, Iterable, Mapping
from functools import lru_cache
from pathlib import Path, PurePosixPath

from ..artifact import ArtifactError, sha256_file, write_text_atomic
from ..errors import CoreError
from .layout import DATASETS, NBRDF, Upstream

__all__ = [
    "DATASETS",
    "ENV_VAR",
    "FETCH_COMMAND",
    "DataNotFoundError",
    "DownloadCancelled",
    "DownloadError",
    "TerminalProgress",
    "default_cache_dir",
    "fetch",
    "load_manifest",
    "mark_verified",
    "missing_files",
    "resolve_data_dir",
    "verify",
]

ENV_VAR = "MATERIAL_APPEARANCE_DATA"
FETCH_COMMAND = "python -m core fetch-data"
MANIFEST_PATH = Path(__file__).with_name("manifest.json")
MANIFEST_KIND = "perceptual-materials/upstream-manifest"
MANIFEST_FORMAT_VERSION = 1
# Written into a dataset folder of the cache once every file matched the manifest: each file's size and
# modification time then, so each later use checks the files with one stat each instead of hashing them.
STAMP_NAME = ".verified.json"
STAMP_KIND = "perceptual-materials/upstream-verified"

# Limits against a hostile or broken server: the real datasets are a few MB each.
DEFAULT_MAX_BYTES = 64 * 1024 * 1024
MAX_ZIP_MEMBERS = 10_000
MAX_UNPACKED_BYTES = 512 * 1024 * 1024
DEFAULT_TIMEOUT_S = 30.0
_CHUNK = 64 * 1024
_USER_AGENT = "perceptual-materials-data/1"

Progress = Callable[[int, "int | None", str], None]


class DataNotFoundError(CoreError, FileNotFoundError):
    """Requested datasets are not available locally; the message says how to get them.

    ``missing`` maps each unavailable dataset to the required files (paths inside its folder) that are absent.
    """

    def __init__(self, message: str, missing: Mapping[str, list[str]] | None = None):
        super().__init__(message)
        self.missing = dict(missing or {})


class DownloadError(CoreError):
    """A download failed or produced files that do not match the manifest; nothing was written."""


class DownloadCancelled(Exception):
    """The caller's cancel event was set during a download; nothing was written."""


# ---------------------------------------------------------------------------------------------------------------
# Manifest


def load_manifest(path: str | os.PathLike | None = None) -> dict:
    """Load and check a data manifest (default: the committed ``core/upstream/manifest.json``).

    Raises :class:`~core.artifact.ArtifactError` naming the file and the problem.
    """
    if path is None:
        return _committed_manifest()
    path = Path(path)
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ArtifactError(f"{path}: not a readable data manifest ({exc})") from exc
    return _checked_manifest(manifest, str(path))


@lru_cache(maxsize=1)
def _committed_manifest() -> dict:
    return load_manifest(MANIFEST_PATH)


def _checked_manifest(manifest: Mapping, where: str) -> dict:
    hint = "regenerate it with tools/make_data_manifest.py"
    if not isinstance(manifest, Mapping) or manifest.get("kind") != MANIFEST_KIND:
        raise ArtifactError(f"{where}: not a data manifest (kind is not {MANIFEST_KIND!r}); {hint}")
    if manifest.get("format_version") != MANIFEST_FORMAT_VERSION:
        raise ArtifactError(
            f"{where}: manifest format version {manifest.get('format_version')!r}, "
            f"this code reads version {MANIFEST_FORMAT_VERSION}; {hint}"
        )
    for name, ds in manifest.get("datasets", {}).items():
        if ds.get("kind") not in ("zip", "files") or not isinstance(ds.get("url"), str):
            raise ArtifactError(f"{where}: dataset {name!r} needs kind 'zip' or 'files' and a url; {hint}")
        for rel, entry in ds.get("files", {}).items():
            # Keys become local paths: refuse anything that could leave the dataset folder.
            if not _is_safe_relative(rel):
                raise ArtifactError(f"{where}: {name}/{rel} is not a safe relative path; {hint}")
            ok = (
                isinstance(entry.get("size"), int)
                and re.fullmatch(r"[0-9a-f]{64}", str(entry.get("sha256")))
                and isinstance(entry.get("required"), bool)
                and (ds["kind"] == "zip" or _is_safe_relative(str(entry.get("remote"))))
            )
            if not ok:
                raise ArtifactError(f"{where}: entry {name}/{rel} lacks size, sha256, required or remote; {hint}")
    return dict(manifest)


def _manifest(manifest: Mapping | str | os.PathLike | None) -> dict:
    if manifest is None or isinstance(manifest, (str, os.PathLike)):
        return load_manifest(manifest)
    return _checked_manifest(manifest, "manifest given in code")


def _dataset(manifest: Mapping, dataset: str) -> dict:
    try:
        return manifest["datasets"][dataset]
    except KeyError:
        known = ", ".join(sorted(manifest.get("datasets", {})))
        raise ValueError(f"unknown dataset {dataset!r}; known datasets: {known}") from None


def _is_safe_relative(name: str) -> bool:
    name = name.replace("\\", "/")
    if not name or name.startswith("/") or re.match(r"^[A-Za-z]:", name):
        return False
    return ".." not in PurePosixPath(name).parts


# ---------------------------------------------------------------------------------------------------------------
# Locating


def default_cache_dir() -> Path:
    """Per-user data root for downloads: ``$XDG_CACHE_HOME/perceptual-materials/upstream``.

    Falls back to ``~/.cache/...``; on Windows ``%LOCALAPPDATA%\\perceptual-materials\\upstream``.
    """
    if os.name == "nt":
        base = os.environ.get("LOCALAPPDATA") or str(Path.home() / "AppData" / "Local")
    else:
        base = os.environ.get("XDG_CACHE_HOME", "")
        # The XDG spec says to ignore relative values.
        if not os.path.isabs(base):
            base = str(Path.home() / ".cache")
    return Path(base) / "perceptual-materials" / "upstream"


def missing_files(data_root: str | os.PathLike, dataset: str, *, manifest=None) -> list[str]:
    """Required files of ``dataset`` absent below ``data_root/<dataset>/`` (paths inside the dataset folder).

    An existence check only (no hashing), cheap enough to run before every use; see :func:`verify`.
    """
    entry = _dataset(_manifest(manifest), dataset)
    folder = Upstream(data_root).dataset_dir(dataset)
    return [rel for rel, f in sorted(entry["files"].items()) if f["required"] and not (folder / rel).is_file()]


def resolve_data_dir(
    datasets: Iterable[str] | str = (NBRDF,),
    *,
    allow_download: bool = False,
    cache_dir: str | os.PathLike | None = None,
    progress: Progress | None = None,
    cancel=None,
    manifest=None,
    base_urls: Mapping[str, str] | None = None,
) -> Path:
    """Return a data root that contains every dataset in ``datasets`` (as ``<root>/<dataset>/``).

    Looks in ``$MATERIAL_APPEARANCE_DATA`` if set (and then only there: a dataset missing from it is an
    error, so a misconfigured variable is never papered over), else in ``cache_dir`` (default
    :func:`default_cache_dir`). Datasets missing from the cache are downloaded into it when
    ``allow_download`` is true (``progress``, ``cancel``, ``base_urls`` as for :func:`fetch`); otherwise
    :class:`DataNotFoundError` says what is missing and how to get it.
    """
    names = (datasets,) if isinstance(datasets, str) else tuple(datasets)
    man = _manifest(manifest)
    for name in names:
        _dataset(man, name)

    env = os.environ.get(ENV_VAR, "")
    if env:
        root = Path(env).expanduser()
        missing = {n: m for n in names if (m := missing_files(root, n, manifest=man))}
        if missing:
            raise DataNotFoundError(_not_found_message(missing, root, man, from_env=True), missing)
        # The user's own folder (maybe read-only) gets no stamp; one stat per file still finds truncation.
        damaged = {n: p for n in names if (p := _size_problems(root, n, man))}
        if damaged:
            raise DataNotFoundError(_damaged_message(damaged, root, from_env=True), damaged)
        return root

    root = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    missing = {n: m for n in names if (m := missing_files(root, n, manifest=man))}
    damaged = {n: p for n in names if n not in missing and (p := _cache_problems(root, n, man))}
    if (missing or damaged) and allow_download:
        for name in (*missing, *damaged):
            fetch(name, root, progress=progress, cancel=cancel, base_urls=base_urls, manifest=man)
        missing = {n: m for n in names if (m := missing_files(root, n, manifest=man))}
        damaged = {n: p for n in names if n not in missing and (p := _cache_problems(root, n, man))}
    if missing:
        raise DataNotFoundError(_not_found_message(missing, root, man, from_env=False), missing)
    if damaged:
        raise DataNotFoundError(_damaged_message(damaged, root, from_env=False), damaged)
    return root


def _size_problems(root: Path, dataset: str, manifest: Mapping) -> list[str]:
    """Listed files of ``root/<dataset>/`` whose size differs from the manifest's (one stat each)."""
    folder = Upstream(root).dataset_dir(dataset)
    problems = []
    for rel, f in sorted(_dataset(manifest, dataset)["files"].items()):
        path = folder / rel
        if path.is_file() and (size := path.stat().st_size) != f["size"]:
            problems.append(f"{path}: size {size} bytes, expected {f['size']}")
    return problems


def _file_state(path: Path) -> list[int]:
    st = path.stat()
    return [st.st_size, st.st_mtime_ns]


def _write_stamp(folder: Path, ds: Mapping) -> None:
    """Record the size and modification time of every listed file present in ``folder`` (just verified)."""
    files = {rel: _file_state(folder / rel) for rel in sorted(ds["files"]) if (folder / rel).is_file()}
    write_text_atomic(folder / STAMP_NAME, json.dumps({"kind": STAMP_KIND, "files": files}, sort_keys=True))


def _read_stamp(folder: Path) -> dict | None:
    path = folder / STAMP_NAME
    if not path.is_file() or path.stat().st_size > 1 << 20:
        return None
    try:
        stamp = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        return None
    if not isinstance(stamp, dict) or stamp.get("kind") != STAMP_KIND or not isinstance(stamp.get("files"), dict):
        return None
    return stamp["files"]


def _cache_problems(root: Path, dataset: str, manifest: Mapping) -> list[str]:
    """Problems of the cached ``root/<dataset>/``, cheaply: sizes against the manifest, times against the stamp.

    A file whose size and modification time are those recorded when it was verified is taken as verified;
    a file changed since (or a folder without a stamp, e.g. filled by hand) is hashed, and the stamp is
    renewed when every hash matches. So a truncated or altered file is found on each use for one stat per
    file, and hashing happens only for what changed.
    """
    ds = _dataset(manifest, dataset)
    folder = Upstream(root).dataset_dir(dataset)
    problems = _size_problems(root, dataset, manifest)
    if problems:
        return problems
    stamp = _read_stamp(folder) or {}
    changed = [rel for rel in sorted(ds["files"])
               if (folder / rel).is_file() and stamp.get(rel) != _file_state(folder / rel)]
    if not changed:
        return []
    for rel in changed:
        got = sha256_file(folder / rel)
        if got != ds["files"][rel]["sha256"]:
            problems.append(f"{folder / rel}: checksum mismatch (expected sha256 {ds['files'][rel]['sha256']}, "
                            f"got {got})")
    if not problems:
        try:
            _write_stamp(folder, ds)
        except OSError:
            pass  # a read-only cache still works; it is hashed again next time
    return problems


def _damaged_message(damaged: Mapping[str, list[str]], root: Path, *, from_env: bool) -> str:
    first = next(iter(damaged.values()))
    n = sum(len(p) for p in damaged.values())
    more = f" (and {n - 1} more)" if n > 1 else ""
    which = next(iter(damaged)) if len(damaged) == 1 else "all"
    fix = f"{FETCH_COMMAND} --dataset {which}" + (f" --dest {shlex.quote(str(root))}"
                                                   if from_env or root != default_cache_dir() else "")
    where = f"{ENV_VAR}={root}" if from_env else str(root)
    return (f"Upstream data in {where} is damaged: {first[0]}{more}; the file was truncated or altered since it "
            f"was verified. Replace it with a verified copy: {fix}")


def _not_found_message(missing: Mapping[str, list[str]], root: Path, manifest: Mapping, *, from_env: bool) -> str:
    where = f"{ENV_VAR}={root}" if from_env else str(root)
    lines = [f"Upstream data not found: {', '.join(missing)}."]
    for name, files in missing.items():
        ds = manifest["datasets"][name]
        n_required = sum(f["required"] for f in ds["files"].values())
        mb = sum(f["size"] for f in ds["files"].values()) / 1e6
        state = "absent" if len(files) == n_required else f"incomplete, {len(files)} of {n_required} files missing"
        lines.append(f"  {name}: {state} in {where} (e.g. {files[0]})")
        lines.append(f"    public source: {ds['url']} (about {mb:.1f} MB; {ds.get('homepage', '')})")
    which = next(iter(missing)) if len(missing) == 1 else "all"
    if from_env:
        lines.append(f"{ENV_VAR} is set, so no other place is searched. Either put the data there:")
        lines.append(f"  {FETCH_COMMAND} --dataset {which} --dest {shlex.quote(str(root))}")
        lines.append(f"or unset {ENV_VAR} to use the per-user cache ({default_cache_dir()}).")
    else:
        dest = "" if root == default_cache_dir() else f" --dest {shlex.quote(str(root))}"
        lines.append("Download it (checksums are verified) with:")
        lines.append(f"  {FETCH_COMMAND} --dataset {which}{dest}")
        lines.append(f"or set {ENV_VAR} to a folder that contains {', '.join(n + '/' for n in missing)}.")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------------------
# Verifying


def verify(data_root: str | os.PathLike, dataset: str, *, manifest=None) -> list[str]:
    """Hash the files of ``data_root/<dataset>/`` against the manifest; return the problems found.

    Each problem is one line naming the file. An empty list means every required file is present and every
    present listed file has the listed size and SHA-256. Files the manifest does not list are ignored.
    """
    entry = _dataset(_manifest(manifest), dataset)
    folder = Upstream(data_root).dataset_dir(dataset)
    if not folder.is_dir():
        dest = ("" if Path(data_root).expanduser().resolve() == default_cache_dir().resolve()
                else f" --dest {shlex.quote(str(data_root))}")
        return [f"{folder}: no such folder; download it with {FETCH_COMMAND} --dataset {dataset}{dest}"]
    problems = []
    for rel, f in sorted(entry["files"].items()):
        path = folder / rel
        if not path.is_file():
            if f["required"]:
                problems.append(f"{path}: missing")
            continue
        size = path.stat().st_size
        if size != f["size"]:
            problems.append(f"{path}: size {size} bytes, expected {f['size']}")
            continue
        got = sha256_file(path)
        if got != f["sha256"]:
            problems.append(f"{path}: checksum mismatch (expected sha256 {f['sha256']}, got {got})")
    return problems


def mark_verified(data_root: str | os.PathLike, dataset: str, *, manifest=None) -> None:
    """Stamp ``data_root/<dataset>/`` as verified, after :func:`verify` found no problem there.

    Records each listed file's size and modification time, so each later use checks it with one stat
    instead of hashing it. Raises ``OSError`` when the folder cannot be written (it is still verified).
    """
    _write_stamp(Path(data_root) / dataset, _dataset(_manifest(manifest), dataset))


# ---------------------------------------------------------------------------------------------------------------
# Downloading


class _Meter:
    """Running byte count of one dataset download: reports progress, enforces the budget, polls cancel."""

    def __init__(self, dataset: str, total: int | None, budget: int, progress: Progress | None, cancel):
        self.dataset, self.total, self.budget = dataset, total, budget
        self.progress, self.cancel, self.done = progress, cancel, 0

    def check_cancel(self) -> None:
        if self.cancel is not None and self.cancel.is_set():
            raise DownloadCancelled(f"{self.dataset}: download cancelled; nothing was written")

    def add(self, n: int, label: str) -> None:
        self.done += n
        if self.done > self.budget:
            raise DownloadError(f"{self.dataset}: more than {self.budget} bytes received in all; refusing the download")
        if self.progress is not None:
            self.progress(self.done, self.total, label)


class _NotFound(DownloadError):
    pass


def _download(opener, url: str, path: Path, *, limit: int, label: str, meter: _Meter, timeout: float,
              announce_total: bool = False) -> str:
    """Stream ``url`` into ``path``, refusing more than ``limit`` bytes; return the SHA-256 of what was written."""
    meter.check_cancel()
    request = urllib.request.Request(url, headers={"User-Agent": _USER_AGENT})
    try:
        response = opener.open(request, timeout=timeout)
    except urllib.error.HTTPError as exc:
        cls = _NotFound if exc.code == 404 else DownloadError
        raise cls(f"{label}: the server answered {exc.code} {exc.reason} for {url}") from exc
    except (urllib.error.URLError, OSError, ValueError) as exc:
        raise DownloadError(f"{label}: cannot reach {url} ({getattr(exc, 'reason', exc)})") from exc
    received = 0
    with response, open(path, "wb") as out:
        length = response.headers.get("Content-Length", "")
        if length.isdigit() and int(length) > limit:
            raise DownloadError(f"{label}: the server announces {int(length)} bytes, more than the {limit} allowed "
                                f"for it; refusing {url}")
        if announce_total and length.isdigit():
            meter.total = int(length)
        while True:
            meter.check_cancel()
            try:
                chunk = response.read(_CHUNK)
            except (OSError, ValueError) as exc:  # timeouts, resets, truncated bodies
                raise DownloadError(f"{label}: download from {url} broke off after {received} bytes ({exc})") from exc
            if not chunk:
                break
            received += len(chunk)
            if received > limit:
                raise DownloadError(f"{label}: more than the {limit} bytes allowed for it arrived; refusing {url}")
            out.write(chunk)
            meter.add(len(chunk), label)
    return sha256_file(path)


def _check_hash(label: str, entry: Mapping, got: str, size: int, source: str) -> None:
    if size != entry["size"] or got != entry["sha256"]:
        raise DownloadError(
            f"{label}: checksum mismatch for {source} (expected sha256 {entry['sha256']} and {entry['size']} bytes, "
            f"got {got} and {size} bytes); the upstream file changed or the transfer was corrupted"
        )


def _fetch_files(ds: Mapping, name: str, base: str, stage: Path, meter: _Meter, opener, timeout: float) -> None:
    for rel, entry in sorted(ds["files"].items()):
        url = base.rstrip("/") + "/" + urllib.parse.quote(entry["remote"], safe="/")
        path = stage / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        label = f"{name}/{rel}"
        before = meter.done
        try:
            got = _download(opener, url, path, limit=entry["size"], label=label, meter=meter, timeout=timeout)
        except _NotFound:
            if entry["required"]:
                raise
            path.unlink(missing_ok=True)
            if meter.total is not None:
                meter.total -= entry["size"]
            continue
        _check_hash(label, entry, got, meter.done - before, url)


def _unsafe_member(info: zipfile.ZipInfo) -> str | None:
    if not _is_safe_relative(info.filename):
        return "an absolute path or a '..' component"
    if stat.S_ISLNK(info.external_attr >> 16):
        return "a symbolic link"
    return None


def _fetch_zip(ds: Mapping, name: str, url: str, stage: Path, work: Path, meter: _Meter, opener, timeout: float,
               max_bytes: int) -> None:
    archive = work / "download.zip"
    label = f"{name}.zip"
    _download(opener, url, archive, limit=max_bytes, label=label, meter=meter, timeout=timeout, announce_total=True)
    try:
        with zipfile.ZipFile(archive) as zf:
            infos = zf.infolist()
            if len(infos) > MAX_ZIP_MEMBERS:
                raise DownloadError(f"{label}: {len(infos)} members, more than the {MAX_ZIP_MEMBERS} allowed; refusing")
            unpacked = sum(i.file_size for i in infos)
            if unpacked > MAX_UNPACKED_BYTES:
                raise DownloadError(f"{label}: would unpack to {unpacked} bytes, more than the {MAX_UNPACKED_BYTES} "
                                    "allowed; refusing")
            by_name: dict[str, list[zipfile.ZipInfo]] = {}
            for info in infos:
                # One bad member taints the archive, even one we would not extract.
                reason = _unsafe_member(info)
                if reason:
                    raise DownloadError(f"{label}: member {info.filename!r} is {reason}; refusing the archive")
                if not info.is_dir():
                    by_name.setdefault(PurePosixPath(info.filename.replace("\\", "/")).name, []).append(info)
            for rel, entry in sorted(ds["files"].items()):
                meter.check_cancel()
                candidates = by_name.get(PurePosixPath(rel).name, [])
                if not candidates:
                    if entry["required"]:
                        raise DownloadError(f"{name}/{rel}: not found in {label} from {url}")
                    continue
                _extract_one(zf, candidates, stage / rel, f"{name}/{rel}", entry, label)
    except (zipfile.BadZipFile, zlib.error, NotImplementedError, RuntimeError, EOFError) as exc:
        raise DownloadError(f"{label}: not a readable zip archive ({exc}); downloaded from {url}") from exc
    finally:
        archive.unlink(missing_ok=True)


def _extract_one(zf: zipfile.ZipFile, candidates: list[zipfile.ZipInfo], path: Path, label: str, entry: Mapping,
                 archive_label: str) -> None:
    """Extract the first candidate member whose bytes match ``entry``; else raise for the first candidate."""
    path.parent.mkdir(parents=True, exist_ok=True)
    first_error = None
    for info in candidates:
        size = 0
        # Read at most one byte more than expected, so a lying header cannot fill the disk.
        with zf.open(info) as src, open(path, "wb") as out:
            while size <= entry["size"]:
                chunk = src.read(min(_CHUNK, entry["size"] + 1 - size))
                if not chunk:
                    break
                size += len(chunk)
                out.write(chunk)
        try:
            _check_hash(label, entry, sha256_file(path), size, f"{archive_label} member {info.filename!r}")
            return
        except DownloadError as exc:
            first_error = first_error or exc
    path.unlink(missing_ok=True)
    raise first_error


def fetch(
    dataset: str,
    dest_root: str | os.PathLike,
    *,
    progress: Progress | None = None,
    cancel=None,
    base_urls: Mapping[str, str] | None = None,
    max_bytes: int = DEFAULT_MAX_BYTES,
    manifest=None,
    timeout: float = DEFAULT_TIMEOUT_S,
) -> Path:
    """Download ``dataset`` into ``dest_root/<dataset>/``, verify every file, and return that folder.

    Uses the network: call it only when the user asked for the download. Files go to a temporary folder
    inside ``dest_root`` and replace ``dest_root/<dataset>`` only once every file matched the manifest, so
    a failure or cancellation leaves nothing behind (and any previous copy untouched).

    ``progress(done_bytes, total_bytes_or_None, label)`` is called as bytes arrive; ``cancel`` is any object
    with ``is_set()`` (e.g. ``threading.Event``), polled between chunks. ``base_urls`` maps a dataset to a URL
    replacing the manifest's (the zip for a zip dataset, the base for a per-file one). ``max_bytes`` caps the
    bytes received for the dataset; each file of a per-file dataset is also capped at its listed size.
    ``timeout`` is in seconds per network operation. Raises :class:`DownloadError` (naming the file and the
    problem), :class:`DownloadCancelled`, or ``OSError`` for local disk trouble.
    """
    ds = _dataset(_manifest(manifest), dataset)
    url = (base_urls or {}).get(dataset, ds["url"])
    if urllib.parse.urlsplit(url).scheme not in ("http", "https"):
        raise DownloadError(f"{dataset}: refusing URL {url!r}; only http and https are used")
    dest_root = Path(dest_root)
    # Folders this call creates, outermost first: a failed fetch removes them again (if still empty).
    created = [p for p in (dest_root, *dest_root.parents) if not p.exists()][::-1]
    dest_root.mkdir(parents=True, exist_ok=True)
    total = sum(f["size"] for f in ds["files"].values()) if ds["kind"] == "files" else None
    meter = _Meter(dataset, total, max_bytes, progress, cancel)
    # A fresh opener picks up the current proxy settings from the environment.
    opener = urllib.request.build_opener()
    try:
        return _fetch_into(ds, dataset, url, dest_root, meter, opener, timeout, max_bytes)
    except BaseException:
        for folder in reversed(created):
            try:
                folder.rmdir()
            except OSError:
                break
        raise


def _fetch_into(ds: Mapping, dataset: str, url: str, dest_root: Path, meter: _Meter, opener, timeout: float,
                max_bytes: int) -> Path:
    """The body of :func:`fetch` once ``dest_root`` exists: stage, verify, stamp and swap in."""
    work = Path(tempfile.mkdtemp(prefix=f".{dataset}.partial-", dir=dest_root))
    keep_work = False
    try:
        stage = Upstream(work).dataset_dir(dataset)  # laid out as its final place
        stage.mkdir()
        if ds["kind"] == "zip":
            _fetch_zip(ds, dataset, url, stage, work, meter, opener, timeout, max_bytes)
        else:
            _fetch_files(ds, dataset, url, stage, meter, opener, timeout)
        meter.check_cancel()
        _write_stamp(stage, ds)
        final = Upstream(dest_root).dataset_dir(dataset)
        try:
            _swap_in(stage, final, work / "previous", dataset)
        except _SwapFailed as exc:
            keep_work = True  # it holds the previous verified copy
            raise DownloadError(str(exc)) from exc
        return final
    finally:
        if not keep_work:
            shutil.rmtree(work, ignore_errors=True)


class _SwapFailed(Exception):
    """Neither the new copy could be put in place nor the previous one restored; it is kept aside."""


def _swap_in(stage: Path, final: Path, aside: Path, dataset: str) -> None:
    """Replace ``final`` by ``stage``: move the previous copy to ``aside``, move the new one in, and on any
    failure of that second move put the previous copy back.

    A previous verified copy is never lost: if restoring it fails too, :class:`_SwapFailed` says where it
    is (``aside`` stays, the caller keeps its folder).
    """
    had_previous = final.exists() or final.is_symlink()
    if had_previous:
        os.replace(final, aside)
    try:
        os.replace(stage, final)
    except BaseException as exc:
        if had_previous:
            try:
                os.replace(aside, final)
            except OSError as restore_exc:
                raise _SwapFailed(
                    f"{dataset}: could not put the new copy in place ({exc}) nor restore the previous one "
                    f"({restore_exc}); the previous copy is kept in {aside}: move it back to {final}"
                ) from exc
        raise


# ---------------------------------------------------------------------------------------------------------------
# Progress on a terminal (the command line's download bar)


class TerminalProgress:
    """A ``progress`` callback drawing a one-line, ``\\r``-updated bar on ``stream`` (default stderr).

    Redraws at most every ``min_interval`` seconds (and whenever the label changes or the download ends).
    Call :meth:`close` to end the line.
    """

    def __init__(self, stream=None, width: int = 28, min_interval: float = 0.1):
        self.stream = stream if stream is not None else sys.stderr
        self.width, self.min_interval = width, min_interval
        self._last, self._label, self._drawn = 0.0, None, 0

    def __call__(self, done: int, total: int | None, label: str) -> None:
        now = time.monotonic()
        finished = total is not None and done >= total
        if label == self._label and not finished and now - self._last < self.min_interval:
            return
        self._last, self._label = now, label
        name = label if len(label) <= 36 else "..." + label[-33:]
        if total:
            frac = min(done / total, 1.0)
            bar = "#" * int(frac * self.width)
            line = f"{name:<36} [{bar:<{self.width}}] {frac:4.0%} {done / 1e6:6.1f}/{total / 1e6:.1f} MB"
        else:
            line = f"{name:<36} {done / 1e6:6.1f} MB"
        self.stream.write("\r" + line.ljust(self._drawn))
        self.stream.flush()
        self._drawn = len(line)

    def close(self) -> None:
        """End the bar's line, if anything was drawn."""
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = 0
