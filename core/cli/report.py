"""``report``: the HTML analysis report of a control space, with the paper's Figs. 5-8 and 11."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..report import paper
from ..space.control import ControlSpace
from ..upstream.store import DataNotFoundError, resolve_data_dir
from .common import CliError, load_space, not_an_input, not_inside, writable_output
from ..upstream.layout import DATASETS, SERRANO, Upstream


def cmd_report(args) -> int:
    """``report``: build the page for a saved space, or for the human-rated space built from the data."""
    log = (lambda message: print(message, file=sys.stderr, flush=True))
    writable_output(args.out, "--out", folder=True)
    if args.space:
        not_an_input(args.out, (args.space,), "--out")
    root = None
    try:
        root = resolve_data_dir((SERRANO,) if args.space else DATASETS,
                                allow_download=args.download)
    except DataNotFoundError as exc:
        if not args.space:
            raise CliError(f"{' '.join(str(exc).split())}; or pass --space SPACE.npz") from None
    if root is not None:
        not_inside(args.out, Upstream(root).dataset_dirs(), "--out")
    if args.space:
        space = load_space(args.space)
        if not isinstance(space, ControlSpace):
            raise CliError(f"{args.space} is a PC basis; the report needs a control space")
    else:
        from ..space.build import build_human_space

        log("building the human-rated space from the upstream data (about two minutes)")
        space = build_human_space(root, log=log)
    data = None
    if root is not None:
        log("reading the ratings")
        data = paper.load_rating_data(root, space)
    report = paper.build_report(args.out, space, data, log=log)
    print(f"wrote {report.index} with {len(report.figures)} figures")
    for note in report.missing:
        print(f"  missing: {note}")
    if report.fig8:
        print(f"Fig. 8: Pearson r over the {report.fig8['n_stated']} stated entries "
              f"{report.fig8['pearson_r_stated_entries']:.4f}; over all {report.fig8['n_all']} printed entries "
              f"{report.fig8['pearson_r_all_entries']:.4f}")
    return 0


def add_cli(subparsers) -> argparse.ArgumentParser:
    """Add ``report`` to an argparse sub-parsers object; ``args.func`` returns the exit code."""
    p = subparsers.add_parser("report", help="HTML analysis report with the paper's Figs. 5-8 and 11")
    p.add_argument("--out", required=True, type=Path, help="output folder (index.html and PNGs)")
    p.add_argument("--space", type=Path, help="a saved control space; default: build the human-rated one from the data")
    p.add_argument("--download", action="store_true", help="allow downloading the upstream data if missing")
    p.set_defaults(func=cmd_report)
    return p
