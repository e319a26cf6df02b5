"""Versioned, validated artefacts on disk: atomic writes and ``.npz`` archives without pickle.

Every file the project writes carries a ``kind`` and a ``format_version``; loading checks both and
every array's presence, dtype and shape, and says what is wrong and how to fix it.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np

from .errors import CoreError


_UMASK = os.umask(0)
os.umask(_UMASK)


class ArtifactError(CoreError, ValueError):
    """A file on disk is not the artefact it claims to be (wrong kind, version, or contents)."""


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it over ``path``, else delete it.

    Readers never see a half-written file, and a failed write leaves any previous file intact.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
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


def save_npz(path: str | os.PathLike, kind: str, version: int, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> None:
    """Save ``arrays`` plus a JSON header (``kind``, ``format_version``, ``meta``) as an uncompressed ``.npz``.

    Object arrays are refused: the archive must load with ``allow_pickle=False``.
    """
    for name, array in arrays.items():
        if np.asarray(array).dtype == object:
            raise TypeError(f"array {name!r} has dtype object, which would need pickle")
    header = json.dumps({"kind": kind, "format_version": version, "meta": dict(meta)}, sort_keys=True)
    payload = {name: np.asarray(a) for name, a in arrays.items()}
    payload["__header__"] = np.frombuffer(header.encode("utf-8"), dtype=np.uint8)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **payload)


def peek_kind(path: str | os.PathLike) -> str | None:
    """The ``kind`` recorded in an archive's header without loading its arrays; None if it has none."""
    try:
        with np.load(path, allow_pickle=False) as archive:
            if "__header__" not in archive.files:
                return None
            return json.loads(archive["__header__"].tobytes().decode("utf-8")).get("kind")
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, UnicodeDecodeError):
        return None


def load_npz(path: str | os.PathLike, kind: str, version: int, schema: Mapping[str, tuple]) -> tuple[dict, dict]:
    """Load an archive written by :func:`save_npz`, checking kind, version and every array.

    ``schema`` maps array names to ``(dtype kind chars, ndim)``, e.g. ``{"Q": ("f", 2)}``.
    Returns ``(meta, arrays)``. Raises :class:`ArtifactError` naming the file and the problem.
    """
    path = Path(path)
    hint = f"rebuild it with the command that made it (see README), or point to another {kind} file"
    if not path.is_file():
        raise ArtifactError(f"{path}: no such file; {hint}")
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ArtifactError(f"{path}: not a readable .npz archive ({exc}); {hint}") from exc
    if "__header__" not in arrays:
        raise ArtifactError(f"{path}: has no header, so it was not written by this project; {hint}")
    try:
        header = json.loads(arrays.pop("__header__").tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ArtifactError(f"{path}: header is corrupt ({exc}); {hint}") from exc
    if header.get("kind") != kind:
        raise ArtifactError(f"{path}: holds a {header.get('kind')!r}, not a {kind!r}; pass a {kind} file")
    if header.get("format_version") != version:
        raise ArtifactError(
            f"{path}: {kind} format version {header.get('format_version')!r}, this code reads version {version}; {hint}"
        )
    for name, (dtype_kinds, ndim) in schema.items():
        if name not in arrays:
            raise ArtifactError(f"{path}: array {name!r} is missing; {hint}")
        a = arrays[name]
        if a.dtype.kind not in dtype_kinds or a.ndim != ndim:
            raise ArtifactError(
                f"{path}: array {name!r} has dtype {a.dtype} and {a.ndim} dimensions, expected kind "
                f"{dtype_kinds!r} and {ndim} dimensions; {hint}"
            )
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise ArtifactError(f"{path}: array {name!r} contains NaN or infinity; {hint}")
    return header.get("meta", {}), arrays
