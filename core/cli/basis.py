"""``build-basis`` and ``project``: the PC basis from the neural MERL reconstructions, and files projected into it."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from .common import (add_data_options, basis_of, data_dir, file_labels, in_range, load_space, not_inside,
                     project_file, shown, stderr_progress, writable_output)
from ..upstream.layout import NBRDF, Upstream

# The basis is fitted to the 100 neural MERL reconstructions; more components than materials say nothing.
MAX_COMPONENTS = 100


def cmd_build_basis(args) -> int:
    """``build-basis``: fit the basis to ``merl_nbrdf`` and save it to ``--out``; exit code."""
    from ..space.basis import build_from_nbrdf

    writable_output(args.out, "--out")
    in_range(args.components, "--components", 1, MAX_COMPONENTS, integer=True)
    root = data_dir(args, (NBRDF,))
    not_inside(args.out, [Upstream(root).nbrdf_dir], "--out")
    print(f"building a {args.components}-component basis from {root / 'merl_nbrdf'}", file=sys.stderr)
    space = build_from_nbrdf(Upstream(root).nbrdf_dir, n_components=args.components, progress=stderr_progress)
    space.save(args.out)
    ratio = ", ".join(f"{r:.4f}" for r in space.explained_variance_ratio_)
    print(f"wrote {args.out}: {len(space.cells_)} cells, explained variance {ratio}", file=sys.stderr)
    return 0


def cmd_project(args) -> int:
    """``project``: each file's CIELab coefficients (and, in a control space, its attributes); exit code."""
    from ..space.control import ControlSpace, coordinates

    space = load_space(args.space)
    result = {}
    for name, label in zip(args.files, file_labels(args.files)):
        path = Path(name)
        lab = basis_of(space).to_lab(project_file(basis_of(space), path))
        entry = {"L": lab[:, 0].tolist(), "a": lab[:, 1].tolist(), "b": lab[:, 2].tolist()}
        if isinstance(space, ControlSpace):
            x = coordinates(lab)
            entry["attributes"] = dict(zip(space.attributes, np.round(space.attribute_values(x), 4).tolist()))
            entry["mos"] = dict(zip(space.attributes, np.round(space.mos_values(x), 4).tolist()))
            entry["scores"] = space.score_kind
        result[label] = entry
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        for stem, entry in result.items():
            print(f"{stem:<32} L = " + " ".join(f"{v:8.2f}" for v in entry["L"]))
            for attribute, value in entry.get("attributes", {}).items():
                print(f"    {attribute:<10} {shown(value)}  " + "#" * int(round(20 * value)))
    return 0


def add_cli(sub) -> None:
    """Add ``build-basis`` and ``project`` to an argparse sub-parsers object."""
    p = sub.add_parser("build-basis", help="build the PC basis from the 100 neural MERL reconstructions")
    p.add_argument("--out", required=True, type=Path, help="output .npz file")
    p.add_argument("--components", type=int, default=5, help="number of principal components (default 5)")
    add_data_options(p)
    p.set_defaults(func=cmd_build_basis)

    p = sub.add_parser("project", help="project MERL .binary or neural .h5 files into a basis or control space")
    p.add_argument("space", type=Path, help="basis (.npz) from build-basis, or a control space")
    p.add_argument("files", nargs="+", help="MERL .binary or neural .h5 files")
    p.add_argument("--json", action="store_true", help='print {name: {"L": [...], "a": [...], "b": [...]}}')
    p.set_defaults(func=cmd_project)
