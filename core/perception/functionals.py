"""Perceptual-attribute functionals: one Gaussian RBF network per attribute (Serrano et al. 2016, Sec. 5.1).

Each functional maps a point ``x`` of the control space -- the five CIELab ``L`` values of a BRDF's
principal-component coefficients divided by 100, magnitudes of order 1 -- to the strength of one
perceptual attribute, a mean opinion score in [0, 1]:

    phi(x) = sum_i w_i h_i(x) + b,    g_i(x) = exp(-beta ||x - c_i||^2),

with ``h_i = g_i`` or, as the authors did, the normalised activations ``h_i = g_i / sum_j g_j``.
The centres ``c_i`` come from k-means on the training inputs, ``beta`` is one width shared by all
centres, and the weights solve a ridge-regularised least-squares problem in closed form (the bias
is not penalised).

The released networks used ``beta = 0.005`` on inputs of magnitude < 1: nearly flat kernels whose
weights reach 4e4. Here ``beta`` and the ridge are chosen by K-fold cross-validation instead
(:func:`select_hyperparameters`); :func:`nested_cv_mse` estimates the error of that whole recipe.
The control spaces fit plain Gaussians, chosen by the one-standard-error rule (:data:`SLIDER_RECIPE`),
so that their sliders move evenly.

Pure numpy/scipy/scikit-learn; never imports bpy.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from types import MappingProxyType

import numpy as np
import scipy.linalg
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.cluster import KMeans
from sklearn.exceptions import NotFittedError
from sklearn.model_selection import KFold
from sklearn.utils.validation import check_is_fitted
from threadpoolctl import threadpool_limits

from ..forked import forked_map

__all__ = [
    "DEFAULT_BETAS",
    "DEFAULT_N_CENTERS",
    "DEFAULT_RIDGES",
    "AttributeFunctionals",
    "RBFFunctional",
    "SELECTION_RULES",
    "SliderScale",
    "PAPER_RECIPE",
    "SLIDER_RECIPE",
    "StackedFunctionals",
    "cv_mse_grid",
    "nested_cv_mse",
    "select_hyperparameters",
]

# Grids for the search. The inputs span about [-1.5, 0.5] per axis (std ~0.35), so squared distances
# between points are O(0.1..3): beta = 0.1 gives kernels much wider than the data (a smooth, nearly
# quadratic surface), beta = 50 nearly disjoint bumps. On the published data CV picks beta ~0.1..3.
DEFAULT_BETAS = (0.1, 0.2, 0.3, 0.5, 1.0, 2.0, 3.0, 5.0, 10.0, 20.0, 50.0)
# The ridge is added to the *sum* of squared residuals (n ~ 300 points; normalised activations sum
# to 1). The grid starts at 1e-2 on purpose: smaller ridges lowered the CV MSE of the published data
# by < 1e-4 but let wide kernels cancel each other with weights up to 1e13 (ridge 0), the fragility
# of the released networks. From 1e-2 up, every weight stays within a few units of the scores (the
# plain Gaussians of SLIDER_RECIPE: at most 2.6 on the human-rated space, 8.6 on the built-in one,
# whose logit scores span about -5 to 5).
DEFAULT_RIDGES = (1e-2, 3e-2, 0.1, 0.3, 1.0, 3.0, 10.0)
# Numbers of centres searched by AttributeFunctionals. The paper's 10 left the mean CV MSE of the
# published data at 0.0183; 15-30 gave 0.0175-0.0178 (nested CV), more did not help.
DEFAULT_N_CENTERS = (10, 15, 20, 30)

# How the control-space builds fit their functionals. Plain Gaussians instead of the authors' normalised
# activations: a normalised network is flat near each centre, where one Gaussian outweighs the rest,
# and k-means puts centres where the materials are, so a slider leaving a library material first moved
# far for little change, then little for much. The one-standard-error rule then takes the simplest
# setting the folds cannot tell from the best (fewest centres, then widest kernels, then most ridge).
# The paths whose largest step is at most twice the median (benchmarks/bench_uniformity.py) went from
# 75.3% to 87.6% on the built-in space (--every 2) and from 63.0% to 84.7% on the human-rated one
# (--every 8); the mean CV MSE from 0.0521 to 0.0518 and from 0.0174 to 0.0183.
SLIDER_RECIPE = MappingProxyType({"normalize": False, "rule": "one_se"})
#: The authors' recipe (Sec. 5.1), which spaces whose provenance names no recipe were fitted by.
PAPER_RECIPE = MappingProxyType({"normalize": True, "rule": "min"})

_KMEANS_N_INIT = 10  # fixed (not "auto") so results do not change with the scikit-learn version
_CHUNK = 1024  # points per block of StackedFunctionals.evaluate: 5 x 14 x 30 doubles each, a 17 MB temporary


# ---------------------------------------------------------------------------------------------------------------
# Validation at the boundary


def _check_X(X, name: str = "X", n_features: int | None = None) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    expected = f"(n, {n_features})" if n_features is not None else "(n, d)"
    if X.ndim != 2 or X.shape[0] == 0 or X.shape[1] == 0:
        raise ValueError(f"{name} must be a non-empty 2-D array of shape {expected}; got shape {X.shape}")
    if n_features is not None and X.shape[1] != n_features:
        raise ValueError(f"{name} must have shape {expected} (fitted on {n_features} features); got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return X


def _check_y(y, n: int, name: str = "y") -> np.ndarray:
    y = np.asarray(y, dtype=np.float64)
    if y.ndim != 1 or y.shape[0] != n:
        raise ValueError(f"{name} must be a 1-D array of shape ({n},) matching X; got shape {y.shape}")
    if not np.all(np.isfinite(y)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return y


def _check_Y(Y, n: int, name: str = "Y") -> np.ndarray:
    Y = np.asarray(Y, dtype=np.float64)
    if Y.ndim != 2 or Y.shape[0] != n or Y.shape[1] == 0:
        raise ValueError(f"{name} must be a 2-D array of shape ({n}, n_attributes) matching X; got shape {Y.shape}")
    if not np.all(np.isfinite(Y)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return Y


# ---------------------------------------------------------------------------------------------------------------
# The three steps of a fit, shared by RBFFunctional.fit and the cross-validation, which reuses the
# k-means centres of a fold for every (beta, ridge) and every attribute (they depend on X only).


def _kmeans_centers(X: np.ndarray, n_centers: int, random_state) -> np.ndarray:
    if n_centers > X.shape[0]:
        raise ValueError(f"n_centers={n_centers} exceeds the number of training points {X.shape[0]}")
    km = KMeans(n_clusters=n_centers, n_init=_KMEANS_N_INIT, random_state=random_state)
    # A few hundred points: one thread is fastest. KMeans' OpenMP threads only add overhead here, and
    # on a busy machine (or inside Blender, which runs its own threads) they made fits ~10x slower.
    with threadpool_limits(limits=1, user_api="openmp"):
        return km.fit(X).cluster_centers_


def _activations(X: np.ndarray, centers: np.ndarray, beta: float, normalize: bool) -> np.ndarray:
    """Hidden-layer outputs h (n, n_centers) at points X (n, d) of one network: Gaussians, or their normalised form."""
    return _stacked_activations(X, centers.T[:, None, :], np.array([[beta]]), bool(normalize))[:, 0]


def _stacked_activations(X: np.ndarray, centers_t: np.ndarray, beta: np.ndarray, normalized: bool | np.ndarray,
                         valid: np.ndarray | None = None) -> np.ndarray:
    """Hidden-layer outputs h (n, m, k) of m networks at points X (n, d): the fit's and every evaluation's.

    ``centers_t`` (d, m, k): the centres coordinate-major. ``beta`` (m, 1). ``normalized``: normalised
    activations ``softmax(-beta d^2)`` (True) or plain Gaussians ``exp(-beta d^2)`` (False) for every
    row, or an (m, 1) bool array choosing row by row. ``valid`` (m, k) masks the padding of networks
    with fewer than k centres: their activations are 0.
    """
    # ||x - c||^2 summed over the leading axis, coordinate after coordinate: the same sums as
    # np.sum(... ** 2, axis=-1) (fewer than 8 terms add in order), without its slow reduction over
    # a short last axis.
    diff = X.T[:, :, None, None] - centers_t[:, None]  # (d, n, m, k)
    diff *= diff
    z = diff.sum(axis=0)
    if valid is not None:
        z[:, ~valid] = np.inf
    z *= -beta  # -beta ||x - c||^2, (n, m, k)
    if normalized is True:
        # scipy.special.softmax's expression. Subtracting the row maximum first keeps the normalised
        # form finite even where every Gaussian underflows (far from all centres with a large beta).
        z -= z.max(axis=2, keepdims=True)
        g = np.exp(z, out=z)
        g /= g.sum(axis=2, keepdims=True)
        return g
    if normalized is False:
        return np.exp(z, out=z)
    g = np.exp(z - np.where(normalized, z.max(axis=2, keepdims=True), 0.0))
    return g / np.where(normalized, g.sum(axis=2, keepdims=True), 1.0)


def _uniform(flags: bool | np.ndarray) -> bool | np.ndarray:
    """``normalized`` flags (m, 1) as one bool when every row agrees (the fast paths), else as they are."""
    if isinstance(flags, bool) or not (flags.all() or not flags.any()):
        return flags
    return bool(flags.all())


def _solve(H: np.ndarray, Y: np.ndarray, ridge: float, bias: bool) -> tuple[np.ndarray, np.ndarray]:
    """Weights (n_centers, m) and intercepts (m,) minimising ||Y - H W - b||^2 + ridge ||W||^2 per column.

    Centring H and Y removes the unpenalised bias from the problem (as in sklearn's Ridge). The
    stacked form [H; sqrt(ridge) I] W = [Y; 0] is solved by least squares, which also gives the
    minimum-norm solution when ridge = 0 and H is rank-deficient (the normalised activations sum to
    one, so with a bias they are collinear with it).
    """
    if bias:
        h_mean, y_mean = H.mean(axis=0), Y.mean(axis=0)
        H, Y = H - h_mean, Y - y_mean
    k = H.shape[1]
    A = np.vstack([H, np.sqrt(ridge) * np.eye(k)])
    B = np.vstack([Y, np.zeros((k, Y.shape[1]))])
    W = scipy.linalg.lstsq(A, B, lapack_driver="gelsd")[0]
    b = y_mean - h_mean @ W if bias else np.zeros(Y.shape[1])
    return W, b


# ---------------------------------------------------------------------------------------------------------------
# The sliders' scale


class SliderScale:
    """Monotone maps ``g_k`` of [0, 1] onto itself, one per attribute: the sliders' scale over the linear one.

    The linear scale ``u = (phi - lo) / (hi - lo)`` puts equal slider steps where the functional rises
    by equal amounts. Near a functional's extremes over the hull it flattens, so there the same step
    moved the material several times as far as in the middle of the range (benchmarks/bench_uniformity.py).
    ``g`` stretches those stretches of ``u``: its slope at ``u`` is proportional to how far the material
    moves per unit of ``u`` there (:func:`core.space.scale.calibrate` measures it along the sliders' own
    solves), so a slider value is the fraction of that distance from the least to the most of the
    attribute. ``g(0) = 0`` and ``g(1) = 1``: the ends are still the hull's least and most. The paths
    whose largest step is at most twice the median went from 85.4% to 95.0% on the human-rated space
    (``--every 8``) and stayed at 89.4% / 89.2% on the built-in one (``--every 2``; README, *Even slider steps*).

    ``slopes`` (m, K + 1): ``g_k'`` at the K + 1 even knots of [0, 1], positive, up to a factor per
    attribute (they are rescaled so that ``g(1) = 1``); ``g'`` is linear between knots, so ``g`` is
    piecewise quadratic with a continuous slope, which the inverse solve's Jacobian needs. Outside [0, 1]
    ``g`` goes on with its end slopes.
    """

    def __init__(self, slopes):
        slopes = np.asarray(slopes, dtype=np.float64)
        if slopes.ndim != 2 or slopes.shape[0] == 0 or slopes.shape[1] < 2:
            raise ValueError(f"slider scale slopes must have shape (n_attributes, knots >= 2); got {slopes.shape}")
        if not (np.all(np.isfinite(slopes)) and np.all(slopes > 0.0)):
            raise ValueError("slider scale slopes must be finite and positive (the scale must rise)")
        h = 1.0 / (slopes.shape[1] - 1)
        pieces = 0.5 * h * (slopes[:, 1:] + slopes[:, :-1])  # the rise of g over each interval
        total = pieces.sum(axis=1, keepdims=True)
        self.slopes = slopes  # as given: what is stored, so that a reloaded scale is the same bytes
        self._slopes = slopes / total
        self._h = h
        m, self._intervals = slopes.shape[0], slopes.shape[1] - 1
        curvature = np.diff(self._slopes, axis=1) / (2.0 * h)  # g = G_j + s_j t + c_j t^2 in interval j
        cumulative = np.concatenate([np.zeros((m, 1)), np.cumsum(pieces / total, axis=1)], axis=1)
        # Raveled, with each attribute's offset: one flat take per quantity is the cheapest lookup for
        # the single points the inverse solve evaluates (a 2-D fancy index cost several times as much).
        self._flat_slopes, self._flat_curvature = self._slopes.ravel(), curvature.ravel()
        self._flat_cumulative = cumulative.ravel()
        self._knot_rows = np.arange(m) * (self._intervals + 1)
        self._interval_rows = np.arange(m) * self._intervals

    def __len__(self) -> int:
        return len(self.slopes)

    def __getitem__(self, rows) -> SliderScale:
        """The maps of the attributes ``rows`` (indices)."""
        return SliderScale(self.slopes[rows])

    def values_and_slopes(self, u) -> tuple[np.ndarray, np.ndarray]:
        """``g_k(u)`` and ``g_k'(u)`` (each (..., m)) for values ``u`` (..., m) on the linear scale, column k
        for attribute k: slider values and the factor the linear scale's gradients take on."""
        u = np.asarray(u, dtype=np.float64)
        inside = np.clip(u, 0.0, 1.0)
        # The interval of each value. A NaN casts to some integer (numpy warns); "clip" keeps its lookups in
        # range and t stays NaN, so g and g' are NaN there, as the value was.
        j = np.minimum((inside * self._intervals).astype(np.intp), self._intervals - 1)
        t = inside - j * self._h
        knot = j + self._knot_rows
        s = self._flat_slopes.take(knot, mode="clip")
        c = self._flat_curvature.take(j + self._interval_rows, mode="clip")
        slope = s + 2.0 * c * t
        g = self._flat_cumulative.take(knot, mode="clip") + t * (s + c * t) + slope * (u - inside)
        # From 1 on, exactly 1 + g'(1) (u - 1): the sum of the intervals' rises may round off 1.
        return np.where(u >= 1.0, 1.0 + slope * (u - 1.0), g), slope

    def slope(self, u) -> np.ndarray:
        """``g_k'(u)`` (..., m) for values ``u`` (..., m) on the linear scale."""
        return self.values_and_slopes(u)[1]

    def __call__(self, u) -> np.ndarray:
        """``g_k(u)`` (..., m): slider values of values ``u`` (..., m) on the linear scale."""
        return self.values_and_slopes(u)[0]


# ---------------------------------------------------------------------------------------------------------------
# Evaluation: every functional's value and gradient, one implementation for one network or many


class StackedFunctionals:
    """RBF networks evaluated together, with their gradients, in one vectorised expression.

    The one evaluator of the fitted networks: :class:`RBFFunctional` and :class:`AttributeFunctionals`
    predict through it, and the inverse solve calls it at one point at a time (the scikit-learn
    estimators validate their input on every call, which would dominate the cost of a 5-D solve).
    ``StackedFunctionals(functionals)`` stacks a fitted :class:`AttributeFunctionals` on the editor's
    normalised scale: ``u = (phi - lo) / (hi - lo)``, then the container's :class:`SliderScale` when it
    has one (``scaled=False``: ``u`` itself); ``normalised=False`` gives the raw scores.
    Inputs are control-space points (d,) or (n, d), as the functionals were fitted on.
    """

    def __init__(self, functionals: AttributeFunctionals, normalised: bool = True, scaled: bool = True):
        functionals._check_fitted()
        m = len(functionals.attributes_)
        lo, hi = (functionals.lo_, functionals.hi_) if normalised else (np.zeros(m), np.ones(m))
        self._stack(functionals.models_, functionals.attributes_, lo, hi,
                    functionals.slider_scale_ if normalised and scaled else None)

    @classmethod
    def _of(cls, models: Sequence[RBFFunctional], attributes: Sequence[str], lo: np.ndarray,
            hi: np.ndarray) -> StackedFunctionals:
        stacked = object.__new__(cls)
        stacked._stack(models, attributes, lo, hi)
        return stacked

    def _stack(self, models, attributes, lo, hi, slider: SliderScale | None = None) -> None:
        m, d = len(models), models[0].centers_.shape[1]
        k_max = max(model.centers_.shape[0] for model in models)
        # Attributes with fewer centres than the widest are padded with centres of no weight that
        # _valid masks out of the activations.
        centers, weights = np.zeros((m, k_max, d)), np.zeros((m, k_max))
        valid = np.zeros((m, k_max), dtype=bool)
        for i, model in enumerate(models):
            k = model.centers_.shape[0]
            centers[i, :k], weights[i, :k], valid[i, :k] = model.centers_, model.weights_, True
        beta = np.array([float(model.beta) for model in models])
        scale = 1.0 / (np.asarray(hi, dtype=np.float64) - np.asarray(lo, dtype=np.float64))
        self.attributes = tuple(attributes)
        self._centers = centers
        self._centers_t = np.ascontiguousarray(np.moveaxis(centers, -1, 0))  # (d, m, k), for the distances
        self._valid = None if valid.all() else valid  # None: no padding to mask
        self._weights = weights
        self._beta = beta[:, None]
        self._normalized = _uniform(np.array([bool(model.normalize) for model in models])[:, None])
        self._offset = np.array([model.intercept_ for model in models]) - lo
        self._scale = scale
        self._gradient_scale = 2.0 * beta[:, None] * scale[:, None]
        self._slider = slider  # None: the linear scale u itself

    def subset(self, rows) -> StackedFunctionals:
        """The same evaluator restricted to the attributes ``rows`` (indices), sliced once."""
        sub = object.__new__(StackedFunctionals)
        sub.attributes = tuple(self.attributes[i] for i in rows)
        for name, value in vars(self).items():
            if name.startswith("_"):
                setattr(sub, name, value[:, rows] if name == "_centers_t" else value[rows]
                        if isinstance(value, (np.ndarray, SliderScale)) else value)
        sub._normalized = _uniform(sub._normalized)
        return sub

    def index(self, attribute: str) -> int:
        """The row of one attribute, by name."""
        try:
            return self.attributes.index(attribute)
        except ValueError:
            raise KeyError(f"unknown attribute {attribute!r}; known: {', '.join(self.attributes)}") from None

    def values_and_jacobian(self, x: np.ndarray, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Attribute values (m,) and their gradients (m, d) at one point ``x`` (d,).

        ``rows`` (indices into :attr:`attributes`) restricts the work to those attributes.
        """
        if rows is not None:
            return self.subset(rows).values_and_jacobian(x)
        values, jacobian = self.evaluate(x[None, :])
        return values[0], jacobian[0]

    def evaluate(self, X: np.ndarray, jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Attribute values (n, m) at points ``X`` (n, d), and their gradients (n, m, d) (None without ``jacobian``).

        The inputs are not validated here: the estimators' ``predict`` do that at the boundary.
        """
        if X.shape[0] > _CHUNK:  # bounds the (n, m, k) temporaries of a large batch
            parts = [self._evaluate(X[i : i + _CHUNK], jacobian) for i in range(0, X.shape[0], _CHUNK)]
            values, jacobians = zip(*parts)
            return np.concatenate(values), np.concatenate(jacobians) if jacobian else None
        return self._evaluate(X, jacobian)

    def _evaluate(self, X: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        h = _stacked_activations(X, self._centers_t, self._beta, self._normalized, self._valid)  # (n, m, k)
        # sum_i w_i h_i (n, m), without the intercept. A matrix product per row, as the fit's own
        # residuals are computed (H @ W): with ill-conditioned weights (no ridge) the order of the sum
        # matters, and this one gives the cross-validation's numbers.
        s = np.matmul(h.transpose(1, 0, 2), self._weights[:, :, None])[:, :, 0].T
        values = (s + self._offset) * self._scale
        if not jacobian:
            return (values, None) if self._slider is None else (self._slider(values), None)
        # Plain rows: d g_i / dx = -2 beta (x - c_i) g_i, so d phi / dx = 2 beta (sum_i w_i g_i c_i - s x).
        # Normalised rows (h = softmax(-beta d^2)): d h_i / dx = 2 beta h_i (c_i - cbar) with
        # cbar = sum_j h_j c_j, so d phi / dx = 2 beta sum_i (w_i - s) h_i c_i.
        normalized = self._normalized
        if normalized is True:
            coefficients = h * (self._weights - s[:, :, None])
        elif normalized is False:
            coefficients = h * self._weights
        else:
            coefficients = h * (self._weights - normalized * s[:, :, None])
        gradient = np.matmul(coefficients.transpose(1, 0, 2), self._centers).transpose(1, 0, 2)
        if normalized is not True:
            gradient -= (s[:, :, None] if normalized is False else ~normalized * s[:, :, None]) * X[:, None, :]
        gradient *= self._gradient_scale
        if self._slider is None:
            return values, gradient
        values, slopes = self._slider.values_and_slopes(values)
        gradient *= slopes[:, :, None]
        return values, gradient

# ---------------------------------------------------------------------------------------------------------------
# One attribute


class RBFFunctional(RegressorMixin, BaseEstimator):
    """Gaussian RBF network ``phi: R^d -> R`` for one perceptual attribute (scikit-learn regressor).

    Parameters
    ----------
    n_centers : number of Gaussian centres, placed by k-means on the training inputs (paper: 10).
    beta : width shared by all centres, in 1 / (input units)^2: ``g_i = exp(-beta ||x - c_i||^2)``.
    ridge : L2 penalty on the weights (not on the bias), added to the *sum* of squared residuals.
    normalize : divide the activations by their sum at each point (the authors' choice).
    bias : add an unpenalised constant term.
    random_state : seed of k-means (run with a fixed ``n_init``), so fits are deterministic.

    Learned attributes: ``centers_`` (n_centers, d), ``weights_`` (n_centers,), ``intercept_`` (float),
    ``n_features_in_`` (d).
    """

    def __init__(self, n_centers: int = 10, beta: float = 1.0, ridge: float = 3e-2, normalize: bool = True,
                 bias: bool = True, random_state: int | None = 0):
        self.n_centers = n_centers
        self.beta = beta
        self.ridge = ridge
        self.normalize = normalize
        self.bias = bias
        self.random_state = random_state

    def _check_params(self) -> None:
        if int(self.n_centers) != self.n_centers or self.n_centers < 1:
            raise ValueError(f"n_centers must be a positive integer; got {self.n_centers!r}")
        if not (np.isfinite(self.beta) and self.beta > 0):
            raise ValueError(f"beta must be a positive finite number; got {self.beta!r}")
        if not (np.isfinite(self.ridge) and self.ridge >= 0):
            raise ValueError(f"ridge must be a non-negative finite number; got {self.ridge!r}")

    def fit(self, X, y) -> RBFFunctional:
        """Place the centres by k-means on ``X`` (n, d) and fit the weights to scores ``y`` (n,); return self."""
        self._check_params()
        X = _check_X(X)
        y = _check_y(y, X.shape[0])
        centers = _kmeans_centers(X, int(self.n_centers), self.random_state)
        return self._fit_with_centers(X, y, centers)

    def _fit_with_centers(self, X: np.ndarray, y: np.ndarray, centers: np.ndarray) -> RBFFunctional:
        H = _activations(X, centers, self.beta, self.normalize)
        W, b = _solve(H, y[:, None], self.ridge, self.bias)
        self.centers_ = centers
        self.weights_ = W[:, 0]
        self.intercept_ = float(b[0])
        self.n_features_in_ = X.shape[1]
        return self

    def predict(self, X) -> np.ndarray:
        """Attribute strength phi(x) (n,) at points ``X`` (n, d); unitless, ~[0, 1] inside the data."""
        check_is_fitted(self, "weights_")
        X = _check_X(X, n_features=self.n_features_in_)
        return self._stacked().evaluate(X, jacobian=False)[0][:, 0]

    def gradient(self, X) -> np.ndarray:
        """Analytic gradient d phi / d x (n, d) at points ``X`` (n, d), in score units per input unit.

        Computed by the shared evaluator, :class:`StackedFunctionals`, whose comments give the formulas.
        """
        check_is_fitted(self, "weights_")
        X = _check_X(X, n_features=self.n_features_in_)
        return self._stacked().evaluate(X)[1][:, 0]

    def _stacked(self) -> StackedFunctionals:
        """This network alone in the shared evaluator, on the raw scale."""
        return StackedFunctionals._of([self], ("phi",), np.zeros(1), np.ones(1))

    def to_arrays(self) -> dict:
        """Parameters and learned state as plain numpy arrays and Python scalars (for a pickle-free .npz)."""
        check_is_fitted(self, "weights_")
        return {
            "n_centers": int(self.n_centers), "beta": float(self.beta), "ridge": float(self.ridge),
            "normalize": bool(self.normalize), "bias": bool(self.bias),
            "random_state": -1 if self.random_state is None else int(self.random_state),
            "centers": np.array(self.centers_, dtype=np.float64),
            "weights": np.array(self.weights_, dtype=np.float64),
            "intercept": float(self.intercept_),
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping) -> RBFFunctional:
        """Rebuild a fitted functional from :meth:`to_arrays` output (values may be 0-d arrays, as from .npz)."""
        missing = [key for key in ("n_centers", "beta", "ridge", "normalize", "bias", "random_state", "centers",
                                   "weights", "intercept") if key not in arrays]
        if missing:
            raise ValueError(f"arrays lacks the keys {missing}")
        rs = int(arrays["random_state"])
        model = cls(n_centers=int(arrays["n_centers"]), beta=float(arrays["beta"]), ridge=float(arrays["ridge"]),
                    normalize=bool(arrays["normalize"]), bias=bool(arrays["bias"]),
                    random_state=None if rs < 0 else rs)
        model._check_params()
        centers = np.asarray(arrays["centers"], dtype=np.float64)
        weights = np.asarray(arrays["weights"], dtype=np.float64)
        if centers.ndim != 2 or centers.shape[0] != model.n_centers:
            raise ValueError(f"centers must have shape ({model.n_centers}, d); got {centers.shape}")
        if weights.shape != (model.n_centers,):
            raise ValueError(f"weights must have shape ({model.n_centers},); got {weights.shape}")
        if not (np.all(np.isfinite(centers)) and np.all(np.isfinite(weights)) and np.isfinite(arrays["intercept"])):
            raise ValueError("centers, weights and intercept must be finite")
        model.centers_, model.weights_ = centers, weights
        model.intercept_ = float(arrays["intercept"])
        model.n_features_in_ = centers.shape[1]
        return model


# ---------------------------------------------------------------------------------------------------------------
# Cross-validation


def _folds(n: int, cv: int, random_state):
    if int(cv) != cv or cv < 2 or cv > n:
        raise ValueError(f"cv must be an integer in [2, n={n}]; got {cv!r}")
    return list(KFold(n_splits=int(cv), shuffle=True, random_state=random_state).split(np.arange(n)))


def _grid(values, name: str, positive: bool, integer: bool = False) -> np.ndarray:
    """Sorted unique grid values; validated so a typo fails here, not deep inside a fit."""
    arr = np.atleast_1d(np.asarray(values, dtype=np.float64))
    ok = arr.ndim == 1 and arr.size > 0 and np.all(np.isfinite(arr)) and np.all(arr > 0 if positive else arr >= 0)
    if integer:
        ok = ok and np.all(arr == np.round(arr))
    if not ok:
        kind = "positive integers" if integer else ("positive numbers" if positive else "non-negative numbers")
        raise ValueError(f"{name} must be a number or a non-empty 1-D sequence of {kind}; got {values!r}")
    return np.unique(arr).astype(np.int64) if integer else np.unique(arr)


def cv_mse_grid(X, Y, betas: Sequence[float] = DEFAULT_BETAS, ridges: Sequence[float] = DEFAULT_RIDGES,
                n_centers: int | Sequence[int] = 10, cv: int = 5, random_state=0, normalize: bool = True,
                bias: bool = True, n_jobs: int | None = None,
                fold_mse: bool = False) -> tuple[dict, np.ndarray] | tuple[dict, np.ndarray, np.ndarray]:
    """K-fold cross-validated MSE of every (n_centers, beta, ridge) for every column of ``Y``.

    ``X`` (n, d) inputs, ``Y`` (n, m) scores (a 1-D ``y`` is one column). Folds come from
    ``KFold(cv, shuffle=True, random_state)``; k-means (same seed) is refitted on each training fold,
    so the centres never see the held-out points, and reused for every beta, ridge and column. The MSE
    pools all held-out residuals (each point is held out once), in squared score units.

    Returns ``(grid, mse)``: ``grid`` maps ``"n_centers"``, ``"beta"``, ``"ridge"`` to the sorted,
    de-duplicated grid values; ``mse`` has shape (len(n_centers), len(beta), len(ridge), m). With
    ``fold_mse``, ``(grid, mse, per_fold)``: ``per_fold`` (cv, ...) is each fold's own MSE, whose spread
    gives the standard error of the one-standard-error rule (:func:`_best`).

    ``n_jobs``: the folds in that many forked processes (scikit-learn's convention, None is 1 and -1 one
    per CPU core, plus the builds' 0, also one per core; :func:`core.forked.forked_map`), summed in
    fold order, so any ``n_jobs`` gives the same numbers. Fork only from a process with no other
    threads running (not from inside Blender).
    """
    X = _check_X(X)
    Y = np.asarray(Y, dtype=np.float64)
    Y = _check_Y(Y[:, None] if Y.ndim == 1 else Y, X.shape[0])
    grid = {"n_centers": _grid(n_centers, "n_centers", positive=True, integer=True),
            "beta": _grid(betas, "betas", positive=True), "ridge": _grid(ridges, "ridges", positive=False)}
    folds = _folds(X.shape[0], cv, random_state)
    workers = 0 if n_jobs == -1 else (1 if n_jobs is None else int(n_jobs))
    if workers < 0:
        raise ValueError(f"n_jobs must be None, -1, 0 or a positive number of processes; got {n_jobs!r}")
    per_fold = dict(forked_map(_fold_sse, range(len(folds)), workers, _FOLD_STATE, X=X, Y=Y, grid=grid,
                               folds=folds, random_state=random_state, normalize=normalize, bias=bias))
    sse = np.zeros((grid["n_centers"].size, grid["beta"].size, grid["ridge"].size, Y.shape[1]))
    for k in range(len(folds)):  # in fold order: the same sums whichever process computed which fold
        sse += per_fold[k]
    if fold_mse:
        return grid, sse / X.shape[0], np.stack([per_fold[k] / len(folds[k][1]) for k in range(len(folds))])
    return grid, sse / X.shape[0]


_FOLD_STATE: dict = {}  # what cv_mse_grid's workers read (inherited by the forked ones)


def _fold_sse(k: int) -> tuple[int, np.ndarray]:
    """Fold ``k``'s held-out squared errors (n_c, n_beta, n_ridge, m) over the grid, with its index."""
    state = _FOLD_STATE
    X, Y, grid = state["X"], state["Y"], state["grid"]
    train, test = state["folds"][k]
    sse = np.zeros((grid["n_centers"].size, grid["beta"].size, grid["ridge"].size, Y.shape[1]))
    for a, n_c in enumerate(grid["n_centers"]):
        centers = _kmeans_centers(X[train], int(n_c), state["random_state"])
        for i, beta in enumerate(grid["beta"]):
            H_train = _activations(X[train], centers, beta, state["normalize"])
            H_test = _activations(X[test], centers, beta, state["normalize"])
            for j, ridge in enumerate(grid["ridge"]):
                W, b = _solve(H_train, Y[train], ridge, state["bias"])
                sse[a, i, j] = np.sum((H_test @ W + b - Y[test]) ** 2, axis=0)
    return k, sse


#: How a grid point is chosen: the least CV MSE, or the simplest within one standard error of it.
SELECTION_RULES = ("min", "one_se")


def _rule(rule: str) -> str:
    if rule not in SELECTION_RULES:
        raise ValueError(f"rule must be one of {SELECTION_RULES}; got {rule!r}")
    return rule


def _best(grid: dict, mse: np.ndarray, per_fold: np.ndarray | None = None) -> dict:
    """The grid point of least CV MSE (mse of shape (n_c, n_beta, n_ridge)), or by the one-standard-error rule.

    Exact ties go to the simplest model -- fewer centres, then smaller beta (wider kernels), then
    larger ridge -- by scanning in that order, since np.argmin returns the first minimum.

    ``per_fold`` (cv, n_c, n_beta, n_ridge), each fold's MSE: choose instead the simplest model, in
    the same order, whose CV MSE is within one standard error of the least (the standard error of
    the least one's fold MSEs; Hastie, Tibshirani and Friedman, *The Elements of Statistical
    Learning*, Sec. 7.10): as accurate as the folds can tell apart, and smoother. ``cv_mse`` is the
    chosen point's.
    """
    flipped = mse[:, :, ::-1]
    a, i, j = np.unravel_index(np.argmin(flipped), flipped.shape)
    if per_fold is not None:
        folds = per_fold[:, a, i, mse.shape[2] - 1 - j]
        within = flipped <= flipped[a, i, j] + np.std(folds, ddof=1) / np.sqrt(len(folds))
        a, i, j = np.unravel_index(np.argmax(within), within.shape)  # the first within, in the scan order
    j = mse.shape[2] - 1 - j
    return {"n_centers": int(grid["n_centers"][a]), "beta": float(grid["beta"][i]),
            "ridge": float(grid["ridge"][j]), "cv_mse": float(mse[a, i, j])}


def select_hyperparameters(X, y, betas: Sequence[float] = DEFAULT_BETAS, ridges: Sequence[float] = DEFAULT_RIDGES,
                           n_centers: int | Sequence[int] = 10, cv: int = 5,
                           random_state=0) -> tuple[dict, list[dict]]:
    """Grid search of ``beta`` and ``ridge`` (and ``n_centers``, if given a sequence) by K-fold CV MSE.

    ``X`` (n, d) inputs, ``y`` (n,) scores of one attribute. Returns ``(best_params, cv_table)``:
    ``best_params`` holds ``n_centers``, ``beta``, ``ridge`` (pass them to :class:`RBFFunctional`
    after removing ``cv_mse``) and ``cv_mse``, the CV MSE of the chosen setting in squared score
    units -- optimistic, since the same folds chose it; :func:`nested_cv_mse` gives an honest one.
    ``cv_table`` lists ``{"n_centers", "beta", "ridge", "cv_mse"}`` for every grid point.
    """
    X = _check_X(X)
    y = _check_y(y, X.shape[0])
    grid, mse = cv_mse_grid(X, y, betas, ridges, n_centers, cv, random_state)
    table = [{"n_centers": int(n_c), "beta": float(b), "ridge": float(r), "cv_mse": float(mse[a, i, j, 0])}
             for a, n_c in enumerate(grid["n_centers"]) for i, b in enumerate(grid["beta"])
             for j, r in enumerate(grid["ridge"])]
    return _best(grid, mse[..., 0]), table


def nested_cv_mse(X, Y, betas: Sequence[float] = DEFAULT_BETAS, ridges: Sequence[float] = DEFAULT_RIDGES,
                  n_centers: int | Sequence[int] = 10, cv: int = 5, inner_cv: int = 5,
                  random_state=0, normalize: bool = True, rule: str = "min") -> np.ndarray:
    """Honest MSE (m,) of the whole recipe "choose the setting per attribute by CV, then fit", by nested CV.

    The outer ``cv`` folds hold out points that the inner ``inner_cv``-fold search never sees; the
    setting it picks (by ``rule``, as :class:`AttributeFunctionals` does, with activations ``normalize``d
    or not) is refitted on the whole outer training fold and scored on the held-out part. ``X`` (n, d),
    ``Y`` (n, m) or (n,); squared score units.
    """
    X = _check_X(X)
    Y = np.asarray(Y, dtype=np.float64)
    Y = _check_Y(Y[:, None] if Y.ndim == 1 else Y, X.shape[0])
    one_se = _rule(rule) == "one_se"
    sse = np.zeros(Y.shape[1])
    for train, test in _folds(X.shape[0], cv, random_state):
        grid, inner, per_fold = cv_mse_grid(X[train], Y[train], betas, ridges, n_centers, inner_cv, random_state,
                                            normalize=normalize, fold_mse=True)
        for k in range(Y.shape[1]):
            params = _best(grid, inner[..., k], per_fold[..., k] if one_se else None)
            params.pop("cv_mse")
            model = RBFFunctional(**params, random_state=random_state, normalize=normalize).fit(X[train], Y[train, k])
            sse[k] += np.sum((model.predict(X[test]) - Y[test, k]) ** 2)
    return sse / X.shape[0]


# ---------------------------------------------------------------------------------------------------------------
# All attributes


class AttributeFunctionals:
    """One :class:`RBFFunctional` per perceptual attribute, in a fixed order.

    ``fit`` chooses ``n_centers``, ``beta`` and ``ridge`` per attribute by K-fold CV over the given
    grids (pass single values to fix them), by the least CV MSE (``rule="min"``) or the one-standard-
    error rule (``"one_se"``, see :func:`_best`), and refits each functional on all the data.
    ``normalize``: the activations of every functional (the authors' normalised ones by default; the
    control-space builds use :data:`SLIDER_RECIPE`).

    Learned: ``attributes_`` (names), ``models_`` (RBFFunctional per attribute), ``cv_mse_`` (n_attr,)
    the CV MSE of each chosen setting (optimistic when a grid has more than one point; see
    :func:`nested_cv_mse`), the range ``lo_``/``hi_`` (n_attr,) used by :meth:`predict_normalised`
    (0 and 1 until :meth:`set_range`), and ``slider_scale_``, the :class:`SliderScale` on top of that
    range (None, the linear scale, until :meth:`set_slider_scale`).
    """

    def __init__(self, n_centers: int | Sequence[int] = DEFAULT_N_CENTERS, betas: Sequence[float] = DEFAULT_BETAS,
                 ridges: Sequence[float] = DEFAULT_RIDGES, cv: int = 5, random_state: int = 0,
                 n_jobs: int | None = None, normalize: bool = True, rule: str = "min"):
        self.n_centers = n_centers
        self.betas = betas
        self.ridges = ridges
        self.cv = cv
        self.random_state = random_state
        self.n_jobs = n_jobs  # cross-validation folds in forked processes (see cv_mse_grid); the same result
        self.normalize = normalize  # every functional's activations (RBFFunctional's parameter)
        self.rule = rule  # how each functional's grid point is chosen (SELECTION_RULES, see _best)

    def fit(self, X, Y, attributes: Sequence[str]) -> AttributeFunctionals:
        """Fit one functional per column of ``Y`` (n, n_attr), scores in [0, 1], on inputs ``X`` (n, d); return self."""
        X = _check_X(X)
        Y = _check_Y(Y, X.shape[0])
        attributes = tuple(str(a) for a in attributes)
        if len(attributes) != Y.shape[1] or len(set(attributes)) != len(attributes):
            raise ValueError(f"attributes must be {Y.shape[1]} distinct names, one per column of Y; got {attributes}")
        one_se = _rule(self.rule) == "one_se"
        grid, mse, per_fold = cv_mse_grid(X, Y, self.betas, self.ridges, self.n_centers, self.cv, self.random_state,
                                          normalize=self.normalize, n_jobs=self.n_jobs, fold_mse=True)
        centers = {}  # k-means on all of X, once per number of centres (it does not depend on Y)
        self.models_, cv_mse = [], []
        for k in range(Y.shape[1]):
            params = _best(grid, mse[..., k], per_fold[..., k] if one_se else None)
            cv_mse.append(params.pop("cv_mse"))
            model = RBFFunctional(**params, random_state=self.random_state, normalize=self.normalize)
            if model.n_centers not in centers:
                centers[model.n_centers] = _kmeans_centers(X, model.n_centers, self.random_state)
            self.models_.append(model._fit_with_centers(X, Y[:, k], centers[model.n_centers]))
        self.attributes_ = attributes
        self.cv_mse_ = np.array(cv_mse)
        self.lo_ = np.zeros(len(attributes))
        self.hi_ = np.ones(len(attributes))
        self.slider_scale_ = None
        self.n_features_in_ = X.shape[1]
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "models_"):
            raise NotFittedError("This AttributeFunctionals instance is not fitted yet; call fit or from_arrays first.")

    def __getitem__(self, attribute: str) -> RBFFunctional:
        """The functional of one attribute, by name."""
        self._check_fitted()
        if attribute not in self.attributes_:
            raise KeyError(f"unknown attribute {attribute!r}; known: {self.attributes_}")
        return self.models_[self.attributes_.index(attribute)]

    def predict(self, X) -> np.ndarray:
        """Raw attribute strengths (n, n_attr) at points ``X`` (n, d), columns in ``attributes_`` order."""
        return self._evaluate(X, normalised=False, jacobian=False)[0]

    def gradient(self, X) -> np.ndarray:
        """Gradients d phi_k / d x (n, n_attr, d) of the raw functionals at points ``X`` (n, d)."""
        return self._evaluate(X, normalised=False, jacobian=True)[1]

    def _evaluate(self, X, normalised: bool, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        self._check_fitted()
        X = _check_X(X, n_features=self.n_features_in_)
        return StackedFunctionals(self, normalised=normalised).evaluate(X, jacobian=jacobian)

    def set_range(self, lo, hi) -> AttributeFunctionals:
        """Store each functional's minimum ``lo`` and maximum ``hi`` over the hull (each (n_attr,)); return self.

        They are computed elsewhere (by sampling the hull); here they only define the normalisation
        ``(phi - lo) / (hi - lo)`` behind the editor's [0, 1] sliders. A slider scale, measured on the
        old range, is dropped.
        """
        self._check_fitted()
        n = len(self.attributes_)
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        if lo.shape != (n,) or hi.shape != (n,):
            raise ValueError(f"lo and hi must have shape ({n},); got {lo.shape} and {hi.shape}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
            raise ValueError("lo and hi must be finite with hi > lo for every attribute")
        self.lo_, self.hi_ = lo, hi
        self.slider_scale_ = None
        return self

    def set_slider_scale(self, scale: SliderScale | None) -> AttributeFunctionals:
        """Store the sliders' scale over the range of :meth:`set_range` (one map per attribute; None: linear)."""
        self._check_fitted()
        if scale is not None and len(scale) != len(self.attributes_):
            raise ValueError(f"the slider scale has {len(scale)} maps for {len(self.attributes_)} attributes")
        self.slider_scale_ = scale
        return self

    def predict_normalised(self, X) -> np.ndarray:
        """Slider values (n, n_attr): the strengths rescaled by the stored range (0 at ``lo``, 1 at ``hi``),
        then mapped by the slider scale when there is one."""
        return self._evaluate(X, normalised=True, jacobian=False)[0]

    def gradient_normalised(self, X) -> np.ndarray:
        """Gradients (n, n_attr, d) of :meth:`predict_normalised`: the raw ones divided by ``hi - lo``, times
        the slider scale's slope."""
        return self._evaluate(X, normalised=True, jacobian=True)[1]

    def to_arrays(self) -> dict:
        """Everything as plain numpy arrays and scalars (for a pickle-free .npz).

        Per-attribute arrays have a leading axis of n_attr; ``centers`` (n_attr, max_centers, d) and
        ``weights`` (n_attr, max_centers) are padded with NaN past each attribute's ``n_centers``.
        ``slider_scale`` (n_attr, knots), the scale's knot slopes, is there only when a scale is set.
        """
        self._check_fitted()
        parts = [m.to_arrays() for m in self.models_]
        k_max = max(p["n_centers"] for p in parts)
        centers = np.full((len(parts), k_max, self.n_features_in_), np.nan)
        weights = np.full((len(parts), k_max), np.nan)
        for k, p in enumerate(parts):
            centers[k, : p["n_centers"]] = p["centers"]
            weights[k, : p["n_centers"]] = p["weights"]
        scale = {} if self.slider_scale_ is None else {"slider_scale": np.array(self.slider_scale_.slopes)}
        return {
            "attributes": np.array(self.attributes_, dtype=np.str_),
            "n_centers": np.array([p["n_centers"] for p in parts], dtype=np.int64),
            "beta": np.array([p["beta"] for p in parts]), "ridge": np.array([p["ridge"] for p in parts]),
            "normalize": np.array([p["normalize"] for p in parts]), "bias": np.array([p["bias"] for p in parts]),
            "random_state": int(self.random_state), "cv": int(self.cv),
            "centers": centers, "weights": weights, "intercept": np.array([p["intercept"] for p in parts]),
            "cv_mse": np.array(self.cv_mse_), "lo": np.array(self.lo_), "hi": np.array(self.hi_),
            **scale,
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping) -> AttributeFunctionals:
        """Rebuild a fitted container from :meth:`to_arrays` output (e.g. the arrays of an .npz archive).

        The search grids are not stored; the rebuilt object's grids are the chosen values.
        """
        attributes = tuple(str(a) for a in np.asarray(arrays["attributes"]).ravel())
        n = len(attributes)
        for key in ("n_centers", "beta", "ridge", "normalize", "bias", "intercept", "cv_mse", "lo", "hi"):
            if np.shape(arrays[key]) != (n,):
                raise ValueError(f"{key} must have shape ({n},) for {n} attributes; got {np.shape(arrays[key])}")
        n_centers = np.asarray(arrays["n_centers"])
        obj = cls(n_centers=tuple(np.unique(n_centers).tolist()), betas=tuple(np.unique(arrays["beta"]).tolist()),
                  ridges=tuple(np.unique(arrays["ridge"]).tolist()), cv=int(arrays["cv"]),
                  random_state=int(arrays["random_state"]))
        centers, weights = np.asarray(arrays["centers"]), np.asarray(arrays["weights"])
        obj.models_ = [RBFFunctional.from_arrays({
            "n_centers": n_centers[k], "beta": arrays["beta"][k], "ridge": arrays["ridge"][k],
            "normalize": arrays["normalize"][k], "bias": arrays["bias"][k], "random_state": obj.random_state,
            "centers": centers[k, : n_centers[k]], "weights": weights[k, : n_centers[k]],
            "intercept": arrays["intercept"][k]}) for k in range(n)]
        # What a refit would use, as far as the arrays tell: normalised only if every functional is. The
        # rule is not stored (a space's provenance names its recipe), so it is the default.
        obj.normalize = bool(np.all(arrays["normalize"]))
        obj.attributes_ = attributes
        obj.cv_mse_ = np.asarray(arrays["cv_mse"], dtype=np.float64)
        obj.n_features_in_ = obj.models_[0].n_features_in_
        obj.set_range(arrays["lo"], arrays["hi"])
        if "slider_scale" in arrays:
            obj.set_slider_scale(SliderScale(arrays["slider_scale"]))
        return obj
