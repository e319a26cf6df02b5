"""``edit``: a material edited by perceptual attributes and colour, printed or exported as a MERL file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .. import limits
from .common import CliError, in_range, library_index, load_space, not_an_input, project_file, shown, writable_output


def _parse_assignments(items, option, default=None, low=None, high=None, meaning="") -> dict[str, float]:
    """``NAME=VALUE`` items as {name: value}; each value finite and within ``[low, high]`` (None: unbounded)."""
    values = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        if not sep and default is None:
            raise CliError(f"{option} {item!r}: expected NAME=VALUE, e.g. {option} metallic=0.8")
        if not name.strip():
            raise CliError(f"{option} {item!r}: the attribute name is missing, e.g. {option} metallic=0.8")
        if name.strip() in values:
            raise CliError(f"{option} names {name.strip()!r} twice; give each attribute once")
        try:
            number = float(value) if sep else default
        except ValueError:
            raise CliError(f"{option} {item!r}: {value!r} is not a number") from None
        if not np.isfinite(number) or (low is not None and number < low) or (high is not None and number > high):
            bounds = f"in [{low:g}, {high:g}]" if high is not None else f"a number >= {low:g}"
            raise CliError(f"{option} {item!r}: the value must be {bounds}{meaning}")
        values[name.strip()] = number
    return values


def _check_colour_options(args) -> None:
    """The colour controls within the add-on's slider ranges (core/limits.py), before any work."""
    for option, value, (low, high) in (("--hue", args.hue, limits.HUE_SHIFT_DEG),
                                       ("--saturation", args.saturation, limits.SATURATION),
                                       ("--lightness", args.lightness, limits.LIGHTNESS)):
        in_range(value, option, low, high)


def cmd_edit(args) -> int:
    """``edit``: a library material or a file edited by attribute targets and colour; exit code."""
    from ..brdf import merl
    from ..space.control import ControlSpace, coordinates
    from ..edit.state import EditState, reconstruct

    _check_colour_options(args)
    targets = _parse_assignments(args.set, "--set", low=0.0, high=1.0, meaning=" (the sliders' scale)")
    hold = _parse_assignments(args.hold, "--hold", default=1.0, low=limits.HOLD_WEIGHT[0], high=limits.HOLD_WEIGHT[1],
                              meaning=" (a weight; 1 is as strong as a target)")
    if hold and not targets:
        raise CliError("--hold keeps attributes near their values while --set moves others; "
                       "give --set ATTR=VALUE too (holds act in the attribute solve, which colour options alone "
                       "do not run)")
    both = sorted(set(hold) & set(targets))
    if both:
        raise CliError(f"{', '.join(both)}: both set and held; --set moves an attribute, --hold keeps it, "
                       "so give each attribute to one of them")
    if args.export:
        writable_output(args.export, "--export")
        not_an_input(args.export, (args.space, args.file), "--export")
        if args.export.suffix.lower() != ".binary":
            raise CliError(f"--export {args.export}: the edited BRDF is written as a MERL table; name the file "
                           f"with .binary (e.g. {args.export.with_suffix('.binary').name})")
    space = load_space(args.space)
    if not isinstance(space, ControlSpace):
        raise CliError(f"{args.space} is a PC basis; editing needs a control space (`python -m core build-space`)")
    if args.material:
        coefficients = space.library_coefficients[library_index(space, args.material, args.space)]
        source = args.material
    else:
        coefficients = project_file(space.basis, Path(args.file))
        source = Path(args.file).stem
    unknown = sorted((set(targets) | set(hold)) - set(space.attributes))
    if unknown:
        raise CliError(f"unknown attribute(s) {', '.join(unknown)}; known: {', '.join(space.attributes)}")
    lab = space.basis.to_lab(coefficients)
    try:
        state = EditState(space, lab, source, hold=hold, slide=not args.no_slide)
        state.set_colour(args.hue, args.saturation, args.lightness)
        state.set_attributes(targets)
        outcome = state.outcome()
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    report = {
        "material": source,
        "space": space.label,
        "scores": space.score_kind,
        "targets": targets,
        "hold": hold,
        "reached": outcome.reached,
        "reaching_material": None if outcome.reached else state.reaching_material(),
        "start_outside_hull": round(state.start_outside(), 6),
        "at_boundary": outcome.at_boundary,
        "before": outcome.before,
        "after": outcome.after,
        "coordinates": {"before": coordinates(lab).tolist(), "after": coordinates(outcome.lab).tolist()},
        "lab": outcome.lab.tolist(),
        "colour": {"hue_shift_deg": args.hue, "saturation": args.saturation, "lightness": args.lightness},
    }
    coloured = (args.hue, args.saturation, args.lightness) != (0.0, 1.0, 1.0)
    if coloured:
        # The colour controls move L after the solve, so the attributes they leave differ from the solve's.
        report["after_solve"] = state.attributes(coloured=False)
    if args.export:
        table, measured = reconstruct(space, outcome.lab)
        merl.write_binary(args.export, table, measured)
        report["export"] = str(args.export)
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    print(f"{source} in {space.label}")
    for attribute in space.attributes:
        mark = " <- target" if attribute in targets else f" <- held (weight {hold[attribute]:g})" \
            if attribute in hold else ""
        print(f"  {attribute:<10} {shown(outcome.before[attribute])} -> {shown(outcome.after[attribute])}{mark}")
    if targets:
        where = " on the boundary of the space" if outcome.at_boundary else ""
        if outcome.reached:
            print(f"  target reached{where}")
        elif hold and _reached_without_holds(space, lab, source, targets, args):
            print(f"  target not reached: holding {', '.join(hold)} stopped it (without the holds it is reached; "
                  "lower weights reach further)")
        else:
            other = state.reaching_material()
            print(f"  target not reached: the closest from this start{where}"
                  + (f"; {other} has the values asked for (--material {other})" if other else "")
                  + state.outside_note())
        if coloured:
            print("  (by the attribute solve; the colour options then moved the values shown)")
    elif not coloured:
        print("  nothing edited: these are the material's own values (give --set ATTR=VALUE or a colour option "
              "to edit it)")
    if args.export:
        print(f"  wrote {args.export}")
    return 0


def _reached_without_holds(space, lab, source, targets, args) -> bool:
    """Whether the same edit without its holds reaches its targets: then the holds, not the space, stopped it."""
    from ..edit.state import EditState

    free = EditState(space, lab, source, slide=not args.no_slide)
    free.set_attributes(targets)
    return free.reached


def add_cli(sub) -> None:
    """Add ``edit`` to an argparse sub-parsers object."""
    p = sub.add_parser("edit", help="edit a material by perceptual attributes and colour")
    p.add_argument("space", type=Path, help="control space (.npz)")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--material", help="a material of the space's library (e.g. red-fabric; "
                        "`python -m core info SPACE` lists them)")
    source.add_argument("--file", help="a MERL .binary or neural .h5 file")
    p.add_argument("--set", action="append", metavar="ATTR=VALUE", help="target on the sliders' [0, 1] scale")
    p.add_argument("--hold", action="append", metavar="ATTR[=WEIGHT]", help="keep an attribute near its value")
    p.add_argument("--hue", type=float, default=0.0, metavar="DEG",
                   help="rotate the colour's hue (degrees, {:g} to {:g})".format(*limits.HUE_SHIFT_DEG))
    p.add_argument("--saturation", type=float, default=1.0,
                   help="scale the colour's saturation (1 keeps it; {:g} to {:g})".format(*limits.SATURATION))
    p.add_argument("--lightness", type=float, default=1.0,
                   help="scale the luminance: lighter or darker, same chromaticity (1 keeps it, 0.5 halves it; "
                   "{:g} to {:g})".format(*limits.LIGHTNESS))
    p.add_argument("--no-slide", action="store_true", help="stop at the hull boundary (the paper's editor)")
    p.add_argument("--export", type=Path, metavar="OUT.binary", help="write the edited BRDF as a MERL file")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_edit)
