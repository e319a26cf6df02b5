"""Building control spaces from data: the human-rated space of Serrano et al. 2016 from the upstream data.

``build_human_space`` follows the paper: the PC basis of the 100 MERL BRDFs, mean opinion scores from
the raw surveys, positions of the rated stimuli in our basis (MERL ones by projection, synthesized ones
through an affine map fitted on the MERL materials both bases share), one RBF functional per attribute,
the hull of the MERL materials, normalisation over the hull, and the database extension of Sec. 3.2
(new materials as convex combinations of the three nearest measured ones) as a library to start from.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .basis import evaluate_nbrdf_folder
from .controlspace import ControlSpace, coordinates, hull_range
from .functionals import AttributeFunctionals
from .hull import Hull, convex_combination_of_nearest, gibbs_sample
from .pcaspace import PCSpace, basis_cells
from .published import load_published_L, merl_name
from .ratings import ATTRIBUTES, mos_from_surveys

Log = Callable[[str], None]
N_EXTENDED = 300  # the paper extended MERL's 100 to 400 materials


def affine_map(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares affine map (M (d, d), t (d,)) with ``target ~ source @ M + t`` for paired points (n, d)."""
    design = np.column_stack([source, np.ones(len(source))])
    solution, *_ = np.linalg.lstsq(design, target, rcond=None)
    return solution[:-1], solution[-1]


def stimulus_positions(basis: PCSpace, stimuli, published: dict[str, np.ndarray]):
    """Control-space coordinates (n, 5) of rated stimuli, and the RMS residual (5,) of the affine map in L units.

    MERL stimuli take our own projection; synthesized ones (which exist only as published coordinates)
    go through the affine map from published L to ours fitted on the MERL materials both have.
    """
    ours = {name: coordinates(basis.to_lab(c)) for name, c in zip(basis.training_names_, basis.training_coefficients_)}
    shared = [s for s in published if merl_name(s) in ours]
    M, t = affine_map(np.array([published[s] for s in shared]), np.array([ours[merl_name(s)] * 100 for s in shared]))
    residual = np.array([published[s] for s in shared]) @ M + t - np.array([ours[merl_name(s)] * 100 for s in shared])
    positions = []
    for s in stimuli:
        name = merl_name(s)
        if name in ours:
            positions.append(ours[name])
        elif s in published:
            positions.append((published[s] @ M + t) / 100.0)
        else:
            raise KeyError(f"stimulus {s!r} has neither a MERL reconstruction nor published coordinates")
    return np.array(positions), np.sqrt(np.mean(residual**2, axis=0))


def extend_library(basis: PCSpace, hull: Hull, values: np.ndarray, n: int, seed: int = 2016, batch: int = 16):
    """Coefficients (n, K, 3) of new materials made as in Sec. 3.2, with their neighbours and weights.

    Points are Gibbs-sampled uniformly in the hull; each becomes the convex combination (fitted in the
    5-D space) of its three nearest measured materials, applied to their BRDF ``values`` (m, N, 3) at
    the basis cells and projected back (a convex combination of valid BRDFs is a valid BRDF).
    """
    samples = gibbs_sample(hull, n, np.random.default_rng(seed))
    indices, weights = convex_combination_of_nearest(hull.points_, samples, k=3)
    coefficients = np.empty((n, basis.n_components, 3))
    for start in range(0, n, batch):
        idx, w = indices[start : start + batch], weights[start : start + batch]
        mixed = np.einsum("bk,bknc->bnc", w.astype(np.float32), values[idx])
        coefficients[start : start + batch] = basis.project(mixed)
    return coefficients, indices, weights


def build_human_space(root: str | Path, log: Log = print, seed: int = 2016) -> ControlSpace:
    """The human-rated control space from an upstream data folder (``merl_nbrdf`` and ``serrano2016``)."""
    root = Path(root)
    started = time.perf_counter()
    log("evaluating the 100 neural MERL reconstructions")
    cells = basis_cells()
    names, values = evaluate_nbrdf_folder(root / "merl_nbrdf", cells)
    basis = PCSpace().fit(values, cells, names=names,
                          provenance={"source": "merl_nbrdf (neural reconstructions of MERL)", "n_materials": len(names)})
    log("computing mean opinion scores from the raw surveys")
    mos = mos_from_surveys(root / "serrano2016" / "surveys").subset(attributes=ATTRIBUTES)
    positions, residual = stimulus_positions(basis, mos.stimuli, load_published_L(root / "serrano2016"))
    log(f"  {len(mos.stimuli)} rated stimuli; affine-map residual RMS (L units) {np.round(residual, 2).tolist()}")
    log("fitting 14 RBF functionals (beta and ridge by 5-fold cross-validation)")
    functionals = AttributeFunctionals(random_state=0).fit(positions, mos.scores, ATTRIBUTES)
    merl_x = coordinates(basis.to_lab(basis.training_coefficients_))
    hull = Hull(merl_x)
    functionals.set_range(*hull_range(functionals, hull, seed))
    log(f"extending the library by {N_EXTENDED} materials inside the hull (Sec. 3.2)")
    extended, _, _ = extend_library(basis, hull, values, N_EXTENDED, seed)
    library_names = tuple(names) + tuple(f"extended-{i + 1:03d}" for i in range(N_EXTENDED))
    library = np.concatenate([basis.training_coefficients_, extended])
    provenance = {
        "name": "Serrano et al. 2016",
        "scores": "human",
        "ratings": {"source": "Serrano et al. 2016 raw surveys (56,000 ratings)", "stimuli": len(mos.stimuli),
                    "counts": mos.provenance.get("counts", {})},
        "positions": {"merl": "projection of the neural reconstructions",
                      "synthesized": "affine map from the published coordinates",
                      "affine_residual_rms_L": residual.round(3).tolist()},
        "seed": seed,
    }
    log(f"built in {time.perf_counter() - started:.1f} s")
    return ControlSpace(basis, hull, functionals, library_names, library, provenance)


DEFAULT_SEED = 2016


def build_default_space(seed: int = DEFAULT_SEED, log: Log = print) -> ControlSpace:
    """The embedded default: works offline from the committed code and predictor coefficients alone.

    Basis of the procedural analytic library (:mod:`.library`); attribute scores PREDICTED from each
    BRDF by the shipped predictor (:mod:`.predictor`), never human ratings; functionals trained on them;
    hull of the library. Deterministic for a given seed on a given machine.
    """
    from .library import evaluate_at_cells, procedural_library
    from .predictor import load_default

    started = time.perf_counter()
    materials = procedural_library(seed)
    cells = basis_cells()
    log(f"tabulating {len(materials)} analytic materials")
    values = evaluate_at_cells(materials, cells)
    names = [m.name for m in materials]
    basis = PCSpace().fit(values, cells, names=names,
                          provenance={"source": f"procedural analytic library (seed {seed})", "n_materials": len(names)})
    predictor = load_default()
    log(f"scores {predictor.label}")
    # The functionals learn the predictor's linear score (the logit of the predicted score), not the
    # score: the logistic link is nearly flat at low and high scores, and functionals fitted on the
    # squashed scores inherited plateaus (|grad metallic| 0.011-0.055 over the whole fabric cluster,
    # against 0.29 for the library median). The sliders normalise the functionals over the hull, a
    # monotone map, so slider order and direction are those of the predicted scores.
    scores = predictor.linear_scores_brdf(values, cells)
    del values
    x = coordinates(basis.to_lab(basis.training_coefficients_))
    log("fitting 14 RBF functionals on the predicted scores' logits")
    functionals = AttributeFunctionals(random_state=0).fit(x, scores, ATTRIBUTES)
    hull = Hull(x)
    functionals.set_range(*hull_range(functionals, hull, seed))
    provenance = {
        "name": "Built-in library",
        "scores": "predicted",
        "ratings": {"source": predictor.label, "stimuli": len(names),
                    "functional_scale": "logit of the predicted score (the predictor's linear score)"},
        "families": sorted({m.family for m in materials}),
        "seed": seed,
    }
    # No timings in the provenance: the artefact must be reproducible bit for bit.
    log(f"built in {time.perf_counter() - started:.1f} s")
    return ControlSpace(basis, hull, functionals, tuple(names), basis.training_coefficients_, provenance)


def default_space_path(folder: str | Path) -> Path:
    """Where the default space is cached in ``folder``: named by the code and predictor versions it depends on."""
    import hashlib

    from . import __version__
    from .predictor import DEFAULT_COEFFICIENTS

    # The cache key covers everything the space is computed from: the predictor's coefficients and the
    # core's own code, so an edited core never reuses a stale space.
    h = hashlib.sha256(DEFAULT_COEFFICIENTS.read_bytes())
    for source in sorted(Path(__file__).parent.glob("*.py")):
        h.update(source.read_bytes())
    digest = h.hexdigest()[:12]
    return Path(folder) / f"default-space-{__version__}-{DEFAULT_SEED}-{digest}.npz"


def load_or_build_default(folder: str | Path, log: Log = print) -> ControlSpace:
    """The default space from the cache in ``folder``, built (about half a minute) and cached when missing."""
    from .artifact import ArtifactError

    path = default_space_path(folder)
    if path.is_file():
        try:
            return ControlSpace.load(path)
        except ArtifactError as exc:
            log(f"rebuilding the default space: {exc}")
    space = build_default_space(log=log)
    space.save(path)
    return space
