"""What every sub-command shares: the usage error, the data root, the input files.

The argument checks (paths, number ranges) live in :mod:`core.outputs` (stdlib only, so ``fetch-data``
and the demo can run them before numpy or Blender is imported) and the file sources in
:mod:`core.space.sources` (shared with the add-on); both are imported here under the names the
sub-commands use.
"""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

from ..errors import UsageError as CliError  # the name the sub-commands raise
from ..outputs import in_range, not_an_input, not_inside, writable_output
from ..space.sources import load_space, project_file
from ..upstream import store

__all__ = [
    "CliError",
    "add_data_options",
    "basis_of",
    "data_dir",
    "file_labels",
    "in_range",
    "library_index",
    "load_space",
    "not_an_input",
    "not_inside",
    "one_line",
    "project_file",
    "shown",
    "stderr_progress",
    "writable_output",
]


def one_line(message) -> str:
    """``message`` with every run of whitespace (newlines included) made one space."""
    return " ".join(str(message).split())


def file_labels(names) -> list[str]:
    """How each file of ``names`` is named in the output: its stem, or the path as given where another file
    has the same stem (a material's measured and neural files, say), so that no result hides another."""
    distinct = list(dict.fromkeys(str(n) for n in names))  # one file named twice is one file
    stems = [Path(n).stem for n in distinct]
    shared = {s for s in stems if stems.count(s) > 1}
    label = {n: n if s in shared else s for n, s in zip(distinct, stems)}
    return [label[str(n)] for n in names]


def library_index(space, name: str, path) -> int:
    """The index of library material ``name`` of ``space`` (read from ``path``); a :class:`CliError` naming
    close names, and how to list them all, otherwise."""
    try:
        return space.library_index(name)
    except KeyError as exc:
        raise CliError(f"{exc.args[0]} (`python -m core info {shlex.quote(str(path))}` lists them)") from None


def shown(value: float) -> str:
    """A slider value as printed, 5 characters with 2 decimals: -0.004 shows as 0.00, not -0.00."""
    return f"{round(float(value), 2) + 0.0:5.2f}"


def data_dir(args, datasets) -> Path:
    """The data root holding ``datasets``, downloading them first when ``args.download`` allows; else CliError."""
    try:
        return store.resolve_data_dir(
            datasets, allow_download=args.download, progress=store.TerminalProgress() if args.download else None
        )
    except store.DataNotFoundError as exc:
        raise CliError(one_line(exc)) from exc


def add_data_options(parser) -> None:
    """The ``--download`` option of the commands that read the upstream data."""
    parser.add_argument(
        "--download",
        action="store_true",
        help="allow downloading the public upstream data into the user cache if it is missing",
    )


def stderr_progress(done, total, label) -> None:
    """A ``progress(done, total, label)`` callback: one ``\\r``-updated line on a terminal's stderr; into a
    log (stderr not a terminal), a line per tenth of the work, so the log stays readable."""
    if sys.stderr.isatty():
        print(f"\r  [{done:3d}/{total}] {label:<32}", end="" if done < total else "\n", file=sys.stderr, flush=True)
    elif done >= total or done * 10 // max(total, 1) != (done - 1) * 10 // max(total, 1):
        print(f"  [{done:3d}/{total}] {label}", file=sys.stderr, flush=True)


def basis_of(space):
    """The PC basis of a control space, or ``space`` itself when it is a basis."""
    return getattr(space, "basis", space)
