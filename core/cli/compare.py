"""``compare-paper`` and ``agreement``: a space or a basis set beside the numbers the paper published."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from .common import CliError, add_data_options, basis_of, data_dir, load_space
from ..upstream.layout import SERRANO, Upstream


def cmd_compare_paper(args) -> int:
    """``compare-paper``: MOS counts, CV MSE beside Table 1, correlations beside Fig. 8; exit code."""
    from ..space.control import ControlSpace, functionals_recipe
    from ..perception.functionals import nested_cv_mse
    from ..upstream.published import TABLE1_MSE, fig8_agreement, load_published_L
    from ..perception.ratings import ATTRIBUTES, attribute_correlation, mos_from_surveys
    from ..space.build import stimulus_positions

    space = load_space(args.space)
    if not isinstance(space, ControlSpace) or space.score_kind != "human":
        raise CliError(f"{args.space} is not a human-rated control space; build one with `python -m core build-space`")
    root = data_dir(args, (SERRANO,))
    mos = mos_from_surveys(Upstream(root).surveys_dir).subset(attributes=ATTRIBUTES)
    counts = mos.provenance.get("counts", {})
    n_merl = sum(s.endswith("_5PCs") for s in mos.stimuli)
    print(f"mean opinion scores: {len(mos.stimuli)} stimuli ({n_merl} MERL, {len(mos.stimuli) - n_merl} synthesized)"
          f" x {len(mos.attributes)} attributes")
    positions, residual = stimulus_positions(space.basis, mos.stimuli, load_published_L(Upstream(root).serrano_dir))
    print("affine map published -> our L, RMS residual per component (L units): "
          + " ".join(f"{r:.2f}" for r in residual))
    print("fitting nested 5-fold cross-validation (hyperparameters chosen inside each outer fold) ...",
          file=sys.stderr, flush=True)
    f = space.functionals
    recipe = functionals_recipe(space.provenance)  # the recipe the space was fitted by
    nested = nested_cv_mse(positions, mos.scores, betas=f.betas, ridges=f.ridges, n_centers=f.n_centers, **recipe)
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


def cmd_agreement(args) -> int:
    """``agreement``: affine R^2 of a basis's L coordinates against the published ones; exit code."""
    from ..space.basis import agreement

    space = basis_of(load_space(args.space))
    source = str(space.provenance_.get("source", "merl_nbrdf"))  # bases saved before provenance: build-basis's
    if not source.startswith("merl_nbrdf"):
        raise CliError(f"{args.space}: its basis was fitted to the {source}, not to the MERL materials, so its "
                       "coordinates have nothing to agree with; give a basis from `python -m core build-basis` or a "
                       "space from `python -m core build-space`")
    root = data_dir(args, (SERRANO,))
    result = agreement(space, Upstream(root).serrano_dir)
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


def add_cli(sub) -> None:
    """Add ``compare-paper`` and ``agreement`` to an argparse sub-parsers object."""
    p = sub.add_parser("compare-paper", help="MOS counts, CV MSE against Table 1 and Fig. 8 correlations")
    p.add_argument("space", type=Path, help="a human-rated control space from build-space")
    add_data_options(p)
    p.set_defaults(func=cmd_compare_paper)

    p = sub.add_parser("agreement", help="affine R^2 of a basis's L coordinates against the published ones")
    p.add_argument("space", type=Path, help="basis (.npz) from build-basis")
    p.add_argument("--json", action="store_true")
    add_data_options(p)
    p.set_defaults(func=cmd_agreement)
