"""Analytic isotropic BRDF models, evaluated at direction pairs and tabulated on the MERL grid.

Conventions used throughout:

- Directions are unit 3-vectors in the local shading frame with the surface normal along +z, as in
  :mod:`core.brdf.grid`. ``wi`` and ``wo`` are arrays of shape ``(N, 3)`` (a single ``(3,)`` vector is accepted
  and treated as ``N = 1``); they are not renormalised, so pass unit vectors.
- Angles are in radians; BRDF values are linear RGB in 1/sr, shape ``(N, 3)``, and are zero wherever
  either direction is at or below the horizon (``z <= 0``).
- Microfacet roughness is the distribution width ``alpha``. Blender's Principled BSDF maps its
  "Roughness" slider ``r`` to ``alpha = r ** 2``; use :func:`alpha_from_roughness` for that mapping.
- Masking-shadowing is the height-correlated Smith form ``G2 = 1 / (1 + Lambda(wi) + Lambda(wo))``
  for both GGX and Beckmann (Heitz 2014), the form Cycles uses for its microfacet closures.

A *lobe* is anything with ``evaluate(wi, wo) -> (N, 3)``. The lobes defined here are frozen dataclasses
(hashable, so derived tables can be cached) and support ``+`` to build a :class:`Sum`. :func:`tabulate`
samples a lobe at every MERL cell (the angles of grid.cell_angles); :func:`directional_albedo` integrates it over the hemisphere
with a deterministic quadrature matched to each lobe (importance-sampled for microfacet lobes).

Pure numpy; never imports bpy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from .grid import SHAPE, Grid, cell_angles, merl_grid

__all__ = [
    "METALS",
    "Coated",
    "Conductor",
    "Constant",
    "Dielectric",
    "Lambertian",
    "Lobe",
    "Microfacet",
    "Schlick",
    "Sheen",
    "Sum",
    "alpha_from_roughness",
    "coat_albedo_table",
    "directional_albedo",
    "erfc",
    "fresnel_conductor",
    "fresnel_dielectric",
    "fresnel_schlick",
    "has_coat_albedo_table",
    "microfacet_d",
    "plastic",
    "remember_coat_albedo_tables",
    "sheen_d",
    "sheen_lambda",
    "smith_g1",
    "smith_g2",
    "smith_lambda",
    "tabulate",
]

DISTRIBUTIONS = ("ggx", "beckmann")

# Complex refractive index (eta, k) of a few metals at linear-RGB primaries, rounded from Mitsuba's
# spectral data integrated against the sRGB primaries (the table also shipped by yocto-gl).
METALS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "silver": ((0.1553, 0.1167, 0.1384), (4.8283, 3.1222, 2.1470)),
    "aluminium": ((1.6575, 0.8804, 0.5212), (9.2239, 6.2695, 4.8370)),
    "gold": ((0.1431, 0.3750, 1.4425), (3.9832, 2.3857, 1.6032)),
    "chromium": ((4.3697, 2.9167, 1.6547), (5.2064, 4.2314, 3.7549)),
    "copper": ((0.2004, 0.9240, 1.1022), (3.9129, 2.4528, 2.1422)),
    "nickel": ((2.3673, 1.6634, 1.4671), (4.4988, 3.0502, 2.3454)),
}

# Directions closer to the horizon than this are treated as grazing limits; keeps 1/cos and tan finite.
_EPS_COS = 1e-9


# --------------------------------------------------------------------------------------------------
# Input validation helpers


def _scalar(value, name: str, *, lo: float | None = None, hi: float | None = None, lo_open: bool = False) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number, got {value!r}") from None
    if not np.isfinite(x):
        raise ValueError(f"{name} must be finite, got {x}")
    if lo is not None and (x <= lo if lo_open else x < lo):
        raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo}, got {x}")
    if hi is not None and x > hi:
        raise ValueError(f"{name} must be <= {hi}, got {x}")
    return x


def _rgb(value, name: str, *, lo: float | None = None, hi: float | None = None, lo_open: bool = False):
    """A scalar or length-3 sequence as a validated tuple of three floats (hashable, for frozen lobes)."""
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 0:
        a = np.repeat(a, 3)
    if a.shape != (3,):
        raise ValueError(f"{name} must be a scalar or an RGB triple, got shape {a.shape}")
    return tuple(_scalar(x, f"{name}[{c}]", lo=lo, hi=hi, lo_open=lo_open) for c, x in enumerate(a))


def _distribution(name) -> str:
    d = str(name).lower()
    if d not in DISTRIBUTIONS:
        raise ValueError(f"distribution must be one of {DISTRIBUTIONS}, got {name!r}")
    return d


def _directions(w, name: str) -> np.ndarray:
    a = np.asarray(w, dtype=np.float64)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3) or (3,), got {np.shape(w)}")
    return a


def alpha_from_roughness(roughness):
    """Microfacet width ``alpha`` (dimensionless) from Blender's perceptual roughness: ``alpha = roughness**2``."""
    r = np.asarray(roughness, dtype=np.float64)
    if np.any(~np.isfinite(r)) or np.any(r < 0):
        raise ValueError(f"roughness must be finite and >= 0, got {roughness!r}")
    return r * r


# --------------------------------------------------------------------------------------------------
# Fresnel


def fresnel_dielectric(cos_theta, ior):
    """Exact unpolarised Fresnel reflectance of a dielectric interface, light arriving from outside.

    ``cos_theta`` is the cosine of the angle between the direction and the (micro)surface normal, in
    [0, 1] (values are clipped); ``ior`` is the relative index n_inside / n_outside (> 0, scalar or any
    shape broadcasting against ``cos_theta``; e.g. an RGB triple with ``cos_theta[..., None]``). For
    ``ior < 1`` total internal reflection gives 1. Returns the dimensionless reflectance.
    """
    eta = np.asarray(ior, dtype=np.float64)
    if np.any(~(eta > 0)) or np.any(~np.isfinite(eta)):
        raise ValueError(f"ior must be finite and > 0, got {ior!r}")
    c = np.clip(np.asarray(cos_theta, dtype=np.float64), 0.0, 1.0)
    g2 = eta * eta - 1.0 + c * c
    tir = g2 < 0.0
    g = np.sqrt(np.where(tir, 0.0, g2))
    # Written with a common factor so c = 0 (grazing) evaluates to exactly 1 without 0/0.
    a = (g - c) / (g + c + 1e-300)
    b = (c * (g + c) - 1.0) / (c * (g - c) + 1.0)
    f = 0.5 * a * a * (1.0 + b * b)
    return np.where(tir, 1.0, np.clip(f, 0.0, 1.0))


def fresnel_conductor(cos_theta, eta, k):
    """Exact unpolarised Fresnel reflectance of a conductor with complex index ``eta + i k`` (relative).

    ``cos_theta`` in [0, 1] (clipped) is the cosine to the (micro)surface normal. ``eta`` (> 0) and ``k``
    (>= 0) broadcast against ``cos_theta``; for RGB indices pass ``cos_theta[..., None]`` and triples.
    Returns the dimensionless reflectance; at normal incidence it is ((n-1)^2+k^2)/((n+1)^2+k^2).
    """
    n = np.asarray(eta, dtype=np.float64)
    kk = np.asarray(k, dtype=np.float64)
    if np.any(~(n > 0)) or np.any(~np.isfinite(n)):
        raise ValueError(f"eta must be finite and > 0, got {eta!r}")
    if np.any(~(kk >= 0)) or np.any(~np.isfinite(kk)):
        raise ValueError(f"k must be finite and >= 0, got {k!r}")
    c = np.clip(np.asarray(cos_theta, dtype=np.float64), 0.0, 1.0)
    c2 = c * c
    s2 = 1.0 - c2
    t0 = n * n - kk * kk - s2
    a2b2 = np.sqrt(t0 * t0 + 4.0 * n * n * kk * kk)
    a = np.sqrt(np.maximum(0.5 * (a2b2 + t0), 0.0))
    rs = (a2b2 + c2 - 2.0 * a * c) / (a2b2 + c2 + 2.0 * a * c)
    t1 = c2 * a2b2 + s2 * s2
    t2 = 2.0 * a * c * s2
    rp = rs * (t1 - t2) / (t1 + t2)
    return np.clip(0.5 * (rs + rp), 0.0, 1.0)


def fresnel_schlick(cos_theta, f0):
    """Schlick's approximation ``f0 + (1 - f0)(1 - cos)^5`` (dimensionless); ``f0`` broadcasts like ``eta``."""
    c = np.clip(np.asarray(cos_theta, dtype=np.float64), 0.0, 1.0)
    f0 = np.asarray(f0, dtype=np.float64)
    return f0 + (1.0 - f0) * (1.0 - c) ** 5


@dataclass(frozen=True)
class Dielectric:
    """Fresnel term of a dielectric of relative index ``ior`` (> 0); grey, so the same in R, G, B."""

    ior: float = 1.5

    def __post_init__(self):
        object.__setattr__(self, "ior", _scalar(self.ior, "ior", lo=0.0, lo_open=True))

    def __call__(self, cos_theta) -> np.ndarray:
        """Reflectance (N, 3) at cosines (N,) to the microfacet normal."""
        f = fresnel_dielectric(cos_theta, self.ior)
        return np.repeat(f[..., None], 3, axis=-1)


@dataclass(frozen=True)
class Conductor:
    """Fresnel term of a conductor with RGB complex index ``eta_rgb + i k_rgb`` (see :data:`METALS`)."""

    eta_rgb: tuple = (0.1431, 0.3750, 1.4425)
    k_rgb: tuple = (3.9832, 2.3857, 1.6032)

    def __post_init__(self):
        object.__setattr__(self, "eta_rgb", _rgb(self.eta_rgb, "eta_rgb", lo=0.0, lo_open=True))
        object.__setattr__(self, "k_rgb", _rgb(self.k_rgb, "k_rgb", lo=0.0))

    @classmethod
    def metal(cls, name: str) -> Conductor:
        """The conductor of a named entry of :data:`METALS` (e.g. ``"gold"``)."""
        try:
            eta, k = METALS[name.lower()]
        except KeyError:
            raise ValueError(f"name must be one of {sorted(METALS)}, got {name!r}") from None
        return cls(eta, k)

    def __call__(self, cos_theta) -> np.ndarray:
        """Reflectance (N, 3) at cosines (N,) to the microfacet normal."""
        c = np.asarray(cos_theta, dtype=np.float64)[..., None]
        return fresnel_conductor(c, np.array(self.eta_rgb), np.array(self.k_rgb))


@dataclass(frozen=True)
class Constant:
    """An angle-independent reflectance ``rgb`` in [0, 1] (``Constant(1)`` for white-furnace tests)."""

    rgb: tuple = (1.0, 1.0, 1.0)

    def __post_init__(self):
        object.__setattr__(self, "rgb", _rgb(self.rgb, "rgb", lo=0.0, hi=1.0))

    def __call__(self, cos_theta) -> np.ndarray:
        """Reflectance (N, 3), independent of the cosines (N,)."""
        c = np.asarray(cos_theta, dtype=np.float64)
        return np.broadcast_to(np.array(self.rgb), c.shape + (3,))


@dataclass(frozen=True)
class Schlick:
    """Schlick's Fresnel approximation with normal-incidence reflectance ``f0_rgb`` in [0, 1]."""

    f0_rgb: tuple = (0.04, 0.04, 0.04)

    def __post_init__(self):
        object.__setattr__(self, "f0_rgb", _rgb(self.f0_rgb, "f0_rgb", lo=0.0, hi=1.0))

    def __call__(self, cos_theta) -> np.ndarray:
        """Reflectance (N, 3) at cosines (N,) to the microfacet normal."""
        return fresnel_schlick(np.asarray(cos_theta, dtype=np.float64)[..., None], np.array(self.f0_rgb))


# --------------------------------------------------------------------------------------------------
# Microfacet distributions and Smith masking


_ERFC_COEFFS = (
    0.17087277,
    -0.82215223,
    1.48851587,
    -1.13520398,
    0.27886807,
    -0.18628806,
    0.09678418,
    0.37409196,
    1.00002368,
    -1.26551223,
)


def erfc(x):
    """Complementary error function, vectorised (fractional error < 1.2e-7; Numerical Recipes ``erfcc``).

    numpy has no erf and Blender's Python ships without scipy, hence this Chebyshev fit.
    """
    x = np.asarray(x, dtype=np.float64)
    z = np.abs(x)
    t = 1.0 / (1.0 + 0.5 * z)
    poly = np.zeros_like(t)
    for c in _ERFC_COEFFS:  # Horner's rule over the 10 coefficients, each step vectorised
        poly = poly * t + c
    r = t * np.exp(-z * z + poly)
    return np.where(x >= 0, r, 2.0 - r)


def _check_alpha(alpha) -> float:
    return _scalar(alpha, "alpha", lo=0.0, lo_open=True)


def microfacet_d(cos_h, alpha, distribution: str = "ggx"):
    """Normal distribution D(h) in 1/sr of GGX (Trowbridge-Reitz) or Beckmann with width ``alpha`` (> 0).

    ``cos_h`` is the cosine of the microfacet normal to the macro normal (+z); D is 0 for ``cos_h <= 0``.
    Normalised so that the projected area integrates to one: int D(h) cos(theta_h) d omega_h = 1.
    """
    alpha = _check_alpha(alpha)
    distribution = _distribution(distribution)
    c = np.asarray(cos_h, dtype=np.float64)
    mu = np.clip(c, _EPS_COS, 1.0)
    mu2 = mu * mu
    s2 = (1.0 - mu) * (1.0 + mu)
    a2 = alpha * alpha
    if distribution == "ggx":
        denom = s2 + mu2 * a2  # = cos^2 (alpha^2 - 1) + 1, written to avoid cancellation near the peak
        d = a2 / (np.pi * denom * denom)
    else:
        d = np.exp(-s2 / (mu2 * a2)) / (np.pi * a2 * mu2 * mu2)
    return np.where(c > 0.0, d, 0.0)


def tan2_theta(cos_theta) -> np.ndarray:
    """tan^2 of the angle to the normal (float64), with the cosine clamped to [1e-9, 1] (finite at the horizon)."""
    mu = np.clip(np.asarray(cos_theta, dtype=np.float64), _EPS_COS, 1.0)
    return (1.0 - mu) * (1.0 + mu) / (mu * mu)


def ggx_lambda_of_tan2(tan2, alpha2) -> np.ndarray:
    """GGX Smith Lambda (dimensionless) from :func:`tan2_theta` and alpha^2 (a scalar, or an array that
    broadcasts against ``tan2``, e.g. one per lobe), for callers that reuse tan^2 over many lobes."""
    x = np.multiply(alpha2, tan2, out=np.empty(np.broadcast_shapes(np.shape(alpha2), np.shape(tan2))))
    # 0.5 x / (1 + sqrt(1 + x)) = (sqrt(1 + x) - 1) / 2 without cancellation; in place, in that order of
    # operations, because the (pairs x lobes) arrays of the validation's references are large.
    root = np.add(x, 1.0, out=np.empty_like(x))  # out=: a 0-d array stays an array, for the in-place steps
    np.sqrt(root, out=root)
    root += 1.0
    x *= 0.5
    x /= root
    return x


def smith_lambda(cos_theta, alpha, distribution: str = "ggx"):
    """Smith's Lambda(w) (dimensionless) for a direction at ``cos_theta`` to the normal; inf at the horizon."""
    alpha = _check_alpha(alpha)
    distribution = _distribution(distribution)
    c = np.asarray(cos_theta, dtype=np.float64)
    tan2 = tan2_theta(c)
    if distribution == "ggx":
        lam = ggx_lambda_of_tan2(tan2, alpha * alpha)
    else:
        a = 1.0 / (alpha * np.sqrt(np.maximum(tan2, 1e-300)))
        lam = np.maximum(0.5 * (np.exp(-a * a) / (a * np.sqrt(np.pi)) - erfc(a)), 0.0)
    return np.where(c > 0.0, lam, np.inf)


def smith_g1(cos_theta, alpha, distribution: str = "ggx"):
    """Smith masking G1(w) = 1 / (1 + Lambda(w)) in [0, 1]; 0 at or below the horizon."""
    return 1.0 / (1.0 + smith_lambda(cos_theta, alpha, distribution))


def smith_g2(cos_i, cos_o, alpha, distribution: str = "ggx"):
    """Height-correlated Smith masking-shadowing G2 = 1 / (1 + Lambda(wi) + Lambda(wo)) in [0, 1]."""
    return 1.0 / (1.0 + smith_lambda(cos_i, alpha, distribution) + smith_lambda(cos_o, alpha, distribution))


# Charlie sheen (Estevez & Kulla 2017): coefficients of the fitted log-Lambda at r = 0 and r = 1.
_SHEEN_FIT_R0 = np.array([25.3245, 3.32435, 0.16801, -1.27393, -4.85967])
_SHEEN_FIT_R1 = np.array([21.5473, 3.82987, 0.19823, -1.97760, -4.32054])


def _sheen_alpha(roughness) -> float:
    r = _scalar(roughness, "roughness", lo=0.0, hi=1.0, lo_open=True)
    return r * r


def sheen_d(cos_h, roughness):
    """Charlie sheen distribution D(h) = (2 + 1/a) sin(theta_h)^(1/a) / (2 pi) in 1/sr, ``a = roughness**2``.

    ``roughness`` in (0, 1] follows glTF's KHR_materials_sheen; D is 0 for ``cos_h <= 0``.
    """
    a = _sheen_alpha(roughness)
    c = np.asarray(cos_h, dtype=np.float64)
    s2 = np.clip((1.0 - c) * (1.0 + c), 0.0, 1.0)
    d = (2.0 + 1.0 / a) * s2 ** (0.5 / a) / (2.0 * np.pi)
    return np.where(c > 0.0, d, 0.0)


def sheen_lambda(cos_theta, roughness):
    """Estevez & Kulla's fitted Lambda of the Charlie sheen (dimensionless), without terminator softening."""
    a = _sheen_alpha(roughness)
    t = (1.0 - a) ** 2
    p = (1.0 - t) * _SHEEN_FIT_R1 + t * _SHEEN_FIT_R0
    c = np.asarray(cos_theta, dtype=np.float64)
    mu = np.clip(c, 0.0, 1.0)

    def log_l(x):
        return p[0] / (1.0 + p[1] * x ** p[2]) + p[3] * x + p[4]

    # The fit is made for mu < 0.5 and mirrored about 0.5 above it so that Lambda(1) stays small.
    lam = np.where(mu < 0.5, np.exp(log_l(mu)), np.exp(2.0 * log_l(0.5) - log_l(1.0 - mu)))
    return np.where(c > 0.0, lam, np.inf)


# --------------------------------------------------------------------------------------------------
# Lobes


@runtime_checkable
class Lobe(Protocol):
    """Anything with ``evaluate(wi, wo) -> (N, 3)`` BRDF values in 1/sr, local frame, +z normal."""

    def evaluate(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray: ...


class _LobeOps:
    """``a + b`` builds a :class:`Sum`."""

    def __add__(self, other):
        if not hasattr(other, "evaluate"):
            return NotImplemented
        left = self.lobes if isinstance(self, Sum) else (self,)
        right = other.lobes if isinstance(other, Sum) else (other,)
        return Sum(left + right)

    def __radd__(self, other):
        if other == 0:  # lets sum([...]) work
            return self
        return NotImplemented


def _cosine_factor(grid: Grid, shadowing) -> np.ndarray:
    """``shadowing(cos_i, cos_o) / (4 cos_i cos_o)`` per MERL cell, shape (90, 90, 180); 0 below the horizon."""
    ci, co = grid.wi[:, 2], grid.wo[:, 2]
    valid = (ci > 0.0) & (co > 0.0)
    g = np.where(valid, shadowing(ci, co) / (4.0 * np.maximum(ci * co, 1e-300)), 0.0)
    return g.reshape(SHAPE)


def _geometry(wi, wo):
    """cos_i, cos_o, cos_h (half vector to normal), cos_d (wi to half vector), above-horizon mask."""
    wi = _directions(wi, "wi")
    wo = _directions(wo, "wo")
    if wi.shape != wo.shape:
        raise ValueError(f"wi and wo must have the same shape, got {wi.shape} and {wo.shape}")
    ci = wi[:, 2]
    co = wo[:, 2]
    dot = np.einsum("ij,ij->i", wi, wo)
    # For unit vectors |wi + wo| = sqrt(2 + 2 wi.wo), and wi.h = |wi + wo| / 2: no (N, 3) half vector needed.
    length = np.sqrt(np.maximum(2.0 + 2.0 * dot, 0.0))
    valid = (ci > 0.0) & (co > 0.0)
    safe = np.where(length > 0.0, length, 1.0)
    cos_h = np.where(valid, (ci + co) / safe, 0.0)
    cos_d = np.clip(0.5 * length, 0.0, 1.0)
    return ci, co, np.clip(cos_h, 0.0, 1.0), cos_d, valid


@dataclass(frozen=True)
class Lambertian(_LobeOps):
    """Ideal diffuse lobe ``albedo_rgb / pi`` in 1/sr; ``albedo_rgb`` in [0, 1] (scalar or RGB)."""

    albedo_rgb: tuple = (0.8, 0.8, 0.8)

    def __post_init__(self):
        object.__setattr__(self, "albedo_rgb", _rgb(self.albedo_rgb, "albedo_rgb", lo=0.0, hi=1.0))

    def evaluate(self, wi, wo) -> np.ndarray:
        """BRDF (N, 3) in 1/sr for unit directions (N, 3), local frame; 0 below the horizon."""
        wi = _directions(wi, "wi")
        wo = _directions(wo, "wo")
        valid = (wi[:, 2] > 0.0) & (wo[:, 2] > 0.0)
        return valid[:, None] * (np.array(self.albedo_rgb) / np.pi)


@dataclass(frozen=True)
class Microfacet(_LobeOps):
    """Cook-Torrance specular lobe ``tint * F(wi.h) D(h) G2(wi, wo) / (4 cos_i cos_o)`` in 1/sr.

    ``distribution`` is ``"ggx"`` or ``"beckmann"``; ``alpha`` (> 0) is the width (Blender: roughness^2);
    ``fresnel`` is a :class:`Dielectric`, :class:`Conductor`, :class:`Constant` or :class:`Schlick`;
    ``tint_rgb`` in [0, 1] scales the lobe. G2 is height-correlated Smith. Single scattering only, so
    energy is lost at high alpha: with F = 1 the normal-incidence albedo of GGX is about 0.95 at
    alpha = 0.2, 0.69 at alpha = 0.5 and exactly 1 - ln 2 = 0.31 at alpha = 1 (Beckmann: 1.0, 0.94, 0.46).
    """

    distribution: str
    alpha: float
    fresnel: Dielectric | Conductor | Constant | Schlick = field(default_factory=Constant)
    tint_rgb: tuple = (1.0, 1.0, 1.0)

    def __post_init__(self):
        object.__setattr__(self, "distribution", _distribution(self.distribution))
        object.__setattr__(self, "alpha", _check_alpha(self.alpha))
        if not callable(self.fresnel):
            raise TypeError(f"fresnel must be a Fresnel term such as Dielectric(1.5), got {self.fresnel!r}")
        object.__setattr__(self, "tint_rgb", _rgb(self.tint_rgb, "tint_rgb", lo=0.0, hi=1.0))

    def evaluate(self, wi, wo) -> np.ndarray:
        """BRDF (N, 3) in 1/sr for unit directions (N, 3), local frame; 0 below the horizon."""
        ci, co, cos_h, cos_d, valid = _geometry(wi, wo)
        d = microfacet_d(cos_h, self.alpha, self.distribution)
        g = smith_g2(ci, co, self.alpha, self.distribution)
        scalar = np.where(valid, d * g / (4.0 * np.maximum(ci * co, 1e-300)), 0.0)
        return scalar[:, None] * self.fresnel(cos_d) * np.array(self.tint_rgb)

    def _tabulate_merl(self, grid: Grid) -> np.ndarray:
        # On the MERL grid D depends on theta_h alone and F on theta_d alone: evaluating them on the 90
        # distinct angles instead of 1.46M cells makes tabulation several times faster (conductor F).
        th, td, _ = cell_angles()
        d = microfacet_d(np.cos(th), self.alpha, self.distribution)
        f = self.fresnel(np.cos(td)) * np.array(self.tint_rgb)
        g = _cosine_factor(grid, lambda ci, co: smith_g2(ci, co, self.alpha, self.distribution))
        return (g[..., None] * d[:, None, None, None] * f[None, :, None, :]).reshape(-1, 3)


@dataclass(frozen=True)
class Sheen(_LobeOps):
    """Charlie sheen (Estevez & Kulla 2017): ``color * D(h) / ((1 + L(wi) + L(wo)) 4 cos_i cos_o)`` in 1/sr.

    ``color_rgb`` in [0, 1]; ``roughness`` in (0, 1] with ``a = roughness^2`` in D, as in glTF's
    KHR_materials_sheen. The fitted Lambda is used without the paper's terminator softening (which is a
    shading-normal fix irrelevant to a flat BRDF table). Reflection peaks at grazing angles, as for cloth.
    """

    color_rgb: tuple = (1.0, 1.0, 1.0)
    roughness: float = 0.5

    def __post_init__(self):
        object.__setattr__(self, "color_rgb", _rgb(self.color_rgb, "color_rgb", lo=0.0, hi=1.0))
        object.__setattr__(self, "roughness", _scalar(self.roughness, "roughness", lo=0.0, hi=1.0, lo_open=True))

    def evaluate(self, wi, wo) -> np.ndarray:
        """BRDF (N, 3) in 1/sr for unit directions (N, 3), local frame; 0 below the horizon."""
        ci, co, cos_h, _, valid = _geometry(wi, wo)
        d = sheen_d(cos_h, self.roughness)
        g = 1.0 / (1.0 + sheen_lambda(ci, self.roughness) + sheen_lambda(co, self.roughness))
        scalar = np.where(valid, d * g / (4.0 * np.maximum(ci * co, 1e-300)), 0.0)
        return scalar[:, None] * np.array(self.color_rgb)

    def _tabulate_merl(self, grid: Grid) -> np.ndarray:
        th, _, _ = cell_angles()
        d = sheen_d(np.cos(th), self.roughness)
        r = self.roughness
        g = _cosine_factor(grid, lambda ci, co: 1.0 / (1.0 + sheen_lambda(ci, r) + sheen_lambda(co, r)))
        return (g[..., None] * d[:, None, None, None] * np.array(self.color_rgb)).reshape(-1, 3)


@dataclass(frozen=True)
class Sum(_LobeOps):
    """The sum of lobes (a tuple of objects with ``evaluate``). Energy is not renormalised: see :class:`Coated`."""

    lobes: tuple

    def __post_init__(self):
        lobes = tuple(self.lobes)
        if not lobes:
            raise ValueError("lobes must contain at least one lobe")
        for i, lobe in enumerate(lobes):
            if not hasattr(lobe, "evaluate"):
                raise TypeError(f"lobes[{i}] has no evaluate(wi, wo): {lobe!r}")
        object.__setattr__(self, "lobes", lobes)

    def evaluate(self, wi, wo) -> np.ndarray:
        """Sum of the lobes' BRDFs (N, 3) in 1/sr for unit directions (N, 3), local frame."""
        out = np.asarray(self.lobes[0].evaluate(wi, wo), dtype=np.float64).copy()
        for lobe in self.lobes[1:]:
            out += lobe.evaluate(wi, wo)
        return out


# Cosines at which a coat's directional albedo is tabulated: dense near the horizon, where it changes fast.
_COAT_MU = np.sin(np.linspace(0.0, np.pi / 2, 65)[1:]) ** 1.5


_COAT_TABLES: dict[Microfacet, np.ndarray] = {}
_COAT_TABLES_KEPT = 256


def coat_albedo_table(coat: Microfacet) -> np.ndarray:
    """Directional albedo (len(_COAT_MU), 3), dimensionless, of ``coat`` at the cosines ``_COAT_MU``.

    Computed once per coat and process (about 0.07 s) and kept, read-only; see
    :func:`remember_coat_albedo_tables` for tables computed elsewhere.
    """
    table = _COAT_TABLES.get(coat)
    if table is None:
        mu = _COAT_MU
        wo = np.stack([np.sqrt(1.0 - mu * mu), np.zeros_like(mu), mu], axis=1)
        table = _keep_coat_albedo_table(coat, np.stack([directional_albedo(coat, w, n_samples=64 * 64) for w in wo]))
    return table


def remember_coat_albedo_tables(tables) -> None:
    """Keep ``tables`` ({coat: table}), each as :func:`coat_albedo_table` computes it (e.g. in another process)."""
    for coat, table in dict(tables).items():
        _keep_coat_albedo_table(coat, table)


def _keep_coat_albedo_table(coat, table) -> np.ndarray:
    """``table`` checked, kept read-only for ``coat`` (the oldest of :data:`_COAT_TABLES_KEPT` dropped) and returned."""
    table = np.array(table, dtype=np.float64)
    if not isinstance(coat, Microfacet) or table.shape != (len(_COAT_MU), 3) or not np.all(np.isfinite(table)):
        raise ValueError(f"a coat albedo table must be a Microfacet's ({len(_COAT_MU)}, 3) finite values, "
                         f"got {type(coat).__name__} and {table.shape}")
    table.flags.writeable = False
    while coat not in _COAT_TABLES and len(_COAT_TABLES) >= _COAT_TABLES_KEPT:
        try:  # another thread may drop or add one meanwhile: dropping any old one is enough
            _COAT_TABLES.pop(next(iter(_COAT_TABLES)), None)
        except (StopIteration, RuntimeError):
            break
    _COAT_TABLES[coat] = table
    return table


def has_coat_albedo_table(coat: Microfacet) -> bool:
    """Whether :func:`coat_albedo_table` of ``coat`` is kept already (costs nothing)."""
    return coat in _COAT_TABLES


@dataclass(frozen=True)
class Coated(_LobeOps):
    """A base lobe under a specular coat, energy-conserving by albedo coupling (Kelemen & Szirmay-Kalos 2001).

    ``f = f_coat + (1 - E(cos_i)) (1 - E(cos_o)) f_base``, where E(cos) is the coat's directional albedo
    (tabulated once per coat). Then for every view the total albedo is <= E + (1 - E) A_base <= 1 whenever
    the base's albedo A_base <= 1, and the product form keeps reciprocity. Refraction of the base lobe
    by the coat is not modelled. ``coat`` defaults to a GGX dielectric (ior 1.5, alpha 0.01).
    """

    base: object
    coat: Microfacet = field(default_factory=lambda: Microfacet("ggx", 0.01, Dielectric(1.5)))

    def __post_init__(self):
        if not hasattr(self.base, "evaluate"):
            raise TypeError(f"base must have evaluate(wi, wo), got {self.base!r}")
        if not isinstance(self.coat, Microfacet):
            raise TypeError(f"coat must be a Microfacet lobe, got {self.coat!r}")

    def coat_albedo(self, cos_theta) -> np.ndarray:
        """The coat's directional albedo E (..., 3), dimensionless, at cosines ``cos_theta`` (...)."""
        table = coat_albedo_table(self.coat)
        c = np.clip(np.asarray(cos_theta, dtype=np.float64), 0.0, 1.0)
        if np.all(table == table[:, :1]):  # grey coat (dielectric): one interpolation instead of three
            e = np.repeat(np.interp(c, _COAT_MU, table[:, 0])[..., None], 3, axis=-1)
        else:
            e = np.stack([np.interp(c, _COAT_MU, table[:, ch]) for ch in range(3)], axis=-1)
        return np.clip(e, 0.0, 1.0)

    def base_weight(self, wi, wo) -> np.ndarray:
        """Attenuation (N, 3) of the base lobe, ``(1 - E(cos_i)) (1 - E(cos_o))``, dimensionless."""
        wi = _directions(wi, "wi")
        wo = _directions(wo, "wo")
        return (1.0 - self.coat_albedo(wi[:, 2])) * (1.0 - self.coat_albedo(wo[:, 2]))

    def evaluate(self, wi, wo) -> np.ndarray:
        """BRDF (N, 3) in 1/sr for unit directions (N, 3), local frame; 0 below the horizon."""
        return self.coat.evaluate(wi, wo) + self.base_weight(wi, wo) * self.base.evaluate(wi, wo)


def plastic(albedo_rgb, alpha: float, ior: float = 1.5, distribution: str = "ggx") -> Coated:
    """A plastic: Lambertian ``albedo_rgb`` under a dielectric microfacet coat of width ``alpha`` and ``ior``."""
    return Coated(Lambertian(albedo_rgb), Microfacet(distribution, alpha, Dielectric(ior)))


# --------------------------------------------------------------------------------------------------
# Tabulation on the MERL grid


def _evaluator(brdf):
    if hasattr(brdf, "evaluate"):
        return brdf.evaluate
    if callable(brdf):
        return brdf
    raise TypeError(f"brdf must have evaluate(wi, wo) or be callable, got {brdf!r}")


def _tabulate_flat(brdf, grid: Grid) -> np.ndarray:
    """(N_CELLS, 3) values of ``brdf`` on ``grid``, via separable fast paths where the grid is MERL's."""
    if grid is merl_grid():
        if isinstance(brdf, Sum):
            out = np.array(_tabulate_flat(brdf.lobes[0], grid), dtype=np.float64)
            for lobe in brdf.lobes[1:]:
                out += _tabulate_flat(lobe, grid)
            return out
        if isinstance(brdf, Coated):
            return _tabulate_flat(brdf.coat, grid) + brdf.base_weight(grid.wi, grid.wo) * _tabulate_flat(
                brdf.base, grid
            )
        if isinstance(brdf, (Microfacet, Sheen)):
            return brdf._tabulate_merl(grid)
    return _evaluator(brdf)(grid.wi, grid.wo)


def tabulate(brdf, grid: Grid | None = None) -> np.ndarray:
    """The lobe ``brdf`` at every MERL cell (grid.cell_angles): float64 array (90, 90, 180, 3), linear RGB in 1/sr.

    ``brdf`` has ``evaluate(wi, wo)`` or is a callable ``f(wi, wo) -> (N, 3)``. ``grid`` defaults to
    :func:`core.brdf.grid.merl_grid` (any :class:`core.brdf.grid.Grid` in MERL cell order works; the separable fast paths
    are used only for the cached MERL grid). Cells where either direction is at or below the horizon are 0.
    """
    grid = merl_grid() if grid is None else grid
    values = np.asarray(_tabulate_flat(brdf, grid), dtype=np.float64)
    if values.shape != (grid.wi.shape[0], 3):
        raise ValueError(f"brdf returned shape {values.shape}, expected {(grid.wi.shape[0], 3)}")
    below = (grid.wi[:, 2] <= 0.0) | (grid.wo[:, 2] <= 0.0)
    values = np.where(below[:, None], 0.0, values)
    return values.reshape(SHAPE + (3,))


# --------------------------------------------------------------------------------------------------
# Directional albedo by deterministic quadrature


def _unit_square(n_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Midpoints of an n x n grid on [0, 1)^2 with n^2 >= n_samples: a deterministic stratified sample."""
    n = max(int(np.ceil(np.sqrt(n_samples))), 2)
    u = (np.arange(n) + 0.5) / n
    u1, u2 = np.meshgrid(u, u, indexing="ij")
    return u1.reshape(-1), u2.reshape(-1)


def _unit_square_tail(n_samples: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Like :func:`_unit_square` but with u1 = 1 - (1 - v)^2 and its Jacobian du1/dv as a weight.

    GGX's heavy tail (a fraction ~alpha^2 of facets steeper than 45 degrees) sits at u1 -> 1 in the
    samplers; midpoints uniform in u1 miss it for small alpha, while uniform v resolves it.
    """
    v, u2 = _unit_square(n_samples)
    return 1.0 - (1.0 - v) ** 2, u2, 2.0 * (1.0 - v)


def _rule_product(wo: np.ndarray, n_samples: int):
    """Gauss-Legendre in cos(theta_i) times the trapezoid rule in phi_i (spectral for periodic integrands)."""
    n_mu = max(int(np.sqrt(n_samples / 2)), 8)
    n_phi = 2 * n_mu
    x, w = np.polynomial.legendre.leggauss(n_mu)
    mu, w_mu = 0.5 * (x + 1.0), 0.5 * w
    phi = (np.arange(n_phi) + 0.5) * (2.0 * np.pi / n_phi)
    MU, PHI = (a.reshape(-1) for a in np.meshgrid(mu, phi, indexing="ij"))
    s = np.sqrt(1.0 - MU * MU)
    wi = np.stack([s * np.cos(PHI), s * np.sin(PHI), MU], axis=1)
    weights = np.repeat(w_mu, n_phi) * (2.0 * np.pi / n_phi)
    return wi, weights


def _rule_cosine(wo: np.ndarray, n_samples: int):
    """Cosine-weighted hemisphere (Malley), pdf cos(theta)/pi: exact for a Lambertian lobe."""
    u1, u2 = _unit_square(n_samples)
    r = np.sqrt(u1)
    phi = 2.0 * np.pi * u2
    mu = np.sqrt(1.0 - u1)
    wi = np.stack([r * np.cos(phi), r * np.sin(phi), mu], axis=1)
    return wi, np.pi / (mu * u1.size)


def _frame(wo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation to bring the azimuth of ``wo`` to phi = 0 and back (isotropy lets samplers assume it)."""
    phi = np.arctan2(wo[1], wo[0])
    c, s = np.cos(phi), np.sin(phi)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rot, rot.T @ wo


def _reflect(wo: np.ndarray, h: np.ndarray) -> np.ndarray:
    return 2.0 * (h @ wo)[:, None] * h - wo


def _rule_ggx_vndf(wo: np.ndarray, n_samples: int, alpha: float):
    """GGX visible-normal sampling (Heitz 2018) on a stratified grid; weights are 1 / (M pdf(wi))."""
    rot, v = _frame(wo)
    u1, u2, jac = _unit_square_tail(n_samples)
    vh = np.array([alpha * v[0], alpha * v[1], v[2]])
    vh /= np.linalg.norm(vh)
    lensq = vh[0] * vh[0] + vh[1] * vh[1]
    if lensq > 1e-24:
        t1_axis = np.array([-vh[1], vh[0], 0.0]) / np.sqrt(lensq)
    else:  # normal incidence: any tangent will do
        t1_axis = np.array([1.0, 0.0, 0.0])
    t2_axis = np.cross(vh, t1_axis)
    r = np.sqrt(u1)
    phi = 2.0 * np.pi * u2
    t1 = r * np.cos(phi)
    t2 = r * np.sin(phi)
    s = 0.5 * (1.0 + vh[2])
    t2 = (1.0 - s) * np.sqrt(np.maximum(1.0 - t1 * t1, 0.0)) + s * t2
    t3 = np.sqrt(np.maximum(1.0 - t1 * t1 - t2 * t2, 0.0))
    nh = t1[:, None] * t1_axis + t2[:, None] * t2_axis + t3[:, None] * vh
    h = np.stack([alpha * nh[:, 0], alpha * nh[:, 1], np.maximum(nh[:, 2], 1e-12)], axis=1)
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    wi = _reflect(v, h)
    # pdf(wi) = D_v(h) / (4 v.h) with D_v(h) = G1(v) max(0, v.h) D(h) / cos_v.
    pdf = smith_g1(v[2], alpha, "ggx") * microfacet_d(h[:, 2], alpha, "ggx") / (4.0 * v[2])
    ok = (wi[:, 2] > 0.0) & (pdf > 0.0)
    weights = np.where(ok, jac / (np.where(ok, pdf, 1.0) * u1.size), 0.0)
    return wi @ rot.T, weights


def _rule_ndf(wo: np.ndarray, n_samples: int, alpha: float, distribution: str):
    """Sampling of D(h) cos(theta_h) on a stratified grid, reflected about h; weights are 1 / (M pdf(wi))."""
    if distribution == "ggx":
        u1, u2, jac = _unit_square_tail(n_samples)
        tan2 = alpha * alpha * u1 / (1.0 - u1)
    else:
        u1, u2 = _unit_square(n_samples)
        jac = 1.0
        tan2 = -alpha * alpha * np.log1p(-u1)
    cos_h = 1.0 / np.sqrt(1.0 + tan2)
    sin_h = np.sqrt(np.maximum(1.0 - cos_h * cos_h, 0.0))
    phi = 2.0 * np.pi * u2
    h = np.stack([sin_h * np.cos(phi), sin_h * np.sin(phi), cos_h], axis=1)
    wi = _reflect(wo, h)
    ho = h @ wo
    pdf = microfacet_d(cos_h, alpha, distribution) * cos_h / (4.0 * np.maximum(np.abs(ho), 1e-300))
    ok = (wi[:, 2] > 0.0) & (ho > 0.0) & (pdf > 0.0)
    weights = np.where(ok, jac / (np.where(ok, pdf, 1.0) * u1.size), 0.0)
    return wi, weights


def _albedo_terms(brdf):
    """Split ``brdf`` into (evaluate, rule) pairs whose integrals sum to its albedo (the integral is linear)."""
    if isinstance(brdf, Sum):
        return [term for lobe in brdf.lobes for term in _albedo_terms(lobe)]
    if isinstance(brdf, Coated):
        coat_terms = _albedo_terms(brdf.coat)
        base_terms = [
            ((lambda wi, wo, f=f: brdf.base_weight(wi, wo) * f(wi, wo)), rule) for f, rule in _albedo_terms(brdf.base)
        ]
        return coat_terms + base_terms
    if isinstance(brdf, Lambertian):
        return [(brdf.evaluate, _rule_cosine)]
    if isinstance(brdf, Microfacet):
        a, dist = brdf.alpha, brdf.distribution
        if dist == "ggx":
            return [(brdf.evaluate, lambda wo, n: _rule_ggx_vndf(wo, n, a))]
        return [(brdf.evaluate, lambda wo, n: _rule_ndf(wo, n, a, dist))]
    # Sheen and unknown lobes are broad (or of unknown shape): use the product rule.
    return [(_evaluator(brdf), _rule_product)]


def directional_albedo(brdf, wo, n_samples: int = 128 * 128) -> np.ndarray:
    """Directional albedo ``int f(wi, wo) cos(theta_i) d omega_i`` over the upper hemisphere, RGB (3,).

    ``wo`` is one outgoing direction (3,) in the local frame (+z normal; normalised here). The result is
    dimensionless (a reflectance; <= 1 for an energy-conserving BRDF) and 0 for ``wo`` below the horizon.
    The quadrature is deterministic, about ``n_samples`` points per lobe: cosine-weighted for Lambertian,
    GGX visible normals or Beckmann D cos(theta_h) for microfacet lobes (so alpha ~ 0.01 still works), and
    Gauss-Legendre x trapezoid in (cos theta_i, phi_i) for sheen and unknown lobes.
    """
    if int(n_samples) < 4:
        raise ValueError(f"n_samples must be >= 4, got {n_samples!r}")
    w = np.asarray(wo, dtype=np.float64).reshape(-1)
    if w.shape != (3,):
        raise ValueError(f"wo must be a single direction of shape (3,), got {np.shape(wo)}")
    norm = np.linalg.norm(w)
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f"wo must be a finite non-zero vector, got {wo!r}")
    w = w / norm
    if w[2] <= 0.0:
        return np.zeros(3)
    total = np.zeros(3)
    for evaluate, rule in _albedo_terms(brdf):
        wi, weights = rule(w, int(n_samples))
        keep = weights > 0.0
        wi, weights = wi[keep], weights[keep]
        f = np.asarray(evaluate(wi, np.broadcast_to(w, wi.shape)), dtype=np.float64)
        total += (weights * wi[:, 2]) @ f
    return total
