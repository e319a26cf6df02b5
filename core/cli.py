"""Sub-commands of ``python -m core``. Each returns an exit code; errors print one line, never a traceback."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from . import __version__
from .edit import analytic as analytic_space
from .upstream import store as data
from .report import demo
from .edit import gamut
from . import limits
from .perception import ratings
from .edit import similarity
from .render import validate
from .report import paper as analysis_report  # cmd_edit has a local named report
from .errors import CoreError
from .errors import UsageError as CliError  # the name the sub-commands raise
# The path checks (core/outputs.py, stdlib only, so fetch-data uses them too) and the file sources
# (core/space/sources.py, shared with the add-on) are re-exported under the names the sub-commands import.
from .outputs import not_an_input, not_inside, writable_output  # noqa: F401
from .space.sources import load_space as _load_space
from .space.sources import project_file


# -- checks every command runs before its work ----------------------------------------------------
def in_range(value, option: str, low=None, high=None, *, integer: bool = False):
    """``value`` if it is a finite number within ``[low, high]`` (either bound may be None); else CliError."""
    import math

    if value is None:
        return None
    ok = math.isfinite(value) and (low is None or value >= low) and (high is None or value <= high)
    if not ok:
        fmt = "{:d}" if integer else "{:g}"
        lo, hi = (None if v is None else fmt.format(v) for v in (low, high))
        bounds = (f"between {lo} and {hi}" if lo is not None and hi is not None
                  else f"at least {lo}" if lo is not None else f"at most {hi}")
        kind = "an integer" if integer else "a number"
        raise CliError(f"{option} {value!r}: must be {kind} {bounds}")
    return value


def _one_line(message: str) -> str:
    return " ".join(str(message).split())


def _data_dir(args, datasets) -> Path:
    try:
        return data.resolve_data_dir(
            datasets, allow_download=args.download, progress=data.TerminalProgress() if args.download else None
        )
    except data.DataNotFoundError as exc:
        raise CliError(_one_line(exc)) from exc




def _add_data_options(parser):
    parser.add_argument(
        "--download",
        action="store_true",
        help="allow downloading the public upstream data into the user cache if it is missing",
    )


def _stderr_progress(done, total, label):
    print(f"\r  [{done:3d}/{total}] {label:<32}", end="" if done < total else "\n", file=sys.stderr, flush=True)


# The basis is fitted to the 100 neural MERL reconstructions; more components than materials say nothing.
MAX_COMPONENTS = 100


# -- build-basis --------------------------------------------------------------------------------
def cmd_build_basis(args) -> int:
    from .space.basis import build_from_nbrdf

    writable_output(args.out, "--out")
    in_range(args.components, "--components", 1, MAX_COMPONENTS, integer=True)
    root = _data_dir(args, ("merl_nbrdf",))
    not_inside(args.out, [root / "merl_nbrdf"], "--out")
    print(f"building a {args.components}-component basis from {root / 'merl_nbrdf'}", file=sys.stderr)
    space = build_from_nbrdf(root / "merl_nbrdf", n_components=args.components, progress=_stderr_progress)
    space.save(args.out)
    ratio = ", ".join(f"{r:.4f}" for r in space.explained_variance_ratio_)
    print(f"wrote {args.out}: {len(space.cells_)} cells, explained variance {ratio}", file=sys.stderr)
    return 0


# -- project ------------------------------------------------------------------------------------
def _basis(space):
    return getattr(space, "basis", space)


def cmd_project(args) -> int:
    from .space.control import ControlSpace, coordinates

    space = _load_space(args.space)
    result = {}
    for name in args.files:
        path = Path(name)
        lab = _basis(space).to_lab(project_file(_basis(space), path))
        entry = {"L": lab[:, 0].tolist(), "a": lab[:, 1].tolist(), "b": lab[:, 2].tolist()}
        if isinstance(space, ControlSpace):
            x = coordinates(lab)
            entry["attributes"] = dict(zip(space.attributes, np.round(space.attribute_values(x), 4).tolist()))
            entry["mos"] = dict(zip(space.attributes, np.round(space.mos_values(x), 4).tolist()))
            entry["scores"] = space.score_kind
        result[path.stem] = entry
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        for stem, entry in result.items():
            print(f"{stem:<32} L = " + " ".join(f"{v:8.2f}" for v in entry["L"]))
            for attribute, value in entry.get("attributes", {}).items():
                print(f"    {attribute:<10} {value:5.2f}  " + "#" * int(round(20 * value)))
    return 0


# -- control spaces -----------------------------------------------------------------------------
def cmd_build_space(args) -> int:
    from .space.build import build_human_space

    writable_output(args.out, "--out")
    root = _data_dir(args, ("merl_nbrdf", "serrano2016"))
    not_inside(args.out, [root / "merl_nbrdf", root / "serrano2016"], "--out")
    space = build_human_space(root, log=lambda message: print(message, file=sys.stderr, flush=True))
    space.save(args.out)
    print(f"wrote {args.out}: {space.label}", file=sys.stderr)
    for attribute, mse in zip(space.attributes, space.functionals.cv_mse_):
        print(f"  {attribute:<10} 5-fold CV MSE {mse:.4f}", file=sys.stderr)
    return 0


def cmd_build_default(args) -> int:
    from .space.build import build_default_space

    writable_output(args.out, "--out")
    space = build_default_space(log=lambda message: print(message, file=sys.stderr, flush=True))
    space.save(args.out)
    print(f"wrote {args.out}: {space.label}", file=sys.stderr)
    return 0


def cmd_info(args) -> int:
    from .space.control import ControlSpace

    space = _load_space(args.space)
    if not isinstance(space, ControlSpace):
        raise CliError(f"{args.space} is a PC basis, not a control space; build one with `python -m core build-space`")
    info = space.info()
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    print(info["label"])
    print(f"  library: {info['library']} materials; hull: {info['hull']['vertices']} vertices, "
          f"{info['hull']['facets']} facets; basis cells: {info['basis_cells']}")
    for attribute, mse in info["cv_mse"].items():
        print(f"  {attribute:<10} CV MSE {mse:.4f}")
    return 0


def _parse_assignments(items, option, default=None, low=None, high=None, meaning="") -> dict[str, float]:
    """``NAME=VALUE`` items as {name: value}; each value finite and within ``[low, high]`` (None: unbounded)."""
    values = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        if not sep and default is None:
            raise CliError(f"{option} {item!r}: expected NAME=VALUE, e.g. {option} metallic=0.8")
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
    from .brdf import merl
    from .space.control import ControlSpace, coordinates
    from .edit.state import edit, reconstruct

    _check_colour_options(args)
    targets = _parse_assignments(args.set, "--set", low=0.0, high=1.0, meaning=" (the sliders' scale)")
    hold = _parse_assignments(args.hold, "--hold", default=1.0, low=limits.HOLD_WEIGHT[0], high=limits.HOLD_WEIGHT[1],
                              meaning=" (a weight; 1 is as strong as a target)")
    if hold and not targets:
        raise CliError("--hold keeps attributes near their values while --set moves others; "
                       "give --set ATTR=VALUE too (colour options alone change no attribute to hold)")
    if args.export:
        writable_output(args.export, "--export")
        not_an_input(args.export, (args.space, args.file), "--export")
    space = _load_space(args.space)
    if not isinstance(space, ControlSpace):
        raise CliError(f"{args.space} is a PC basis; editing needs a control space (`python -m core build-space`)")
    if args.material:
        try:
            coefficients = space.library_coefficients[space.library_index(args.material)]
        except KeyError as exc:
            raise CliError(str(exc.args[0])) from None
        source = args.material
    else:
        coefficients = project_file(space.basis, Path(args.file))
        source = Path(args.file).stem
    unknown = sorted((set(targets) | set(hold)) - set(space.attributes))
    if unknown:
        raise CliError(f"unknown attribute(s) {', '.join(unknown)}; known: {', '.join(space.attributes)}")
    lab = space.basis.to_lab(coefficients)
    try:
        outcome = edit(space, lab, targets, hold, args.hue, args.saturation, slide=not args.no_slide,
                       lightness=args.lightness)
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    report = {
        "material": source,
        "space": space.label,
        "scores": space.score_kind,
        "targets": targets,
        "reached": outcome.reached,
        "at_boundary": outcome.at_boundary,
        "before": outcome.before,
        "after": outcome.after,
        "coordinates": {"before": coordinates(lab).tolist(), "after": coordinates(outcome.lab).tolist()},
        "lab": outcome.lab.tolist(),
        "colour": {"hue_shift_deg": args.hue, "saturation": args.saturation, "lightness": args.lightness},
    }
    if args.lightness != 1.0:
        # Lightness moves L after the solve, so the attributes it leaves differ from the solve's.
        values = space.attribute_values(coordinates(outcome.uncoloured))
        report["after_solve"] = dict(zip(space.attributes, values.tolist()))
    if args.export:
        table, measured = reconstruct(space, outcome.lab)
        merl.write_binary(args.export, table, measured)
        report["export"] = str(args.export)
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    print(f"{source} in {space.label}")
    for attribute in space.attributes:
        mark = " <- target" if attribute in targets else ""
        print(f"  {attribute:<10} {outcome.before[attribute]:5.2f} -> {outcome.after[attribute]:5.2f}{mark}")
    if targets:
        where = " on the boundary of the space" if outcome.at_boundary else ""
        if outcome.reached:
            print(f"  target reached{where}")
        else:
            print(f"  target not reached: the closest the space allows{where}")
        if args.lightness != 1.0:
            print(f"  (by the attribute solve; lightness {args.lightness:g} then moved the values shown)")
    if args.export:
        print(f"  wrote {args.export}")
    return 0


# -- comparison with the paper ---------------------------------------------------------------------
def cmd_compare_paper(args) -> int:
    from .space.control import ControlSpace
    from .perception.functionals import nested_cv_mse
    from .upstream.published import TABLE1_MSE, fig8_agreement, load_published_L
    from .perception.ratings import ATTRIBUTES, attribute_correlation, mos_from_surveys
    from .space.build import stimulus_positions

    space = _load_space(args.space)
    if not isinstance(space, ControlSpace) or space.score_kind != "human":
        raise CliError(f"{args.space} is not a human-rated control space; build one with `python -m core build-space`")
    root = _data_dir(args, ("serrano2016",))
    mos = mos_from_surveys(root / "serrano2016" / "surveys").subset(attributes=ATTRIBUTES)
    counts = mos.provenance.get("counts", {})
    n_merl = sum(s.endswith("_5PCs") for s in mos.stimuli)
    print(f"mean opinion scores: {len(mos.stimuli)} stimuli ({n_merl} MERL, {len(mos.stimuli) - n_merl} synthesized)"
          f" x {len(mos.attributes)} attributes")
    positions, residual = stimulus_positions(space.basis, mos.stimuli, load_published_L(root / "serrano2016"))
    print("affine map published -> our L, RMS residual per component (L units): "
          + " ".join(f"{r:.2f}" for r in residual))
    print("fitting nested 5-fold cross-validation (hyperparameters chosen inside each outer fold) ...",
          file=sys.stderr, flush=True)
    f = space.functionals
    nested = nested_cv_mse(positions, mos.scores, betas=f.betas, ridges=f.ridges, n_centers=f.n_centers)
    print(f"\n{'attribute':<10} {'CV MSE':>8} {'nested':>8} {'Table 1':>8}")
    for attribute, cv, nest in zip(ATTRIBUTES, f.cv_mse_, nested):
        print(f"{attribute:<10} {cv:8.4f} {nest:8.4f} {TABLE1_MSE[attribute]:8.4f}")
    print(f"{'mean':<10} {np.mean(f.cv_mse_):8.4f} {np.mean(nested):8.4f} {np.mean(list(TABLE1_MSE.values())):8.4f}")
    r, pairs = fig8_agreement(attribute_correlation(mos), ATTRIBUTES)
    print("\nattribute correlations of our MOS against the entries of Fig. 8 the paper states:")
    for name, (ours, theirs) in pairs.items():
        print(f"  {name:<20} {ours:+.3f}  paper {theirs:+.2f}")
    print(f"  Pearson r over these {len(pairs)} entries: {r:.3f}")
    if counts:
        print(f"\nrating filters: {json.dumps(counts)}")
    return 0


# -- agreement ----------------------------------------------------------------------------------
def cmd_agreement(args) -> int:
    from .space.basis import agreement

    space = _basis(_load_space(args.space))
    root = _data_dir(args, ("serrano2016",))
    result = agreement(space, root / "serrano2016")
    if args.json:
        print(json.dumps({"materials": len(result.materials), "r2": result.r2.tolist(),
                          "best_signs": result.best_signs.tolist()}))
        return 0
    print(f"affine R^2 of our L against the published L over {len(result.materials)} MERL materials")
    print("  " + "  ".join(f"PC{k + 1:<5}" for k in range(len(result.r2))))
    print("  " + "  ".join(f"{r:.4f}" for r in result.r2))
    if np.any(result.best_signs < 0):
        print(f"note: flipping axes {np.flatnonzero(result.best_signs < 0) + 1} would agree better", file=sys.stderr)
    return 0


# -- entry point --------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m core", description=__doc__)
    parser.add_argument("--version", action="version", version=f"perceptual-materials core {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("build-basis", help="build the PC basis from the 100 neural MERL reconstructions")
    p.add_argument("--out", required=True, type=Path, help="output .npz file")
    p.add_argument("--components", type=int, default=5, help="number of principal components (default 5)")
    _add_data_options(p)
    p.set_defaults(func=cmd_build_basis)

    p = sub.add_parser("project", help="project MERL .binary or neural .h5 files into a basis or control space")
    p.add_argument("space", type=Path, help="basis (.npz) from build-basis, or a control space")
    p.add_argument("files", nargs="+", help="MERL .binary or neural .h5 files")
    p.add_argument("--json", action="store_true", help='print {name: {"L": [...], "a": [...], "b": [...]}}')
    p.set_defaults(func=cmd_project)

    p = sub.add_parser("build-space", help="build the human-rated control space from the upstream data")
    p.add_argument("--out", required=True, type=Path, help="output .npz file")
    _add_data_options(p)
    p.set_defaults(func=cmd_build_space)

    p = sub.add_parser("build-default", help="build the offline default space (analytic library, predicted scores)")
    p.add_argument("--out", required=True, type=Path, help="output .npz file")
    p.set_defaults(func=cmd_build_default)

    p = sub.add_parser("info", help="what a control space is: attributes, CV MSE, provenance")
    p.add_argument("space", type=Path)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("edit", help="edit a material by perceptual attributes and colour")
    p.add_argument("space", type=Path, help="control space (.npz)")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--material", help="a material of the space's library (e.g. red-fabric2)")
    source.add_argument("--file", help="a MERL .binary or neural .h5 file")
    p.add_argument("--set", action="append", metavar="ATTR=VALUE", help="target on the sliders' [0, 1] scale")
    p.add_argument("--hold", action="append", metavar="ATTR[=WEIGHT]", help="keep an attribute near its value")
    p.add_argument("--hue", type=float, default=0.0, metavar="DEG", help="rotate the colour's hue")
    p.add_argument("--saturation", type=float, default=1.0, help="scale the colour's saturation (1 keeps it)")
    p.add_argument("--lightness", type=float, default=1.0,
                   help="scale the reflectance: lighter or darker, same finish (1 keeps it, 0.5 halves it)")
    p.add_argument("--no-slide", action="store_true", help="stop at the hull boundary (the paper's editor)")
    p.add_argument("--export", type=Path, metavar="OUT.binary", help="write the edited BRDF as a MERL file")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_edit)

    p = sub.add_parser("compare-paper", help="MOS counts, CV MSE against Table 1 and Fig. 8 correlations")
    p.add_argument("space", type=Path, help="a human-rated control space from build-space")
    _add_data_options(p)
    p.set_defaults(func=cmd_compare_paper)

    p = sub.add_parser("agreement", help="affine R^2 of a basis's L coordinates against the published ones")
    p.add_argument("space", type=Path, help="basis (.npz) from build-basis")
    p.add_argument("--json", action="store_true")
    _add_data_options(p)
    p.set_defaults(func=cmd_agreement)

    data.add_cli(sub)
    demo.add_cli(sub)
    ratings.add_cli(sub)
    for module in (similarity, gamut, analytic_space, analysis_report, validate):
        module.add_cli(sub)
    return parser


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
    args = build_parser().parse_args(argv)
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
        print(f"error: {_one_line(exc)}", file=sys.stderr)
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
