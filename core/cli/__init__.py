"""Sub-commands of ``python -m core``. Each returns an exit code; errors print one line, never a traceback."""

from __future__ import annotations

import argparse
import os
import sys

from .. import __version__
from ..errors import CoreError
from . import analytic, basis, compare, data, demo, edit, gamut, mos, report, similarity, spaces, validate
from .common import CliError, one_line

__all__ = ["CliError", "build_parser", "main"]

#: The modules that add sub-commands, in the order ``--help`` lists them.
COMMANDS = (basis, spaces, edit, compare, data, demo, mos, similarity, gamut, analytic, report, validate)


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``python -m core``: one sub-command per job, each with ``func`` returning the exit code."""
    parser = argparse.ArgumentParser(prog="python -m core", description=__doc__)
    parser.add_argument("--version", action="version", version=f"perceptual-materials core {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS:
        module.add_cli(sub)
    return parser


def check_options(parser: argparse.ArgumentParser, argv: list[str]) -> None:
    """Refuse a mistyped ``--option`` before argparse parses ``argv``: argparse reports a missing required
    argument or command first ("one of --material --file is required" for ``--materal``), which hides the typo.
    Exits with argparse's usage error (2) naming the option, and the nearest known ones; also for an option
    of one value given twice (argparse keeps the last, so ``--export a.binary --export b.binary`` wrote one)."""
    import difflib

    commands = parser._subparsers._group_actions[0].choices  # argparse keeps its sub-parsers only there
    chosen = next((a for a in argv if not a.startswith("-")), None)
    if chosen is not None and chosen not in commands:
        return  # a mistyped command: argparse names it ("invalid choice") better than any option
    target = commands.get(chosen, parser)
    actions = {o: action for action in target._actions for o in action.option_strings}
    known = list(actions) + ([o for action in parser._actions for o in action.option_strings]
                             if target is not parser else [])
    given = {}
    for i, token in enumerate(argv):
        if token == "--":
            return
        name = token.split("=", 1)[0]
        # Long options only (a negative number is a value); argparse reads a token with a space as a value too.
        if not name.startswith("--") or len(name) < 3 or " " in token:
            continue
        matches = [o for o in known if o == name] or [o for o in known if o.startswith(name)]
        if not matches:
            near = difflib.get_close_matches(name, known, n=2, cutoff=0.6)
            target.error(f"unrecognized option {name}" + (f" (did you mean {' or '.join(near)}?)" if near else ""))
        action = actions.get(matches[0]) if len(matches) == 1 else None  # an ambiguous one: argparse says so
        if isinstance(action, argparse._StoreAction):  # one value: a second would silently replace the first
            shown = token if "=" in token else " ".join(argv[i : i + 2])
            if action in given:
                target.error(f"{matches[0]} is given twice ({given[action]}, then {shown}); give it once")
            given[action] = shown


def _os_error_line(exc: OSError) -> str:
    """One line naming the file and the system's reason, e.g. ``out.npz: No space left on device``."""
    reason = exc.strerror or str(exc)
    names = [str(n) for n in (exc.filename, exc.filename2) if n is not None]
    return f"{' -> '.join(names)}: {reason}" if names else reason


def _quiet_stdout() -> None:
    """Point stdout at devnull, so the interpreter's final flush cannot raise on a closed pipe again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def main(argv=None) -> int:
    """Run ``python -m core``; every failure a user can cause ends in one ``error:`` line and exit 1.

    A last-resort net under the sub-commands' own checks: :class:`CoreError` prints its message,
    ``OSError`` names the file and the reason, ``MemoryError`` says so; Ctrl-C exits with 130 and a
    closed pipe (``| head``) with 141, as a shell's SIGPIPE would, silently. Other exceptions are bugs
    and keep their traceback.
    """
    parser = build_parser()
    check_options(parser, sys.argv[1:] if argv is None else list(argv))
    args = parser.parse_args(argv)
    try:
        try:
            return args.func(args)
        finally:
            # Flush here, inside the net: a closed pipe then raises now, not at interpreter exit.
            sys.stdout.flush()
    except BrokenPipeError:
        _quiet_stdout()
        return 141
    except CoreError as exc:
        print(f"error: {one_line(exc)}", file=sys.stderr)
        return 1
    except MemoryError:
        print("error: out of memory; the input is larger than this machine can hold (check its size), "
              "or close other programs and retry", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"error: {_os_error_line(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
