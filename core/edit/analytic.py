"""Perceptual functionals over analytic BRDF parameters (Serrano et al. 2016, Sec. 7 and Fig. 14).

The paper fits its rated materials to an analytic model and trains new functionals from the model's
parameters to the same mean opinion scores. Here two models are fitted:

- ``beckmann``: ``f = kd / pi + ks D(h) G2(wi, wo) / (4 cos_i cos_o)``, isotropic Beckmann ``D`` of width
  ``A``, height-correlated Smith ``G2`` (:mod:`core.brdf.analytic`) and no Fresnel term (``ks`` absorbs its mean).
  Parameters ``kd`` (linear RGB albedo in [0, 1]), ``ks`` in [0, 1], ``A`` in [0.003, 1].
- ``principled``: Blender's Principled BSDF approximated as a Lambertian diffuse plus one GGX lobe with
  Schlick's Fresnel, blended by ``metallic`` as Blender does: ``f = (1 - m) C / pi + F(wi.h) D G2 /
  (4 cos_i cos_o)`` with ``F0 = (1 - m) 0.08 s + m C``, ``alpha = roughness^2``. Parameters base colour
  ``C`` (linear RGB), ``metallic`` ``m``, ``roughness`` in [0.05, 1] and ``specular`` ``s`` (Blender 4+'s
  "Specular IOR Level" at IOR 1.5, where ``0.5`` gives ``F0 = 0.04``; Blender 3's "Specular" has the
  same mapping). Left out: the diffuse's energy coupling to the coat, multiple scattering, F82 tint,
  sheen, coat and transmission.

Fits minimise the log-relative residual ``log(f c + eps) - log(rho c + eps)`` (``c = cos_i cos_o``,
``eps`` of :mod:`core.space.pca`, the mapping the PC space itself uses, so a peak and a diffuse floor weigh
alike) or the cosine-weighted residual ``(f - rho) c`` at a fixed, seeded subsample of the basis cells
(grazing cells with ``c < 0.01`` left out), by ``scipy.optimize.least_squares`` within the parameter
bounds, started from the best of bounded linear fits over a grid of roughnesses (and, for Principled,
``metallic`` 0 and 1: the problem is linear in the colours once the lobe shape is fixed).

The functionals act on *features* of the parameters: the CIELab lightness (/100) of the diffuse or base
colour plus the scalar parameters (``ks``, ``sqrt(A)``; ``metallic``, ``roughness``, ``specular``), all
in [0, 1]. Chromaticity stays out, as in the paper's PC space (Sec. 5.1: functionals act on achromatic
reflectance, colour is edited apart): an edit rescales the colour, so its hue and saturation are kept.

:class:`ParameterSpace` (and :class:`PrincipledSpace`) evaluates and inverts these functionals inside the
box of fitted feature ranges, reusing the sliders' solve (:func:`core.space.inverse.solve_continued`) with
the box as a :class:`core.space.hull.Hull`, so an ordinary Principled BSDF can be driven by perceptual
sliders without baking a BRDF.

Never imports bpy.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from itertools import product

import numpy as np
from scipy.optimize import least_squares, lsq_linear
from threadpoolctl import threadpool_limits

from ..brdf import colour
from ..brdf.analytic import microfacet_d, smith_g2
from ..artifact import ArtifactError, load_npz, save_npz
from ..space.control import functionals_recipe
from ..perception.functionals import DEFAULT_N_CENTERS, SLIDER_RECIPE, AttributeFunctionals, StackedFunctionals
from ..brdf.grid import merl_grid
from ..space.hull import Hull, combine_tables, convex_combination_of_nearest
from ..space.inverse import solve_continued
from ..space.pca import EPS

KIND = "analytic-functionals"
FORMAT_VERSION = 1
N_FIT_CELLS = 3000
MIN_COS_WEIGHT = 0.01
_NORMALISATION_SAMPLES = 20000
_LUMA = colour.RGB_TO_XYZ[1]  # Y of linear RGB (rows sum to 1, so grey (v, v, v) has Y = v)


# ---------------------------------------------------------------------------------------------------------
# Geometry of the fitting cells


@dataclass(frozen=True)
class CellGeometry:
    """Cosines at a set of MERL cells (flat indices ``cells``): to the normal (i, o), of h, and of wi.h."""

    cells: np.ndarray
    cos_i: np.ndarray
    cos_o: np.ndarray
    cos_h: np.ndarray
    cos_d: np.ndarray
    # Microfacet lobes by (alpha, distribution): a fit's finite differences and every material's start
    # grid ask for the same widths again and again.
    _lobes: dict = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def from_cells(cls, cells) -> "CellGeometry":
        """Geometry of MERL cells (flat indices into the 90 x 90 x 180 grid)."""
        g = merl_grid()
        cells = np.asarray(cells, dtype=np.int64)
        return cls(cells, g.cos_i[cells], g.cos_o[cells], g.half[cells, 2], g.diff[cells, 2])

    @property
    def weight(self) -> np.ndarray:
        """``cos_i cos_o`` (N,), the cosine weight of the log-relative mapping."""
        return self.cos_i * self.cos_o


def fit_cells(basis_cells, n: int = N_FIT_CELLS, seed: int = 0) -> np.ndarray:
    """A fixed subsample (sorted flat MERL indices, at most ``n``) of ``basis_cells`` with ``c >= 0.01``.

    Seeded uniform sampling over the basis cells: the MERL grid is already dense near the specular peak
    (theta_h is sampled by its square root), so no stratification is needed.
    """
    cells = np.asarray(basis_cells, dtype=np.int64)
    cells = cells[merl_grid().cos_product[cells] >= MIN_COS_WEIGHT]
    if len(cells) <= n:
        return np.sort(cells)
    return np.sort(np.random.default_rng(seed).choice(cells, n, replace=False))


def _lightness(rgb) -> np.ndarray:
    """CIELab L / 100 (...,) of linear RGB (..., 3); depends on luminance only."""
    return colour.rgb_to_lab(rgb)[..., 0] / 100.0


def _rescale_lightness(rgb, lightness) -> np.ndarray:
    """``rgb`` (3,) scaled to CIELab lightness ``lightness`` (L / 100), hue and saturation kept, clipped to 1."""
    rgb = np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0)
    y_new = float(colour._f_inv(np.asarray((100.0 * lightness + 16.0) / 116.0)))
    y_old = float(_LUMA @ rgb)
    if y_old < 1e-9:  # black: no chromaticity to keep, so grey
        return np.full(3, min(max(y_new, 0.0), 1.0))
    return np.clip(rgb * max(y_new, 0.0) / y_old, 0.0, 1.0)


def _max_lightness(rgb) -> float:
    """The largest L / 100 reachable by scaling ``rgb`` (3,) without a channel above 1."""
    rgb = np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0)
    top = rgb.max()
    return 1.0 if top < 1e-9 else float(_lightness(rgb / top))


# ---------------------------------------------------------------------------------------------------------
# Models


def _specular(geom: CellGeometry, alpha: float, distribution: str) -> np.ndarray:
    """``D G2 / (4 cos_i cos_o)`` (N,) in 1/sr at ``geom``'s cells: a microfacet lobe with F = 1 (cached)."""
    key = (float(alpha), distribution)
    lobe = geom._lobes.get(key)
    if lobe is None:
        if len(geom._lobes) > 256:
            geom._lobes.clear()
        d = microfacet_d(geom.cos_h, alpha, distribution)
        lobe = d * smith_g2(geom.cos_i, geom.cos_o, alpha, distribution) / (4.0 * geom.cos_i * geom.cos_o)
        geom._lobes[key] = lobe
    return lobe


def _lobe_derivative(geom: CellGeometry, alpha: float, distribution: str) -> np.ndarray:
    """d/d alpha of :func:`_specular` (N,), by a forward difference (relative step 1e-6) from the cached lobe."""
    h = 1e-6 * alpha
    return (_specular(geom, alpha + h, distribution) - _specular(geom, alpha, distribution)) / h


class _Model:
    """An analytic model: parameter vector, bounds, BRDF, features, and start points for the fit."""

    name: str
    param_names: tuple[str, ...]
    feature_names: tuple[str, ...]
    lo: np.ndarray
    hi: np.ndarray

    def evaluate(self, p: np.ndarray, geom: CellGeometry) -> np.ndarray:  # pragma: no cover - abstract
        """BRDF values (N, 3) in 1/sr at ``geom``'s cells for the parameter vector ``p`` (P,)."""
        raise NotImplementedError

    def jacobian(self, p: np.ndarray, geom: CellGeometry) -> np.ndarray:  # pragma: no cover - abstract
        """d f / d p (N, 3, P) in 1/sr per parameter unit."""
        raise NotImplementedError

    def features(self, P) -> np.ndarray:  # pragma: no cover - abstract
        """Features (n, F) in [0, 1] the functionals act on, of parameter vectors (n, P) or (P,)."""
        raise NotImplementedError

    def from_features(self, x, like) -> np.ndarray:  # pragma: no cover - abstract
        """Parameters (P,) with features ``x`` (F,), the colour's chromaticity taken from ``like`` (P,)."""
        raise NotImplementedError

    def colour_limit(self, p) -> float:
        """Largest colour lightness (L / 100) reachable with the chromaticity of ``p``'s colour (its first 3)."""
        return _max_lightness(p[:3])

    def starts(self, rho, geom) -> list[list[np.ndarray]]:  # pragma: no cover - abstract
        """Groups of start points (bounded linear fits); the best of each group is refined."""
        raise NotImplementedError

    def check(self, p) -> np.ndarray:
        """``p`` as a float vector of this model's length, clipped into its bounds."""
        p = np.asarray(p, dtype=np.float64).reshape(-1)
        if p.shape != self.lo.shape or not np.all(np.isfinite(p)):
            raise ValueError(f"{self.name} parameters must be {len(self.lo)} finite numbers "
                             f"({', '.join(self.param_names)}), got shape {p.shape}")
        return np.clip(p, self.lo, self.hi)

    def to_dict(self, p) -> dict:
        """Parameters as a JSON-able dict (colours as RGB lists)."""
        return dict(zip(self._dict_names, self._split(self.check(p))))

    def from_dict(self, params: dict) -> np.ndarray:
        """The parameter vector of a dict written by :meth:`to_dict` (missing keys are an error)."""
        try:
            parts = [np.atleast_1d(np.asarray(params[n], dtype=np.float64)) for n in self._dict_names]
        except KeyError as exc:
            raise ValueError(f"{self.name} parameters lack {exc.args[0]!r}; need {list(self._dict_names)}") from None
        return self.check(np.concatenate(parts))


def _bounded_linear(M, const, rho_w, lo, hi):
    """Bounded least squares ``min ||M u + const - rho_w||`` (lo <= u <= hi); returns u."""
    return lsq_linear(M, rho_w - const, bounds=(lo, hi), method="bvls").x


class BeckmannModel(_Model):
    """Lambertian ``kd`` plus a Beckmann lobe ``ks``, width ``A`` (see the module docstring)."""

    name = "beckmann"
    param_names = ("kd_r", "kd_g", "kd_b", "ks", "A")
    feature_names = ("kd lightness", "ks", "sqrt(A)")
    _dict_names = ("kd", "ks", "A")
    lo = np.array([0.0, 0.0, 0.0, 0.0, 0.003])
    hi = np.array([1.0, 1.0, 1.0, 1.0, 1.0])

    def _split(self, p):
        return [p[:3].tolist(), float(p[3]), float(p[4])]

    def evaluate(self, p, geom):
        """BRDF (N, 3) in 1/sr at the cells of ``geom`` for parameters ``p`` (5,)."""
        return p[None, :3] / np.pi + p[3] * _specular(geom, float(p[4]), "beckmann")[:, None]

    def jacobian(self, p, geom):
        """d f / d p (N, 3, 5); the width derivative by a finite difference of the cached lobe."""
        spec = _specular(geom, float(p[4]), "beckmann")
        J = np.zeros((len(spec), 3, 5))
        J[:, [0, 1, 2], [0, 1, 2]] = 1.0 / np.pi
        J[:, :, 3] = spec[:, None]
        J[:, :, 4] = (p[3] * _lobe_derivative(geom, float(p[4]), "beckmann"))[:, None]
        return J

    def features(self, P):
        """Features (n, 3): L(kd) / 100, ks, sqrt(A), each in [0, 1], of parameters (n, 5)."""
        P = np.atleast_2d(P)
        return np.column_stack([_lightness(P[:, :3]), P[:, 3], np.sqrt(P[:, 4])])

    def from_features(self, x, like):
        """Parameters (5,) with features ``x`` (3,), keeping the chromaticity of ``like``'s kd."""
        return self.check(np.concatenate([_rescale_lightness(like[:3], x[0]), [x[1], x[2] ** 2]]))

    def starts(self, rho, geom):
        # For a fixed A, f is linear in (kd, ks): fit it with relative weights 1 / (rho c + eps), which
        # linearise the log-relative residual, for each A of a grid and keep the best start.
        c = geom.weight[:, None]
        w = c / (rho * c + EPS)  # (N, 3)
        n = len(c)
        best = []
        for alpha in np.geomspace(0.004, 0.8, 14):
            spec = _specular(geom, alpha, "beckmann")
            M = np.zeros((3 * n, 4))
            for ch in range(3):
                M[ch * n:(ch + 1) * n, ch] = w[:, ch] / np.pi
                M[ch * n:(ch + 1) * n, 3] = w[:, ch] * spec
            u = _bounded_linear(M, 0.0, (rho * w).T.reshape(-1), self.lo[:4], self.hi[:4])
            best.append(np.concatenate([u, [alpha]]))
        return [best]


class PrincipledModel(_Model):
    """Blender's Principled BSDF as diffuse + GGX with Schlick Fresnel blended by metallic (module docstring)."""

    name = "principled"
    param_names = ("base_r", "base_g", "base_b", "metallic", "roughness", "specular")
    feature_names = ("base lightness", "metallic", "roughness", "specular")
    _dict_names = ("base_color", "metallic", "roughness", "specular")
    lo = np.array([0.0, 0.0, 0.0, 0.0, 0.05, 0.0])
    hi = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0])

    def _split(self, p):
        return [p[:3].tolist(), float(p[3]), float(p[4]), float(p[5])]

    def evaluate(self, p, geom):
        """BRDF (N, 3) in 1/sr at the cells of ``geom`` for parameters ``p`` (6,)."""
        base, m, r, s = p[:3], p[3], p[4], p[5]
        spec = _specular(geom, float(r * r), "ggx")[:, None]
        f0 = (1.0 - m) * 0.08 * s + m * base
        schlick = ((1.0 - geom.cos_d) ** 5)[:, None]
        return (1.0 - m) * base[None, :] / np.pi + spec * (f0 + (1.0 - f0) * schlick)

    def jacobian(self, p, geom):
        """d f / d p (N, 3, 6); the roughness derivative through a finite difference in alpha."""
        base, m, r, s = p[:3], p[3], p[4], p[5]
        spec = _specular(geom, float(r * r), "ggx")[:, None]
        w = ((1.0 - geom.cos_d) ** 5)[:, None]
        f0 = (1.0 - m) * 0.08 * s + m * base
        J = np.zeros((len(spec), 3, 6))
        J[:, [0, 1, 2], [0, 1, 2]] = (1.0 - m) / np.pi + spec * (1.0 - w) * m
        J[:, :, 3] = -base / np.pi + spec * (1.0 - w) * (base - 0.08 * s)
        J[:, :, 4] = 2.0 * r * _lobe_derivative(geom, float(r * r), "ggx")[:, None] * (f0 + (1.0 - f0) * w)
        J[:, :, 5] = (spec * (1.0 - w) * (1.0 - m) * 0.08)[:, 0][:, None]
        return J

    def features(self, P):
        """Features (n, 4): L(base colour) / 100, metallic, roughness, specular, each in [0, 1]."""
        P = np.atleast_2d(P)
        return np.column_stack([_lightness(P[:, :3]), P[:, 3], P[:, 4], P[:, 5]])

    def from_features(self, x, like):
        """Parameters (6,) with features ``x`` (4,), keeping the chromaticity of ``like``'s base colour."""
        return self.check(np.concatenate([_rescale_lightness(like[:3], x[0]), x[1:4]]))

    def starts(self, rho, geom):
        # With the roughness fixed and metallic 0 or 1 the model is linear in the colours (and in the
        # specular level for m = 0): f = C / pi + spec (w + 0.08 s (1 - w)), or f = spec (w + C (1 - w)).
        c = geom.weight[:, None]
        wgt = c / (rho * c + EPS)
        n = len(c)
        schlick = (1.0 - geom.cos_d) ** 5
        target = (rho * wgt).T.reshape(-1)
        starts = {0.0: [], 1.0: []}
        for r in np.geomspace(0.06, 0.95, 12):
            spec = _specular(geom, r * r, "ggx")
            for metallic in (0.0, 1.0):
                M = np.zeros((3 * n, 4 if metallic == 0.0 else 3))
                const = np.empty(3 * n)
                for ch in range(3):
                    rows = slice(ch * n, (ch + 1) * n)
                    const[rows] = wgt[:, ch] * spec * schlick
                    if metallic == 0.0:
                        M[rows, ch] = wgt[:, ch] / np.pi
                        M[rows, 3] = wgt[:, ch] * spec * 0.08 * (1.0 - schlick)
                    else:
                        M[rows, ch] = wgt[:, ch] * spec * (1.0 - schlick)
                k = M.shape[1]
                u = _bounded_linear(M, const, target, np.zeros(k), np.ones(k))
                s = u[3] if metallic == 0.0 else 0.5
                starts[metallic].append(np.array([*u[:3], metallic, r, s]))
        # Dielectric and metal starts are refined apart: the two are separate basins of the fit.
        return list(starts.values())


MODELS: dict[str, _Model] = {"beckmann": BeckmannModel(), "principled": PrincipledModel()}


def _model(name) -> _Model:
    if isinstance(name, _Model):
        return name
    try:
        return MODELS[name]
    except KeyError:
        raise ValueError(f"unknown model {name!r}; known: {', '.join(MODELS)}") from None


# ---------------------------------------------------------------------------------------------------------
# Fitting


@dataclass(frozen=True)
class Fit:
    """One fitted material: parameters (P,), and the RMS of the residual minimised (log or 1/sr units)."""

    params: np.ndarray
    rms: float


def _residual(model, rho, geom, metric):
    """Residual function r(p) (3N,) and its Jacobian (3N, P) for ``metric`` "log" or "cosine"."""
    c = geom.weight[:, None]
    if metric == "log":
        target = np.log(rho * c + EPS)

        def fun(p):
            return (np.log(np.maximum(model.evaluate(p, geom), 0.0) * c + EPS) - target).ravel()

        def jac(p):
            scale = c / (np.maximum(model.evaluate(p, geom), 0.0) * c + EPS)
            return (scale[:, :, None] * model.jacobian(p, geom)).reshape(-1, len(p))

        return fun, jac
    if metric == "cosine":
        return (lambda p: ((model.evaluate(p, geom) - rho) * c).ravel(),
                lambda p: (c[:, :, None] * model.jacobian(p, geom)).reshape(-1, len(p)))
    raise ValueError(f"metric must be 'log' or 'cosine', got {metric!r}")


def fit_material(model, rho, geom: CellGeometry, metric: str = "log") -> Fit:
    """Fit ``model`` ("beckmann", "principled") to BRDF values ``rho`` (N, 3), 1/sr, at ``geom``'s cells.

    Weighted least squares within the parameter bounds (``scipy.optimize.least_squares``, trust-region
    reflective), refined from the best start of each group of :meth:`_Model.starts`; ``metric`` is
    ``"log"`` (log-relative) or ``"cosine"`` (cosine-weighted), see the module docstring.
    """
    model = _model(model)
    rho = np.maximum(np.asarray(rho, dtype=np.float64), 0.0)
    if rho.shape != (len(geom.cells), 3):
        raise ValueError(f"rho must have shape ({len(geom.cells)}, 3) to match the cells, got {rho.shape}")
    residual, jacobian = _residual(model, rho, geom, metric)
    def cost(p):
        return float(np.sum(residual(model.check(p)) ** 2))

    best = None
    # Small (3N x P) problems: multi-threaded BLAS only adds overhead (10x slower on a busy machine).
    with threadpool_limits(limits=1, user_api="blas"):
        starts = sorted(((cost(p), p) for p in (min(g, key=cost) for g in model.starts(rho, geom))),
                        key=lambda item: item[0])
        for start_cost, p0 in starts:
            if best is not None and start_cost > 2.0 * starts[0][0]:
                continue  # a basin that starts twice as bad rarely wins; skip its refinement
            # A start on a bound is nudged inside: trf needs strictly feasible points.
            p0 = np.clip(p0, model.lo + 1e-6, model.hi - 1e-6)
            res = least_squares(residual, p0, jac=jacobian, bounds=(model.lo, model.hi), method="trf", x_scale="jac",
                                ftol=1e-7, xtol=1e-7, max_nfev=100)
            if best is None or res.cost < best.cost:
                best = res
    return Fit(best.x, float(np.sqrt(2.0 * best.cost / best.fun.size)))


def fit_materials(model, values, geom: CellGeometry, metric: str = "log", log=None) -> tuple[np.ndarray, np.ndarray]:
    """Fit every material of ``values`` (n, N, 3) in 1/sr; returns parameters (n, P) and residual RMS (n,)."""
    fits = []
    with threadpool_limits(limits=1, user_api="blas"):  # see fit_material
        for i, rho in enumerate(values):
            fits.append(fit_material(model, rho, geom, metric))
            if log and (i + 1) % 100 == 0:
                log(f"  {_model(model).name}: {i + 1}/{len(values)} fitted")
    return np.array([f.params for f in fits]), np.array([f.rms for f in fits])


# ---------------------------------------------------------------------------------------------------------
# Parameter spaces with functionals


def _n_centers_for(n: int, cv: int = 5) -> tuple[int, ...]:
    """The default numbers of centres that k-means can place in a training fold of ``n`` points."""
    fold = n - -(-n // cv)
    usable = tuple(k for k in DEFAULT_N_CENTERS if k <= fold)
    return usable or (max(2, fold // 2),)


def train_functionals(X, Y, attributes) -> AttributeFunctionals:
    """Attribute functionals on features ``X`` (n, F) against scores ``Y`` (n, n_attr), hyperparameters by 5-fold CV."""
    # The sliders' recipe, as the control spaces' functionals: the Principled panel solves with these.
    # By the authors' recipe its slider paths were even (largest / median step <= 2) on 44.0% of paths
    # and reached their end on 66.6%; by this one on 67.5% and 82.5% (the built-in space's library,
    # benchmarks/bench_principled_sliders.py --every 2).
    return AttributeFunctionals(n_centers=_n_centers_for(len(X)), random_state=0, **SLIDER_RECIPE).fit(
        X, Y, attributes)


@dataclass
class ParameterSpace:
    """Functionals over one analytic model's features, with the box of fitted feature ranges.

    ``functionals`` are normalised to [0, 1] over the box (as the PC-space editor normalises over its
    hull); ``box_lo``/``box_hi`` (F,) bound the features an edit may reach (the range of the training
    materials' features); ``hull`` is the convex hull of those features (stored for reference and
    coverage checks); ``params`` (n, P) and ``fit_rms`` (n,) describe the training fits. Box and hull
    are in feature space (module docstring), not raw parameters.
    """

    model: _Model
    functionals: AttributeFunctionals
    box_lo: np.ndarray
    box_hi: np.ndarray
    hull: Hull
    params: np.ndarray
    fit_rms: np.ndarray
    provenance: dict = field(default_factory=dict)

    def __post_init__(self):
        self.model = _model(self.model)
        self._stacked = StackedFunctionals(self.functionals)

    @property
    def attribute_names(self) -> tuple[str, ...]:
        """The attributes the functionals predict, in order."""
        return tuple(self.functionals.attributes_)

    def _vector(self, params) -> np.ndarray:
        return self.model.from_dict(params) if isinstance(params, dict) else self.model.check(params)

    def attributes(self, params) -> dict[str, float]:
        """Normalised attribute values ([0, 1] over the box) of one parameter set (dict or vector)."""
        x = self.model.features(self._vector(params))
        return dict(zip(self.attribute_names, self.functionals.predict_normalised(x)[0].tolist()))

    def _box_hull(self, p) -> Hull:
        hi = self.box_hi.copy()
        # The colour's lightness cannot exceed what its chromaticity allows with every channel <= 1.
        hi[0] = max(min(hi[0], self.model.colour_limit(p)), self.box_lo[0] + 1e-6)
        return Hull(np.array(list(product(*zip(self.box_lo, hi)))))

    def edit(self, params, targets: dict, hold: dict | None = None):
        """Parameters reaching attribute ``targets`` ({name: value in [0, 1]}) nearest to ``params``.

        The sliders' inverse solve (:func:`core.space.inverse.solve_continued`) in feature space, the box of
        fitted ranges as a :class:`core.space.hull.Hull` (its corners) so the functionals are never
        extrapolated; ``hold`` keeps other attributes ({name: weight}). Colours keep their chromaticity.
        Returns the same type as ``params`` (dict or vector). As with :func:`core.edit.state.edit`, a
        caller driving sliders passes the *start* parameters and every slider set since, never the last
        result, so that a slider value gives one set of parameters whatever path led to it.
        """
        p = self._vector(params)
        x0 = self.model.features(p)[0]
        result = solve_continued(self._stacked, self._box_hull(p), x0, targets, hold)
        new = self.model.from_features(result.x, p)
        return self.model.to_dict(new) if isinstance(params, dict) else new

    # -- persistence ----------------------------------------------------------------------------
    def to_arrays(self, prefix: str) -> dict:
        """Plain arrays named ``<prefix>.<part>`` for a pickle-free archive (NaN padding stored as masks)."""
        arrays = {f"{prefix}.box_lo": self.box_lo, f"{prefix}.box_hi": self.box_hi,
                  f"{prefix}.params": self.params, f"{prefix}.fit_rms": self.fit_rms}
        arrays.update({f"{prefix}.hull.{k}": v for k, v in self.hull.to_arrays().items()})
        for key, value in self.functionals.to_arrays().items():
            value = np.asarray(value)
            if value.dtype.kind == "f" and np.isnan(value).any():  # padding of attributes with fewer centres
                arrays[f"{prefix}.functionals.{key}.nan"] = np.isnan(value)
                value = np.nan_to_num(value)
            arrays[f"{prefix}.functionals.{key}"] = value
        return arrays

    @classmethod
    def from_arrays(cls, model: str, arrays: dict, provenance: dict | None = None) -> "ParameterSpace":
        """Rebuild the space of ``model`` from :meth:`to_arrays` output (prefix = the model's name)."""
        prefix = f"{model}."
        part = {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
        funcs = {k[len("functionals."):]: v for k, v in part.items() if k.startswith("functionals.")}
        for key in [k for k in funcs if k.endswith(".nan")]:
            mask = funcs.pop(key)
            funcs[key[:-4]] = np.where(mask, np.nan, funcs[key[:-4]])
        hull = Hull.from_arrays({k[len("hull."):]: v for k, v in part.items() if k.startswith("hull.")})
        return cls(model, AttributeFunctionals.from_arrays(funcs), part["box_lo"], part["box_hi"], hull,
                   part["params"], part["fit_rms"], dict(provenance or {}))


class PrincipledSpace(ParameterSpace):
    """A :class:`ParameterSpace` of the Principled BSDF: params as ``{"base_color": [r, g, b], "metallic",
    "roughness", "specular"}`` (linear RGB in [0, 1]; specular is Blender's "Specular IOR Level" at IOR 1.5)."""

    @classmethod
    def load(cls, path) -> "PrincipledSpace":
        """The Principled part of an artefact written by :meth:`AnalyticFunctionals.save`."""
        return AnalyticFunctionals.load(path).principled

    def node_inputs(self, params) -> dict:
        """Inputs of Blender's Principled BSDF node (Blender 4+ socket names) for ``params`` (dict or vector).

        Blender 3 names the specular level "Specular" and has no "IOR" effect on it; same value.
        """
        p = self.model.to_dict(self._vector(params))
        return {"Base Color": (*p["base_color"], 1.0), "Metallic": p["metallic"], "Roughness": p["roughness"],
                "Specular IOR Level": p["specular"], "IOR": 1.5}


def fit_parameter_space(model, values, geom, scores, attributes, metric="log", provenance=None, log=None):
    """Fit ``values`` (n, N, 3) to ``model``, train functionals on the features against ``scores`` (n, n_attr)."""
    model = _model(model)
    params, rms = fit_materials(model, values, geom, metric, log)
    X = model.features(params)
    functionals = train_functionals(X, scores, attributes)
    lo, hi = X.min(axis=0), X.max(axis=0)
    hi = np.maximum(hi, lo + 1e-3)  # a constant feature (e.g. every fit at a bound) still spans a box
    box = Hull(np.array(list(product(*zip(lo, hi)))))
    # Normalise over the box as the PC space does over its hull; a box is sampled uniformly directly.
    samples = np.vstack([box.points_, np.random.default_rng(0).uniform(lo, hi, (_NORMALISATION_SAMPLES, len(lo)))])
    values = functionals.predict(samples)
    functionals.set_range(values.min(axis=0), values.max(axis=0))
    try:
        hull = Hull(X)
    except ValueError:  # the fitted features span fewer dimensions (a parameter stuck at a bound)
        hull = box
    cls = PrincipledSpace if model.name == "principled" else ParameterSpace
    return cls(model, functionals, lo, hi, hull, params, rms, dict(provenance or {}))


@dataclass
class AnalyticFunctionals:
    """The artefact: one :class:`ParameterSpace` per model, the CV table, stimuli and provenance.

    ``cv_table`` maps attribute -> {"pc", "beckmann", "principled"} 5-fold CV MSE (squared score units)
    of the chosen hyperparameters, all fitted with the same grids, folds and recipe on the same scores
    (by :func:`build_from_space`, the "pc" column is the space's own, fitted by the recipe it records).
    """

    spaces: dict[str, ParameterSpace]
    stimuli: tuple[str, ...]
    cv_table: dict
    provenance: dict = field(default_factory=dict)

    @property
    def principled(self) -> PrincipledSpace:
        """The Principled BSDF's space."""
        return self.spaces["principled"]

    def save(self, path) -> None:
        """Write a versioned ``.npz`` (no pickle; atomic)."""
        arrays = {"stimuli": np.array(self.stimuli, dtype=np.str_)}
        for name, space in self.spaces.items():
            arrays.update(space.to_arrays(name))
        meta = {"models": list(self.spaces), "cv_table": self.cv_table, "provenance": self.provenance,
                "features": {n: list(s.model.feature_names) for n, s in self.spaces.items()},
                "params": {n: list(s.model.param_names) for n, s in self.spaces.items()}}
        save_npz(path, KIND, FORMAT_VERSION, meta, arrays)

    @classmethod
    def load(cls, path) -> "AnalyticFunctionals":
        """Read an artefact written by :meth:`save`, validating kind, version and arrays."""
        meta, arrays = load_npz(path, KIND, FORMAT_VERSION, {"stimuli": ("U", 1)})
        try:
            spaces = {}
            for name in meta["models"]:
                kind = PrincipledSpace if name == "principled" else ParameterSpace
                spaces[name] = kind.from_arrays(name, arrays, meta.get("provenance"))
        except (KeyError, ValueError) as exc:
            raise ArtifactError(f"{path}: invalid analytic functionals ({exc}); rebuild with "
                                "`python -m core analytic-functionals`") from exc
        return cls(spaces, tuple(str(s) for s in arrays["stimuli"]), meta["cv_table"], meta.get("provenance", {}))


# ---------------------------------------------------------------------------------------------------------
# Rated stimuli as BRDF values


def stimulus_values(basis, stimuli, published: dict, cells) -> np.ndarray:
    """BRDF values (n, len(cells), 3), 1/sr, of rated stimuli at MERL cells ``cells`` (a subset of the basis's).

    MERL stimuli (``<name>_5PCs``): their 5-PC reconstructions, as they were rendered for the study.
    Synthesized stimuli exist only as published coordinates: rebuilt as in Sec. 3.2, the convex
    combination of the 3 MERL materials nearest in published-L space, weights fitted to reproduce the
    published L (:func:`core.space.hull.convex_combination_of_nearest`), applied to those materials' 5-PC
    reconstructions. An approximation: the authors mixed the 15-D coefficients' neighbours of the full
    BRDFs, with neighbours found in 5-D; mixing reconstructions differs by the PCA truncation only.
    """
    from ..upstream.published import merl_name

    rows = np.searchsorted(basis.cells_, cells)
    if np.any(rows >= len(basis.cells_)) or np.any(basis.cells_[np.minimum(rows, len(basis.cells_) - 1)] != cells):
        raise ValueError("cells must be a subset of the basis cells")
    names = list(basis.training_names_)
    recon = np.stack([basis.reconstruct_cells(c)[rows] for c in basis.training_coefficients_])
    shared = [s for s in published if merl_name(s) in names]
    P = np.array([published[s] for s in shared])
    ours = np.array([names.index(merl_name(s)) for s in shared])
    out = np.empty((len(stimuli), len(cells), 3))
    synth = []
    for i, s in enumerate(stimuli):
        if merl_name(s) in names:
            out[i] = recon[names.index(merl_name(s))]
        elif s in published:
            synth.append(i)
        else:
            raise KeyError(f"stimulus {s!r} has neither a MERL reconstruction nor published coordinates")
    if synth:
        idx, w = convex_combination_of_nearest(P, np.array([published[stimuli[i]] for i in synth]), k=3)
        out[synth] = combine_tables(recon[ours], idx, w)
    return out


def build_from_upstream(root, basis=None, log=print, n_cells: int = N_FIT_CELLS) -> AnalyticFunctionals:
    """Fit the 346 rated stimuli of Serrano et al. to both models and train functionals on their MOS.

    ``root`` holds ``serrano2016`` (and ``merl_nbrdf`` when ``basis``, a :class:`core.space.pca.PCSpace` of the
    neural MERL reconstructions, is not given). The PC-space functionals are trained on the same scores
    (stimulus positions as in :func:`core.space.build.stimulus_positions`) for the CV table.
    """
    from ..upstream.layout import Upstream
    from ..upstream.published import load_published_L
    from ..perception.ratings import ATTRIBUTES, mos_from_surveys
    from ..space.build import stimulus_positions

    upstream = Upstream(root)
    started = time.perf_counter()
    if basis is None:
        from ..space.basis import build_from_nbrdf

        log("building the PC basis from the neural MERL reconstructions")
        basis = build_from_nbrdf(upstream.nbrdf_dir)
    mos = mos_from_surveys(upstream.surveys_dir).subset(attributes=ATTRIBUTES)
    published = load_published_L(upstream.serrano_dir)
    geom = CellGeometry.from_cells(fit_cells(basis.cells_, n_cells))
    log(f"reconstructing {len(mos.stimuli)} rated stimuli at {len(geom.cells)} cells")
    values = stimulus_values(basis, mos.stimuli, published, geom.cells)
    positions, _ = stimulus_positions(basis, mos.stimuli, published)
    pc = train_functionals(positions, mos.scores, ATTRIBUTES)
    provenance = {"scores": "human", "source": "Serrano et al. 2016 MOS of 346 rated stimuli",
                  "stimuli": "MERL: 5-PC reconstructions; synthesized: convex combination of 3 nearest MERL "
                             "in published-L space", "fit_cells": len(geom.cells), "metric": "log-relative",
                  "functionals": dict(SLIDER_RECIPE)}
    spaces = {}
    for name in MODELS:
        log(f"fitting the {name} model and training its functionals")
        spaces[name] = fit_parameter_space(name, values, geom, mos.scores, ATTRIBUTES, provenance=provenance, log=log)
    table = {a: {"pc": float(pc.cv_mse_[k]), **{n: float(s.functionals.cv_mse_[k]) for n, s in spaces.items()}}
             for k, a in enumerate(ATTRIBUTES)}
    log(f"done in {time.perf_counter() - started:.0f} s")
    return AnalyticFunctionals(spaces, tuple(mos.stimuli), table, provenance)


def build_from_space(space, n_cells: int = N_FIT_CELLS, log=None) -> AnalyticFunctionals:
    """Parameter-space functionals from a control space's library and its functionals' scores (no data needed).

    Each library material's 5-PC reconstruction is fitted; the training scores are the space's raw
    attribute values at the material (``space.mos_values``), so the result inherits the space's score kind.
    The CV table's "pc" column is then the CV MSE of the space's own functionals as stored.
    """
    geom = CellGeometry.from_cells(fit_cells(space.basis.cells_, n_cells))
    rows = np.searchsorted(space.basis.cells_, geom.cells)
    values = np.stack([space.basis.reconstruct_cells(c)[rows] for c in space.library_coefficients])
    x = space.library_coordinates
    scores = space.mos_values(x)
    provenance = {"scores": space.score_kind, "source": f"library of {space.label}", "fit_cells": len(geom.cells),
                  "metric": "log-relative", "functionals": dict(SLIDER_RECIPE),
                  "pc_functionals": functionals_recipe(space.provenance)}
    spaces = {n: fit_parameter_space(n, values, geom, scores, space.attributes, provenance=provenance, log=log)
              for n in MODELS}
    table = {a: {"pc": float(space.functionals.cv_mse_[k]), **{n: float(s.functionals.cv_mse_[k])
             for n, s in spaces.items()}} for k, a in enumerate(space.attributes)}
    return AnalyticFunctionals(spaces, tuple(space.library_names), table, provenance)


# ---------------------------------------------------------------------------------------------------------
# Text output


def format_table(result: AnalyticFunctionals) -> str:
    """The CV table as text: one row per attribute, PC space beside each model (and Table 1 of the paper)."""
    from ..upstream.published import TABLE1_MSE

    models = list(result.spaces)
    lines = [f"{'attribute':<10} {'PC space':>9} " + " ".join(f"{m:>10}" for m in models) + f" {'Table 1':>8}"]
    for attribute, row in result.cv_table.items():
        paper = TABLE1_MSE.get(attribute, float("nan"))
        lines.append(f"{attribute:<10} {row['pc']:9.4f} " + " ".join(f"{row[m]:10.4f}" for m in models)
                     + f" {paper:8.4f}")
    means = [np.mean([r[k] for r in result.cv_table.values()]) for k in ["pc", *models]]
    lines.append(f"{'mean':<10} {means[0]:9.4f} " + " ".join(f"{v:10.4f}" for v in means[1:])
                 + f" {np.mean(list(TABLE1_MSE.values())):8.4f}")
    recipe = result.provenance.get("functionals")
    lines.append(f"functionals fitted by the recipe {recipe} (Table 1: the authors', normalised activations at the "
                 "least CV MSE)" if recipe else "functionals fitted by the authors' recipe (an earlier version)")
    pc = result.provenance.get("pc_functionals", recipe)
    if pc != recipe:
        lines.append(f"the PC space's column: its own functionals, fitted by the recipe {pc}")
    for m in models:
        s = result.spaces[m]
        box = ", ".join(f"{n} {lo:.2f}..{hi:.2f}" for n, lo, hi in zip(s.model.feature_names, s.box_lo, s.box_hi))
        lines.append(f"{m}: median fit RMS {np.median(s.fit_rms):.3f} (log units); feature box {box}")
    return "\n".join(lines)
