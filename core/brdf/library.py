"""A deterministic procedural library of about 100 isotropic analytic materials spanning the MERL families.

The MERL database (Matusik et al. 2003) groups its 100 measured materials into metals, plastics,
phenolics, acrylics, paints, metallic paints, fabrics, rubbers and ceramics. This module generates
analytic stand-ins for each family from the lobes of :mod:`core.brdf.analytic`, with physically plausible
parameters (diffuse albedo <= 0.9, a roughness range per family) drawn from a seeded
``np.random.default_rng``. It lets the project build and demonstrate a principal-component space
with no download: the space is *not* the paper's (which is learned from measured BRDFs), only a
stand-in with the same machinery.

Every material's lobe is a pure function of its ``params`` (see :func:`make_brdf`), which are plain
JSON-able values rounded to four significant digits before the lobe is built, so that a preset written
from ``params`` rebuilds the identical lobe.

Pure numpy; never imports bpy.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..forked import forked_call, worker_count
from . import analytic as A
from .grid import N_CELLS, N_PHI_D, N_THETA_D, cell_angles, merl_grid

__all__ = [
    "FAMILIES",
    "FAMILY_COUNTS",
    "PALETTE",
    "LibraryMaterial",
    "evaluate_at_cells",
    "make_brdf",
    "procedural_library",
    "tabulate_coats",
]

FAMILIES = (
    "metal",
    "plastic",
    "phenolic",
    "acrylic",
    "paint",
    "metallic-paint",
    "fabric",
    "rubber",
    "ceramic",
)

# Default number of materials per family (100 in all). Metals are six named conductors times three
# finishes; the other families get one material per palette colour drawn.
FAMILY_COUNTS = {
    "metal": 18,
    "plastic": 12,
    "phenolic": 10,
    "acrylic": 8,
    "paint": 12,
    "metallic-paint": 10,
    "fabric": 12,
    "rubber": 8,
    "ceramic": 10,
}

# Named base colours as linear-RGB reflectances (roughly the linearised sRGB of the colour name).
# Every channel is <= 0.85, so scaled albedos stay below the ~0.9 of the brightest real diffusers.
PALETTE: dict[str, tuple[float, float, float]] = {
    "red": (0.70, 0.05, 0.04),
    "orange": (0.80, 0.25, 0.03),
    "yellow": (0.80, 0.62, 0.05),
    "green": (0.08, 0.45, 0.10),
    "teal": (0.03, 0.35, 0.33),
    "blue": (0.04, 0.12, 0.65),
    "purple": (0.30, 0.06, 0.50),
    "pink": (0.80, 0.30, 0.42),
    "brown": (0.25, 0.10, 0.04),
    "beige": (0.65, 0.52, 0.35),
    "white": (0.85, 0.85, 0.83),
    "grey": (0.30, 0.30, 0.30),
    "black": (0.03, 0.03, 0.03),
    "navy": (0.01, 0.03, 0.18),
    "olive": (0.22, 0.25, 0.04),
    "maroon": (0.25, 0.02, 0.03),
}
_CHROMATIC = tuple(c for c in PALETTE if c not in ("white", "grey", "black"))

# Coat widths and indices are drawn from these ladders rather than continuously: a Coated lobe tabulates
# its coat's directional albedo once per distinct coat (about 0.3 s each, cached in analytic), so shared
# coats make building the library several times faster at no cost in plausibility.
_COAT_ALPHAS = (0.003, 0.005, 0.008, 0.012, 0.02, 0.03, 0.05, 0.08, 0.12, 0.18, 0.25, 0.35, 0.5)
_COAT_IORS = (1.45, 1.5, 1.55)

METAL_FINISHES = ("polished", "brushed", "rough")
_METAL_ORDER = ("gold", "silver", "copper", "aluminium", "chromium", "nickel")


@dataclass(frozen=True)
class LibraryMaterial:
    """One procedural material: a unique human-readable ``name`` (e.g. ``"red-plastic-glossy"``), its
    ``family`` (one of :data:`FAMILIES`), the analytic lobe ``brdf`` (``evaluate(wi, wo) -> (N, 3)`` in
    1/sr) and the JSON-able ``params`` it was built from (``make_brdf(family, params) == brdf``)."""

    name: str
    family: str
    brdf: object
    params: dict


# --------------------------------------------------------------------------------------------------
# Lobes from parameters


def _coat(params: dict) -> A.Microfacet:
    tint = params.get("coat_tint", 1.0)
    return A.Microfacet(
        params.get("coat_distribution", "ggx"), params["coat_alpha"], A.Dielectric(params["coat_ior"]), (tint,) * 3
    )


def make_brdf(family: str, params: dict):
    """The analytic lobe of a material of ``family`` (see :data:`FAMILIES`) from its ``params`` dict.

    Colours are linear-RGB triples in [0, 1], widths ``alpha`` are microfacet widths (dimensionless),
    indices of refraction are relative. Keys per family (as written by :func:`procedural_library`):

    - metal: ``metal`` (a key of :data:`core.brdf.analytic.METALS`), ``distribution``, ``alpha``.
    - plastic, phenolic, acrylic, paint, rubber, ceramic: ``albedo_rgb`` under a dielectric coat
      ``coat_alpha``, ``coat_ior``, optional ``coat_tint`` (weakens the coat) and ``coat_distribution``.
    - metallic-paint: ``albedo_rgb`` plus a conductor flake lobe (``flake_metal``, ``flake_alpha``,
      ``flake_tint_rgb``) under the coat.
    - fabric: Lambertian ``albedo_rgb`` plus Charlie sheen ``sheen_rgb`` of ``sheen_roughness``.
    """
    if family == "metal":
        return A.Microfacet(params["distribution"], params["alpha"], A.Conductor.metal(params["metal"]))
    if family in ("plastic", "phenolic", "acrylic", "paint", "rubber", "ceramic"):
        return A.Coated(A.Lambertian(params["albedo_rgb"]), _coat(params))
    if family == "metallic-paint":
        flake = A.Microfacet("ggx", params["flake_alpha"], A.Conductor.metal(params["flake_metal"]),
                             params["flake_tint_rgb"])
        return A.Coated(A.Lambertian(params["albedo_rgb"]) + flake, _coat(params))
    if family == "fabric":
        return A.Lambertian(params["albedo_rgb"]) + A.Sheen(params["sheen_rgb"], params["sheen_roughness"])
    raise ValueError(f"family must be one of {FAMILIES}, got {family!r}")


# --------------------------------------------------------------------------------------------------
# Generation


def _r(x) -> float:
    """A plain float rounded to 4 significant digits: exact in JSON and in the lobe built from it."""
    return float(f"{float(x):.4g}")


def _rgb(values) -> list[float]:
    return [_r(v) for v in np.clip(values, 0.0, 0.9)]


def _jitter(rng: np.random.Generator, colour, spread: float = 0.08) -> np.ndarray:
    """The palette colour with a small multiplicative per-channel jitter, so two "reds" differ."""
    return np.asarray(colour) * rng.uniform(1.0 - spread, 1.0 + spread, size=3)


def _ladder(rng: np.random.Generator, values, lo: float, hi: float) -> float:
    choices = [v for v in values if lo <= v <= hi]
    return float(choices[rng.integers(len(choices))])


def _colours(rng: np.random.Generator, names, n: int, first: str | None = None) -> list[str]:
    """``n`` colour names drawn without replacement from ``names`` (cycled if n is larger), ``first`` leading."""
    order = [names[i] for i in rng.permutation(len(names))]
    if first is not None:
        order.remove(first)
        order.insert(0, first)
    return [order[i % len(order)] for i in range(n)]


def _metals(rng, n):
    # Metal-major order (gold-polished, gold-brushed, gold-rough, silver-...); a smaller n takes an even
    # spread of it, so every finish and most metals stay represented.
    combos = [(m, f) for m in _METAL_ORDER for f in METAL_FINISHES]
    if n >= len(combos):  # beyond 18 the combinations repeat, with fresh roughness (gold-polished-2, ...)
        picks = [combos[i % len(combos)] for i in range(n)]
    else:
        picks = [combos[i] for i in np.linspace(0, len(combos) - 1, n).round().astype(int)]
    out = []
    for metal, finish in picks:
        # Draw all three alphas so a finish's value does not depend on which other finishes were picked.
        polished, brushed, rough = rng.uniform(0.004, 0.015), rng.uniform(0.05, 0.12), rng.uniform(0.2, 0.4)
        alpha = {"polished": polished, "brushed": brushed, "rough": rough}[finish]
        # Brushed metals use Beckmann: its lighter tail is closer to the measured satin metals than GGX's.
        dist = "beckmann" if finish == "brushed" else "ggx"
        out.append((f"{metal}-{finish}", {"metal": metal, "distribution": dist, "alpha": _r(alpha)}))
    return out


def _plastics(rng, n):
    out = []
    for c in _colours(rng, tuple(PALETTE), n):
        alpha = _ladder(rng, _COAT_ALPHAS, 0.02, 0.25)
        finish = "glossy" if alpha <= 0.05 else "satin" if alpha <= 0.12 else "matte"
        params = {"colour": c, "albedo_rgb": _rgb(_jitter(rng, PALETTE[c])), "coat_alpha": alpha,
                  "coat_ior": _ladder(rng, _COAT_IORS, 1.45, 1.55)}
        out.append((f"{c}-plastic-{finish}", params))
    return out


def _phenolics(rng, n):
    # Phenolic resins are dark, saturated and shiny: a low albedo under a fairly sharp coat.
    out = []
    for c in _colours(rng, (*_CHROMATIC, "black"), n):
        albedo = _jitter(rng, PALETTE[c]) * rng.uniform(0.15, 0.4)
        params = {"colour": c, "albedo_rgb": _rgb(albedo), "coat_alpha": _ladder(rng, _COAT_ALPHAS, 0.012, 0.05),
                  "coat_ior": _ladder(rng, _COAT_IORS, 1.5, 1.55)}
        out.append((f"{c}-phenolic", params))
    return out


def _acrylics(rng, n):
    # Cast acrylic is optically smooth: the narrowest coats of the ladder.
    out = []
    for c in _colours(rng, tuple(PALETTE), n):
        albedo = _jitter(rng, PALETTE[c]) * rng.uniform(0.5, 1.0)
        params = {"colour": c, "albedo_rgb": _rgb(albedo), "coat_alpha": _ladder(rng, _COAT_ALPHAS, 0.003, 0.008),
                  "coat_ior": 1.5}
        out.append((f"{c}-acrylic", params))
    return out


def _paints(rng, n):
    # Paints are mostly diffuse; a broad coat at reduced strength gives the faint sheen of eggshell finishes.
    out = []
    for c in _colours(rng, tuple(PALETTE), n):
        params = {"colour": c, "albedo_rgb": _rgb(_jitter(rng, PALETTE[c]) * rng.uniform(0.85, 1.0)),
                  "coat_alpha": _ladder(rng, _COAT_ALPHAS, 0.18, 0.5), "coat_ior": 1.5,
                  "coat_tint": float(rng.choice([0.25, 0.5]))}
        out.append((f"{c}-paint", params))
    return out


def _metallic_paints(rng, n):
    # A diffuse pigment plus a glossy aluminium/silver flake lobe tinted by the pigment, under a clear coat.
    # Their albedos add: diffuse weight w and flake weight (1 - w) of a colour <= 0.9 keep the base <= 0.9.
    out = []
    for c in _colours(rng, (*_CHROMATIC, "grey", "white"), n):
        colour = _jitter(rng, PALETTE[c])
        w = rng.uniform(0.2, 0.5)
        tint = (1.0 - w) * 0.9 * colour / colour.max()
        params = {"colour": c, "albedo_rgb": _rgb(w * colour), "flake_metal": str(rng.choice(["aluminium", "silver"])),
                  "flake_alpha": _r(rng.uniform(0.15, 0.35)), "flake_tint_rgb": _rgb(tint),
                  "coat_alpha": _ladder(rng, _COAT_ALPHAS, 0.005, 0.02), "coat_ior": 1.5}
        out.append((f"{c}-metallic-paint", params))
    return out


def _fabrics(rng, n):
    # Cloth: diffuse plus Charlie sheen, which grows towards grazing angles (fibres seen side-on).
    # Sheen albedo reaches ~0.92 at grazing for a white sheen, so strength s and diffuse (1 - s) keep
    # the sum below one: 0.9 (1 - s) + 0.92 s < 1.
    out = []
    for c in _colours(rng, tuple(PALETTE), n):
        colour = _jitter(rng, PALETTE[c])
        s = rng.uniform(0.2, 0.5)
        sheen = s * (0.5 * colour + 0.45)  # fibre highlights are paler than the dyed body colour
        params = {"colour": c, "albedo_rgb": _rgb((1.0 - s) * colour), "sheen_rgb": _rgb(sheen),
                  "sheen_roughness": _r(rng.uniform(0.3, 0.9))}
        out.append((f"{c}-fabric", params))
    return out


def _rubbers(rng, n):
    # Rubber: dark diffuse and a broad, weak specular (Beckmann, the rough end of the ladder).
    out = []
    dark = ("black", "grey", "red", "blue", "green", "brown", "yellow", "navy", "orange", "maroon")
    for c in _colours(rng, dark, n, first="black"):
        albedo = _jitter(rng, PALETTE[c]) * rng.uniform(0.2, 0.45)
        params = {"colour": c, "albedo_rgb": _rgb(albedo), "coat_alpha": _ladder(rng, _COAT_ALPHAS, 0.25, 0.5),
                  "coat_ior": 1.5, "coat_distribution": "beckmann"}
        out.append((f"{c}-rubber", params))
    return out


def _ceramics(rng, n):
    # Glazed ceramic: a bright diffuse body (a pale version of the colour) under a sharp glaze.
    out = []
    names = ("white", "beige", "blue", "teal", "green", "yellow", "pink", "red", "orange", "purple", "brown")
    for c in _colours(rng, names, n, first="white"):
        # Mix the colour towards a 0.88 white: glazes over a white body are pale and bright.
        t = 1.0 if c == "white" else rng.uniform(0.45, 0.75)
        pale = t * 0.88 + (1.0 - t) * np.asarray(PALETTE[c])
        params = {"colour": c, "albedo_rgb": _rgb(_jitter(rng, pale, 0.03)),
                  "coat_alpha": _ladder(rng, _COAT_ALPHAS, 0.003, 0.012),
                  "coat_ior": _ladder(rng, _COAT_IORS, 1.5, 1.55)}
        out.append((f"{c}-ceramic", params))
    return out


_GENERATORS: dict[str, Callable] = {
    "metal": _metals,
    "plastic": _plastics,
    "phenolic": _phenolics,
    "acrylic": _acrylics,
    "paint": _paints,
    "metallic-paint": _metallic_paints,
    "fabric": _fabrics,
    "rubber": _rubbers,
    "ceramic": _ceramics,
}


def procedural_library(seed: int = 2016, n_per_family: int | None = None) -> list[LibraryMaterial]:
    """The procedural material library: about 100 materials, grouped by family in :data:`FAMILIES` order.

    ``n_per_family`` (>= 1) overrides the per-family counts of :data:`FAMILY_COUNTS` (e.g. 3 for quick
    tests). Deterministic: the same ``seed`` and ``n_per_family`` give the same list, parameters and
    order bit for bit. Each family draws from its own generator ``default_rng([seed, family index])``,
    so one family's parameters do not depend on how many materials another family has.
    """
    if n_per_family is not None and int(n_per_family) < 1:
        raise ValueError(f"n_per_family must be >= 1 or None, got {n_per_family!r}")
    materials: list[LibraryMaterial] = []
    seen: dict[str, int] = {}
    for k, family in enumerate(FAMILIES):
        rng = np.random.default_rng([int(seed), k])
        n = FAMILY_COUNTS[family] if n_per_family is None else int(n_per_family)
        for name, params in _GENERATORS[family](rng, n):
            # Colours repeat once n exceeds a family's palette: number the repeats (red-fabric-2, ...).
            seen[name] = seen.get(name, 0) + 1
            if seen[name] > 1:
                name = f"{name}-{seen[name]}"
            materials.append(LibraryMaterial(name, family, make_brdf(family, params), params))
    return materials


# --------------------------------------------------------------------------------------------------
# Evaluation at MERL cells


def _coats(brdf) -> list[A.Microfacet]:
    """The coats of the Coated lobes in ``brdf`` (a lobe or a sum of lobes)."""
    if isinstance(brdf, A.Sum):
        return [coat for lobe in brdf.lobes for coat in _coats(lobe)]
    if isinstance(brdf, A.Coated):
        return [brdf.coat, *_coats(brdf.base)]
    return []


def _coat_tables(coats) -> dict:
    return {coat: A.coat_albedo_table(coat) for coat in coats}


def tabulate_coats(materials, workers: int | None = None, meanwhile: Callable[[], object] | None = None):
    """Compute the coat albedo tables (:func:`.analytic.coat_albedo_table`) of ``materials`` that this process
    lacks, in ``workers`` forked processes (None or 0: one per CPU core; 1: here), and keep them here.

    ``meanwhile()``, when given, runs here while the workers compute; its value is returned. The default
    library's 30 coats take 2 s of CPU, all of it before its first cells can be evaluated, and the
    tables are small Python-bound loops that run no faster in threads; in processes they run on
    every core. The same tables either way, each depending on its coat alone (to ~1e-15: another
    process's BLAS sums may round differently; they were equal bit for bit on the reference machine).
    """
    brdfs = [m.brdf if isinstance(m, LibraryMaterial) else m for m in materials]
    missing = list(dict.fromkeys(c for brdf in brdfs for c in _coats(brdf) if not A.has_coat_albedo_table(c)))
    n = worker_count(workers, len(missing)) if missing else 1
    pending = [forked_call(_coat_tables, missing[i::n], fork=n > 1) for i in range(n)] if missing else []
    value = meanwhile() if meanwhile is not None else None
    for later in pending:
        A.remember_coat_albedo_tables(later.result())
    return value


_CHUNK = 1 << 16


class _CellGeometry:
    """What the lobes need at a set of MERL cells (flat indices), computed once for all materials.

    On the MERL grid the half-vector elevation theta_h and difference elevation theta_d of a cell are
    among 90 values each, so D(theta_h) and F(theta_d) are evaluated on those 90 angles and gathered;
    only the shadowing terms, which depend on both directions, are computed per cell. This mirrors the
    separable fast path of analytic.tabulate but for an arbitrary subset of cells.
    """

    def __init__(self, cells: np.ndarray):
        g = merl_grid()
        self.cells = cells
        self.ci = g.wi[cells, 2]
        self.co = g.wo[cells, 2]
        self.valid = (self.ci > 0.0) & (self.co > 0.0)
        self.all_valid = bool(self.valid.all())  # true for the basis cells, which skip grazing angles
        self.i_theta_h = cells // (N_THETA_D * N_PHI_D)
        self.i_theta_d = (cells // N_PHI_D) % N_THETA_D
        self.i_angles = self.i_theta_h * N_THETA_D + self.i_theta_d  # into a (90 * 90) theta_h x theta_d table
        th, td, _ = cell_angles()
        self.cos_theta_h = np.cos(th)
        self.cos_theta_d = np.cos(td)
        self._wi = self._wo = None
        # Kept for all the lobes evaluated on these cells: tan^2 of both directions and 4 cos_i cos_o
        # (for GGX shadowing), and each coat's value and attenuation of its base (70 of the default
        # library's materials share 30 coats).
        self._tan2 = None
        self._four_cos = None
        self._coat_weights = {}
        self._coat_values = {}

    def directions(self):
        if self._wi is None:
            g = merl_grid()
            self._wi, self._wo = g.wi[self.cells], g.wo[self.cells]
        return self._wi, self._wo

    def cosine_factor(self, shadowing) -> np.ndarray:
        """``shadowing(cos_i, cos_o) / (4 cos_i cos_o)`` per cell (N,), 0 below the horizon."""
        if self._four_cos is None:
            self._four_cos = 4.0 * np.maximum(self.ci * self.co, 1e-300)
        return np.where(self.valid, shadowing(self.ci, self.co) / self._four_cos, 0.0)

    def ggx_factor(self, alpha: float) -> np.ndarray:
        """:meth:`cosine_factor` of GGX's :func:`.analytic.smith_g2`, bit for bit, from the kept tan^2."""
        if self._tan2 is None:
            self._tan2 = (A.tan2_theta(self.ci), A.tan2_theta(self.co))
        # Below the horizon smith_lambda is inf (G2 = 0); those cells are 0 here whatever G2 is.
        lam_i, lam_o = (A.ggx_lambda_of_tan2(t, alpha * alpha) for t in self._tan2)
        return self.cosine_factor(lambda ci, co: 1.0 / (1.0 + lam_i + lam_o))

    def coat_weight(self, coated: A.Coated) -> np.ndarray:
        """``(1 - E(cos_i)) (1 - E(cos_o))`` (N, 3) of a coated lobe, as :meth:`.analytic.Coated.base_weight`."""
        key = coated.coat
        if key not in self._coat_weights:
            self._coat_weights[key] = (1.0 - coated.coat_albedo(self.ci)) * (1.0 - coated.coat_albedo(self.co))
        return self._coat_weights[key]

    def coat_value(self, coated: A.Coated) -> np.ndarray:
        """The coat lobe's own values (N, 3) in 1/sr, evaluated once for every material sharing it (read-only)."""
        key = coated.coat
        if key not in self._coat_values:
            value = _evaluate(key, self)
            value.flags.writeable = False
            self._coat_values[key] = value
        return self._coat_values[key]


def _evaluate(brdf, geo: _CellGeometry) -> np.ndarray:
    """(N, 3) float64 values of ``brdf`` at the cells of ``geo``, 1/sr; fast paths for the analytic lobes."""
    if isinstance(brdf, A.Sum):
        out = np.array(_evaluate(brdf.lobes[0], geo), dtype=np.float64)
        for lobe in brdf.lobes[1:]:
            out += _evaluate(lobe, geo)
        return out
    if isinstance(brdf, A.Coated):
        return geo.coat_value(brdf) + geo.coat_weight(brdf) * _evaluate(brdf.base, geo)
    if isinstance(brdf, A.Lambertian):
        value = np.array(brdf.albedo_rgb) / np.pi
        if geo.all_valid:  # a read-only broadcast view: no (N, 3) array is written for a constant
            return np.broadcast_to(value, (len(geo.cells), 3))
        return np.where(geo.valid[:, None], value, 0.0)
    if isinstance(brdf, A.Microfacet):
        a, dist = brdf.alpha, brdf.distribution
        d = A.microfacet_d(geo.cos_theta_h, a, dist)
        f = brdf.fresnel(geo.cos_theta_d) * np.array(brdf.tint_rgb)  # (90, 3)
        g = geo.ggx_factor(a) if dist == "ggx" else geo.cosine_factor(lambda ci, co: A.smith_g2(ci, co, a, dist))
        # D(theta_h) F(theta_d) as one (90 * 90, 3) table: a single gather per cell instead of two.
        df = (d[:, None, None] * f[None, :, :]).reshape(-1, 3)
        return g[:, None] * df[geo.i_angles]
    if isinstance(brdf, A.Sheen):
        r = brdf.roughness
        d = A.sheen_d(geo.cos_theta_h, r)
        g = geo.cosine_factor(lambda ci, co: 1.0 / (1.0 + A.sheen_lambda(ci, r) + A.sheen_lambda(co, r)))
        return (g * d[geo.i_theta_h])[:, None] * np.array(brdf.color_rgb)
    wi, wo = geo.directions()
    return np.asarray(brdf.evaluate(wi, wo), dtype=np.float64)


def evaluate_at_cells(materials, cells) -> np.ndarray:
    """Reflectance of ``materials`` at the MERL cells ``cells``: float32 array (n, len(cells), 3), RGB in 1/sr.

    ``materials`` is a sequence of :class:`LibraryMaterial` or of bare lobes (anything with
    ``evaluate(wi, wo)``); ``cells`` are flat MERL indices (e.g. :func:`core.space.pca.basis_cells`), evaluated
    at the directions of :func:`core.brdf.grid.merl_grid`. Values equal ``analytic.tabulate(brdf)`` at those cells
    after the float32 cast (the same separable formulas restricted to the cells; measured 0.1-0.2 s CPU
    per material at the ~1.05M basis cells, ~9 s for the default library, against ~0.3 s per full
    table); unknown lobes fall back to their ``evaluate``. Cells with a direction at or below the
    horizon are 0.
    """
    cells = np.asarray(cells, dtype=np.int64).reshape(-1)
    if cells.size and (cells.min() < 0 or cells.max() >= N_CELLS):
        raise ValueError(f"cells must be flat MERL indices in [0, {N_CELLS}), got range [{cells.min()}, {cells.max()}]")
    brdfs = [m.brdf if isinstance(m, LibraryMaterial) else m for m in materials]
    out = np.empty((len(brdfs), len(cells), 3), dtype=np.float32)
    # Every material over one chunk of cells at a time: the dozen temporaries of a lobe evaluation stay
    # in cache (1.5x faster than whole-array numpy at a million cells), and what the chunk's geometry
    # keeps for all the materials (tan^2, the coats' weights: ~45 MB for the default library's 30 coats)
    # is freed before the next. Results are identical.
    for start in range(0, len(cells), _CHUNK):
        geo = _CellGeometry(cells[start : start + _CHUNK])
        stop = start + len(geo.cells)
        for i, brdf in enumerate(brdfs):
            values = _evaluate(brdf, geo)
            if values.shape != (len(geo.cells), 3):
                raise ValueError(f"material {i} returned shape {values.shape}, expected {(len(geo.cells), 3)}")
            out[i, start:stop] = values if geo.all_valid else np.where(geo.valid[:, None], values, 0.0)
    return out
