"""The sliders' scale: the monotone map over the linear normalisation (core.perception.functionals.SliderScale),
its place in every evaluation, its storage, and its measurement along the sliders' solves (core.space.scale)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.artifact import ArtifactError
from core.perception.functionals import AttributeFunctionals, SliderScale, StackedFunctionals
from core.space.control import ControlSpace, coordinates
from core.space.scale import calibrate, walk_speeds

RNG = np.random.default_rng(13)
SCALE = SliderScale(RNG.uniform(0.2, 5.0, (3, 21)))


def test_the_scale_maps_zero_and_one_to_themselves_and_rises():
    assert np.allclose(SCALE(np.zeros((1, 3))), 0.0, atol=1e-15)
    assert np.allclose(SCALE(np.ones((1, 3))), 1.0, atol=1e-15)
    u = np.sort(RNG.uniform(-0.3, 1.3, (2000, 3)), axis=0)
    assert np.all(np.diff(SCALE(u), axis=0) > 0.0)


def test_the_slope_is_the_derivative_and_continuous_at_the_knots():
    u = RNG.uniform(-0.3, 1.3, (500, 3))
    e = 1e-6
    assert np.allclose((SCALE(u + e) - SCALE(u - e)) / (2 * e), SCALE.slope(u), rtol=1e-6, atol=1e-6)
    knots = np.repeat(np.linspace(0.0, 1.0, 21)[:, None], 3, axis=1)
    assert np.allclose(SCALE.slope(knots - 1e-9), SCALE.slope(knots + 1e-9), atol=1e-6)


def test_outside_zero_one_the_scale_goes_on_with_its_end_slopes():
    below, above = np.full((1, 3), -0.2), np.full((1, 3), 1.3)
    assert np.allclose(SCALE(below), -0.2 * SCALE.slope(np.zeros((1, 3))))
    assert np.allclose(SCALE(above), 1.0 + 0.3 * SCALE.slope(np.ones((1, 3))))


def test_even_slopes_are_the_identity_and_rows_select_maps():
    u = RNG.uniform(-0.2, 1.2, (300, 3))
    assert np.allclose(SliderScale(np.full((3, 2), 4.0))(u), u, atol=1e-15)
    assert np.allclose(SCALE[[2, 0]](u[:, [2, 0]]), SCALE(u)[:, [2, 0]])


@pytest.mark.parametrize("slopes, words", [
    (np.ones(5), "shape"), (np.ones((2, 1)), "shape"), (np.zeros((2, 4)), "positive"),
    (np.array([[1.0, np.nan]]), "finite"), (np.array([[1.0, -1.0, 1.0]]), "positive"),
])
def test_bad_slopes_are_refused(slopes, words):
    with pytest.raises(ValueError, match=words):
        SliderScale(slopes)


def _scaled(space) -> AttributeFunctionals:
    """A copy of ``space``'s functionals with a random slider scale."""
    functionals = AttributeFunctionals.from_arrays(space.functionals.to_arrays())
    return functionals.set_slider_scale(SliderScale(RNG.uniform(0.3, 3.0, (len(space.attributes), 11))))


def test_every_normalised_evaluation_goes_through_the_scale(synthetic_space):
    functionals = _scaled(synthetic_space)
    x = coordinates(synthetic_space.basis.to_lab(synthetic_space.library_coefficients))
    linear = StackedFunctionals(functionals, scaled=False).evaluate(x)[0]
    assert np.allclose(functionals.predict_normalised(x), functionals.slider_scale_(linear))
    scaled = StackedFunctionals(functionals).evaluate(x, jacobian=False)[0]
    assert np.allclose(scaled, functionals.slider_scale_(linear))
    assert np.array_equal(functionals.predict(x), synthetic_space.functionals.predict(x))  # raw scores untouched
    # The Jacobian the inverse solve uses is the scaled values' own, by central differences.
    stacked, e = StackedFunctionals(functionals), 1e-6
    for point in x[:5]:
        _, jacobian = stacked.values_and_jacobian(point)
        value = lambda p: stacked.values_and_jacobian(p)[0]  # noqa: E731
        numeric = np.stack([(value(point + e * d) - value(point - e * d)) / (2 * e) for d in np.eye(len(point))], axis=1)
        assert np.allclose(jacobian, numeric, atol=1e-5)
        rows = np.array([2, 0])
        assert np.allclose(stacked.values_and_jacobian(point, rows=rows)[1], jacobian[rows])


def test_the_scale_is_stored_and_a_new_range_drops_it(synthetic_space):
    functionals = _scaled(synthetic_space)
    again = AttributeFunctionals.from_arrays(functionals.to_arrays())
    assert np.array_equal(again.slider_scale_.slopes, functionals.slider_scale_.slopes)
    assert "slider_scale" not in synthetic_space.functionals.to_arrays()  # a linear space stores nothing new
    with pytest.raises(ValueError, match="3 maps for 14 attributes"):
        functionals.set_slider_scale(SliderScale(np.ones((3, 2))))
    functionals.set_range(functionals.lo_, functionals.hi_ + 1.0)
    assert functionals.slider_scale_ is None


def _space_with(space, functionals) -> ControlSpace:
    return ControlSpace(space.basis, space.hull, functionals, space.library_names, space.library_coefficients,
                        space.provenance, space.vocabulary)


def test_a_space_with_a_scale_round_trips_and_a_format_2_file_loads_linear(synthetic_space, tmp_path):
    scaled = _space_with(synthetic_space, _scaled(synthetic_space))
    scaled.save(tmp_path / "scaled.npz")
    loaded = ControlSpace.load(tmp_path / "scaled.npz")
    x = coordinates(synthetic_space.basis.to_lab(synthetic_space.library_coefficients))
    assert loaded.fingerprint() == scaled.fingerprint() != synthetic_space.fingerprint()
    assert np.allclose(loaded.attribute_values(x), scaled.attribute_values(x), atol=1e-12)
    # A format-2 file (written before the scale existed) is the same space with linear sliders.
    synthetic_space.save(tmp_path / "linear.npz")
    old = ControlSpace.load(_as_format_2(tmp_path / "linear.npz", tmp_path / "v2.npz"))
    assert old.functionals.slider_scale_ is None and old.fingerprint() == synthetic_space.fingerprint()
    # One that carries a scale all the same was not written by any version: refused, in one line.
    with pytest.raises(ArtifactError, match="only format 3 has") as info:
        ControlSpace.load(_as_format_2(tmp_path / "scaled.npz", tmp_path / "v2-scaled.npz"))
    assert "\n" not in str(info.value) and "build-space" in str(info.value)


def _as_format_2(src, dst):
    """A copy of the control-space archive ``src`` at ``dst``, its header saying format 2."""
    with np.load(src, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    header = json.loads(bytes(arrays["__header__"]).decode())
    header["format_version"] = 2
    arrays["__header__"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    np.savez(dst, **arrays)
    return dst


def test_walks_measure_positive_speeds_inside_zero_one(synthetic_space):
    x0 = coordinates(synthetic_space.basis.to_lab(synthetic_space.library_coefficients[3]))
    linear = StackedFunctionals(synthetic_space.functionals, scaled=False)
    mids, speeds = walk_speeds(linear, synthetic_space.hull, x0, synthetic_space.attributes.index("glossy"))
    assert len(mids) >= 10 and np.all((mids > 0.0) & (mids < 1.0)) and np.all(speeds > 0.0)


@pytest.mark.parametrize("starts, knots, words", [
    (np.empty((0, 5)), 20, "non-empty"), (np.zeros((3, 4)), 20, "non-empty"), (np.zeros((3, 5)), 0, "positive"),
    (np.zeros((3, 5)), 2.5, "positive"),
])
def test_calibration_refuses_bad_arguments(synthetic_space, starts, knots, words):
    with pytest.raises(ValueError, match=words):
        calibrate(synthetic_space.functionals, synthetic_space.hull, starts, knots=knots)


def test_calibration_is_the_same_in_one_process_or_two_and_reports_progress(synthetic_space):
    x = coordinates(synthetic_space.basis.to_lab(synthetic_space.library_coefficients))
    done = []
    one = calibrate(synthetic_space.functionals, synthetic_space.hull, x, knots=10, max_starts=4, workers=1,
                    progress=done.append)
    two = calibrate(synthetic_space.functionals, synthetic_space.hull, x, knots=10, max_starts=4, workers=2)
    assert one.slopes.shape == (14, 11) and np.array_equal(one.slopes, two.slopes)
    assert done == [0.25, 0.5, 0.75, 1.0]
    assert synthetic_space.functionals.slider_scale_ is None  # measured on the linear scale, nothing changed


def test_a_scaled_slider_moves_the_material_more_evenly_along_one_walk(synthetic_space):
    # The scale's whole point, on one attribute of the synthetic space: with it, the material moves about
    # as far per slider unit everywhere the walks measured; the linear scale's speeds spread more.
    x = coordinates(synthetic_space.basis.to_lab(synthetic_space.library_coefficients))
    functionals = AttributeFunctionals.from_arrays(synthetic_space.functionals.to_arrays())
    functionals.set_slider_scale(calibrate(functionals, synthetic_space.hull, x, knots=10, max_starts=8, workers=1))
    row = synthetic_space.attributes.index("glossy")
    spread = {}
    for name, stacked in (("linear", StackedFunctionals(functionals, scaled=False)),
                          ("scaled", StackedFunctionals(functionals))):
        speeds = np.concatenate([walk_speeds(stacked, synthetic_space.hull, start, row)[1] for start in x[::3]])
        spread[name] = np.percentile(speeds, 90) / np.percentile(speeds, 10)
    assert spread["scaled"] < spread["linear"], spread
