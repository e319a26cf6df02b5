"""Building control spaces from data: the human-rated space of Serrano et al. 2016 from the upstream data.

``build_human_space`` follows the paper: the PC basis of the 100 MERL BRDFs, mean opinion scores from
the raw surveys, positions of the rated stimuli in our basis (MERL ones by projection, synthesized ones
through an affine map fitted on the MERL materials both bases share), one RBF functional per attribute,
the database extension of Sec. 3.2 (new materials as convex combinations of the three nearest measured
ones, sampled in the hull of the MERL materials) as a library to start from, the hull of that whole
library, normalisation over the hull, and the sliders' scale measured along their own solves
(:mod:`.scale`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ..forked import forked_call
from .basis import NbrdfCells, StreamedValues, fit_streamed, one_blas_thread
from .control import ControlSpace, coordinates, hull_range, hull_range_points
from ..perception.functionals import SLIDER_RECIPE, AttributeFunctionals
from .hull import Hull, combine_tables, convex_combination_of_nearest, gibbs_sample
from .pca import PCSpace, StreamedFit, basis_cells, cell_chunks
from .scale import KNOTS, STARTS, calibrate
from ..upstream.layout import Upstream
from ..upstream.published import load_published_L, merl_name
from ..perception.ratings import ATTRIBUTES, mos_from_surveys

Log = Callable[[str], None]
Progress = Callable[[float, str], None]  # (fraction done in [0, 1], what is being done)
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


def extension_mixtures(hull: Hull, n: int, seed: int = 2016) -> tuple[np.ndarray, np.ndarray]:
    """Which measured materials each new material of Sec. 3.2 mixes, and how: indices (n, 3), weights (n, 3).

    Points are Gibbs-sampled uniformly in the hull; each becomes the convex combination (fitted in
    the 5-D space) of its three nearest measured materials (``hull.points_``).
    """
    samples = gibbs_sample(hull, n, np.random.default_rng(seed))
    return convex_combination_of_nearest(hull.points_, samples, k=3)


def mixture_sums(basis: PCSpace, values: np.ndarray, rows: slice, indices: np.ndarray, weights: np.ndarray,
                 batch: int = 50, pool: ThreadPoolExecutor | None = None) -> np.ndarray:
    """Projection sums (m, 3, K) over the cells ``rows`` of the mixtures ``weights`` (m, k) of ``values[indices]``.

    ``values`` (n, len(rows), 3) are the measured BRDFs at those cells (1/sr). A convex combination
    of valid BRDFs is a valid BRDF; mixed per cell in float32 as the BRDF values are, projected with
    :meth:`PCSpace.project_partial` (sum the results over all chunks, then ``finish_projection``).
    """
    out = np.empty((len(indices), 3, basis.n_components))

    def one_batch(start):  # a batch of mixtures at a time bounds the temporaries
        mixed = combine_tables(values, indices[start : start + batch], weights[start : start + batch], batch=batch)
        out[start : start + batch] = basis.project_partial(mixed, rows, overwrite=True)

    # Batches write disjoint rows of ``out``: the same result whichever thread runs which.
    starts = range(0, len(indices), batch)
    for _ in (pool.map(one_batch, starts) if pool else map(one_batch, starts)):
        pass
    return out


def extend_library(basis: PCSpace, hull: Hull, values: np.ndarray, n: int, seed: int = 2016):
    """Coefficients (n, K, 3) of new materials made as in Sec. 3.2, with their neighbours and weights.

    ``values`` (m, N, 3) are the measured BRDFs at the basis cells (1/sr); see
    :func:`extension_mixtures` and :func:`mixture_sums`. One pass over the cells in chunks, all
    mixtures per chunk: no mixed BRDF is ever held at every cell.
    """
    indices, weights = extension_mixtures(hull, n, seed)
    sums = np.zeros((n, 3, basis.n_components))
    for rows in cell_chunks(len(basis.cells_)):
        sums += mixture_sums(basis, values[:, rows], rows, indices, weights)
    return basis.finish_projection(sums), indices, weights


def build_human_space(root: str | Path, log: Log = print, seed: int = 2016,
                      progress: Progress | None = None, workers: int | None = None) -> ControlSpace:
    """The human-rated control space from an upstream data folder (``merl_nbrdf`` and ``serrano2016``).

    Streamed over chunks of cells (:class:`.pcaspace.StreamedFit`): about 0.5 GB of memory at most,
    the networks' values kept between the two passes in an unnamed temporary file of about 1.3 GB
    (evaluated again if none can be written). ``progress(fraction, message)``, when given, is
    called often (fraction from 0 to 1) for a progress bar; ``log`` gets the stage lines. ``workers``:
    1 forks no process (inside Blender), anything else fits the functionals in a forked one.
    """
    upstream = Upstream(root)
    started = time.perf_counter()
    report = progress or (lambda fraction, message: None)
    log("evaluating the 100 neural MERL reconstructions")
    report(0.0, "loading the neural MERL reconstructions")
    cells = basis_cells()
    source = NbrdfCells(upstream.nbrdf_dir, cells)
    with one_blas_thread(), source, ThreadPoolExecutor(max_workers=1) as beside:
        # The scores need no basis: read from the surveys on a thread of their own during pass 1.
        scoring = beside.submit(mos_from_surveys, upstream.surveys_dir)
        fit = StreamedFit(cells, len(source.names))
        basis = fit_streamed(source, fit, source.names,
                             {"source": "merl_nbrdf (neural reconstructions of MERL)",
                              "n_materials": len(source.names)}, report, share=(0.0, 0.6))
        log("computing mean opinion scores from the raw surveys")
        report(0.6, "computing mean opinion scores from the raw surveys")
        mos = scoring.result().subset(attributes=ATTRIBUTES)
        positions, residual = stimulus_positions(basis, mos.stimuli, load_published_L(upstream.serrano_dir))
        log(f"  {len(mos.stimuli)} rated stimuli; affine-map residual RMS (L units) {np.round(residual, 2).tolist()}")
        merl_x = coordinates(basis.to_lab(basis.training_coefficients_))
        merl_hull = Hull(merl_x)
        log(f"extending the library by {N_EXTENDED} materials inside the hull (Sec. 3.2)")
        report(0.62, "extending the library")
        # Drawn before the fit starts beside it: the Gibbs sampler's many small steps hold the GIL,
        # and beside the fit they took 1.1 s instead of 0.2 s.
        indices, weights = extension_mixtures(merl_hull, N_EXTENDED, seed)
        log("fitting 14 RBF functionals (beta and ridge by 5-fold cross-validation)")
        report(0.7, "fitting 14 RBF functionals")
        # Needed only for the normalisation at the end: fitted beside pass 2, whose main thread leaves
        # a core idle while it computes each chunk's components. In a forked process where allowed
        # (the pass's threads only wait for work now): on a thread, its many small steps and the
        # pass's contended for the GIL.
        fit_functionals = AttributeFunctionals(random_state=0, **SLIDER_RECIPE).fit
        fitting = (beside.submit(fit_functionals, positions, mos.scores, ATTRIBUTES) if workers == 1 else
                   forked_call(fit_functionals, positions, mos.scores, ATTRIBUTES))
        # Pass 2: the components and the projections of all mixtures, chunk by chunk.
        sums = np.zeros((N_EXTENDED, 3, basis.n_components))
        with ThreadPoolExecutor(max_workers=2) as pool:
            for i, values in source.again(fit.chunks):
                fit.add_components(values, i)
                sums += mixture_sums(basis, values, fit.chunks[i], indices, weights, pool=pool)
                report(0.72 + 0.23 * (i + 1) / len(fit.chunks), "projecting the extended library")
        functionals = fitting.result()
    extended = basis.finish_projection(sums)
    library_names = tuple(source.names) + tuple(f"extended-{i + 1:03d}" for i in range(N_EXTENDED))
    library = np.concatenate([basis.training_coefficients_, extended])
    # The mixtures are sampled inside the MERL hull, but about a quarter of their projections land
    # outside it (by up to 0.23): the log mapping and the colour transform are not linear in the
    # BRDF. Each is a valid BRDF (a convex combination of measured ones), so the space's hull is that
    # of the whole library, and every library material is a start the editor keeps as it is.
    library_x = coordinates(basis.to_lab(library))
    hull = Hull(library_x)
    report(0.95, "normalising the attributes over the hull")
    with one_blas_thread():  # small products: BLAS threads only contend (see build_default_space)
        functionals.set_range(*hull_range(functionals, hull, seed))
    scale = scale_sliders(functionals, hull, library_x, workers, log, report, (0.96, 0.99))
    provenance = {
        "name": "Serrano et al. 2016",
        "scores": "human",
        "ratings": {"source": "Serrano et al. 2016 raw surveys (56,000 ratings)", "stimuli": len(mos.stimuli),
                    "counts": mos.provenance.get("counts", {})},
        "positions": {"merl": "projection of the neural reconstructions",
                      "synthesized": "affine map from the published coordinates",
                      "affine_residual_rms_L": residual.round(3).tolist()},
        "functionals": dict(SLIDER_RECIPE),  # how they were fitted (compare-paper's nested CV refits so)
        "slider_scale": scale,
        "seed": seed,
    }
    log(f"built in {time.perf_counter() - started:.1f} s")
    report(1.0, "built")
    return ControlSpace(basis, hull, functionals, library_names, library, provenance)


DEFAULT_SEED = 2016
# The built-in space's training mixtures are projected over every 8th basis cell: their coordinates
# were within 1.6e-4 (L / 100; median 6e-5) of the all-cell projection on the default library, far
# below a slider step (~0.2), at an eighth of the cost (600 mixtures at every cell took ~40 s).
MIXTURE_STRIDE = 8


def build_default_space(seed: int = DEFAULT_SEED, log: Log = print, workers: int | None = None,
                        progress: Progress | None = None) -> ControlSpace:
    """The embedded default: works offline from the committed code and predictor coefficients alone.

    Basis of the procedural analytic library (:mod:`core.brdf.library`); attribute scores PREDICTED
    from each BRDF by the shipped predictor (:mod:`core.perception.predictor`), never human ratings;
    functionals trained on them, at the library materials and at ``2 N_EXTENDED`` mixtures of them
    (:func:`default_mixtures`), each scored from its own BRDF; hull of the library. Deterministic for
    a given seed on a given machine. ``workers``: processes for the library's coat tables
    (:func:`.library.tabulate_coats`) and the functionals' cross-validation (None: one per core, 1:
    none forked, as inside Blender); the same space whatever their number (bit for bit in the builds
    measured; another process's BLAS sums may round differently, by ~1e-15). ``progress(fraction,
    message)``, when given, is called for every chunk of cells (fraction from 0 to 1), as by
    :func:`build_human_space`: a progress bar, and a place to stop a cancelled build by raising.
    """
    from ..brdf.library import evaluate_at_cells, procedural_library, tabulate_coats
    from ..perception.predictor import load_default

    started = time.perf_counter()
    report = progress or (lambda fraction, message: None)
    materials = procedural_library(seed)
    names = [m.name for m in materials]
    log(f"tabulating {len(materials)} analytic materials")
    with one_blas_thread():  # two forked workers, each with BLAS threads of its own, took 2.5 s, not 1.1 s
        cells = tabulate_coats(materials, workers, meanwhile=basis_cells)
    # Streamed as the human-rated space is: the library is evaluated chunk by chunk of cells and
    # kept between the two passes in a temporary file, never at all cells in memory.
    fit = StreamedFit(cells, len(materials))
    evaluate = lambda rows, part: evaluate_at_cells(materials[part], cells[rows])  # noqa: E731
    predictor = load_default()
    with one_blas_thread(), StreamedValues(evaluate, len(materials), split=False) as source, \
            ThreadPoolExecutor(max_workers=1) as beside:
        # Pass 2 needs the centred blocks (the components) and every MIXTURE_STRIDE-th cell's values
        # (the mixtures): kept instead of the values, 1.125 times their size, with no second mapping.
        basis = fit_streamed(source, fit, names, {"source": f"procedural analytic library (seed {seed})",
                                                  "n_materials": len(names)}, report, share=(0.05, 0.75),
                             keep=lambda values, centred: (centred, values[:, ::MIXTURE_STRIDE]))
        x = coordinates(basis.to_lab(basis.training_coefficients_))
        hull = Hull(x)
        indices, weights = default_mixtures(hull, N_EXTENDED, seed)
        log(f"scores {predictor.label}")
        # The scores need no basis, only the mixtures: computed on a thread beside pass 2, whose own
        # threads mostly run long numpy loops and matrix products that release the GIL.
        # The normalisation's Gibbs samples, in a process of their own: beside the scores on a thread,
        # the sampler's many small steps and the scores' contended for the GIL (2.1 s instead of 0.85 s).
        # Forked before the scoring thread starts; the store's writer thread may still be writing the
        # last chunk, which the child never touches.
        range_points = forked_call(hull_range_points, hull, seed, fork=workers != 1)
        scoring = beside.submit(_predicted_scores, predictor, materials, cells, indices, weights)
        # Pass 2: the components and the projections of the mixtures, chunk by chunk, over every
        # MIXTURE_STRIDE-th cell (the sums scaled to all cells).
        sums = np.zeros((len(indices), 3, basis.n_components))
        with ThreadPoolExecutor(max_workers=2) as pool:
            for i, (centred, sparse_values) in source.again(fit.chunks):
                fit.add_centred(centred, i)
                rows = fit.chunks[i]
                sparse = slice(rows.start, rows.stop, MIXTURE_STRIDE)
                sums += MIXTURE_STRIDE * mixture_sums(basis, sparse_values, sparse, indices, weights, pool=pool)
                report(0.75 + 0.15 * (i + 1) / len(fit.chunks), "projecting the mixtures")
        scores, points = scoring.result(), range_points.result()
    mixed_x = coordinates(basis.to_lab(basis.finish_projection(sums)))
    # The functionals learn the predictor's linear score (the logit of the predicted score), not the
    # score: the logistic link is nearly flat at low and high scores, and functionals fitted on the
    # squashed scores inherited plateaus (|grad metallic| 0.011-0.055 over the whole fabric cluster,
    # against 0.29 for the library median). The sliders normalise the functionals over the hull, a
    # monotone map, so slider order and direction are those of the predicted scores.
    # They learn it at mixtures of the library too, not at the library alone: its families are
    # clusters (the nearest material with a normalised metallic over 0.1 was 0.94 from red-fabric),
    # and across the gaps the normalised RBF network, fitted on the clusters only, stayed at each
    # cluster's value and then rose steeply (metallic |grad| 0.18 at red-fabric, 1.5 mid-path): the
    # Fig. 1 demo's first step was 2.6 times the median. A convex combination of BRDFs is a BRDF, so
    # the predictor scores the gaps from their own BRDFs (benchmarks/bench_uniformity.py).
    log(f"fitting 14 RBF functionals on the predicted scores' logits of {len(names)} materials and "
        f"{len(indices)} mixtures")
    report(0.92, "fitting 14 RBF functionals")
    # A few hundred points: BLAS threads only add overhead to the fits' small least-squares problems,
    # and on a busy machine they spun (the fit took 6.6 s instead of 1.2 s). The cross-validation's folds
    # go to ``workers`` forked processes (the pass's threads have ended): 0.6 s instead of 1.1 s, the
    # same numbers.
    with one_blas_thread():
        functionals = AttributeFunctionals(random_state=0, n_jobs=-1 if workers is None else workers,
                                           **SLIDER_RECIPE).fit(
            np.vstack([x, mixed_x]), scores, ATTRIBUTES)
        functionals.set_range(*hull_range(functionals, hull, points=points))
    scale = scale_sliders(functionals, hull, x, workers, log, report, (0.95, 0.99))
    provenance = {
        "name": "Built-in library",
        "scores": "predicted",
        "ratings": {"source": predictor.label, "stimuli": len(names) + len(indices),
                    "functional_scale": "logit of the predicted score (the predictor's linear score)",
                    "training": f"{len(names)} library materials and {len(indices)} convex combinations of "
                                f"them ({N_EXTENDED} of three nearest as in Sec. 3.2, {N_EXTENDED} of two at "
                                "random), each scored by the predictor from its BRDF"},
        "families": sorted({m.family for m in materials}),
        "functionals": dict(SLIDER_RECIPE),
        "slider_scale": scale,
        "seed": seed,
    }
    # No timings in the provenance: the artefact must be reproducible bit for bit.
    log(f"built in {time.perf_counter() - started:.1f} s")
    report(1.0, "built")
    return ControlSpace(basis, hull, functionals, tuple(names), basis.training_coefficients_, provenance)


def scale_sliders(functionals: AttributeFunctionals, hull: Hull, library_x: np.ndarray, workers: int | None, log: Log,
                  report: Progress, share: tuple[float, float]) -> dict:
    """Measure and store the sliders' scale of ``functionals`` (:func:`.scale.calibrate`) from walks of the
    library at coordinates ``library_x`` (n, d); return what the provenance says of it. ``share``: the part
    of the progress bar the walks fill."""
    starts = min(STARTS, len(library_x))
    log(f"measuring the sliders' scale along their solves from {starts} library materials")
    report(share[0], "measuring the sliders' scale")
    with one_blas_thread():  # 5 x 5 solves: BLAS threads only contend
        functionals.set_slider_scale(calibrate(
            functionals, hull, library_x, workers=workers,
            progress=lambda done: report(share[0] + (share[1] - share[0]) * done, "measuring the sliders' scale")))
    return {"measure": "control-space distance moved per unit of the linear scale, median over the walks of "
                       "each attribute from library materials to 0 and to 1 (core.space.scale)",
            "knots": KNOTS, "starts": starts}


def _predicted_scores(predictor, materials, cells: np.ndarray, indices: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The predictor's linear scores (n + m, n_attr) of the library ``materials`` and of their mixtures
    ``weights`` (m, k) of ``indices`` (m, k), from their BRDFs at the basis ``cells`` it reads."""
    from ..brdf.library import evaluate_at_cells
    from ..perception.predictor import statistic_cells

    # The predictor reads a few thousand cells only; the same statistics as from all basis cells.
    read = np.intersect1d(cells, statistic_cells())
    library_values = evaluate_at_cells(materials, read)
    mixed_values = combine_tables(library_values, indices, weights)
    return predictor.linear_scores_brdf(np.concatenate([library_values, mixed_values]), read)


def default_mixtures(hull: Hull, n: int, seed: int = DEFAULT_SEED) -> tuple[np.ndarray, np.ndarray]:
    """Which library materials the built-in space's ``2 n`` training mixtures mix, and how: (2n, 3), (2n, 3).

    ``n`` as in Sec. 3.2 (:func:`extension_mixtures`: the three materials nearest a uniform sample of
    ``hull``), which stay near the library's clusters, and ``n`` of two distinct materials drawn at
    random with a uniform weight (third index repeated, weight 0), which span the gaps between
    clusters that slider edits cross. ``hull.points_`` are the library's coordinates.
    """
    indices, weights = extension_mixtures(hull, n, seed)
    rng = np.random.default_rng([seed, 2])  # a stream of its own: the Sec. 3.2 draws stay as they were
    m = len(hull.points_)
    first = rng.integers(0, m, n)
    second = (first + rng.integers(1, m, n)) % m  # never the first
    t = rng.random(n)
    pairs = np.column_stack([first, second, first])
    return (np.vstack([indices, pairs]),
            np.vstack([weights, np.column_stack([1.0 - t, t, np.zeros(n)])]))


def default_space_path(folder: str | Path) -> Path:
    """Where the default space is cached in ``folder``: named by the code and predictor versions it depends on."""
    from .. import __version__
    from ..perception.predictor import DEFAULT_COEFFICIENTS

    # The cache key covers everything the space is computed from: the predictor's coefficients and the
    # core's own code, so an edited core never reuses a stale space.
    digest = code_digest(DEFAULT_COEFFICIENTS.read_bytes())
    return Path(folder) / f"default-space-{__version__}-{DEFAULT_SEED}-{digest}.npz"


def code_digest(data: bytes = b"") -> str:
    """12 hex digits of SHA-256 over ``data`` and the source of every module of the core: a cache key
    that changes whenever the code that builds a space does."""
    import hashlib

    h = hashlib.sha256(data)
    for source in sorted(Path(__file__).resolve().parents[1].rglob("*.py")):
        h.update(source.read_bytes())
    return h.hexdigest()[:12]


def load_or_build_default(folder: str | Path, log: Log = print, workers: int | None = None,
                          progress: Progress | None = None) -> ControlSpace:
    """The default space from the cache in ``folder``, built (under a minute of CPU) and cached when missing
    (``workers`` and ``progress`` as for :func:`build_default_space`)."""
    from ..artifact import ArtifactError

    path = default_space_path(folder)
    if path.is_file():
        try:
            return ControlSpace.load(path)
        except ArtifactError as exc:
            log(f"rebuilding the default space: {exc}")
    space = build_default_space(log=log, workers=workers, progress=progress)
    space.save(path)
    return space
