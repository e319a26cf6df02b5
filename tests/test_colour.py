import numpy as np
import pytest

from core.brdf import colour


def test_white_is_lightness_100_and_neutral():
    lab = colour.rgb_to_lab(np.ones(3))
    np.testing.assert_allclose(lab, [100.0, 0.0, 0.0], atol=2e-3)


def test_black_is_zero():
    np.testing.assert_allclose(colour.rgb_to_lab(np.zeros(3)), [0.0, 0.0, 0.0], atol=1e-9)


def test_negative_coefficients_use_the_linear_branch():
    # PC coefficients are often negative: L must follow 116 * (7.787 Y + 16/116) - 16 = 903.3 Y there.
    rgb = np.array([-0.05, -0.05, -0.05])
    y = colour.RGB_TO_XYZ[1] @ rgb
    assert colour.rgb_to_lab(rgb)[0] == pytest.approx(116 * 7.787 * y, rel=1e-12)


def test_not_odd_symmetric():
    rgb = np.array([0.2, 0.1, 0.05])
    assert colour.rgb_to_lab(-rgb)[0] != pytest.approx(-colour.rgb_to_lab(rgb)[0], rel=1e-3)


def test_round_trip_over_both_branches():
    rng = np.random.default_rng(1)
    rgb = rng.normal(scale=0.2, size=(1000, 5, 3))
    np.testing.assert_allclose(colour.lab_to_rgb(colour.rgb_to_lab(rgb)), rgb, atol=1e-12)


def test_lightness_is_continuous_at_the_threshold():
    t = colour._THRESHOLD
    below, above = colour._f(np.array(t - 1e-12)), colour._f(np.array(t + 1e-12))
    assert abs(float(below - above)) < 1e-4


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(2)
    lab = colour.rgb_to_lab(rng.normal(scale=0.2, size=(20, 3)))
    jac = colour.lab_jacobian(lab)
    h = 1e-6
    for k in range(3):
        step = np.zeros(3)
        step[k] = h
        numeric = (colour.lab_to_rgb(lab + step) - colour.lab_to_rgb(lab - step)) / (2 * h)
        np.testing.assert_allclose(jac[:, :, k], numeric, rtol=1e-5, atol=1e-8)
