"""``analytic-functionals``: functionals over Beckmann and Principled BSDF parameters (Sec. 7), beside the PC's."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..edit import analytic
from .common import (CliError, add_data_options, data_dir, in_range, load_space, not_an_input, not_inside,
                     writable_output)
from ..upstream.layout import DATASETS, SERRANO


def cmd_analytic_functionals(args) -> int:
    """``analytic-functionals``: fit, train, print the CV table, save the artefact; exit code."""
    log = (lambda message: print(message, file=sys.stderr, flush=True))
    in_range(args.cells, "--cells", 1, integer=True)
    if args.out:
        writable_output(args.out, "--out")
        not_an_input(args.out, (args.basis, args.library_space), "--out")
    if args.library_space:
        space = load_space(args.library_space)
        if not hasattr(space, "library_coefficients"):
            raise CliError(f"{args.library_space} is a PC basis; --library-space needs a control space")
        result = analytic.build_from_space(space, n_cells=args.cells, log=log)
    else:
        datasets = (SERRANO,) if args.basis else DATASETS
        root = data_dir(args, datasets)
        if args.out:
            not_inside(args.out, [root / name for name in datasets], "--out")
        basis = None
        if args.basis:
            loaded = load_space(args.basis)
            basis = getattr(loaded, "basis", loaded)
        result = analytic.build_from_upstream(root, basis, log=log, n_cells=args.cells)
    print(f"5-fold CV MSE per attribute ({result.provenance['scores']} scores; squared score units)")
    print(analytic.format_table(result))
    if args.out:
        result.save(args.out)
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


def add_cli(subparsers) -> argparse.ArgumentParser:
    """Add ``analytic-functionals`` to an argparse sub-parsers object; ``args.func`` returns the exit code."""
    p = subparsers.add_parser(
        "analytic-functionals",
        help="functionals over Beckmann and Principled BSDF parameters (Sec. 7); CV table against the PC space")
    p.add_argument("--out", type=Path, help="write the parameter-space functionals (.npz)")
    p.add_argument("--basis", type=Path, help="reuse the PC basis of this basis or control space (.npz) "
                                              "instead of rebuilding it from merl_nbrdf (about a minute)")
    p.add_argument("--library-space", type=Path, metavar="SPACE",
                   help="no rating data: train on this control space's library and its functionals' scores")
    p.add_argument("--cells", type=int, default=analytic.N_FIT_CELLS,
                   help=f"number of basis cells the fits use (default {analytic.N_FIT_CELLS})")
    add_data_options(p)
    p.set_defaults(func=cmd_analytic_functionals)
    return p
