"""Perceptual attribute scores *predicted* from a BRDF: interpretable statistics plus a small calibrated model.

The human-rated control space of Serrano et al. 2016 needs their survey data, which the project may not
redistribute. For the embedded offline default (the procedural library of :mod:`.library`) the attribute
scores are instead predicted from each BRDF by a deliberately small model:

1. :func:`brdf_statistics` reduces a BRDF, tabulated at MERL cells in 1/sr, to the :data:`FEATURE_NAMES`:
   a dozen physically interpretable numbers (diffuse lightness and chroma, specular peak height and
   contrast, lobe width and tail, Fresnel growth, specular tint, grazing sheen, ...).
2. :class:`AttributePredictor` maps them to the 14 attributes of :data:`.ratings.ATTRIBUTES` with one
   standardised linear model per attribute under a logistic link (scores live in [0, 1]):
   ``score = sigmoid(w . z + b)``, ``z`` the statistics standardised (and clipped to the calibration range,
   so that materials unlike any rated one saturate instead of extrapolating wildly). Each attribute's
   weights are a ridge-regularised least-squares fit on the logit of the clipped human mean opinion
   scores, its ridge strength chosen by leave-one-out cross-validation.

The coefficients shipped in ``predictor_coefficients.json`` were calibrated (by ``tools/fit_predictor.py``)
on the 82 rated MERL materials of the Serrano et al. study, represented as the survey showed them: by their
5-principal-component reconstructions. Only the fitted coefficients are shipped, never the ratings.
Scores computed by this model are *predictions*, never human ratings: :attr:`AttributePredictor.label`
says so and should accompany them wherever they are shown or stored.

Statistics read only a fixed, strided subset of the MERL grid (:func:`statistic_cells`, a few thousand
cells): evaluating a material there is enough, and values at any superset (e.g. the ~1.05M basis cells)
give the same statistics.

Pure numpy; never imports bpy.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..artifact import ArtifactError, write_text_atomic
from ..brdf.colour import RGB_TO_XYZ, rgb_to_lab
from ..brdf.grid import N_CELLS, N_PHI_D, N_THETA_D, N_THETA_H, cell_angles, half_diff_to_io
from .ratings import ATTRIBUTES

__all__ = [
    "CALIBRATION_DATA",
    "DEFAULT_COEFFICIENTS",
    "DEFAULT_RIDGES",
    "FEATURE_NAMES",
    "FEATURE_UNITS",
    "FORMAT_VERSION",
    "KIND",
    "MODEL_NAME",
    "REFIT_COMMAND",
    "SCORE_CLIP",
    "AttributePredictor",
    "brdf_statistics",
    "calibrate",
    "calibration_data",
    "cross_validated_predictions",
    "load_default",
    "r2_per_attribute",
    "statistic_cells",
]

KIND = "attribute-predictor"
FORMAT_VERSION = 1
DEFAULT_COEFFICIENTS = Path(__file__).with_name("predictor_coefficients.json")

# --------------------------------------------------------------------------------------------------
# Statistics

#: Names of the statistics, in the column order of :func:`brdf_statistics`.
FEATURE_NAMES: tuple[str, ...] = (
    "diffuse_lightness",
    "diffuse_chroma",
    "total_lightness",
    "specular_lightness",
    "peak_log",
    "specular_contrast",
    "lobe_width",
    "lobe_tail",
    "fresnel_growth",
    "specular_tint",
    "grazing_sheen",
)

#: What each statistic measures and its unit (``Y``: CIE luminance of linear RGB, 1/sr for BRDF values).
FEATURE_UNITS: dict[str, str] = {
    "diffuse_lightness": "CIE L* (0-100) of pi x the off-specular band median (an albedo)",
    "diffuse_chroma": "CIE C*ab of the same albedo",
    "total_lightness": "CIE L* of the estimated normal-incidence albedo Y (diffuse + integrated lobe)",
    "specular_lightness": "CIE L* of the integrated specular lobe albedo Y alone",
    "peak_log": "log10 of pi x Y at the specular peak (theta_h ~ 0), albedo-equivalent",
    "specular_contrast": "log10 of Y(peak) / Y(off-specular), floored; 0 for a Lambertian",
    "lobe_width": "log10 of the theta_h (degrees) where the specular excess halves; 59.2 deg (the reach) if no lobe",
    "lobe_tail": "log10 of the excess at theta_h 8-20 deg relative to the peak excess, floored; 0 without a lobe",
    "fresnel_growth": "log10 of Y at theta_d ~ 78 deg over Y at theta_d ~ 20 deg, both at theta_h ~ 0",
    "specular_tint": "CIE C*ab of the specular excess colour (plus grey Y_D) scaled to Y = 0.5; 0 for grey",
    "grazing_sheen": "log10 of Y at theta_h 60-80 deg, theta_d < 15 deg (grazing back-scatter) over off-specular Y",
}

# Floor added to BRDF luminances (1/sr) before ratios and logs: an albedo of about 0.3 %, well below any
# real material's diffuse reflectance, so ratios of near-zero values stay finite and near 1.
_FLOOR = 1e-3
_LUMA = RGB_TO_XYZ[1]  # Y weights of linear RGB


# Bands of cells, as MERL index ranges (theta_h index ih, theta_d index id, phi_d index ip) plus the largest
# elevation (degrees) either direction may have. theta_h indices are square-root spaced, ih -> 90 (ih/90)^2
# degrees: ih 0-2 is theta_h < 0.1 deg, ih 27-42 is 8-20 deg, ih 57-73 is 36-59 deg, ih 74-84 is 61-78 deg.
# Strides in theta_d and phi_d keep each band to a few hundred cells: medians of that many cells are robust
# to the noise of fitted reconstructions, and reading a few thousand cells instead of a million is what makes
# the statistics cheap (evaluate a material at statistic_cells() only).
_PEAK_IH = range(0, 3)
_TAIL_IH = range(27, 43)
_PROFILE_IH = range(0, 74)  # the theta_h profile stops where the off-specular band starts being read
_BANDS: dict[str, tuple[range, range, range, float]] = {
    # Off-specular ("diffuse") reflectance: half vector 36-59 deg from the normal, moderate theta_d, and no
    # direction beyond 75 deg, so neither the specular peak nor grazing Fresnel/sheen effects dominate.
    "diffuse": (range(57, 74, 2), range(10, 41, 3), range(0, N_PHI_D, 12), 75.0),
    # theta_h profile: every theta_h index at theta_d 5-30 deg (where a lobe is seen from near the normal).
    "profile": (_PROFILE_IH, range(5, 31, 5), range(0, N_PHI_D, 15), 86.0),
    # Mirror configuration (theta_h ~ 0) seen at theta_d ~ 15-25 deg and ~ 75-81 deg, for Fresnel growth.
    "grazing_low": (_PEAK_IH, range(15, 26, 2), range(0, N_PHI_D, 15), 86.0),
    "grazing_high": (_PEAK_IH, range(75, 82, 2), range(0, N_PHI_D, 15), 86.0),
    # Grazing back-scatter: half vector far from the normal, the two directions close to each other (small
    # theta_d), both grazing. Fibres seen side-on (cloth sheen, retro-reflection) light up here.
    "sheen": (range(74, 85), range(0, 15, 2), range(0, N_PHI_D, 6), 86.0),
}


def _split(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # Flat MERL index = ip + 180 * (id + 90 * ih).
    return cells // (N_THETA_D * N_PHI_D), (cells // N_PHI_D) % N_THETA_D, cells % N_PHI_D


def _table(r: range, n: int) -> np.ndarray:
    t = np.zeros(n, dtype=bool)
    t[list(r)] = True
    return t


@dataclass(frozen=True)
class _Layout:
    """Where the bands' cells sit in a given ``cells`` array (positions into it), computed once per array."""

    bands: dict  # name -> positions (m,) into cells
    profile_bins: tuple  # per present theta_h index of the profile: positions into cells
    profile_theta_h: np.ndarray  # (B,) theta_h in radians of those bins
    tail_bins: np.ndarray  # indices into profile_bins lying in the tail range


def _band_masks(cells: np.ndarray) -> dict[str, np.ndarray]:
    """Boolean masks over ``cells`` (flat MERL indices) of every band, elevation limits included."""
    ih, id_, ip = _split(cells)
    masks = {}
    th, td, pd = cell_angles()
    for name, (r_h, r_d, r_p, max_elevation) in _BANDS.items():
        mask = _table(r_h, N_THETA_H)[ih] & _table(r_d, N_THETA_D)[id_] & _table(r_p, N_PHI_D)[ip]
        candidates = np.flatnonzero(mask)
        # Elevation limit on the candidates only (a few thousand), with the grid's own direction formula.
        wi, wo = half_diff_to_io(th[ih[candidates]], td[id_[candidates]], pd[ip[candidates]])
        limit = math.cos(math.radians(max_elevation))
        mask[candidates] = (wi[:, 2] > limit) & (wo[:, 2] > limit)
        masks[name] = mask
    return masks


@lru_cache(maxsize=1)
def statistic_cells() -> np.ndarray:
    """Flat MERL indices (M,) of every cell :func:`brdf_statistics` reads, sorted; a few thousand cells.

    Values at these cells are all the statistics need: a material evaluated only here gives the same
    statistics as one evaluated at any superset of them (e.g. :func:`.pcaspace.basis_cells`). Read-only.
    """
    everything = np.arange(N_CELLS, dtype=np.int64)
    keep = np.zeros(N_CELLS, dtype=bool)
    for mask in _band_masks(everything).values():
        keep |= mask
    out = np.flatnonzero(keep).astype(np.int64)
    out.flags.writeable = False
    return out


_LAYOUTS: dict[tuple[int, bytes], _Layout] = {}


def _layout(cells: np.ndarray) -> _Layout:
    # Cached by content: the editor calls the statistics repeatedly with the same (large) cells array.
    key = (len(cells), hashlib.sha1(np.ascontiguousarray(cells).tobytes()).digest())
    if key in _LAYOUTS:
        return _LAYOUTS[key]
    masks = _band_masks(cells)
    empty = [name for name, mask in masks.items() if name != "profile" and not mask.any()]
    if empty:
        raise ValueError(f"the cells contain none of the cells of band(s) {empty}; evaluate the BRDF at "
                         "predictor.statistic_cells() or at a superset of them (e.g. pcaspace.basis_cells())")
    bands = {name: np.flatnonzero(mask) for name, mask in masks.items()}
    ih = _split(cells[bands["profile"]])[0]
    present = np.unique(ih)
    if len(present) < 2 or present[0] >= _PEAK_IH.stop or not np.isin(present, list(_TAIL_IH)).any():
        raise ValueError("the cells hold too little of the theta_h profile (theta_d 5-30 deg) to measure the "
                         "specular lobe; evaluate the BRDF at predictor.statistic_cells() or a superset of them")
    bins = tuple(bands["profile"][ih == k] for k in present)
    theta_h = cell_angles()[0][present]
    tail = np.flatnonzero(np.isin(present, list(_TAIL_IH)))
    layout = _Layout(bands, bins, theta_h, tail)
    if len(_LAYOUTS) >= 8:
        _LAYOUTS.pop(next(iter(_LAYOUTS)))
    _LAYOUTS[key] = layout
    return layout


def _lightness(y: np.ndarray) -> np.ndarray:
    """CIE L* (0-100 for Y in [0, 1]) of luminance ``y``, with the CIE linear branch below the threshold."""
    return rgb_to_lab(np.repeat(np.asarray(y, dtype=np.float64)[..., None], 3, axis=-1))[..., 0]


def _chroma(rgb: np.ndarray) -> np.ndarray:
    """CIE C*ab of linear RGB triples (..., 3)."""
    lab = rgb_to_lab(rgb)
    return np.hypot(lab[..., 1], lab[..., 2])


def _median(values: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Per-channel median (n, 3) over the cells at ``positions`` of values (n, N, 3), as float64."""
    return np.median(values[:, positions, :], axis=1).astype(np.float64)


def brdf_statistics(values: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """The :data:`FEATURE_NAMES` statistics of BRDFs, float64 (n, F); a single BRDF (N, 3) gives (F,).

    ``values`` (n, N, 3) are linear-RGB reflectances in 1/sr at the flat MERL indices ``cells`` (N,), at the
    geometry of :func:`.grid.merl_grid` (e.g. ``PCSpace.reconstruct_cells`` at ``space.cells_``, or
    ``library.evaluate_at_cells(materials, statistic_cells())``). Only the cells of :func:`statistic_cells`
    present in ``cells`` are read. Small negative values (fitting noise) are treated as 0. Every band value
    is a per-channel median over its cells; ``Y`` below is the CIE luminance of such a median (1/sr).

    - ``diffuse_lightness``, ``diffuse_chroma``: CIE L* and C*ab of the albedo ``pi x D``, D the median of
      the off-specular band (theta_h 36-59 deg, theta_d 10-40 deg, no direction beyond 75 deg).
    - ``total_lightness``: L* of ``pi Y_D + A_s``, A_s the specular lobe's albedo at normal incidence,
      integrated from the theta_h profile excess ``e(theta_h) = Y(theta_h) - Y_D`` (theta_d 5-30 deg) as
      ``8 pi int_0^45deg e cos(2 t) cos(t) sin(t) dt``; ``specular_lightness``: L* of A_s alone.
    - ``peak_log``: ``log10(pi (Y_P + f))``, Y_P at theta_h < 0.1 deg (the first profile bins); f = 1e-3 1/sr.
    - ``specular_contrast``: ``log10((Y_P + f) / (Y_D + f))``; about 0 for a Lambertian.
    - ``lobe_width``: log10 of the theta_h (degrees) where e falls to half of e(0), interpolated between
      profile bins; blended towards 60 deg (the profile's reach, read as "no lobe") as e(0) vanishes
      against 5 % of Y_D, so it is defined (and continuous) for a Lambertian.
    - ``lobe_tail``: ``log10((e_T + g) / (e(0) + g))``, e_T the median excess at theta_h 8-20 deg and
      g = 0.05 Y_D + f: near 0 without a lobe or for long-tailed lobes, very negative for mirror-like ones.
    - ``fresnel_growth``: ``log10((Y_G80 + f) / (Y_G20 + f))`` at theta_h < 0.1 deg, theta_d 75-81 deg over
      theta_d 15-25 deg: Fresnel plus the geometric growth of a specular lobe toward grazing; 0 for Lambertian.
    - ``specular_tint``: C*ab of the excess colour ``max(P - D, 0) + (Y_D + f)`` (the added part grey) scaled
      to Y = 0.5, so it measures hue saturation, not strength: ~ 0 for dielectric (white) highlights and for
      materials without a peak, large for gold or copper.
    - ``grazing_sheen``: ``log10((Y_S + f) / (Y_D + f))``, S the grazing back-scatter band (theta_h 61-78 deg,
      theta_d < 15 deg, directions up to 86 deg): > 0 for cloth sheen, < 0 for coated materials.
    """
    values = np.asarray(values)
    single = values.ndim == 2
    if single:
        values = values[None]
    cells = np.asarray(cells).reshape(-1)
    if values.ndim != 3 or values.shape[1:] != (len(cells), 3):
        raise ValueError(f"values must have shape (n_materials, {len(cells)}, 3) for {len(cells)} cells, "
                         f"got {values.shape}")
    if cells.dtype.kind not in "iu" or (cells.size and (cells.min() < 0 or cells.max() >= N_CELLS)):
        raise ValueError(f"cells must be integer flat MERL indices in [0, {N_CELLS})")
    layout = _layout(cells.astype(np.int64))
    # Gather the few thousand cells read once (a copy of n x M x 3), then take medians of its bands.
    used = np.unique(np.concatenate(list(layout.bands.values())))
    sub = np.asarray(values[:, used, :], dtype=np.float64)
    if not np.all(np.isfinite(sub)):
        raise ValueError("values contain NaN or infinity at the cells the statistics read")
    np.maximum(sub, 0.0, out=sub)
    where = {name: np.searchsorted(used, pos) for name, pos in layout.bands.items()}
    med = {name: _median(sub, where[name]) for name in ("diffuse", "grazing_low", "grazing_high", "sheen")}
    profile_rgb = np.stack([_median(sub, np.searchsorted(used, pos)) for pos in layout.profile_bins], axis=1)

    d_rgb = med["diffuse"]
    y_d = d_rgb @ _LUMA
    profile_y = profile_rgb @ _LUMA  # (n, B)
    excess = profile_y - y_d[:, None]
    n_peak = int(np.sum(layout.profile_theta_h < cell_angles()[0][_PEAK_IH.stop]))
    p_rgb = profile_rgb[:, :n_peak].mean(axis=1)
    y_p = p_rgb @ _LUMA
    e0 = np.maximum(excess[:, :n_peak].mean(axis=1), 0.0)

    # Specular albedo at normal incidence: there theta_o = 2 theta_h, d(omega_o) = 4 cos(theta_h) d(omega_h).
    t = layout.profile_theta_h
    inside = t <= np.pi / 4
    integrand = np.maximum(excess[:, inside], 0.0) * (8 * np.pi * np.cos(2 * t[inside]) * np.cos(t[inside])
                                                      * np.sin(t[inside]))
    a_s = (0.5 * (integrand[:, 1:] + integrand[:, :-1]) * np.diff(t[inside])).sum(axis=1)  # trapezoid rule

    # Half width: first profile bin whose excess is below half of e0, linear interpolation before it.
    reach = math.degrees(t[-1])
    below = excess < 0.5 * e0[:, None]
    below[:, 0] = False  # the peak bin itself never counts as the crossing
    found = below.any(axis=1)
    k = np.where(found, np.argmax(below, axis=1), len(t) - 1)
    k0 = np.maximum(k - 1, 0)
    rows = np.arange(len(e0))
    e_a, e_b = excess[rows, k0], excess[rows, k]
    frac = np.clip((e_a - 0.5 * e0) / np.maximum(e_a - e_b, 1e-300), 0.0, 1.0)
    width = np.where(found, np.degrees(t[k0] + frac * (t[k] - t[k0])), reach)
    width = np.clip(width, 0.01, reach)
    # Without a lobe the crossing is noise: blend towards "no lobe" (the widest) as e0 vanishes.
    confidence = e0 / (e0 + 0.05 * y_d + _FLOOR)
    lobe_width = confidence * np.log10(width) + (1.0 - confidence) * math.log10(reach)

    g = 0.05 * y_d + _FLOOR
    e_tail = np.maximum(np.median(excess[:, layout.tail_bins], axis=1), 0.0)
    lobe_tail = np.log10((e_tail + g) / (e0 + g))

    # The grey floor is the diffuse luminance itself: the tint is that of the excess when the excess
    # dominates (metals), and fades to grey when the peak barely rises above a coloured body, whose
    # channel-wise medians would otherwise turn reconstruction noise into a hue.
    excess_rgb = np.maximum(p_rgb - d_rgb, 0.0) + (y_d + _FLOOR)[:, None]
    tint_rgb = 0.5 * excess_rgb / (excess_rgb @ _LUMA)[:, None]

    def log_ratio(a, b):
        return np.log10((a + _FLOOR) / (b + _FLOOR))

    columns = {
        "diffuse_lightness": _lightness(np.pi * y_d),
        "diffuse_chroma": _chroma(np.pi * d_rgb),
        "total_lightness": _lightness(np.pi * y_d + a_s),
        "specular_lightness": _lightness(a_s),
        "peak_log": np.log10(np.pi * (y_p + _FLOOR)),
        "specular_contrast": log_ratio(y_p, y_d),
        "lobe_width": lobe_width,
        "lobe_tail": lobe_tail,
        "fresnel_growth": log_ratio(med["grazing_high"] @ _LUMA, med["grazing_low"] @ _LUMA),
        "specular_tint": _chroma(tint_rgb),
        "grazing_sheen": log_ratio(med["sheen"] @ _LUMA, y_d),
    }
    out = np.stack([columns[name] for name in FEATURE_NAMES], axis=1)
    return out[0] if single else out


# --------------------------------------------------------------------------------------------------
# The attribute model

#: The model's name, used in the provenance label of every predicted score.
MODEL_NAME = f"logistic-linear on {len(FEATURE_NAMES)} BRDF statistics"

#: Ridge strengths tried by leave-one-out cross-validation (penalty on standardised weights; intercept free).
DEFAULT_RIDGES: tuple[float, ...] = tuple(float(x) for x in np.logspace(-3, 3, 25))

#: Scores are clipped to [SCORE_CLIP, 1 - SCORE_CLIP] before the logit, which is infinite at 0 and 1.
SCORE_CLIP = 0.05

# Statistics are clipped to the calibration range widened by this fraction of it on both sides.
_RANGE_MARGIN = 0.1


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))  # overflow-free logistic


def _standardise(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = x.mean(axis=0)
    scale = x.std(axis=0)
    return mean, np.where(scale > 1e-12, scale, 1.0)  # a constant statistic gets weight ~ 0, not NaN


def _working(y: np.ndarray, clip: float) -> tuple[np.ndarray, np.ndarray]:
    """Logit targets and their weights for scores ``y`` clipped to [clip, 1 - clip].

    The weights ``mu (1 - mu)`` (mu the clipped score) are those of one iteratively-reweighted
    least-squares step of a quasi-binomial logistic regression started at the scores themselves: a
    logit error near 0 or 1 matters less, in score units, than one near 0.5, and the logit of an extreme
    score rests mostly on the clipping. (Compared with unweighted logits on the calibration data, this
    raised the cross-validated R^2 slightly, mostly on the least predictable attributes.)
    """
    mu = np.clip(y, clip, 1.0 - clip)
    return np.log(mu / (1.0 - mu)), mu * (1.0 - mu)


def _design(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # Intercept column first; the ridge penalty leaves the intercept free.
    penalty = np.eye(z.shape[1] + 1)
    penalty[0, 0] = 0.0
    return np.hstack([np.ones((len(z), 1)), z]), penalty


def _loo_logits(z: np.ndarray, t: np.ndarray, w: np.ndarray, ridges: Sequence[float]) -> np.ndarray:
    """Leave-one-out predicted logits (len(ridges), n, k) of weighted ridge fits of ``t`` (n, k) on ``z`` (n, F).

    A weighted ridge fit is a linear smoother ``t_hat = H t``, so the exact leave-one-out residual is the
    fitted residual over ``1 - H_ii``: no refits. ``z`` is standardised once on all rows, a negligible leak
    for choosing a ridge strength (the outer estimate of :func:`cross_validated_predictions` refits the
    standardisation per fold).
    """
    a, penalty = _design(z)
    lam = np.asarray(ridges, dtype=np.float64)[:, None, None]
    out = np.empty((len(ridges), *t.shape))
    for j in range(t.shape[1]):
        aw = a * w[:, j, None]
        m = np.linalg.inv(a.T @ aw + lam * penalty)  # (R, F+1, F+1)
        beta = m @ (aw.T @ t[:, j])  # (R, F+1)
        h = np.einsum("ij,rjk,ik->ri", a, m, aw)  # (R, n) diagonal of the hat matrix
        residual = t[:, j] - beta @ a.T
        out[:, :, j] = t[:, j] - residual / (1.0 - h)
    return out


def _fit(x: np.ndarray, y: np.ndarray, ridges: Sequence[float], clip: float):
    """Fit standardisation and per-attribute weights on statistics ``x`` (n, F) and scores ``y`` (n, k).

    Returns ``(mean, scale, lower, upper, weights (k, F), intercepts (k,), chosen ridge per attribute (k,))``;
    each attribute's ridge minimises the leave-one-out squared error of the *scores* (after the sigmoid).
    """
    lo, hi = x.min(axis=0), x.max(axis=0)
    lower, upper = lo - _RANGE_MARGIN * (hi - lo), hi + _RANGE_MARGIN * (hi - lo)
    mean, scale = _standardise(x)
    z = (x - mean) / scale
    t, w = _working(y, clip)
    loo = _sigmoid(_loo_logits(z, t, w, ridges))  # (R, n, k)
    errors = ((loo - y[None]) ** 2).mean(axis=1)  # (R, k)
    # Ties (flat error curves) go to the strongest ridge: the simplest model that is as good.
    best = len(ridges) - 1 - np.argmin(errors[::-1], axis=0)
    chosen = np.asarray(ridges, dtype=np.float64)[best]
    a, penalty = _design(z)
    beta = np.stack([np.linalg.solve(a.T @ (a * w[:, j, None]) + lam * penalty, a.T @ (w[:, j] * t[:, j]))
                     for j, lam in enumerate(chosen)])
    return mean, scale, lower, upper, beta[:, 1:], beta[:, 0], chosen


@dataclass
class AttributePredictor:
    """Predicted perceptual attribute scores in [0, 1] from :func:`brdf_statistics`, one logistic-linear
    model per attribute: ``sigmoid(weights @ ((clip(x, lower, upper) - mean) / scale) + intercepts)``.

    Arrays: ``mean_``, ``scale_``, ``lower_``, ``upper_`` (F,) in the statistics' units; ``weights_``
    (14, F) per standardised statistic; ``intercepts_`` (14,) and ``ridges_`` (14,) (the chosen ridge
    strengths). ``attributes`` follows :data:`.ratings.ATTRIBUTES`; ``provenance`` says what the model
    was calibrated on. Build with :meth:`fit`, read with :meth:`from_json` or :func:`load_default`.
    """

    mean_: np.ndarray
    scale_: np.ndarray
    lower_: np.ndarray
    upper_: np.ndarray
    weights_: np.ndarray
    intercepts_: np.ndarray
    ridges_: np.ndarray
    attributes: tuple[str, ...] = ATTRIBUTES
    feature_names: tuple[str, ...] = FEATURE_NAMES
    score_clip: float = SCORE_CLIP
    provenance: dict = field(default_factory=dict)

    def __post_init__(self):
        f, k = len(self.feature_names), len(self.attributes)
        for name, shape in (("mean_", (f,)), ("scale_", (f,)), ("lower_", (f,)), ("upper_", (f,)),
                            ("weights_", (k, f)), ("intercepts_", (k,)), ("ridges_", (k,))):
            a = np.array(getattr(self, name), dtype=np.float64)
            if a.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name} contains NaN or infinity")
            setattr(self, name, a)
        if np.any(self.scale_ <= 0) or np.any(self.upper_ < self.lower_):
            raise ValueError("scale_ must be positive and upper_ >= lower_")
        self.attributes = tuple(self.attributes)
        self.feature_names = tuple(self.feature_names)

    # -- fitting ----------------------------------------------------------------------------------
    @classmethod
    def fit(cls, statistics: np.ndarray, scores: np.ndarray, *, attributes: Sequence[str] = ATTRIBUTES,
            ridges: Sequence[float] = DEFAULT_RIDGES, score_clip: float = SCORE_CLIP,
            provenance: Mapping | None = None) -> AttributePredictor:
        """Calibrate on ``statistics`` (n, F) of :func:`brdf_statistics` and mean opinion ``scores`` (n, k) in [0, 1].

        Each attribute's weights are ridge least squares on ``logit(clip(score))`` over standardised
        statistics, weighted by ``mu (1 - mu)`` (mu the clipped score; one IRLS step of a quasi-binomial
        logistic regression), its ridge strength (from ``ridges``) the one with the least leave-one-out
        squared error of the predicted scores. Deterministic: closed form, no random numbers.
        """
        x = np.asarray(statistics, dtype=np.float64)
        y = np.asarray(scores, dtype=np.float64)
        attributes = tuple(attributes)
        if x.ndim != 2 or x.shape[1] != len(FEATURE_NAMES):
            raise ValueError(f"statistics must have shape (n, {len(FEATURE_NAMES)}), got {x.shape}")
        if y.shape != (len(x), len(attributes)):
            raise ValueError(f"scores must have shape ({len(x)}, {len(attributes)}), got {y.shape}")
        if len(x) < 3 or not np.all(np.isfinite(x)) or not np.all(np.isfinite(y)):
            raise ValueError("need at least 3 materials with finite statistics and scores (no unrated pairs)")
        if np.any((y < 0) | (y > 1)):
            raise ValueError("scores must lie in [0, 1]")
        parts = _fit(x, y, ridges, score_clip)
        return cls(*parts, attributes=attributes, score_clip=score_clip, provenance=dict(provenance or {}))

    # -- prediction -------------------------------------------------------------------------------
    def predict(self, statistics: np.ndarray) -> np.ndarray:
        """Predicted scores (n, 14) in [0, 1] (in :attr:`attributes` order) of statistics (n, F); (F,) gives (14,).

        Statistics outside the calibration range (widened by 10 %) are clipped to it first, so a material
        unlike every rated one gets the scores of the nearest extreme rather than an extrapolation.
        """
        x = np.asarray(statistics, dtype=np.float64)
        if x.shape[-1:] != (len(self.feature_names),) or x.ndim not in (1, 2):
            raise ValueError(f"statistics must have shape (n, {len(self.feature_names)}), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("statistics contain NaN or infinity")
        return _sigmoid(self.linear_scores(x))

    def linear_scores(self, statistics: np.ndarray) -> np.ndarray:
        """The linear predictor (n, 14) of statistics (n, F), before the logistic link: the logit of :meth:`predict`.

        Unbounded and linear in the (clipped, standardised) statistics, so it keeps one slope over the
        whole calibration range where the sigmoid flattens out at low and high scores (every library
        fabric sits at a metallic logit of -2.4 to -2.9, where the sigmoid's slope is under a tenth of
        its maximum). The built-in space fits its functionals on this scale
        (:func:`core.space.build.build_default_space`); the sliders' min-max normalisation is monotone
        in it, hence in the predicted score.
        """
        x = np.asarray(statistics, dtype=np.float64)
        if x.shape[-1:] != (len(self.feature_names),) or x.ndim not in (1, 2):
            raise ValueError(f"statistics must have shape (n, {len(self.feature_names)}), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("statistics contain NaN or infinity")
        z = (np.clip(x, self.lower_, self.upper_) - self.mean_) / self.scale_
        return z @ self.weights_.T + self.intercepts_

    def predict_brdf(self, values: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """Predicted scores (n, 14) of BRDF values (n, N, 3) in 1/sr at flat MERL indices ``cells`` (N,).

        Shorthand for ``predict(brdf_statistics(values, cells))``; see :func:`brdf_statistics`.
        """
        return self.predict(brdf_statistics(values, cells))

    def linear_scores_brdf(self, values: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """:meth:`linear_scores` (n, 14) of BRDF values (n, N, 3) in 1/sr at flat MERL indices ``cells`` (N,)."""
        return self.linear_scores(brdf_statistics(values, cells))

    @property
    def label(self) -> str:
        """Provenance label for predicted scores: ``"predicted by <model> calibrated on <data>"``."""
        data = self.provenance.get("calibrated_on", "unrecorded data")
        return f"predicted by {self.provenance.get('model', MODEL_NAME)} calibrated on {data}"

    # -- persistence ------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The coefficients as a JSON-able dict (kind, format version, names, arrays, provenance)."""
        return {
            "kind": KIND,
            "format_version": FORMAT_VERSION,
            "model": MODEL_NAME,
            "link": "logistic",
            "features": list(self.feature_names),
            "feature_units": {name: FEATURE_UNITS[name] for name in self.feature_names},
            "attributes": list(self.attributes),
            "score_clip": self.score_clip,
            "standardisation": {"mean": self.mean_.tolist(), "scale": self.scale_.tolist(),
                                "lower": self.lower_.tolist(), "upper": self.upper_.tolist()},
            "weights": self.weights_.tolist(),
            "intercepts": self.intercepts_.tolist(),
            "ridges": self.ridges_.tolist(),
            "provenance": self.provenance,
        }

    def to_json(self, path: str | Path) -> None:
        """Write the coefficients as JSON (atomically: readers never see a half-written file)."""
        write_text_atomic(path, json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def from_dict(cls, doc: Mapping, source: str = "predictor coefficients") -> AttributePredictor:
        """Rebuild from :meth:`to_dict` output; :class:`.artifact.ArtifactError` names ``source`` if it is wrong.

        The statistics named in the file must be exactly :data:`FEATURE_NAMES` of this code, in order:
        coefficients for other statistics would silently mean something else.
        """
        hint = "refit it with `python tools/fit_predictor.py`"
        if not isinstance(doc, Mapping) or doc.get("kind") != KIND:
            raise ArtifactError(f"{source}: not an {KIND} file; {hint}")
        if doc.get("format_version") != FORMAT_VERSION:
            raise ArtifactError(f"{source}: format version {doc.get('format_version')!r}, this code reads "
                                f"version {FORMAT_VERSION}; {hint}")
        if tuple(doc.get("features", ())) != FEATURE_NAMES:
            raise ArtifactError(f"{source}: statistics {doc.get('features')} differ from this code's "
                                f"{list(FEATURE_NAMES)}; {hint}")
        try:
            std = doc["standardisation"]
            return cls(
                np.array(std["mean"], dtype=float), np.array(std["scale"], dtype=float),
                np.array(std["lower"], dtype=float), np.array(std["upper"], dtype=float),
                np.array(doc["weights"], dtype=float), np.array(doc["intercepts"], dtype=float),
                np.array(doc["ridges"], dtype=float), attributes=tuple(doc["attributes"]),
                score_clip=float(doc["score_clip"]), provenance=dict(doc.get("provenance", {})),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ArtifactError(f"{source}: coefficients are incomplete or malformed ({exc}); {hint}") from exc

    @classmethod
    def from_json(cls, path: str | Path) -> AttributePredictor:
        """Read coefficients written by :meth:`to_json`, checking kind, version, names and shapes."""
        path = Path(path)
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ArtifactError(f"{path}: cannot read predictor coefficients ({exc})") from exc
        return cls.from_dict(doc, source=str(path))


@lru_cache(maxsize=1)
def load_default() -> AttributePredictor:
    """The predictor shipped with the package (``core/perception/predictor_coefficients.json``); cached, do not mutate."""
    return AttributePredictor.from_json(DEFAULT_COEFFICIENTS)


# --------------------------------------------------------------------------------------------------
# Calibration on the Serrano et al. ratings

#: What the shipped coefficients were calibrated on, as the provenance label says it.
CALIBRATION_DATA = "human mean opinion scores of 82 MERL materials (Serrano et al. 2016)"
#: The command that refits the shipped coefficients.
REFIT_COMMAND = "MATERIAL_APPEARANCE_DATA=<folder with merl_nbrdf/ and serrano2016/> python tools/fit_predictor.py"


def calibration_data(space, table) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """The calibration set: ``(names, statistics (n, F), scores (n, k))`` for every rated MERL material.

    ``space`` is a 5-component PC basis with MERL training materials (a :class:`.pcaspace.PCSpace`, e.g.
    ``basis.build_from_nbrdf``); ``table`` a :class:`.ratings.RatingsTable` of the survey MOS, whose MERL
    stimuli are named ``<merl-name>_5PCs``. Each material enters as the survey showed it, by its
    5-component reconstruction ``space.reconstruct_cells(space.training_coefficients_[i])`` (1/sr), in
    the order of ``table.stimuli``; scores are its MOS row in ``table.attributes`` order. Materials are
    reconstructed one at a time, so memory stays at one BRDF.
    """
    suffix = "_5PCs"
    rows, stats, names = [], [], []
    for r, stimulus in enumerate(table.stimuli):
        if not stimulus.endswith(suffix):
            continue
        name = stimulus[: -len(suffix)]
        if name not in space.training_names_:
            raise ValueError(f"rated MERL material {name!r} is not among the basis' training materials")
        coefficients = space.training_coefficients_[space.training_names_.index(name)]
        stats.append(brdf_statistics(space.reconstruct_cells(coefficients), space.cells_))
        rows.append(r)
        names.append(name)
    if not rows:
        raise ValueError(f"the ratings table has no MERL stimuli (names ending {suffix!r})")
    return tuple(names), np.array(stats), np.asarray(table.scores, dtype=np.float64)[rows]


def calibrate(space, table, *, ridges: Sequence[float] = DEFAULT_RIDGES,
              provenance: Mapping | None = None) -> tuple[AttributePredictor, tuple[str, ...], np.ndarray, np.ndarray]:
    """Fit the predictor on :func:`calibration_data` of ``space`` and ``table``, provenance filled in.

    Returns ``(predictor, names, statistics, scores)``; ``provenance`` entries are added to the standard ones.
    """
    names, x, y = calibration_data(space, table)
    record = {
        "model": MODEL_NAME,
        "calibrated_on": CALIBRATION_DATA,
        "targets": "serrano2016/surveys -> mean opinion scores by core.perception.ratings.mos_from_surveys, rows <merl>_5PCs",
        "inputs": "brdf_statistics of the 5-PC reconstructions (PCSpace.reconstruct_cells of the training "
                  "coefficients) in the basis core.space.basis.build_from_nbrdf(merl_nbrdf) builds",
        "fit": f"ridge least squares on logit(clip(score, {SCORE_CLIP})) weighted by mu(1 - mu), standardised "
               "statistics clipped to the calibration range +-10 %, ridge per attribute by leave-one-out",
        "n_materials": len(names),
        "materials": list(names),
        "command": REFIT_COMMAND,
        "note": "scores from this model are predictions, never human ratings; the ratings are not shipped",
    }
    record.update(provenance or {})
    model = AttributePredictor.fit(x, y, attributes=table.attributes, ridges=ridges, provenance=record)
    return model, names, x, y


# --------------------------------------------------------------------------------------------------
# Honest error estimates


def cross_validated_predictions(statistics: np.ndarray, scores: np.ndarray, *, n_folds: int | None = None,
                                ridges: Sequence[float] = DEFAULT_RIDGES,
                                score_clip: float = SCORE_CLIP) -> np.ndarray:
    """Out-of-fold predicted scores (n, k) of the whole recipe of :meth:`AttributePredictor.fit`.

    Nested: for each outer fold the standardisation, clipping range, ridge selection (inner leave-one-out)
    and weights are all refitted on the other materials only, then the held-out ones are predicted.
    ``n_folds`` None means leave-one-out (deterministic); otherwise contiguous folds of the given count.
    """
    x = np.asarray(statistics, dtype=np.float64)
    y = np.asarray(scores, dtype=np.float64)
    n = len(x)
    folds = np.arange(n) if n_folds is None else np.arange(n) * int(n_folds) // n
    out = np.empty_like(y)
    for fold in np.unique(folds):
        test = folds == fold
        model = AttributePredictor(*_fit(x[~test], y[~test], ridges, score_clip),
                                   attributes=tuple(f"a{j}" for j in range(y.shape[1])))
        out[test] = model.predict(x[test])
    return out


def r2_per_attribute(scores: np.ndarray, predictions: np.ndarray) -> np.ndarray:
    """Coefficient of determination (k,) per column: ``1 - SSE / SST``, SST about each column's mean."""
    y = np.asarray(scores, dtype=np.float64)
    p = np.asarray(predictions, dtype=np.float64)
    sst = ((y - y.mean(axis=0)) ** 2).sum(axis=0)
    return 1.0 - ((y - p) ** 2).sum(axis=0) / np.where(sst > 0, sst, np.nan)
