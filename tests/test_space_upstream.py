"""The human-rated control space built from the upstream data, end to end (about two minutes)."""

from pathlib import Path

import numpy as np
import pytest

from core.edit import presets
from core.space.control import ControlSpace, coordinates
from core.edit.state import edit
from core.perception.functionals import SLIDER_RECIPE, nested_cv_mse
from core.upstream.published import load_published_L
from core.perception.ratings import ATTRIBUTES, mos_from_surveys
from core.space.build import build_human_space, stimulus_positions
from core.upstream.layout import Upstream
from conftest import even_path_share

pytestmark = pytest.mark.upstream


@pytest.fixture(scope="module")
def built(upstream_dir):
    """The human-rated space, built once for the module, and the progress it reported: [(fraction, message)]."""
    seen = []
    space = build_human_space(upstream_dir, log=lambda message: None,
                              progress=lambda fraction, message: seen.append((fraction, message)))
    return space, seen


@pytest.fixture(scope="module")
def space(built):
    return built[0]


def test_space_is_labelled_human_and_complete(space):
    assert space.score_kind == "human" and "human ratings" in space.label
    assert space.attributes == ATTRIBUTES
    assert len(space.library_names) == 400 and space.provenance["ratings"]["stimuli"] == 346


def test_cross_validated_error_meets_the_bar(space, upstream_dir):
    # The CV MSE of the chosen settings, and the honest nested estimate of the whole recipe.
    # The one-standard-error rule (SLIDER_RECIPE) gives up to one standard error of CV MSE for smoother
    # functionals: a mean of 0.0183 against 0.0174 at the least CV MSE (the paper's Table 1: 0.0162).
    assert np.all(space.functionals.cv_mse_ <= 0.03) and space.functionals.cv_mse_.mean() <= 0.019
    mos = mos_from_surveys(Upstream(upstream_dir).surveys_dir).subset(attributes=ATTRIBUTES)
    positions, residual = stimulus_positions(space.basis, mos.stimuli, load_published_L(Upstream(upstream_dir).serrano_dir))
    assert np.all(residual[:3] < 3.0), residual  # L units; PC4/PC5 agree less (see README)
    f = space.functionals
    assert space.provenance["functionals"] == dict(SLIDER_RECIPE)
    nested = nested_cv_mse(positions, mos.scores, betas=f.betas, ridges=f.ridges, n_centers=f.n_centers,
                           **space.provenance["functionals"])
    assert np.all(nested <= 0.03) and nested.mean() <= 0.0195, nested  # 0.0186 by the one-standard-error rule


def test_most_slider_paths_move_in_even_steps(space):
    # Issue 13 on the human-rated space (see the same test of the built-in space): every 40th material.
    # The functionals of normalised activations gave 66% here (63% over every 2nd material), the plain
    # ones 85%, and with the slider scale 94% (95.0% over every 8th).
    paths, even = even_path_share(space, every=40)
    assert paths > 200 and even >= 0.9


def test_the_slider_scale_is_what_evens_them(space):
    # The same space with linear sliders (its scale dropped, nothing else changed) has fewer even paths.
    from core.perception.functionals import AttributeFunctionals

    assert space.functionals.slider_scale_ is not None and space.provenance["slider_scale"]["starts"] == 24
    arrays = {k: v for k, v in space.functionals.to_arrays().items() if k != "slider_scale"}
    linear = ControlSpace(space.basis, space.hull, AttributeFunctionals.from_arrays(arrays), space.library_names,
                          space.library_coefficients, space.provenance, space.vocabulary)
    assert even_path_share(space, every=40)[1] >= even_path_share(linear, every=40)[1] + 0.05


def test_round_trip(space, tmp_path):
    space.save(tmp_path / "space.npz")
    loaded = ControlSpace.load(tmp_path / "space.npz")
    assert loaded.fingerprint() == space.fingerprint()


@pytest.mark.parametrize(
    "material, attribute",
    [("red-fabric2", "metallic"), ("pink-plastic", "ceramic"), ("blue-metallic-paint2", "rough"),
     ("yellow-paint", "metallic")],
)
def test_paper_edits_move_the_attribute_the_right_way(space, material, attribute):
    # Fig. 1 and Fig. 12: one attribute raised on a measured material.
    lab = space.basis.to_lab(space.library_coefficients[space.library_index(material)])
    before = space.attribute_values(coordinates(lab))[space.attributes.index(attribute)]
    target = min(before + 0.3, 1.0)
    outcome = edit(space, lab, {attribute: target})
    assert outcome.after[attribute] > before + 0.15
    assert outcome.reached or outcome.at_boundary
    assert space.hull.contains(coordinates(outcome.lab), tol=1e-7)


@pytest.mark.parametrize("name", sorted(p.name for p in (Path(__file__).resolve().parents[1] / "presets")
                                         .glob("paper-*.json")))
def test_every_shipped_paper_preset_reaches_its_targets(space, name):
    preset = presets.load(Path(__file__).resolve().parents[1] / "presets" / name)
    _, outcome = presets.apply(space, preset)
    assert outcome.reached, {a: (outcome.before[a], v, outcome.after[a]) for a, v in preset.recipe.targets.items()}


def test_every_library_material_is_inside_the_hull(space):
    # Issue 11: a quarter of the extended materials used to lie outside the MERL hull (by up to 0.23).
    # The hull is now the library's own, so each lies inside or on a facet; 1e-9 (in x, L / 100) is far
    # above the float64 rounding of Qhull's planes and far below any real distance.
    x = coordinates(space.basis.to_lab(space.library_coefficients))
    assert np.all(space.hull.contains(x, tol=1e-9)), int(np.sum(~space.hull.contains(x, tol=1e-9)))


def test_progress_runs_from_zero_to_one(built):
    # What the add-on's progress bar is driven by: fractions that never go back, from 0 to 1, each with a
    # message (checked on the module's one build, so no second build of the space is needed).
    seen = built[1]
    fractions = np.array([fraction for fraction, _ in seen])
    assert all(isinstance(message, str) and message for _, message in seen)
    assert fractions[0] == 0.0 and fractions[-1] == 1.0 and np.all(np.diff(fractions) >= 0) and len(seen) > 100
