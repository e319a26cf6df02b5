"""The embedded default: built offline from committed code, labelled as predicted everywhere."""

import json
from pathlib import Path

import numpy as np
import pytest

from core.edit import presets
from core.cli import main
from core.space.control import ControlSpace, coordinates
from core.edit.state import edit
from core.perception.ratings import ATTRIBUTES
from conftest import even_path_share


def test_built_from_committed_code_and_labelled_predicted(default_space):
    assert default_space.score_kind == "predicted"
    assert "predicted by a model, not rated by people" in default_space.label
    assert "predicted by" in default_space.provenance["ratings"]["source"]
    assert "human" not in default_space.label.replace("human mean opinion", "")
    assert len(default_space.library_names) == 100 and default_space.attributes == ATTRIBUTES


def test_rebuild_is_bit_for_bit_identical(default_space, tmp_path):
    from core.space.build import build_default_space

    default_space.save(tmp_path / "a.npz")
    build_default_space(log=lambda message: None).save(tmp_path / "b.npz")
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()


def test_cli_output_says_predicted(default_space, tmp_path, capsys):
    path = tmp_path / "default.npz"
    default_space.save(path)
    assert main(["info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["scores"] == "predicted" and "predicted" in info["label"]
    assert main(["edit", str(path), "--material", "red-fabric", "--set", "metallic=0.9", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["scores"] == "predicted" and "predicted" in report["space"]


def test_presets_made_with_it_record_the_label(default_space):
    preset = presets.load(next(p for p in presets_dir().glob("builtin-*.json")))
    applied, _ = presets.apply(default_space, preset)
    assert "predicted" in applied.result["space_label"]


@pytest.mark.parametrize("name", sorted(p.name for p in (Path(__file__).resolve().parents[1] / "presets")
                                         .glob("builtin-*.json")))
def test_every_shipped_builtin_preset_reaches_its_targets(default_space, name):
    preset = presets.load(presets_dir() / name)
    _, outcome = presets.apply(default_space, preset)
    assert outcome.reached, {a: (outcome.before[a], v, outcome.after[a]) for a, v in preset.recipe.targets.items()}


def presets_dir():
    return Path(__file__).resolve().parents[1] / "presets"


@pytest.mark.parametrize("attribute", ["metallic", "glossy", "rough", "fabric"])
def test_raising_an_attribute_raises_it(default_space, attribute):
    k = default_space.attributes.index(attribute)
    rose = 0
    for name in ("red-fabric", "gold-rough", "white-ceramic", "black-rubber", "blue-plastic-matte"):
        lab = default_space.basis.to_lab(default_space.library_coefficients[default_space.library_index(name)])
        before = default_space.attribute_values(coordinates(lab))[k]
        target = min(before + 0.2, 1.0)
        outcome = edit(default_space, lab, {attribute: target})
        rose += outcome.reached or outcome.after[attribute] > before + 0.5 * (target - before)
    assert rose >= 4


def test_saved_default_space_loads(default_space, tmp_path):
    default_space.save(tmp_path / "d.npz")
    loaded = ControlSpace.load(tmp_path / "d.npz")
    np.testing.assert_array_equal(loaded.library_coefficients, default_space.library_coefficients)


def test_a_slider_value_gives_one_state_after_100_cycles(default_space):
    # The case: metallic 0.2 <-> 0.8, 100 times. Solved from the start material each time (as
    # the add-on does), each state is the same computation in one process: equal to rounding (1e-12
    # in L / 100 units; chained solves from the last state drifted 0.515 and kept growing).
    from core.edit.state import slider_path

    lab = default_space.basis.to_lab(default_space.library_coefficients[default_space.library_index("red-fabric")])
    first = slider_path(default_space, lab, "metallic", [0.2, 0.8])
    cycles = slider_path(default_space, lab, "metallic", [0.2, 0.8] * 100)
    for a, b in ((cycles[-2], first[0]), (cycles[-1], first[1])):
        np.testing.assert_allclose(coordinates(a.lab), coordinates(b.lab), atol=1e-12)
    assert abs(cycles[-1].after["metallic"] - 0.8) < 2e-3 and abs(cycles[-2].after["metallic"] - 0.2) < 2e-3


def test_metallic_is_not_flat_over_the_fabrics(default_space):
    # The logistic link put every library fabric at a metallic logit of -2.4 to -2.9, where it is nearly
    # flat; functionals fitted on those scores had |grad| 0.011-0.055 there, the lowest 4% of the library
    # median (0.29). Fitted on the logits, every fabric keeps well over 15% of the median.
    x = coordinates(default_space.basis.to_lab(default_space.library_coefficients))
    k = default_space.attributes.index("metallic")
    g = np.linalg.norm(default_space.functionals.gradient_normalised(x)[:, k], axis=-1)
    fabrics = [i for i, n in enumerate(default_space.library_names) if "fabric" in n]
    assert len(fabrics) >= 10 and g[fabrics].min() > 0.15 * np.median(g)
    assert "logit" in default_space.provenance["ratings"]["functional_scale"]


def test_the_fig1_demo_path_moves_in_even_steps(default_space):
    # Issue 13's goal for the demo (addon/demo.py: red-fabric, metallic from its value to 0.9 in 4 equal
    # steps, each solved from the start): the largest coordinate step at most twice the median. Fitted
    # on the library alone the metallic functional stayed flat over the fabric cluster and the first
    # step was 2.63 times the median; with the mixtures it is 1.23 (benchmarks/bench_uniformity.py).
    from core.edit.state import slider_path

    i = default_space.library_index("red-fabric")
    lab = default_space.basis.to_lab(default_space.library_coefficients[i])
    k = default_space.attributes.index("metallic")
    v0 = float(np.clip(default_space.attribute_values(coordinates(lab))[k], 0.0, 1.0))
    outcomes = slider_path(default_space, lab, "metallic", np.linspace(v0, 0.9, 5)[1:])
    xs = coordinates(np.stack([lab] + [o.lab for o in outcomes]))
    steps = np.linalg.norm(np.diff(xs, axis=0), axis=1)
    assert outcomes[-1].reached and steps.max() <= 2.0 * np.median(steps)


def test_most_slider_paths_move_in_even_steps(default_space):
    # Issue 13: every 20th library material, every attribute, from its value to 0.9 and to 0.1 in 8 equal
    # slider steps solved from the start; the share of paths whose largest coordinate step is at most
    # twice the median (benchmarks/bench_uniformity.py, whose --every 20 this is). The functionals of
    # normalised activations gave 76% here (75% over every 2nd material), the plain ones 88% (87%); the slider
    # scale changed next to nothing on this space (89%, 89.2%).
    paths, even = even_path_share(default_space, every=20)
    assert paths > 100 and even >= 0.8


def test_a_slider_stays_on_the_branch_it_starts_on(default_space):
    # red-acrylic, tint of reflections down to 0.1 in 8 slider steps. Each solve beginning at the start
    # reached the first four, then jumped 1.93 (L / 100) to another family and missed (0.01 for 0.10);
    # by continuation (solve_continued) every step is within 0.1 of the others and the target is met.
    from core.space.inverse import solve
    from core.edit.state import slider_path

    i = default_space.library_index("red-acrylic")
    lab = default_space.basis.to_lab(default_space.library_coefficients[i])
    x0 = coordinates(lab)
    k = default_space.attributes.index("reftint")
    values = np.linspace(float(default_space.attribute_values(x0)[k]), 0.1, 9)[1:]
    cold = [solve(default_space.stacked, default_space.hull, x0, {"reftint": v}).x for v in values]
    assert np.linalg.norm(np.diff([x0, *cold], axis=0), axis=1).max() > 1.0  # the jump this guards against
    outcomes = slider_path(default_space, lab, "reftint", values)
    steps = np.linalg.norm(np.diff(coordinates(np.stack([lab] + [o.lab for o in outcomes])), axis=0), axis=1)
    assert outcomes[-1].reached and steps.max() - steps.min() < 0.1, steps


def test_the_space_names_the_recipe_of_its_functionals(default_space):
    from core.perception.functionals import PAPER_RECIPE, SLIDER_RECIPE
    from core.space.control import outdated_functionals

    assert default_space.provenance["functionals"] == dict(SLIDER_RECIPE)
    assert not outdated_functionals(default_space.provenance)
    assert all(not m.normalize for m in default_space.functionals.models_)
    # Spaces built before their provenance named a recipe were fitted by the authors'.
    assert outdated_functionals({"scores": "human"}) and outdated_functionals({"functionals": dict(PAPER_RECIPE)})


def test_the_space_has_a_slider_scale_and_spaces_without_one_are_outdated(default_space):
    from core.perception.functionals import SLIDER_RECIPE
    from core.space.control import outdated_space

    assert default_space.functionals.slider_scale_ is not None and not outdated_space(default_space.provenance)
    assert default_space.provenance["slider_scale"]["starts"] == 24
    assert outdated_space({"scores": "human", "functionals": dict(SLIDER_RECIPE)})  # no scale: built before it


def test_functionals_are_trained_on_the_library_and_its_mixtures(default_space):
    # The provenance says what the functionals saw; the mixtures fill the gaps between the library's
    # clusters, so the functionals still pass near the library's own (logit) scores there.
    from core.brdf.library import evaluate_at_cells, procedural_library
    from core.perception.predictor import load_default, statistic_cells
    from core.space.build import N_EXTENDED

    ratings = default_space.provenance["ratings"]
    assert ratings["stimuli"] == 100 + 2 * N_EXTENDED and "convex combinations" in ratings["training"]
    cells = statistic_cells()
    logits = load_default().linear_scores_brdf(evaluate_at_cells(procedural_library(), cells), cells)
    fitted = default_space.functionals.predict(coordinates(default_space.basis.to_lab(default_space.library_coefficients)))
    # RMS residual per attribute against the spread of the scores: the fit explains most of it.
    rms = np.sqrt(np.mean((fitted - logits) ** 2, axis=0))
    assert np.all(rms < 0.5 * logits.std(axis=0))


def test_default_mixtures_are_convex_and_reproducible():
    from core.space.build import default_mixtures
    from core.space.hull import Hull

    points = np.random.default_rng(0).normal(size=(30, 3))
    indices, weights = default_mixtures(Hull(points), 40, seed=5)
    assert indices.shape == weights.shape == (80, 3)
    assert np.all(weights >= 0) and np.allclose(weights.sum(axis=1), 1.0)
    assert indices.min() >= 0 and indices.max() < 30
    pairs = indices[40:]
    assert np.all(pairs[:, 0] != pairs[:, 1]) and np.all(weights[40:, 2] == 0)
    again = default_mixtures(Hull(points), 40, seed=5)
    np.testing.assert_array_equal(again[0], indices)
    np.testing.assert_array_equal(again[1], weights)


def test_every_library_material_is_inside_the_hull(default_space):
    # The hull is that of the library's coordinates, so each lies inside or on a facet. 1e-9 (in x, L / 100)
    # is far above the float64 rounding of Qhull's planes (~1e-15) and far below any real distance.
    x = coordinates(default_space.basis.to_lab(default_space.library_coefficients))
    assert np.all(default_space.hull.contains(x, tol=1e-9))


@pytest.fixture(scope="module")
def small_library():
    """12 analytic materials at every 50th basis cell (~21,000 cells): a fit that takes a second."""
    from core.brdf.library import evaluate_at_cells, procedural_library
    from core.space.pca import basis_cells

    cells = basis_cells()[::50]
    return cells, evaluate_at_cells(procedural_library(2016, n_per_family=2)[:12], cells)


@pytest.mark.parametrize("scratch", [True, False])
def test_streamed_fit_matches_the_in_memory_fit(small_library, scratch):
    # The streamed fit (chunks of cells, Gram matrix, components in a second pass, values kept in a
    # temporary file or evaluated again) against PCSpace.fit on all values at once, in one process.
    from core.space.basis import StreamedValues, fit_streamed
    from core.space.pca import PCSpace, StreamedFit

    cells, values = small_library
    reference = PCSpace().fit(values, cells)
    fit = StreamedFit(cells, len(values), chunk=3000)  # uneven chunks: 21,000 cells is not a multiple
    with StreamedValues(lambda rows, part: values[part, rows], len(values), scratch=scratch) as source:
        streamed = fit_streamed(source, fit, (), {})
        for i, chunk in source.again(fit.chunks):
            fit.add_components(chunk, i)
    # Medians select a value and means are per cell: the same float32 operations, so the same numbers.
    np.testing.assert_array_equal(streamed.median_, reference.median_)
    np.testing.assert_array_equal(streamed.mean_, reference.mean_)
    # Gram matrix summed in another order (float64): singular values to 1e-12 relative.
    np.testing.assert_allclose(streamed.singular_values_, reference.singular_values_, rtol=1e-12)
    # Components: float32 products either way, so to a few float32 ulps of the largest.
    scale = np.abs(reference.components_).max()
    np.testing.assert_allclose(streamed.components_, reference.components_, atol=1e-6 * scale)
    # Training coefficients: from the Gram matrix in float64 here, a float32 sum over the cells in the
    # reference; the reference's own rounding (~1e-7 relative per term, 21,000 terms) sets the tolerance.
    scale = np.abs(reference.training_coefficients_).max()
    np.testing.assert_allclose(streamed.training_coefficients_, reference.training_coefficients_, atol=1e-5 * scale)


def test_chunked_projection_and_extension_match_full_projections(small_library):
    # extend_library projects every mixture chunk by chunk of cells; the reference mixes each new
    # material at all cells and projects it with PCSpace.project, as the build did before.
    from core.space.hull import Hull
    from core.space.pca import PCSpace
    from core.space.build import extend_library

    cells, values = small_library
    basis = PCSpace().fit(values, cells)
    hull = Hull(coordinates(basis.to_lab(basis.training_coefficients_)))
    coefficients, indices, weights = extend_library(basis, hull, values, 20, seed=1)
    mixed = np.einsum("bk,bknc->bnc", weights.astype(np.float32), values[indices])
    reference = basis.project(mixed)
    # float32 sums over ~21,000 cells in both, grouped differently: 1e-5 of the largest coefficient.
    np.testing.assert_allclose(coefficients, reference, atol=1e-5 * np.abs(reference).max())
    assert np.all(weights >= 0) and np.allclose(weights.sum(axis=1), 1.0)


def test_a_raising_progress_callback_stops_the_build_within_its_first_chunks():
    # The add-on passes a progress callback that raises when its job is cancelled: the built-in space's
    # build must call it for every chunk of cells, in order, and stop there, not after minutes of work.
    from core.space.build import build_default_space

    class Cancelled(Exception):
        pass

    fractions = []

    def progress(fraction, message):
        fractions.append(fraction)
        if len(fractions) == 3:
            raise Cancelled(message)

    with pytest.raises(Cancelled, match="evaluated 100 BRDFs at"):
        build_default_space(log=lambda message: None, workers=1, progress=progress)
    assert fractions == sorted(fractions) and 0.0 < fractions[-1] < 0.1
