"""Checks on a command's arguments, run before any work: can an output path be written, is it one of the
inputs, is a number within its range.

Stdlib only (``fetch-data`` runs where numpy may not be imported yet). Each check raises
:class:`~core.errors.UsageError` with one line naming the option, the path or value and what to do.

Missing parent folders are *accepted*: the atomic writer creates them (``artifact.atomic_path`` makes
parents), so a check refuses only what cannot work. Nothing is created or changed on disk by a check.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

from .errors import UsageError


def in_range(value, option: str, low=None, high=None, *, integer: bool = False):
    """``value`` if it is a finite number within ``[low, high]`` (either bound may be None); else UsageError."""
    if value is None:
        return None
    ok = math.isfinite(value) and (low is None or value >= low) and (high is None or value <= high)
    if not ok:
        fmt = "{:d}" if integer else "{:g}"
        lo, hi = (None if v is None else fmt.format(v) for v in (low, high))
        bounds = (f"between {lo} and {hi}" if lo is not None and hi is not None
                  else f"at least {lo}" if lo is not None else f"at most {hi}")
        kind = "an integer" if integer else "a number"
        raise UsageError(f"{option} {value!r}: must be {kind} {bounds}")
    return value


def writable_output(path, option: str, *, folder: bool = False) -> Path:
    """``path`` as a Path if the command can write it there; else :class:`~core.errors.UsageError` naming ``option``.

    Runs before any long work, so a build never fails at its end on a path it could have refused at
    its start. ``folder`` says the output is a folder of files (``report``, ``demo``), not one file.
    A missing parent folder is fine: the atomic writer creates it (``artifact.atomic_path`` makes
    parents), so this only refuses when that cannot work: an existing folder where a file is expected
    (or a file or FIFO where a folder is), an ancestor that is a file, or a nearest existing folder
    this process cannot write in. Nothing is created or changed on disk.
    """
    path = Path(path).expanduser()
    what = "folder" if folder else "file"
    if path.exists() or path.is_symlink():
        if folder and not path.is_dir():
            raise UsageError(f"{option} {path}: exists and is not a directory; name a folder to write into")
        if not folder and path.is_dir():
            raise UsageError(f"{option} {path}: is a folder; name the {what} to write, e.g. {path / 'out'}")
        if not folder and not path.is_file():
            raise UsageError(f"{option} {path}: exists and is not a regular file (a FIFO or device?); "
                           f"name a plain {what}")
    existing = path if folder and path.is_dir() else path.parent
    while not existing.exists():
        if existing.is_symlink():
            raise UsageError(f"{option} {path}: {existing} is a broken link; name another {what}")
        existing = existing.parent
    if not existing.is_dir():
        raise UsageError(f"{option} {path}: {existing} is a file, not a folder; name another {what}")
    if not _can_write_in(existing):
        raise UsageError(f"{option} {path}: cannot write in {existing} (permission denied or read-only); "
                       f"name another {what}")
    return path


def _can_write_in(folder: Path) -> bool:
    """Whether a file can be created in the existing ``folder``: a real probe, since root ignores modes."""
    if not os.access(folder, os.W_OK | os.X_OK):
        return False
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-probe.", dir=folder)
    except OSError:
        return False
    os.close(fd)
    os.unlink(probe)
    return True


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return Path(os.path.abspath(a)) == Path(os.path.abspath(b))


def not_an_input(output, inputs, option: str) -> None:
    """Refuse an output that is (or, for a folder output, contains) one of the command's inputs.

    ``inputs`` are paths or None; an input is matched by :func:`os.path.samefile` (hard links and
    symbolic links included) or, when it does not exist yet, by its absolute path.
    """
    if output is None:
        return
    output = Path(output).expanduser()
    for item in inputs:
        if item is None:
            continue
        item = Path(item).expanduser()
        if _same_file(output, item):
            raise UsageError(f"{option} {output}: is also an input of this command ({item}); "
                           "writing it would destroy the input, name another output")


def not_inside(output, folders, option: str) -> None:
    """Refuse an output inside one of ``folders`` (the upstream datasets the command reads)."""
    out = Path(os.path.realpath(Path(output).expanduser()))
    for folder in folders:
        folder = Path(os.path.realpath(folder))
        if out == folder or folder in out.parents:
            raise UsageError(f"{option} {output}: lies inside the upstream data folder {folder}, which this "
                           "command reads; write elsewhere")
