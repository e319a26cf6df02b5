"""Refit the attribute predictor's coefficients (``core/perception/predictor_coefficients.json``) from the upstream data.

Usage::

    MATERIAL_APPEARANCE_DATA=/path/to/upstream python tools/fit_predictor.py [--basis BASIS.npz]
        [--output core/perception/predictor_coefficients.json] [--no-library] [--dry-run]

The upstream folder holds ``merl_nbrdf/`` (the neural MERL reconstructions) and ``serrano2016/`` (the
survey files). Steps: build the 5-component PC basis from ``merl_nbrdf`` (about a minute and ~5 GB of
memory; ``--basis`` loads one saved by ``python -m core`` instead, which must come from the same recipe),
turn the surveys into mean opinion scores, compute the BRDF statistics of the 82 rated MERL materials'
5-PC reconstructions, fit the model, and write the JSON atomically. It prints, per attribute, the
cross-validated R^2 and MSE of the whole recipe (nested leave-one-out: standardisation, ridge choice and
weights refitted without the held-out material), and, unless ``--no-library``, the 14 x 14 correlation
matrix of the predicted scores over the procedural library with its Pearson r against the correlation
matrix of the human scores (off-diagonal entries; a proxy for the structure of the paper's Fig. 8).

Only the fitted coefficients are written, never the ratings. The output is deterministic: no dates.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from core.upstream import store as data
from core.upstream.layout import NBRDF, SERRANO, Upstream
from core.perception import predictor
from core.perception import ratings  # noqa: E402


def _log(message: str) -> None:
    print(message, flush=True)


def _matrix(name: str, matrix: np.ndarray, labels) -> None:
    _log(name)
    _log(" " * 10 + " ".join(f"{a[:7]:>7}" for a in labels))
    for label, row in zip(labels, matrix):
        _log(f"{label[:10]:10s}" + " ".join(f"{v:7.2f}" for v in row))


def library_comparison(model: predictor.AttributePredictor, human: np.ndarray, human_merl: np.ndarray) -> dict:
    """Predicted scores over the procedural library, their attribute correlations and the comparison.

    ``human`` and ``human_merl`` are (14, 14) correlation matrices of the human MOS (all rated stimuli,
    and the 82 MERL ones). Returns the numbers printed, for the caller to record.
    """
    from core.brdf import library

    materials = library.procedural_library()
    cells = predictor.statistic_cells()
    scores = model.predict_brdf(library.evaluate_at_cells(materials, cells), cells)
    corr = np.corrcoef(scores, rowvar=False)
    upper = np.triu_indices(len(corr), 1)
    r_all = float(np.corrcoef(corr[upper], human[upper])[0, 1])
    r_merl = float(np.corrcoef(corr[upper], human_merl[upper])[0, 1])
    _matrix("Correlation of the human MOS over all rated stimuli (for reference):", human, model.attributes)
    _matrix(f"Correlation of predicted scores over the procedural library ({len(materials)} materials):",
            corr, model.attributes)
    _log(f"Pearson r with the human MOS correlations, off-diagonal: {r_all:.3f} (all rated stimuli), "
         f"{r_merl:.3f} (the 82 MERL stimuli)")
    return {"n_materials": len(materials), "r_all_stimuli": round(r_all, 3), "r_merl_stimuli": round(r_merl, 3)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--basis", type=Path, help="a saved PC basis (.npz) instead of building one")
    parser.add_argument("--output", type=Path, default=predictor.DEFAULT_COEFFICIENTS,
                        help="where to write the coefficients (default: %(default)s)")
    parser.add_argument("--no-library", action="store_true", help="skip the procedural-library comparison")
    parser.add_argument("--dry-run", action="store_true", help="fit and report, but write nothing")
    args = parser.parse_args(argv)

    upstream = Upstream(data.resolve_data_dir((NBRDF, SERRANO)))
    start = time.perf_counter()
    if args.basis:
        from core.space.pca import PCSpace

        space = PCSpace.load(args.basis)
        _log(f"basis: {args.basis}")
    else:
        from core.space.basis import build_from_nbrdf

        _log("building the 5-component basis from merl_nbrdf (about a minute) ...")
        space = build_from_nbrdf(upstream.nbrdf_dir)
    table = ratings.mos_from_surveys(upstream.surveys_dir)
    model, names, x, y = predictor.calibrate(space, table)
    _log(f"calibration set: {len(names)} rated MERL materials, {x.shape[1]} statistics "
         f"({time.perf_counter() - start:.0f} s so far)")

    oof = predictor.cross_validated_predictions(x, y)
    r2 = predictor.r2_per_attribute(y, oof)
    mse = ((y - oof) ** 2).mean(axis=0)
    _log("Nested leave-one-out cross-validation of the whole recipe (predicted vs human MOS):")
    _log(f"{'attribute':10s} {'R^2':>7} {'MSE':>8}  ridge")
    for a, r, m, lam in zip(model.attributes, r2, mse, model.ridges_):
        _log(f"{a:10s} {r:7.3f} {m:8.4f}  {lam:.3g}")
    _log(f"{'mean':10s} {r2.mean():7.3f} {mse.mean():8.4f}")
    model.provenance["cross_validation"] = {
        "scheme": "nested leave-one-out over the calibration materials",
        "r2": {a: round(float(v), 3) for a, v in zip(model.attributes, r2)},
        "mse": {a: round(float(v), 4) for a, v in zip(model.attributes, mse)},
    }

    if not args.no_library:
        human = ratings.attribute_correlation(table)
        human_merl = np.corrcoef(y, rowvar=False)
        try:
            model.provenance["library_correlation_check"] = library_comparison(model, human, human_merl)
        except ImportError as exc:
            _log(f"(no procedural library to compare: {exc})")

    if args.dry_run:
        _log("dry run: nothing written")
    else:
        model.to_json(args.output)
        _log(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
