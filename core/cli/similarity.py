"""``similarity``: per-attribute distances of two materials beside a cosine-weighted RMSE (Fig. 13)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ..edit import similarity
from ..space.control import ControlSpace
from .common import CliError, file_labels, in_range, library_index, load_space, project_file


def _material(space: ControlSpace, name: str, where) -> tuple[str, np.ndarray]:
    """(label, coefficients (K, 3)) of a library name or a .binary/.h5 file (``where``: the space's path)."""
    path = Path(name)
    if path.suffix.lower() in (".binary", ".h5"):
        return path.stem, project_file(space.basis, path)  # it refuses folders, FIFOs and missing files
    return name, space.library_coefficients[library_index(space, name, where)]


def cmd_similarity(args) -> int:
    """``similarity``: compare two materials, or search the Fig. 13 example; exit code."""
    in_range(args.tolerance, "--tolerance", 0.0, 1.0)
    space = load_space(args.space)
    if not isinstance(space, ControlSpace):
        raise CliError(f"{args.space} is a PC basis; similarity needs a control space (`python -m core build-space`)")
    if args.find_example and args.a:
        raise CliError("give either two materials A B or --find-example, not both (--find-example searches the "
                       "library for its own three)")
    if args.find_example:
        try:
            ex = similarity.find_example(space, args.attribute, args.tolerance)
        except (KeyError, ValueError) as exc:
            raise CliError(str(exc.args[0])) from None
        if args.json:
            print(json.dumps(ex.to_dict(), indent=1))
            return 0
        print(f"in {space.label}:")
        pairs = (("A-B", ex.b, ex.rmse_ab, ex.distance_ab), ("A-C", ex.c, ex.rmse_ac, ex.distance_ac))
        for pair, other, rmse, d in pairs:
            print(f"  {pair}  {ex.a} - {other}: cosine-weighted RMSE {rmse:.5g} 1/sr, {ex.attribute} distance {d:.4f}")
        ratio = abs(ex.rmse_ab - ex.rmse_ac) / max(ex.rmse_ab, ex.rmse_ac)
        gap = abs(ex.distance_ac - ex.distance_ab)
        print(f"  the RMSEs differ by {ratio:.2%}; the {ex.attribute} distances by {gap:.3f}")
        return 0
    if not args.b:
        raise CliError("give two materials A B (library names or .binary/.h5 files), or --find-example")
    (name_a, ca), (name_b, cb) = _material(space, args.a, args.space), _material(space, args.b, args.space)
    if name_a == name_b and args.a != args.b:  # two files of one name (a/x.binary, b/x.binary): by their paths
        name_a, name_b = file_labels([args.a, args.b])
    result = {"a": name_a, "b": name_b, "space": space.label, "scores": space.score_kind,
              **similarity.compare(space, ca, cb)}
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"{name_a} vs {name_b} in {space.label}")
    print(f"  cosine-weighted RMSE {result['cosine_weighted_rmse']:.5g} 1/sr "
          f"(luminance {result['cosine_weighted_rmse_luminance']:.5g})")
    for attribute, d in result["attribute_distance"].items():
        print(f"  {attribute:<10} {d:6.3f}  " + "#" * int(round(40 * d)))
    return 0


def add_cli(subparsers) -> argparse.ArgumentParser:
    """Add ``similarity`` to an argparse sub-parsers object; ``args.func`` returns the exit code."""
    p = subparsers.add_parser("similarity", help="per-attribute distances of two materials beside a "
                                                 "cosine-weighted RMSE (Fig. 13)")
    p.add_argument("space", type=Path, help="a control space (.npz)")
    p.add_argument("a", nargs="?", help="library material name, or a MERL .binary / neural .h5 file")
    p.add_argument("b", nargs="?", help="the second material")
    p.add_argument("--find-example", action="store_true",
                   help="search two pairs with nearly equal RMSE but very different --attribute")
    p.add_argument("--attribute", default="bright", help="attribute for --find-example (default bright)")
    p.add_argument("--tolerance", type=float, default=0.01,
                   help="relative RMSE difference allowed between the pairs, in [0, 1] (default 0.01)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_similarity)
    return p
