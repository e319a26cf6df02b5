"""The coordinates Serrano et al. 2016 published for their stimuli, and our agreement with them.

``serrano2016/projections_Lab`` holds one MATLAB file per stimulus with ``L`` (1 x 5): the CIELab
lightness of the five PC coefficient triples, not divided by 100. MERL materials are stored as
``<merl-name> _5PCs.mat`` (note the space), synthesized stimuli as ``NNN.mat``. Stimulus names used
throughout the project are those of ``names.txt`` without ``.png``: ``<merl-name>_5PCs`` and ``NNN``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .layout import PUBLISHED

MERL_SUFFIX = "_5PCs"


def load_published_L(serrano_dir: str | Path) -> dict[str, np.ndarray]:
    """Published L coordinates (5,) by stimulus name, from a ``serrano2016`` folder."""
    from scipy.io import loadmat  # Only this loader needs scipy.io.

    folder = Path(serrano_dir) / PUBLISHED
    files = sorted(folder.glob("*.mat"))
    if not files:
        raise FileNotFoundError(f"{folder}: no published coordinates (*.mat); is this a serrano2016 folder?")
    published = {}
    for path in files:
        L = np.asarray(loadmat(path)["L"], dtype=np.float64).reshape(-1)
        if L.shape != (5,) or not np.all(np.isfinite(L)):
            raise ValueError(f"{path}: 'L' must hold 5 finite values, got {L.shape}")
        published[path.stem.replace(" ", "")] = L
    return published


def merl_name(stimulus: str) -> str | None:
    """MERL material name of a stimulus (``alum-bronze_5PCs`` -> ``alum-bronze``); None for synthesized ones."""
    return stimulus[: -len(MERL_SUFFIX)] if stimulus.endswith(MERL_SUFFIX) else None


def affine_fit(ours: np.ndarray, theirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-column least-squares affine map ``theirs ~ slope * ours + intercept`` for (n, k) arrays.

    Returns ``(slope, intercept, r2)``, each (k,): R^2 is the coefficient of determination of the fit.
    """
    ours = np.asarray(ours, dtype=np.float64)
    theirs = np.asarray(theirs, dtype=np.float64)
    if ours.shape != theirs.shape or ours.ndim != 2 or len(ours) < 3:
        raise ValueError(f"need two (n >= 3, k) arrays of equal shape, got {ours.shape} and {theirs.shape}")
    dx = ours - ours.mean(axis=0)
    dy = theirs - theirs.mean(axis=0)
    slope = (dx * dy).sum(axis=0) / (dx * dx).sum(axis=0)
    intercept = theirs.mean(axis=0) - slope * ours.mean(axis=0)
    residual = theirs - (slope * ours + intercept)
    r2 = 1.0 - (residual**2).sum(axis=0) / (dy**2).sum(axis=0)
    return slope, intercept, r2


def best_axis_signs(coefficients: np.ndarray, published: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sign of each principal axis that best matches published L, and the resulting affine R^2.

    ``coefficients`` (n, 5, 3) are our RGB coefficient triples of the n shared materials, ``published``
    their published L (n, 5). The L of component k depends only on the sign of axis k, so the 2^5
    search separates into five independent choices.
    """
    from ..brdf.colour import rgb_to_lab

    coefficients = np.asarray(coefficients, dtype=np.float64)
    r2_plus = affine_fit(rgb_to_lab(coefficients)[..., 0], published)[2]
    r2_minus = affine_fit(rgb_to_lab(-coefficients)[..., 0], published)[2]
    signs = np.where(r2_minus > r2_plus, -1, 1)
    return signs, np.maximum(r2_plus, r2_minus)


# Numbers printed in the paper (NOTES.md section 8), for side-by-side reports.
TABLE1_MSE = {
    "plastic": 0.0062, "rubber": 0.0127, "metallic": 0.0127, "fabric": 0.0161, "ceramic": 0.0133,
    "soft": 0.0224, "hard": 0.0271, "matte": 0.0125, "glossy": 0.0178, "bright": 0.0195,
    "rough": 0.0170, "refstrng": 0.0134, "refsharp": 0.0214, "reftint": 0.0149,
}
# The entries of Fig. 8 (Pearson correlation between attributes over the rated stimuli) that the text
# states; the figure itself is a colour-coded matrix without printed values.
FIG8_PEARSON = {
    ("glossy", "matte"): -0.91, ("refstrng", "refsharp"): 0.94, ("glossy", "refstrng"): 0.92,
    ("hard", "soft"): -0.85, ("rough", "matte"): 0.74, ("metallic", "rubber"): -0.71,
}


def fig8_agreement(correlation: np.ndarray, attributes) -> tuple[float, dict]:
    """Pearson r between our attribute correlations and the Fig. 8 entries the paper states, and the pairs.

    ``correlation`` (n_attr, n_attr) is a correlation matrix over ``attributes``. Only the entries of
    :data:`FIG8_PEARSON` are known, so the r is over those pairs.
    """
    attributes = list(attributes)
    pairs = {f"{a}-{b}": (float(correlation[attributes.index(a), attributes.index(b)]), v)
             for (a, b), v in FIG8_PEARSON.items()}
    ours, theirs = np.array(list(pairs.values())).T
    return float(np.corrcoef(ours, theirs)[0, 1]), pairs
