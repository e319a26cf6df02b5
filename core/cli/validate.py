"""``validate``: the bake against the tabulated BRDFs, rendered headless with Cycles; a report and contact sheets.

The command line is the top layer, so it is where the core learns of the Blender side: :func:`blender_runner`
is the command that renders a job list in the bpy wheel's Python, and :class:`core.render.validate.CyclesRenderer`
is given it (the renderer itself names no script).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..errors import CoreError
from ..render import validate
from .common import basis_of, load_space
from ..upstream import store
from ..upstream.layout import NBRDF, Upstream

#: The Blender side of validate: run with the bpy wheel's Python, it renders a job list with Cycles.
RUNNER_SCRIPT = Path(__file__).resolve().parents[2] / "tools" / "validate_blender.py"


def blender_runner() -> tuple[str, str]:
    """The command that renders a job list (its path is appended): this Python, which has the bpy wheel,
    and :data:`RUNNER_SCRIPT`."""
    return (sys.executable, str(RUNNER_SCRIPT))


_DESCRIPTION = """\
Validate the bake with Cycles: for each material, render the baked node group and the best single
Principled BSDF under each HDRI with Cycles (headless, through the bpy wheel in a subprocess), compare
each with a numpy render of the tabulated BRDF itself (CIEDE2000 over the sphere), and write a contact
sheet per HDRI and report.json to --out. The materials are the 5-component reconstructions of the 100
neural MERL materials (as the survey showed them). Exit code 0 when the thresholds hold, 2 otherwise.
"""


def add_cli(subparsers) -> argparse.ArgumentParser:
    """Add the ``validate`` sub-command to an ``argparse`` sub-parsers object; return its parser.

    Its ``func`` default is :func:`cmd_validate`, which returns the exit code.
    """
    p = subparsers.add_parser("validate", help="headless Cycles validation of the bake against the tabulated BRDFs",
                              description=_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--materials", default="all",
                   help="'all' (default), N (N materials spread over the sorted list) or name,name,...")
    p.add_argument("--hdri", nargs="+", default=list(validate.DEFAULT_HDRIS), metavar="NAME",
                   help=f"bundled HDRI names or EXR paths (default: {' '.join(validate.DEFAULT_HDRIS)})")
    p.add_argument("--resolution", type=int, default=validate.DEFAULT_RESOLUTION,
                   help="image width = height in pixels")
    p.add_argument("--samples", type=int, default=validate.DEFAULT_SAMPLES,
                   help=f"Cycles samples per pixel of the bake (default {validate.DEFAULT_SAMPLES})")
    p.add_argument("--baseline-samples", type=int, default=validate.DEFAULT_BASELINE_SAMPLES,
                   help="Cycles samples per pixel of the Principled baseline, whose error (2-13 CIEDE2000) is "
                        f"well above its noise (~0.75 at 128) (default {validate.DEFAULT_BASELINE_SAMPLES})")
    p.add_argument("--threads", type=int, default=0, help="Cycles CPU threads (0: all)")
    p.add_argument("--noise-materials", type=int, default=2,
                   help="materials rendered with a second seed to measure Cycles' noise (default 2)")
    p.add_argument("--basis", type=Path, help="a saved 5-component basis (.npz from build-basis, or a control space, "
                   "whose basis is used) instead of building it from the upstream data (~15 s, 0.5 GB)")
    p.add_argument("--renderer", choices=("cycles", "numpy"), default="cycles",
                   help="'numpy': a noise-free stand-in for Cycles (checks the pipeline, not Blender)")
    p.add_argument("--reference-workers", type=int, default=0,
                   help="processes for the fits and the numpy references, beside Cycles (0: one per CPU core)")
    p.add_argument("--reuse-renders", action="store_true",
                   help="keep an earlier run's renders in --out whose jobs are unchanged (re-run the comparisons)")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--download", action="store_true", help="allow downloading the upstream data if missing")
    p.set_defaults(func=cmd_validate)
    return p


def cmd_validate(args) -> int:
    """Run ``python -m core validate``; exit code 0 when the thresholds hold, 2 when not, 1 on errors."""

    def log(message):
        print(message, file=sys.stderr, flush=True)

    start = time.perf_counter()
    # Everything that can be checked is checked before the basis build (~15 s) and the renders.
    validate.check_settings(resolution=args.resolution, noise_materials=args.noise_materials,
                            samples=args.samples, threads=args.threads, reference_workers=args.reference_workers,
                            baseline_samples=args.baseline_samples)
    out = Path(args.out).resolve()
    if args.reuse_renders and (out / "jobs.json").is_file():
        validate.read_jobs(out / "jobs.json")
    try:
        for h in args.hdri:
            validate.find_hdri(h)
        space = basis_of(load_space(args.basis)) if args.basis is not None else None
        if space is not None:  # unknown material names fail now, not after the output folder is made
            names = validate.select_materials(space.training_names_, args.materials)
        elif not str(args.materials).strip().lower() == "all" and str(args.materials).strip().isdigit():
            validate.select_materials(["?"], args.materials)  # N < 1
    except (ValueError, OSError) as exc:
        raise CoreError(str(exc)) from None
    validate.check_output_folder(out)
    if space is None:
        from ..brdf import neural as nbrdf
        from ..space.basis import build_from_nbrdf

        root = store.resolve_data_dir((NBRDF,), allow_download=args.download)
        try:  # the basis is trained on every material of the folder, by name: check the names before it
            names = validate.select_materials([p.stem for p in nbrdf.list_materials(Upstream(root).nbrdf_dir)],
                                              args.materials)
        except (ValueError, OSError) as exc:
            raise CoreError(str(exc)) from None
        log(f"building the 5-component basis from {root / 'merl_nbrdf'} (~15 s)")
        space = build_from_nbrdf(Upstream(root).nbrdf_dir)
        if not set(names) <= set(space.training_names_):  # the folder changed while the basis was built
            raise CoreError(f"{root / 'merl_nbrdf'} changed during the build; run validate again")
    cases = validate.merl_cases(space, names, log=log, workers=args.reference_workers)
    renderer = (validate.CyclesRenderer(args.samples, args.threads, log=log, runner=blender_runner(),
                                        baseline_samples=args.baseline_samples)
                if args.renderer == "cycles" else validate.NumpyRenderer(cases))
    report = validate.validate(cases, args.hdri, out, resolution=args.resolution, renderer=renderer,
                               noise_materials=args.noise_materials, log=log, reuse_renders=args.reuse_renders,
                               reference_workers=args.reference_workers,
                               extra={"basis": str(args.basis) if args.basis else "built from merl_nbrdf",
                                      "command": " ".join(sys.argv)})
    print(validate.format_summary(report))
    print(f"wall time {time.perf_counter() - start:.0f} s; report {Path(args.out) / 'report.json'}")
    return 0 if report["passed"] else 2
