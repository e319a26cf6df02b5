"""Versioned, validated artefacts on disk: atomic writes, ``.npz`` archives without pickle, safe readers.

Every file the project writes carries a ``kind`` and a ``format_version``; loading checks both and
every array's presence, dtype and shape, and says what is wrong and how to fix it.

Every reader of the core opens its input through :func:`open_regular_file` (or checks a path it must
hand to a library with :func:`require_regular_file`): a folder, a FIFO or a device is refused in one
line before anything is opened, so no reader blocks on a pipe. Archives are checked member by member
from the zip directory and each ``.npy`` header (declared dtype, shape and size against the schema and
a size cap) before a single data byte is decompressed.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import re
import socket
import stat
import struct
import tempfile
import time
import zipfile
import zlib
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO, Callable, Iterator, Mapping

import numpy as np

from .errors import CoreError


_UMASK = os.umask(0)
os.umask(_UMASK)

#: Upper bound on the arrays of one archive, in bytes once decompressed. The largest artefact the project
#: writes (the built-in space over ~1e6 cells) holds about 50 MB; a file declaring more is damaged or hostile.
MAX_NPZ_BYTES = 1 << 30
#: Upper bound on the number of members of an archive (a control space has about 30).
MAX_NPZ_MEMBERS = 1024
#: A deflated member may expand at most this much (zeros compress ~1000:1, so members under
#: :data:`_RATIO_FREE_BYTES` are exempt); a bigger ratio is a compression bomb.
MAX_COMPRESSION_RATIO = 200
_RATIO_FREE_BYTES = 16 << 20
#: Upper bound on a JSON text (an archive's header, a preset, a survey) read before parsing.
MAX_JSON_BYTES = 16 << 20
_NPY_HEADER_MAX = 1 << 16


class ArtifactError(CoreError, ValueError):
    """A file on disk is not the artefact it claims to be (wrong kind, version, or contents)."""


class NotAFileError(ArtifactError):
    """An input path names a folder, a FIFO, a device or nothing readable instead of a regular file."""


class MissingFileError(NotAFileError, FileNotFoundError):
    """An input path does not exist (also a ``FileNotFoundError``, for callers that test for that)."""


# -- regular input files ---------------------------------------------------------------------------

def _file_problem(mode: int) -> str | None:
    """Why a file of ``st_mode`` ``mode`` cannot be read as an input file, or None for a regular file."""
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "is a folder, not a file"
    if stat.S_ISFIFO(mode):
        return "is not a regular file (a FIFO, i.e. a named pipe)"
    return "is not a regular file (a socket or a device)"


@functools.lru_cache(maxsize=None)
def _missing_class(error: type) -> type:
    """``error``'s class made also a ``FileNotFoundError`` (so both kinds of caller catch a missing file)."""
    if issubclass(error, FileNotFoundError):
        return error
    if issubclass(MissingFileError, error):  # ArtifactError, NotAFileError, CoreError
        return MissingFileError
    return type(f"Missing{error.__name__}", (error, MissingFileError), {"__module__": error.__module__})


def _missing(path, what: str, error) -> Exception:
    cls = _missing_class(error) if isinstance(error, type) and issubclass(error, CoreError) else MissingFileError
    return cls(f"{path}: no such file; expected {what}")


def _refuse(path, problem: str, what: str, error: Callable[[str], Exception]) -> Exception:
    return error(f"{path}: {problem}; expected {what}")


def require_regular_file(path: str | os.PathLike, what: str = "a file",
                         error: Callable[[str], Exception] = NotAFileError) -> os.stat_result:
    """Check that ``path`` is an existing regular file (symlinks followed) without opening it.

    ``what`` names the expected file in the message (e.g. ``"a MERL .binary file"``). Raises
    :class:`MissingFileError` when it does not exist, else ``error(message)`` with a one-line message
    saying it is a folder, a FIFO or a device. Returns the ``os.stat`` result (``st_size`` in bytes).
    Use it for libraries that open paths themselves; prefer :func:`open_regular_file` otherwise.
    """
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise _missing(path, what, error) from None
    except (OSError, ValueError) as exc:  # permission, a name too long, an embedded NUL
        raise _refuse(path, f"cannot be read ({_os_reason(exc)})", what, error) from None
    problem = _file_problem(st.st_mode)
    if problem:
        raise _refuse(path, problem, what, error)
    return st


def open_regular_file(path: str | os.PathLike, what: str = "a file",
                      error: Callable[[str], Exception] = NotAFileError) -> BinaryIO:
    """Open ``path`` for binary reading, refusing anything but a regular file without blocking.

    The path is checked first (:func:`require_regular_file`), then opened non-blocking and checked
    again on the open descriptor, so a FIFO swapped in between cannot make the open or a read hang.
    """
    require_regular_file(path, what, error)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise _missing(path, what, error) from None
    except OSError as exc:
        raise _refuse(path, f"cannot be read ({_os_reason(exc)})", what, error) from None
    try:
        problem = _file_problem(os.fstat(fd).st_mode)
        if problem:
            raise _refuse(path, problem, what, error)
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_regular_file(path: str | os.PathLike, what: str, max_bytes: int,
                      error: Callable[[str], Exception] = NotAFileError) -> bytes:
    """The bytes of the regular file ``path``, refusing (with ``error``) a file over ``max_bytes``."""
    with open_regular_file(path, what, error) as f:
        size = os.fstat(f.fileno()).st_size
        if size > max_bytes:
            raise error(f"{path}: is {size} bytes, more than the {max_bytes} {what} may have")
        try:
            data = f.read(max_bytes + 1)
        except OSError as exc:
            raise error(f"{path}: cannot be read ({_os_reason(exc)})") from None
    if len(data) > max_bytes:  # grew while being read
        raise error(f"{path}: is more than the {max_bytes} bytes {what} may have")
    return data


def _os_reason(exc: BaseException) -> str:
    return getattr(exc, "strerror", None) or one_line(exc)


def parse_json(data: bytes | str, source, what: str, error: Callable[[str], Exception] = ArtifactError,
               max_bytes: int = MAX_JSON_BYTES):
    """Parse JSON ``data`` from ``source`` (a file name); refuse oversize, non-UTF-8, malformed or too deep text.

    Returns the parsed value, whose type the caller still checks. Every failure is ``error`` with one line.
    """
    if len(data) > max_bytes:
        raise error(f"{source}: is {len(data)} bytes of JSON, more than the {max_bytes} allowed; expected {what}")
    try:
        text = data.decode("utf-8-sig") if isinstance(data, (bytes, bytearray)) else data
        return json.loads(text)
    except UnicodeDecodeError as exc:
        raise error(f"{source}: not UTF-8 text (byte {exc.start}); expected {what}") from None
    except json.JSONDecodeError as exc:
        raise error(f"{source}: not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno}); "
                    f"expected {what}") from None
    except RecursionError:
        raise error(f"{source}: JSON nested too deeply for any file of this project; expected {what}") from None
    except (ValueError, MemoryError) as exc:  # e.g. an integer of 10^5 digits
        raise error(f"{source}: unusable JSON ({one_line(exc)[:200]}); expected {what}") from None


def read_json_file(path: str | os.PathLike, what: str, error: Callable[[str], Exception] = ArtifactError,
                   max_bytes: int = MAX_JSON_BYTES):
    """Read and parse the JSON file ``path`` (a regular file of at most ``max_bytes``); see :func:`parse_json`."""
    return parse_json(read_regular_file(path, what, max_bytes, error), path, what, error, max_bytes)


def one_line(exc: BaseException) -> str:
    """The message of ``exc`` collapsed to one line (for embedding a library's error in ours)."""
    return " ".join(str(exc).split()) or type(exc).__name__



# -- hashing ----------------------------------------------------------------------------------------


def sha256_file(path: str | os.PathLike) -> str:
    """SHA-256 of the file at ``path``, as lowercase hex, read in blocks of 1 MiB (any size of file)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# -- atomic writes ---------------------------------------------------------------------------------

_HOST = hashlib.sha256(socket.gethostname().encode("utf-8", "replace")).hexdigest()[:4]
#: A temporary whose owner cannot be checked (another host, or written by an older version) is taken as
#: abandoned once it has not been modified for this long, in seconds.
STALE_TEMPORARY_S = 60.0


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True  # ours: another thread may be writing it
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (OSError, OverflowError, ValueError):
        return True  # exists but not ours (EPERM), or unknowable: keep it
    return True


def _remove_stale_temporaries(path: Path) -> None:
    """Delete temporaries of ``path`` left by killed writers; a live writer's file is never touched.

    Names are ``.<name>.<pid>-<host>.<random>.tmp`` (this version) or ``.<name>.<random>.tmp`` (older
    ones). A temporary of this host whose process is gone is stale at once; any other one once it has
    not been modified for :data:`STALE_TEMPORARY_S` seconds.
    """
    pattern = re.compile(r"\." + re.escape(path.name) + r"\.(?:(\d+)-([0-9a-f]{4})\.)?[a-z0-9_]{8}\.tmp")
    try:
        entries = list(os.scandir(path.parent))
    except OSError:
        return
    now = time.time()
    for entry in entries:
        match = pattern.fullmatch(entry.name)
        if not match:
            continue
        try:
            if not entry.is_file(follow_symlinks=False):
                continue
            pid, host = match.group(1), match.group(2)
            if pid is not None and host == _HOST:
                stale = not _pid_alive(int(pid))
            else:
                stale = now - entry.stat(follow_symlinks=False).st_mtime > STALE_TEMPORARY_S
            if stale:
                os.unlink(entry.path)
        except (OSError, ValueError):
            continue  # raced with its owner or another cleaner: nothing to do


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it over ``path``, else delete it.

    Readers never see a half-written file, and a failed write leaves any previous file intact. The
    temporary's name records this process (``.<name>.<pid>-<host>.<random>.tmp``), so the next write
    of the same ``path`` removes what a killed writer left behind without touching a live one's.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_temporaries(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}-{_HOST}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    # mkstemp creates the file private (0600); give the result the permissions a plain open() would.
    os.chmod(tmp_path, 0o666 & ~_UMASK)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        tmp_path.unlink(missing_ok=True)


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


# -- .npz archives ---------------------------------------------------------------------------------

def save_npz(path: str | os.PathLike, kind: str, version: int, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> None:
    """Save ``arrays`` plus a JSON header (``kind``, ``format_version``, ``meta``) as an uncompressed ``.npz``.

    Object arrays are refused: the archive must load with ``allow_pickle=False``.
    """
    for name, array in arrays.items():
        if np.asarray(array).dtype.hasobject:
            raise TypeError(f"array {name!r} has dtype object, which would need pickle")
    header = json.dumps({"kind": kind, "format_version": version, "meta": dict(meta)}, sort_keys=True)
    payload = {name: np.asarray(a) for name, a in arrays.items()}
    payload["__header__"] = np.frombuffer(header.encode("utf-8"), dtype=np.uint8)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **payload)


# -- OpenEXR ----------------------------------------------------------------------------------------


def write_exr(path: str | os.PathLike, rgb: np.ndarray, attributes: Mapping | None = None) -> None:
    """Write ``rgb`` (H, W, 3), top row first, as the "RGB" channels of an OpenEXR file at ``path``, atomically.

    The one place that says how the project writes EXR files: scanline image, ZIP compression
    (lossless); the pixel type is the array's (float32 for FLOAT, float16 for HALF). ``attributes``
    become extra header attributes (strings, or numbers as OpenEXR stores them); they may not replace
    those two settings (``ValueError``). OpenEXR is imported here only, so numpy-only callers never load it.
    """
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in (attributes or {}).items():
        if key in header:
            raise ValueError(f"metadata key {key!r} would overwrite a required EXR attribute")
        header[key] = value
    with atomic_path(path) as tmp:
        with OpenEXR.File(header, {"RGB": np.ascontiguousarray(rgb)}) as f:
            f.write(str(tmp))


# Errors zipfile and zlib raise on damaged archives (bad directory, CRC, unsupported or encrypted members).
_ZIP_ERRORS = (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, ValueError, RuntimeError,
               NotImplementedError, zlib.error, struct.error, OverflowError, KeyError, IndexError)
_HINT = "rebuild it with the command that made it (see README), or point to another file holding {kind}"
#: How messages name what a file of a kind holds: its ``kind`` field is a name for the code, not for people.
_KIND_WORDS = {"pc-space": "a PC basis", "control-space": "a control space",
               "analytic-functionals": "Principled functionals", "brdf-lut": "a lookup texture",
               "attribute-predictor": "an attribute predictor"}


def kind_words(kind: str) -> str:
    """What a file of ``kind`` holds, in words for messages ("a PC basis" for ``pc-space``)."""
    return _KIND_WORDS.get(kind, f"kind {kind!r}")


def rebuild_hint(kind: str) -> str:
    """The end of a message about a damaged or foreign file of ``kind``: how to get a good one."""
    return _HINT.format(kind=kind_words(kind))
_NOT_OURS = "not a .npz archive written by this project"


def _human_bytes(n: int) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} bytes"


class _Member:
    """One ``.npy`` member of an archive as declared by its zip entry and ``.npy`` header (no data read)."""

    def __init__(self, info: zipfile.ZipInfo, dtype: np.dtype, shape: tuple, fortran: bool, offset: int):
        self.info, self.dtype, self.shape, self.fortran, self.offset = info, dtype, shape, fortran, offset
        self.nbytes = math.prod(shape) * dtype.itemsize


def _read_npy_header(archive: zipfile.ZipFile, info: zipfile.ZipInfo, fail) -> _Member:
    """Parse the ``.npy`` header of one member, decompressing only its first bytes."""
    name = info.filename[:-4]
    with archive.open(info) as fp:
        try:
            major, minor = np.lib.format.read_magic(fp)
            if (major, minor) == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(fp, max_header_size=_NPY_HEADER_MAX)
            elif (major, minor) == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(fp, max_header_size=_NPY_HEADER_MAX)
            else:
                raise fail(f"array {name!r} is in .npy format version {major}.{minor}, which this project never writes")
        except (ValueError, EOFError, SyntaxError, TypeError, struct.error) as exc:
            raise fail(f"array {name!r} has a damaged .npy header ({one_line(exc)})") from None
        offset = fp.tell()
    if not isinstance(shape, tuple) or not all(isinstance(n, int) and n >= 0 for n in shape):
        raise fail(f"array {name!r} declares an invalid shape {shape!r}")
    return _Member(info, dtype, shape, fortran, offset)


def _read_member_data(archive: zipfile.ZipFile, member: _Member, fail) -> np.ndarray:
    """The array of a checked member (its declared size was already bounded)."""
    name = member.info.filename[:-4]
    try:
        buffer = bytearray(member.nbytes)
    except MemoryError:
        raise fail(f"array {name!r} ({_human_bytes(member.nbytes)}) does not fit in memory") from None
    view = memoryview(buffer)
    with archive.open(member.info) as fp:
        fp.read(member.offset)
        done = 0
        while done < member.nbytes:
            got = fp.readinto(view[done:])
            if not got:
                raise fail(f"array {name!r} is truncated ({done} of {member.nbytes} bytes)")
            done += got
        if fp.read(1):
            raise fail(f"array {name!r} has bytes past its declared shape")
    array = np.frombuffer(buffer, dtype=member.dtype)
    return array.reshape(member.shape[::-1]).T if member.fortran else array.reshape(member.shape)


def _open_archive(path: Path, kind: str, fail):
    """Open ``path`` as a zip archive of ``.npy`` members; returns (file, ZipFile, {name: ZipInfo})."""
    f = open_regular_file(path, f"a {kind} .npz archive", error=ArtifactError)
    try:
        try:
            archive = zipfile.ZipFile(f)
            infos = archive.infolist()
        except _ZIP_ERRORS as exc:
            raise fail(f"{_NOT_OURS} (not a readable zip archive: {one_line(exc)})") from None
        if len(infos) > MAX_NPZ_MEMBERS:
            raise fail(f"{_NOT_OURS}: it has {len(infos)} members, more than {MAX_NPZ_MEMBERS}")
        members: dict[str, zipfile.ZipInfo] = {}
        for info in infos:
            if not info.filename.endswith(".npy") or info.is_dir():
                raise fail(f"{_NOT_OURS}: member {info.filename[:80]!r} is not a .npy array")
            name = info.filename[:-4]
            if name in members:
                raise fail(f"member {info.filename[:80]!r} appears twice (the archive was edited)")
            members[name] = info
        return f, archive, members
    except BaseException:
        f.close()
        raise


def _read_header(archive: zipfile.ZipFile, members: dict, path: Path, fail) -> dict:
    """The parsed JSON header (a dict with ``kind``, ``format_version``, ``meta``) of an archive."""
    if "__header__" not in members:
        raise fail("has no header, so it was not written by this project")
    member = _read_npy_header(archive, members["__header__"], fail)
    if member.dtype != np.uint8 or len(member.shape) != 1:
        raise fail(f"header has dtype {member.dtype} and shape {member.shape}, expected UTF-8 bytes")
    if member.nbytes > MAX_JSON_BYTES:
        raise fail(f"header declares {_human_bytes(member.nbytes)}, more than {_human_bytes(MAX_JSON_BYTES)}")
    _check_declared_size(member, fail)
    raw = bytes(_read_member_data(archive, member, fail))
    header = parse_json(raw, path, "a JSON header", fail)
    if not isinstance(header, dict):
        raise fail(f"header is a JSON {type(header).__name__}, not an object")
    return header


def _check_declared_size(member: _Member, fail) -> None:
    """The ``.npy`` header's shape must account for exactly the member's declared uncompressed size."""
    info, name = member.info, member.info.filename[:-4]
    if member.offset + member.nbytes != info.file_size:
        raise fail(f"array {name!r} declares shape {member.shape} of {member.dtype} ({_human_bytes(member.nbytes)}), "
                   f"but its member holds {_human_bytes(max(info.file_size - member.offset, 0))}: the file is damaged")
    if info.compress_type != zipfile.ZIP_STORED and info.file_size > _RATIO_FREE_BYTES:
        ratio = info.file_size / max(info.compress_size, 1)
        if ratio > MAX_COMPRESSION_RATIO:
            raise fail(f"array {name!r} would expand {ratio:.0f}-fold to {_human_bytes(info.file_size)} "
                       "(a compression bomb); refusing to decompress it")


def peek_kind(path: str | os.PathLike) -> str | None:
    """The ``kind`` recorded in an archive's header without loading its arrays; None if it has none.

    Never raises for a bad file (the loader that follows says what is wrong); never blocks on a FIFO.
    """
    def fail(message):
        return ArtifactError(message)
    try:
        f, archive, members = _open_archive(Path(path), "project", fail)
    except CoreError:
        return None
    try:
        with f, archive:
            kind = _read_header(archive, members, Path(path), fail).get("kind")
    except (CoreError, *_ZIP_ERRORS, MemoryError):
        return None
    return kind if isinstance(kind, str) else None


def load_npz(path: str | os.PathLike, kind: str, version: int, schema: Mapping[str, tuple], *,
             optional: Mapping[str, tuple] | None = None, extra: bool = True,
             max_bytes: int = MAX_NPZ_BYTES) -> tuple[dict, dict]:
    """Load an archive written by :func:`save_npz` in format ``version``; see :func:`load_npz_versions`."""
    _, meta, arrays = load_npz_versions(path, kind, (version,), schema, optional=optional, extra=extra,
                                        max_bytes=max_bytes)
    return meta, arrays


def load_npz_versions(path: str | os.PathLike, kind: str, versions: tuple[int, ...], schema: Mapping[str, tuple], *,
                      optional: Mapping[str, tuple] | None = None, extra: bool = True,
                      max_bytes: int = MAX_NPZ_BYTES) -> tuple[int, dict, dict]:
    """Load an archive written by :func:`save_npz`, checking kind, version (one of ``versions``) and every array.

    ``schema`` maps required array names to ``(dtype kind chars, ndim)``, e.g. ``{"Q": ("f", 2)}``;
    ``optional`` names arrays that may be absent. Other members are refused unless ``extra`` (then
    they are bounded like the rest). Before any data is decompressed every member's ``.npy`` header is
    read and checked: dtype (never an object array), dimensions, that the declared shape accounts for
    the member's size, the compression ratio, and that all arrays together stay within ``max_bytes``.
    Float arrays must be finite. Raises :class:`ArtifactError` (one line,
    naming the file, the problem and the fix) for any damaged, foreign or oversize file. Returns
    ``(version, meta, arrays)``: the format version found (a reader migrating older files needs it).
    """
    path = Path(path)
    hint = rebuild_hint(kind)

    def fail(message):
        return ArtifactError(f"{path}: {message}; {hint}")

    f, archive, members = _open_archive(path, kind, fail)
    try:
        with f, archive:
            header = _read_header(archive, members, path, fail)
            found = header.get("kind")
            if found != kind:
                shown = kind_words(found[:80]) if isinstance(found, str) else "no valid kind"
                wanted = kind_words(kind)
                raise ArtifactError(f"{path}: holds {shown}, not {wanted}; pass a file holding {wanted}")
            found_version = header.get("format_version")
            if found_version not in versions or isinstance(found_version, bool):
                shown = [str(v) for v in versions]
                reads = "version " + (shown[0] if len(shown) == 1 else ", ".join(shown[:-1]) + " or " + shown[-1])
                raise fail(f"{kind} format version {str(found_version)[:40]}, this code reads {reads}")
            meta = header.get("meta", {})
            if not isinstance(meta, dict):
                raise fail(f"header field 'meta' is a JSON {type(meta).__name__}, not an object")
            checked = _check_members(archive, members, schema, optional or {}, extra, max_bytes, fail)
            arrays = {name: _read_member_data(archive, member, fail) for name, member in checked.items()}
    except CoreError:
        raise
    except MemoryError:
        raise fail("does not fit in memory") from None
    except _ZIP_ERRORS as exc:  # a CRC error or a damaged entry found while reading
        raise fail(f"is damaged ({one_line(exc)})") from None
    for name, a in arrays.items():
        try:
            finite = a.dtype.kind not in "fc" or bool(np.all(np.isfinite(a)))
        except MemoryError:
            raise fail("does not fit in memory") from None
        if not finite:
            raise fail(f"array {name!r} contains NaN or infinity")
    return found_version, meta, arrays


def _check_members(archive, members, schema, optional, extra, max_bytes, fail) -> dict[str, _Member]:
    """Declared dtype, shape and size of every array member, checked against the schema and the caps."""
    for name in schema:
        if name not in members:
            raise fail(f"array {name!r} is missing")
    checked, total = {}, 0
    for name, info in members.items():
        if name == "__header__":
            continue
        spec = schema.get(name) or optional.get(name)
        if spec is None and not extra:
            raise fail(f"has an unexpected array {name[:80]!r}")
        member = _read_npy_header(archive, info, fail)
        if member.dtype.hasobject or member.dtype.fields is not None or member.dtype.subdtype is not None:
            raise fail(f"array {name!r} holds {'Python objects (pickled data)' if member.dtype.hasobject else 'records'}, "
                       "which this project never writes")
        if spec is not None:
            dtype_kinds, ndim = spec
            if member.dtype.kind not in dtype_kinds or len(member.shape) != ndim:
                raise fail(f"array {name!r} has dtype {member.dtype} and {len(member.shape)} dimensions, expected kind "
                           f"{dtype_kinds!r} and {ndim} dimensions")
        _check_declared_size(member, fail)
        total += member.nbytes
        if total > max_bytes:
            raise fail(f"its arrays declare more than {_human_bytes(max_bytes)} in all, more than any artefact "
                       "of this project holds")
        checked[name] = member
    return checked
