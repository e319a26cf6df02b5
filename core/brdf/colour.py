"""The paper's CIELab transform of principal-component coefficient triples (Serrano et al. 2016, Sec. 3.1).

Projecting the three colour channels of a BRDF gives, per principal component, an (R, G, B) triple of
coefficients. The paper converts each triple like a linear-sRGB colour to CIELab (D65): the lightness
``L`` carries the achromatic behaviour the perceptual functionals act on, ``a`` and ``b`` the
chromaticity. Coefficients can be negative, so the cube root is applied only above the CIE threshold
and the linear branch covers everything below it (negative values included); the transform is
therefore invertible everywhere but not odd-symmetric.
"""

from __future__ import annotations

import numpy as np

RGB_TO_XYZ = np.array(
    [
        [0.412453, 0.357580, 0.180423],
        [0.212671, 0.715160, 0.072169],
        [0.019334, 0.119193, 0.950227],
    ]
)
XYZ_TO_RGB = np.linalg.inv(RGB_TO_XYZ)
WHITE = np.array([0.950456, 1.0, 1.088754])  # Xn, Yn, Zn of D65 in this matrix's scale
_THRESHOLD = 0.008856
_SLOPE = 7.787
_OFFSET = 16.0 / 116.0
_F_THRESHOLD = _THRESHOLD ** (1.0 / 3.0)


def _f(t: np.ndarray) -> np.ndarray:
    # np.cbrt of the clipped value keeps the unused branch free of NaN warnings for negative t.
    return np.where(t > _THRESHOLD, np.cbrt(np.maximum(t, _THRESHOLD)), _SLOPE * t + _OFFSET)


def _f_inv(f: np.ndarray) -> np.ndarray:
    return np.where(f > _F_THRESHOLD, f**3, (f - _OFFSET) / _SLOPE)


def rgb_to_lab(rgb: np.ndarray) -> np.ndarray:
    """CIELab (L in [0, 100] for colours in gamut, unbounded otherwise) of linear RGB triples (..., 3)."""
    xyz = np.asarray(rgb, dtype=np.float64) @ RGB_TO_XYZ.T / WHITE
    fx, fy, fz = _f(xyz[..., 0]), _f(xyz[..., 1]), _f(xyz[..., 2])
    return np.stack([116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)], axis=-1)


def lab_to_rgb(lab: np.ndarray) -> np.ndarray:
    """Exact inverse of :func:`rgb_to_lab`: linear RGB triples (..., 3) of CIELab triples (..., 3)."""
    lab = np.asarray(lab, dtype=np.float64)
    fy = (lab[..., 0] + 16.0) / 116.0
    fx = fy + lab[..., 1] / 500.0
    fz = fy - lab[..., 2] / 200.0
    xyz = np.stack([_f_inv(fx), _f_inv(fy), _f_inv(fz)], axis=-1) * WHITE
    return xyz @ XYZ_TO_RGB.T


def lab_jacobian(lab: np.ndarray) -> np.ndarray:
    """d rgb / d lab of :func:`lab_to_rgb` at CIELab triples (..., 3): shape (..., 3, 3), rows rgb.

    Used by the inverse solve to carry gradients with respect to L back to RGB coefficients.
    """
    lab = np.asarray(lab, dtype=np.float64)
    fy = (lab[..., 0] + 16.0) / 116.0
    f = np.stack([fy + lab[..., 1] / 500.0, fy, fy - lab[..., 2] / 200.0], axis=-1)
    dt_df = np.where(f > _F_THRESHOLD, 3.0 * f**2, 1.0 / _SLOPE)  # (..., 3) for x, y, z
    df_dlab = np.array([[1 / 116, 1 / 500, 0.0], [1 / 116, 0.0, 0.0], [1 / 116, 0.0, -1 / 200]])
    dxyz_dlab = (dt_df * WHITE)[..., :, None] * df_dlab
    return XYZ_TO_RGB @ dxyz_dlab
