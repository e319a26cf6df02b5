"""``gamut``: a material moved into a reproducible set along an attribute's iso-contour (Fig. 15)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..edit import gamut
from ..space.control import ControlSpace, coordinates
from ..space.hull import Hull
from .common import CliError, library_index, load_space


def _parse_box(text: str, dim: int) -> gamut.Box:
    lo_text, sep, hi_text = text.partition(":")
    try:
        lo = [float(v) for v in lo_text.split(",")]
        hi = [float(v) for v in hi_text.split(",")]
    except ValueError:
        raise CliError(f"--box {text!r}: expected lo1,...,lo{dim}:hi1,...,hi{dim} (numbers)") from None
    if not sep or len(lo) != dim or len(hi) != dim:
        raise CliError(f"--box {text!r}: expected {dim} lower and {dim} upper bounds, as lo1,...:hi1,...")
    try:
        return gamut.Box(lo, hi)
    except ValueError as exc:
        raise CliError(f"--box: {exc}") from None


def _printable_hull(space: ControlSpace, names: str, where) -> Hull:
    idx = [library_index(space, n.strip(), where) for n in names.split(",") if n.strip()]
    if len(set(idx)) <= space.hull.dim:
        raise CliError(f"--printable: name at least {space.hull.dim + 1} different materials (the printable "
                       f"gamut is their hull in {space.hull.dim}-D), got {len(set(idx))}")
    x = coordinates(space.basis.to_lab(space.library_coefficients[idx]))
    try:
        return Hull(x)
    except ValueError as exc:
        raise CliError(f"--printable: {exc}") from None


def cmd_gamut(args) -> int:
    """``gamut``: map a library material into a box or a printable hull keeping one attribute; exit code."""
    space = load_space(args.space)
    if not isinstance(space, ControlSpace):
        raise CliError(f"{args.space} is a PC basis; gamut mapping needs a control space")
    if args.keep not in space.attributes:
        raise CliError(f"unknown attribute {args.keep!r}; known: {', '.join(space.attributes)}")
    coefficients = space.library_coefficients[library_index(space, args.material, args.space)]
    target = _parse_box(args.box, space.hull.dim) if args.box else _printable_hull(space, args.printable, args.space)
    x0 = coordinates(space.basis.to_lab(coefficients))
    try:
        result = gamut.gamut_map(space, x0, args.keep, target)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    others = dict(zip(space.attributes, (space.attribute_values(result.x) - space.attribute_values(x0)).tolist()))
    report = {"material": args.material, "space": space.label, "coordinates_before": x0.tolist(),
              **result.to_dict(), "attribute_changes": others}
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    print(f"{args.material} in {space.label}, keeping {args.keep}")
    print("  before " + " ".join(f"{v:7.3f}" for v in x0))
    print("  after  " + " ".join(f"{v:7.3f}" for v in result.x) + f"   (moved {result.distance:.4f}, {result.method})")
    print(f"  inside the target set: {'yes' if result.inside else 'no'}")
    print(f"  {args.keep}: {result.before:.4f} -> {result.after:.4f} (drift {result.drift:+.4f})")
    for attribute, change in others.items():
        if attribute != args.keep:
            print(f"    {attribute:<10} {change:+.3f}")
    return 0


def add_cli(subparsers) -> argparse.ArgumentParser:
    """Add ``gamut`` to an argparse sub-parsers object; ``args.func`` returns the exit code."""
    p = subparsers.add_parser("gamut", help="move a material into a reproducible set along an attribute's "
                                            "iso-contour (Fig. 15)")
    p.add_argument("space", type=Path, help="a control space (.npz)")
    p.add_argument("--material", required=True, help="library material to map")
    p.add_argument("--keep", required=True, help="attribute to hold fixed (e.g. glossy)")
    target = p.add_mutually_exclusive_group(required=True)
    target.add_argument("--box", metavar="LO1,..,LO5:HI1,..,HI5",
                        help="reproducible box in control coordinates (write --box=... when LO1 is negative)")
    target.add_argument("--printable", metavar="NAME,NAME,...",
                        help="library materials known to be reproducible; their convex hull is the target")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_gamut)
    return p
