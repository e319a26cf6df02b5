"""Start an edit from the artist's own Principled BSDF: tabulate it, project it into the space, say how close.

The add-on reads a material's Principled BSDF inputs (:class:`PrincipledInputs`); :func:`start_from_principled`
turns them into a starting point of a control space and a figure the artist can read:

1. :class:`PrincipledBRDF` evaluates the inputs as a BRDF (1/sr, linear Rec.709 RGB, local frame with +z the
   normal, as in :mod:`core.brdf.analytic`) at the space's basis cells. The model extends the core's two-lobe
   Principled model (:class:`core.edit.analytic.PrincipledModel`: diffuse plus one GGX lobe with Schlick's
   Fresnel, blended by metallic) with Blender 4+'s IOR, specular tint, coat and sheen, built from the lobes
   of :mod:`core.brdf.analytic`:

   - dielectric: a Lambertian base colour under a GGX specular layer with Schlick ``F0 = ((ior - 1) /
     (ior + 1))^2 * 2 * specular * specular_tint`` (Blender's "Specular IOR Level" 0.5 leaves the IOR's
     F0, 1 doubles it), energy-coupled by the layer's albedo (:class:`core.brdf.analytic.Coated`);
   - metal: a GGX lobe with Schlick's Fresnel of ``F0 = base colour`` (Blender's F82 edge tint is left
     out); the two blended by ``metallic``; ``alpha = roughness^2`` for both;
   - coat: a GGX dielectric of ``coat_ior`` and ``coat_roughness^2`` weighted by ``coat_weight``, over the
     base, which it attenuates by ``(1 - w E(cos_i)) (1 - w E(cos_o))`` (``E`` the coat's directional
     albedo) and tints by ``mix(1, coat_tint, w)`` (Blender's angle-dependent absorption is left out);
   - sheen: a Charlie sheen lobe (:class:`core.brdf.analytic.Sheen`) of ``sheen_roughness`` and colour
     ``sheen_weight * sheen_tint`` added on top; the base is not dimmed under it (the sheen's albedo is
     small, under 0.2 for a white tint).

   Left out: subsurface, transmission, anisotropy, thin film, emission and alpha (a BRDF table has none).
   Roughness below :data:`MIN_ROUGHNESS` is raised to it (a perfect mirror cannot be tabulated) and said so.
2. The basis projects the values to coefficients (:meth:`core.space.pca.PCSpace.project`); their control-space
   coordinates (the five L / 100) are moved to the nearest point inside the hull of real materials
   (:meth:`core.space.hull.Hull.project_inside`), keeping each component's a and b: the start.
3. The match figure: a small numpy reference render (:func:`core.render.reference.render`, :data:`MATCH_SIZE` pixels
   square) of the sphere under :func:`studio_environment`, once with the Principled BRDF itself and once
   with the start's reconstructed table; the mean CIEDE2000 over the sphere (silhouette pixels dropped),
   both images exposed alike so the brighter's 99th-percentile luminance is 1 (:func:`mean_delta_e`).

Never imports bpy; numpy only (CIEDE2000 is implemented here, as Blender's Python has no scikit-image).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from ..brdf import analytic as A
from ..brdf import colour
from ..render import hdri
from ..space.control import ControlSpace, coordinates
from ..errors import UsageError
from ..render.imagediff import erode
from ..brdf.library import evaluate_at_cells
from ..render.reference import Camera, merl_brdf, render

#: Lowest roughness tabulated (alpha = 0.0025): the core's Principled model uses 0.05 as well.
MIN_ROUGHNESS = 0.05
#: Side of the match renders in pixels, and the rows of their lighting quadrature.
MATCH_SIZE = 32
MATCH_LIGHTING_HEIGHT = 32


def _rgb(value, name: str) -> tuple[float, float, float]:
    v = np.asarray(value, dtype=np.float64).reshape(-1)
    if v.size == 4:  # Blender colours are RGBA
        v = v[:3]
    if v.size == 1:
        v = np.repeat(v, 3)
    if v.size != 3 or not np.all(np.isfinite(v)):
        raise UsageError(f"{name} must be an RGB colour (three finite numbers), got {value!r}")
    return tuple(float(c) for c in v)


@dataclass(frozen=True)
class PrincipledInputs:
    """Inputs of Blender 4+'s Principled BSDF that the start uses (socket names in the field docs).

    Colours are linear Rec.709 RGB ("Base Color", "Specular Tint", "Coat Tint", "Sheen Tint"); the
    rest are the sockets' plain values ("Metallic", "Roughness", "IOR", "Specular IOR Level", "Coat
    Weight", "Coat Roughness", "Coat IOR", "Sheen Weight", "Sheen Roughness"). Defaults are Blender's.
    """

    base_color: tuple = (0.8, 0.8, 0.8)
    metallic: float = 0.0
    roughness: float = 0.5
    ior: float = 1.5
    specular: float = 0.5
    specular_tint: tuple = (1.0, 1.0, 1.0)
    coat_weight: float = 0.0
    coat_roughness: float = 0.03
    coat_ior: float = 1.5
    coat_tint: tuple = (1.0, 1.0, 1.0)
    sheen_weight: float = 0.0
    sheen_roughness: float = 0.5
    sheen_tint: tuple = (1.0, 1.0, 1.0)

    def __post_init__(self):
        for name in ("base_color", "specular_tint", "coat_tint", "sheen_tint"):
            object.__setattr__(self, name, _rgb(getattr(self, name), name))
        for name in ("metallic", "roughness", "ior", "specular", "coat_weight", "coat_roughness", "coat_ior",
                     "sheen_weight", "sheen_roughness"):
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise UsageError(f"{name} must be a number, got {value!r}") from None
            if not math.isfinite(value):
                raise UsageError(f"{name} must be finite, got {value!r}")
            object.__setattr__(self, name, value)

    @classmethod
    def from_dict(cls, values: dict) -> PrincipledInputs:
        """Inputs from a dict of the field names (unknown keys are an error: a typo would be ignored)."""
        unknown = sorted(set(values) - set(cls.__dataclass_fields__))
        if unknown:
            raise UsageError(f"unknown Principled inputs {unknown}; expected some of {sorted(cls.__dataclass_fields__)}")
        return cls(**values)

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    def clamped(self) -> tuple[PrincipledInputs, list[str]]:
        """The inputs brought into the model's range, and one plain sentence per change made."""
        notes, out = [], {}

        def clip(name, lo, hi, why=""):
            value = getattr(self, name)
            new = min(max(value, lo), hi)
            unused = (name.startswith("coat_") and self.coat_weight <= 0) or (name.startswith("sheen_") and self.sheen_weight <= 0)
            if new != value and not unused:  # a layer of weight 0 does not show: no note about it
                notes.append(f"{name.replace('_', ' ')} {value:.3g} taken as {new:.3g}{why}")
            out[name] = new

        for name in ("metallic", "specular", "coat_weight", "sheen_weight"):
            clip(name, 0.0, 1.0)
        clip("roughness", MIN_ROUGHNESS, 1.0, " (a perfect mirror cannot be tabulated)" if self.roughness < MIN_ROUGHNESS else "")
        clip("coat_roughness", MIN_ROUGHNESS, 1.0, "" if self.coat_roughness >= MIN_ROUGHNESS else " (the sharpest coat tabulated)")
        clip("sheen_roughness", 0.05, 1.0)
        clip("ior", 1.01, 4.0)
        clip("coat_ior", 1.01, 4.0)
        for name in ("base_color", "specular_tint", "coat_tint", "sheen_tint"):
            value = getattr(self, name)
            new = tuple(min(max(c, 0.0), 1.0) for c in value)
            if new != value:
                notes.append(f"{name.replace('_', ' ')} {tuple(round(c, 3) for c in value)} clipped to [0, 1]")
            out[name] = new
        return PrincipledInputs(**out), notes


class PrincipledBRDF:
    """The BRDF of (clamped) :class:`PrincipledInputs` (module docstring, step 1): ``evaluate`` and ``at_cells``."""

    def __init__(self, inputs: PrincipledInputs):
        p, self.notes = inputs.clamped()
        self.inputs = p
        alpha = p.roughness ** 2
        f0 = ((p.ior - 1.0) / (p.ior + 1.0)) ** 2 * 2.0 * p.specular * np.asarray(p.specular_tint)
        m = p.metallic
        base = np.asarray(p.base_color)
        # Dielectric and metal parts as lobes whose weights are folded into their colours (exact: the lobes
        # are linear in them), so every part keeps the analytic fast paths of core.brdf.library.
        self.dielectric = A.Coated(A.Lambertian(tuple((1.0 - m) * base)),
                                   A.Microfacet("ggx", alpha, A.Schlick(tuple(np.clip(f0, 0.0, 1.0)))))
        self.dielectric_weight = 1.0 - m
        self.metal = A.Microfacet("ggx", alpha, A.Schlick(tuple(base)), tint_rgb=(m, m, m))
        w = p.coat_weight
        self.coat = A.Microfacet("ggx", p.coat_roughness ** 2, A.Dielectric(p.coat_ior), tint_rgb=(w, w, w)) if w > 0 else None
        self.coat_tint = 1.0 - w + w * np.asarray(p.coat_tint)
        s = p.sheen_weight
        self.sheen = A.Sheen(tuple(s * np.asarray(p.sheen_tint)), p.sheen_roughness) if s > 0 else None

    def _assemble(self, ci, co, evaluate) -> np.ndarray:
        """The BRDF (N, 3) from ``evaluate(lobe) -> (N, 3)`` of the parts, at cosines ``ci``, ``co`` (N,) to the normal."""
        m = self.dielectric_weight
        layer = self.dielectric.coat
        valid = ((ci > 0.0) & (co > 0.0))[:, None]
        # Dielectric: (1 - m) [layer + (1 - E(ci)) (1 - E(co)) C / pi]; (1 - m) C is the Lambertian's albedo.
        coupling = (1.0 - self.dielectric.coat_albedo(ci)) * (1.0 - self.dielectric.coat_albedo(co))
        diffuse = np.asarray(self.dielectric.base.albedo_rgb) / np.pi
        out = m * evaluate(layer) + np.where(valid, coupling * diffuse, 0.0) + evaluate(self.metal)
        if self.coat is not None:
            coated = A.Coated(self.dielectric.base, self.coat)  # only for its (cached) coat albedo
            weight = (1.0 - coated.coat_albedo(ci)) * (1.0 - coated.coat_albedo(co))
            out = evaluate(self.coat) + weight * self.coat_tint * out
        if self.sheen is not None:
            out = out + evaluate(self.sheen)
        return out

    def evaluate(self, wi, wo) -> np.ndarray:
        """BRDF (N, 3) in 1/sr for unit directions (N, 3) in the local frame; 0 below the horizon."""
        wi = np.atleast_2d(np.asarray(wi, dtype=np.float64))
        wo = np.atleast_2d(np.asarray(wo, dtype=np.float64))
        return self._assemble(wi[:, 2], wo[:, 2], lambda lobe: np.asarray(lobe.evaluate(wi, wo), dtype=np.float64))

    def at_cells(self, cells) -> np.ndarray:
        """Values (N, 3) float64 in 1/sr at flat MERL cell indices ``cells`` (e.g. a basis' ``cells_``)."""
        from ..brdf.grid import merl_grid

        cells = np.asarray(cells, dtype=np.int64)
        g = merl_grid()
        out = self._assemble(g.wi[cells, 2], g.wo[cells, 2],
                             lambda lobe: evaluate_at_cells([lobe], cells)[0].astype(np.float64))
        below = (g.wi[cells, 2] <= 0.0) | (g.wo[cells, 2] <= 0.0)
        return np.where(below[:, None], 0.0, out)


# ------------------------------------------------------------------------------------------------------------
# The match figure


def studio_environment(height: int = MATCH_LIGHTING_HEIGHT) -> np.ndarray:
    """A small synthetic studio (height, 2 height, 3), linear RGB, Blender's equirectangular mapping (:mod:`core.render.hdri`).

    A dim grey sky brightening to the zenith, a darker floor, a warm key light (a soft disc of 25 degrees
    radius, upper left of the camera at -y) and a cool, weaker rim light behind: enough structure to show
    highlights, their sharpness and Fresnel, with no data file (Blender's Python has no OpenEXR).
    """
    d = hdri.pixel_directions(height, 2 * height)  # (H, W, 3) world directions, z up
    z = d[..., 2]
    env = np.where(z[..., None] > 0, 0.25 + 0.35 * z[..., None], 0.08) * np.array([1.0, 1.0, 1.0])

    def disc(direction, radius_deg, rgb):
        u = np.asarray(direction, dtype=np.float64)
        u = u / np.linalg.norm(u)
        cos = d @ u
        edge = np.cos(np.radians(radius_deg))
        return np.clip((cos - edge) / (1.0 - edge), 0.0, 1.0)[..., None] ** 0.5 * np.asarray(rgb)

    env = env + disc((-0.6, -0.7, 0.6), 25.0, (6.0, 5.4, 4.6)) + disc((0.5, 0.9, 0.4), 18.0, (1.5, 1.8, 2.4))
    return env.astype(np.float64)


def _lab_of_linear(rgb: np.ndarray) -> np.ndarray:
    """CIELab (D65) of linear Rec.709 RGB clipped to [0, 1], as an sRGB display shows it."""
    return colour.rgb_to_lab(np.clip(rgb, 0.0, 1.0))


def ciede2000(lab1: np.ndarray, lab2: np.ndarray) -> np.ndarray:
    """CIEDE2000 colour difference (...,) of CIELab arrays (..., 3) (Sharma, Wu and Dalal 2005; kL = kC = kH = 1)."""
    L1, a1, b1 = np.moveaxis(np.asarray(lab1, dtype=np.float64), -1, 0)
    L2, a2, b2 = np.moveaxis(np.asarray(lab2, dtype=np.float64), -1, 0)
    c_bar = 0.5 * (np.hypot(a1, b1) + np.hypot(a2, b2))
    g = 0.5 * (1.0 - np.sqrt(c_bar ** 7 / (c_bar ** 7 + 25.0 ** 7)))
    a1p, a2p = (1.0 + g) * a1, (1.0 + g) * a2
    c1p, c2p = np.hypot(a1p, b1), np.hypot(a2p, b2)
    h1p = np.degrees(np.arctan2(b1, a1p)) % 360.0
    h2p = np.degrees(np.arctan2(b2, a2p)) % 360.0
    dLp = L2 - L1
    dCp = c2p - c1p
    both = (c1p * c2p) != 0.0
    dh = h2p - h1p
    dh = np.where(dh > 180.0, dh - 360.0, np.where(dh < -180.0, dh + 360.0, dh))
    dh = np.where(both, dh, 0.0)
    dHp = 2.0 * np.sqrt(c1p * c2p) * np.sin(np.radians(dh) / 2.0)
    L_bar = 0.5 * (L1 + L2)
    c_bar_p = 0.5 * (c1p + c2p)
    h_sum = h1p + h2p
    h_bar = np.where(np.abs(h1p - h2p) > 180.0, np.where(h_sum < 360.0, h_sum + 360.0, h_sum - 360.0), h_sum) / 2.0
    h_bar = np.where(both, h_bar, h_sum)
    t = (1.0 - 0.17 * np.cos(np.radians(h_bar - 30.0)) + 0.24 * np.cos(np.radians(2.0 * h_bar))
         + 0.32 * np.cos(np.radians(3.0 * h_bar + 6.0)) - 0.20 * np.cos(np.radians(4.0 * h_bar - 63.0)))
    d_theta = 30.0 * np.exp(-(((h_bar - 275.0) / 25.0) ** 2))
    r_c = 2.0 * np.sqrt(c_bar_p ** 7 / (c_bar_p ** 7 + 25.0 ** 7))
    s_l = 1.0 + 0.015 * (L_bar - 50.0) ** 2 / np.sqrt(20.0 + (L_bar - 50.0) ** 2)
    s_c = 1.0 + 0.045 * c_bar_p
    s_h = 1.0 + 0.015 * c_bar_p * t
    r_t = -np.sin(np.radians(2.0 * d_theta)) * r_c
    return np.sqrt((dLp / s_l) ** 2 + (dCp / s_c) ** 2 + (dHp / s_h) ** 2 + r_t * (dCp / s_c) * (dHp / s_h))


def mean_delta_e(reference: np.ndarray, other: np.ndarray, mask: np.ndarray) -> float:
    """Mean CIEDE2000 over ``mask`` of two linear renders (H, W, 3), exposed alike (99th pct luminance of the brighter = 1)."""
    luma = np.array([0.2126, 0.7152, 0.0722])
    level = max(float(np.percentile(reference[mask] @ luma, 99.0)), float(np.percentile(other[mask] @ luma, 99.0)))
    k = 1.0 / level if level > 0 else 1.0
    de = ciede2000(_lab_of_linear(reference[mask] * k), _lab_of_linear(other[mask] * k))
    return float(de.mean())


# ------------------------------------------------------------------------------------------------------------
# The start


@dataclass
class Start:
    """A start inside the space for a Principled material, and how close it is.

    ``lab`` (K, 3): the start's per-component CIELab (coordinates inside the hull); ``projected_lab``: the
    projection before the hull (the closest the basis gets); ``hull_distance``: how far the hull moved the
    coordinates (Euclidean, control-space units, L / 100); ``delta_e``: mean CIEDE2000 of the start's render
    against the Principled render (``delta_e_projection`` the same for ``projected_lab``); ``notes``: what
    was changed to fit the model; ``images``: ``{"original", "start"}`` linear renders (MATCH_SIZE,
    MATCH_SIZE, 3), top row first, and ``"mask"``; ``seconds``: time of each step.
    """

    lab: np.ndarray
    projected_lab: np.ndarray
    hull_distance: float
    delta_e: float
    delta_e_projection: float
    notes: list[str] = field(default_factory=list)
    images: dict = field(default_factory=dict, repr=False)
    seconds: dict = field(default_factory=dict)

    def summary(self) -> str:
        """One line for the artist, e.g. ``start matches your material within ΔE 1.8``."""
        line = f"start matches your material within \N{GREEK CAPITAL LETTER DELTA}E {self.delta_e:.1f}"
        if self.hull_distance > 1e-9:
            line += " (moved into the space of real materials)"
        return line


def _table_of(space: ControlSpace, lab: np.ndarray) -> np.ndarray:
    table, _ = space.basis.reconstruct(space.basis.from_lab(lab))
    return table


def into_hull(space: ControlSpace, lab: np.ndarray) -> tuple[np.ndarray, float]:
    """``(lab, distance)``: Lab (K, 3) with its coordinates moved to the nearest point of the hull, and how far.

    Only the L of each component moves (the coordinates are L / 100); a and b are kept. ``distance`` is
    Euclidean in control-space units, 0 for a point already inside.
    """
    lab = np.asarray(lab, dtype=np.float64)
    x = coordinates(lab)
    inside = space.hull.project_inside(x)
    out = lab.copy()
    out[: len(inside), 0] = 100.0 * inside
    return out, float(np.linalg.norm(inside - x))


def start_from_principled(space: ControlSpace, inputs: PrincipledInputs | dict, *, match: bool = True,
                          size: int = MATCH_SIZE, compare_projection: bool = False) -> Start:
    """The start of ``inputs`` in ``space`` (module docstring): tabulate, project, move into the hull, compare.

    ``match=False`` skips the renders (``delta_e`` then NaN), for callers that only need the point.
    ``compare_projection`` also renders the projection before the hull (``delta_e_projection``; else NaN
    when the hull moved the point), to tell the basis' error from the hull's.
    """
    if isinstance(inputs, dict):
        inputs = PrincipledInputs.from_dict(inputs)
    seconds = {}
    t0 = time.perf_counter()
    brdf = PrincipledBRDF(inputs)
    values = brdf.at_cells(space.basis.cells_)
    seconds["tabulate"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    projected = space.basis.to_lab(space.basis.project(values))
    lab, distance = into_hull(space, projected)
    seconds["project"] = time.perf_counter() - t0
    start = Start(lab, projected, distance, float("nan"), float("nan"), list(brdf.notes), seconds=seconds)
    if match:
        t0 = time.perf_counter()
        env = studio_environment(MATCH_LIGHTING_HEIGHT)
        camera = Camera(width=size, height=size)
        kw = {"lighting_height": MATCH_LIGHTING_HEIGHT, "background": False}
        original = render(brdf, env, camera, **kw)
        ours = render(merl_brdf(_table_of(space, lab)), env, camera, **kw)
        mask = erode(original.mask, 1)
        start.delta_e = mean_delta_e(original.image, ours.image, mask)
        if start.hull_distance > 1e-9 and compare_projection:
            plain = render(merl_brdf(_table_of(space, projected)), env, camera, **kw)
            start.delta_e_projection = mean_delta_e(original.image, plain.image, mask)
        elif start.hull_distance <= 1e-9:
            start.delta_e_projection = start.delta_e
        start.images = {"original": original.image, "start": ours.image, "mask": original.mask}
        seconds["match"] = time.perf_counter() - t0
    return start
