"""``demo``: the headless demo, a PC space from analytic materials with plots (no data, no network).

:func:`main` runs it on its own (``--out DIR [--seed N] [--quick]``), printing its errors itself.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import CoreError
from ..report import demo
from .common import in_range, writable_output


def cmd_demo(args) -> int:
    """Run the demo for parsed ``args`` (``out``, ``seed``, ``quick``); print where the files are; exit code."""
    try:
        writable_output(args.out, "--out", folder=True)
        # numpy's generators take seeds in [0, 2**128); the CLI keeps to the integers a user types.
        in_range(args.seed, "--seed", 0, 2**63 - 1, integer=True)
        summary = demo.run_demo(args.out, seed=args.seed, quick=args.quick)
    except (CoreError, OSError) as exc:  # demo.main is an entry point of its own, so it prints the line
        print(f"error: {exc}", file=sys.stderr)
        return 1
    ratio = summary["basis"]["explained_variance_ratio"]
    print(f"demo: {summary['library']['size']} analytic materials (not measured, not human-rated), "
          f"{len(ratio)} PCs explain {100 * sum(ratio):.1f}% of the variance")
    for name in summary["files"]:
        print(f"  {Path(args.out) / name}")
    return 0


_DESCRIPTION = (
    "Build a 5-component principal-component space from procedurally generated analytic materials "
    "(no data directory, no network) and write summary.json and PNG plots into DIR. The space is a "
    "stand-in for the paper's, which is learned from measured BRDFs."
)


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder (created)")
    parser.add_argument("--seed", type=int, default=2016, help="seed of the procedural library (default 2016)")
    parser.add_argument("--quick", action="store_true",
                        help=f"{demo.QUICK_PER_FAMILY} materials per family and a coarser phi_d stride "
                             "(seconds; for tests)")
    parser.set_defaults(func=cmd_demo)


def add_cli(subparsers) -> argparse.ArgumentParser:
    """Add the ``demo`` sub-command to an ``argparse`` sub-parsers object; return its parser.

    Its ``func`` default is :func:`cmd_demo`, which returns the exit code.
    """
    parser = subparsers.add_parser(
        "demo",
        help="headless demo: a PC space from analytic materials, with plots (no data, no network)",
        description=_DESCRIPTION,
    )
    _add_arguments(parser)
    return parser


def main(argv=None) -> int:
    """``demo`` on its own: parse ``argv`` (``--out DIR [--seed N] [--quick]``) and run; exit code."""
    parser = argparse.ArgumentParser(prog="python -m core demo", description=_DESCRIPTION)
    _add_arguments(parser)
    args = parser.parse_args(argv)
    return args.func(args)
