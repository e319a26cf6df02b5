"""``build-space``, ``build-default`` and ``info``: control spaces built, and described."""

from __future__ import annotations

import json
import sys
import textwrap
from pathlib import Path

from .common import CliError, add_data_options, data_dir, load_space, not_inside, writable_output
from ..upstream.layout import DATASETS, Upstream


def _log(message) -> None:
    print(message, file=sys.stderr, flush=True)


def cmd_build_space(args) -> int:
    """``build-space``: the human-rated control space from the upstream data, saved to ``--out``; exit code."""
    from ..space.build import build_human_space

    writable_output(args.out, "--out")
    root = data_dir(args, DATASETS)
    not_inside(args.out, Upstream(root).dataset_dirs(), "--out")
    space = build_human_space(root, log=_log)
    space.save(args.out)
    print(f"wrote {args.out}: {space.label}", file=sys.stderr)
    for attribute, mse in zip(space.attributes, space.functionals.cv_mse_):
        print(f"  {attribute:<10} 5-fold CV MSE {mse:.4f}", file=sys.stderr)
    return 0


def cmd_build_default(args) -> int:
    """``build-default``: the offline default space (analytic library, predicted scores); exit code."""
    from ..space.build import build_default_space

    writable_output(args.out, "--out")
    space = build_default_space(log=_log)
    space.save(args.out)
    print(f"wrote {args.out}: {space.label}", file=sys.stderr)
    return 0


def cmd_info(args) -> int:
    """``info``: label, library, hull and cross-validated MSE of a control space; exit code."""
    from ..space.control import ControlSpace

    space = load_space(args.space)
    if not isinstance(space, ControlSpace):
        raise CliError(f"{args.space} is a PC basis, not a control space; build one with `python -m core build-space`")
    info = space.info()
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    print(info["label"])
    print(f"  library: {info['library']} materials; hull: {info['hull']['vertices']} vertices, "
          f"{info['hull']['facets']} facets; basis cells: {info['basis_cells']}")
    print(textwrap.fill(", ".join(space.library_names), 110, initial_indent="  materials: ", break_on_hyphens=False,
                        subsequent_indent="    "))
    for attribute, mse in info["cv_mse"].items():
        print(f"  {attribute:<10} CV MSE {mse:.4f}")
    provenance = info["provenance"]
    for key in sorted(provenance):  # what it was built from and how (--json gives it whole)
        value = provenance[key]
        text = json.dumps(value) if isinstance(value, (dict, list)) else str(value)
        print(f"  {key}: {text if len(text) <= 100 else text[:97] + '...'}")
    return 0


def add_cli(sub) -> None:
    """Add ``build-space``, ``build-default`` and ``info`` to an argparse sub-parsers object."""
    p = sub.add_parser("build-space", help="build the human-rated control space from the upstream data")
    p.add_argument("--out", required=True, type=Path, help="output .npz file")
    add_data_options(p)
    p.set_defaults(func=cmd_build_space)

    p = sub.add_parser("build-default", help="build the offline default space (analytic library, predicted scores)")
    p.add_argument("--out", required=True, type=Path, help="output .npz file")
    p.set_defaults(func=cmd_build_default)

    p = sub.add_parser("info", help="what a control space is: materials, attributes, CV MSE, provenance")
    p.add_argument("space", type=Path, help="control space (.npz)")
    p.add_argument("--json", action="store_true", help="print everything, the whole provenance included, as JSON")
    p.set_defaults(func=cmd_info)
