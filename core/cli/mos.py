"""``mos``: mean opinion scores from the raw Serrano et al. 2016 surveys, written as a ratings CSV."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import CoreError
from ..outputs import not_an_input, not_inside, writable_output
from ..perception import ratings
from ..upstream import store
from ..upstream.layout import SERRANO, Upstream


def run_mos(args) -> int:
    """Body of ``mos``: compute MOS from a survey folder and write the wide CSV; return an exit code.

    Prints the counts report to stderr. 0 on success, 1 on any problem (printed as one ``error:`` line).
    """
    try:
        writable_output(args.out, "--out")
        not_an_input(args.out, (args.names,), "--out")
        survey_dir = args.survey_dir
        if survey_dir is None:
            survey_dir = Upstream(store.resolve_data_dir((SERRANO,))).surveys_dir
        # Never write over the rating data the command reads: the surveys or the names.txt beside them.
        not_inside(args.out, [survey_dir], "--out")
        not_an_input(args.out, (Path(survey_dir) / "names.txt", Path(survey_dir).parent / "names.txt"), "--out")
        table, report = ratings.compute_mos(survey_dir, names=args.names)
        ratings.write_ratings_csv(args.out, table, layout="long" if args.long else "wide")
    except (CoreError, OSError, ValueError) as exc:  # DataNotFoundError is an OSError
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    print(report.summary(), file=sys.stderr)
    print(f"wrote {table.shape[0]} x {table.shape[1]} scores to {args.out}", file=sys.stderr)
    return 0


def add_cli(subparsers) -> argparse.ArgumentParser:
    """Add the ``mos`` sub-command to an ``argparse`` sub-parsers object; return its parser.

    ``args.func`` is :func:`run_mos`, so a main can do ``return args.func(args)``.
    """
    parser = subparsers.add_parser(
        "mos",
        help="mean opinion scores from the raw Serrano et al. 2016 surveys",
        description="Compute the mean opinion scores (in [0, 1]) of every stimulus on the 14 perceptual "
        "attributes from the raw survey files, by the authors' filtering rules, and write them as a ratings CSV: "
        "one row per stimulus, columns 'stimulus' then the attributes in the paper's order.",
    )
    parser.add_argument("survey_dir", nargs="?", default=None, metavar="SURVEY_DIR",
                        help="the surveys folder (or the serrano2016 folder holding it); default: the "
                             "serrano2016 dataset from the data root")
    parser.add_argument("--out", required=True, metavar="CSV", help="ratings CSV to write (atomically)")
    parser.add_argument("--names", default=None, metavar="FILE",
                        help="stimulus list (default: names.txt beside the surveys folder)")
    parser.add_argument("--long", action="store_true",
                        help="write the long layout (stimulus,attribute,score) instead of the wide one")
    parser.set_defaults(func=run_mos)
    return parser
