"""The perceptual control space as one artefact: basis, hull, functionals, normalisation, library, provenance.

Coordinates ``x`` of the control space are the CIELab ``L`` values of a BRDF's principal-component
coefficient triples divided by 100 (Serrano et al. 2016, Sec. 4.2), one per component of the basis (the
paper's five). The functionals map ``x`` to the attributes of the space's :attr:`~ControlSpace.vocabulary`
(the paper's 14, or a study's own); the hull is that of the measured (or library) materials in ``x``;
attribute values shown to a user are normalised to [0, 1] by each functional's minimum and maximum over
the hull, as the authors' editor did, then mapped by the space's slider scale when it has one
(:class:`~core.perception.functionals.SliderScale`: equal slider steps move the material about equally
far, on average over the library). The ``library`` holds the coefficients of materials a user can start from.

``provenance["scores"]`` says what the functionals were trained on: ``"human"`` (mean opinion scores of
a rating study) or ``"predicted"`` (scores computed by a model); every user-facing label derives from it.

File format versions: 3 may store the slider scale (``functionals.slider_scale``). 2 stores the
vocabulary (names, labels, groups, descriptions, short labels) in the header and no slider scale, all
that differs from 3: it still loads, with linear sliders. Version 1 had no vocabulary: such a file
still loads when its attributes are keys of the paper's vocabulary, which it then gets
(:func:`.vocabulary.default_for`; a migration, nothing else differs), and is refused with
a one-line "rebuild it" otherwise.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..artifact import ArtifactError, load_npz_versions, one_line, save_npz
from ..perception.functionals import PAPER_RECIPE, SLIDER_RECIPE, AttributeFunctionals
from ..perception.vocabulary import PAPER, Vocabulary, VocabularyError, default_for
from .hull import Hull, gibbs_sample
from ..perception.functionals import StackedFunctionals
from .pca import PCSpace

KIND = "control-space"
FORMAT_VERSION = 3
#: Older format versions :meth:`ControlSpace.load` still reads (see the module docstring).
MIGRATED_VERSIONS = (2, 1)
SCORE_KINDS = ("human", "predicted")
_NORMALISATION_SAMPLES = 5000


def coordinates(lab: np.ndarray) -> np.ndarray:
    """Control-space coordinates (..., K): the L of per-PC CIELab triples (..., K, 3) divided by 100."""
    return np.asarray(lab)[..., 0] / 100.0


def hull_range_points(hull: Hull, seed: int = 0) -> np.ndarray:
    """The points (n, d) :func:`hull_range` takes each functional's extremes over: the hull's vertices and
    Gibbs samples inside it. They need no functionals, so a build may draw them while it fits those."""
    # The extremes of smooth functionals sit mostly on the boundary, which the vertices cover; the
    # samples find interior ones. Thinning by 4 is plenty for a min/max and keeps this to seconds.
    samples = gibbs_sample(hull, _NORMALISATION_SAMPLES, np.random.default_rng(seed), thin=4)
    return np.vstack([hull.vertex_points_, samples])


def hull_range(functionals: AttributeFunctionals, hull: Hull, seed: int = 0,
               points: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Minimum and maximum (n_attr,) of each raw functional over the hull, at :func:`hull_range_points`
    (``points``, when given, are those points, drawn already)."""
    values = functionals.predict(hull_range_points(hull, seed) if points is None else points)
    return values.min(axis=0), values.max(axis=0)


def functionals_recipe(provenance) -> dict:
    """The recipe an artefact of this ``provenance`` (its header's) fitted its functionals by, as keyword
    arguments of :class:`~core.perception.functionals.AttributeFunctionals`: the one it names, else the
    authors' (:data:`~core.perception.functionals.PAPER_RECIPE`), as every build before recipes were named."""
    recipe = provenance.get("functionals") if isinstance(provenance, dict) else None
    return dict(PAPER_RECIPE if recipe is None else recipe)


def outdated_functionals(provenance) -> bool:
    """Whether an artefact of this ``provenance`` fitted its functionals otherwise than this version's
    builds do (:data:`~core.perception.functionals.SLIDER_RECIPE`; see :func:`functionals_recipe`): by
    the authors' recipe, whose sliders move less evenly."""
    return functionals_recipe(provenance) != dict(SLIDER_RECIPE)


def outdated_space(provenance) -> bool:
    """Whether a control space of this ``provenance`` was built otherwise than this version's builds: its
    functionals by another recipe (:func:`outdated_functionals`), or without a slider scale, so that its
    sliders are linear in the functionals (:mod:`.scale`; the provenance names the scale it measured)."""
    return outdated_functionals(provenance) or "slider_scale" not in provenance  # a non-dict is outdated first


@dataclass
class ControlSpace:
    """A complete, versioned control space. Build one with :func:`core.space.build.build_human_space` or load one."""

    basis: PCSpace
    hull: Hull
    functionals: AttributeFunctionals
    library_names: tuple[str, ...]
    library_coefficients: np.ndarray  # (n, K, 3) RGB coefficient triples
    provenance: dict = field(default_factory=dict)
    #: Labels, groups and descriptions of the functionals' attributes, in their order; None: the default
    #: for their keys (:func:`.vocabulary.default_for`: the paper's entries for the paper's keys).
    vocabulary: Vocabulary | None = None

    def __post_init__(self):
        kind = self.provenance.get("scores")
        if kind not in SCORE_KINDS:
            raise ValueError(f"provenance['scores'] must be one of {SCORE_KINDS}, got {kind!r}")
        self.library_coefficients = np.asarray(self.library_coefficients, dtype=np.float64)
        if self.library_coefficients.shape != (len(self.library_names), self.basis.n_components, 3):
            raise ValueError(
                f"library_coefficients must have shape ({len(self.library_names)}, {self.basis.n_components}, 3), "
                f"got {self.library_coefficients.shape}"
            )
        names = tuple(self.functionals.attributes_)
        if self.vocabulary is None:
            self.vocabulary = default_for(names)
        if not isinstance(self.vocabulary, Vocabulary) or self.vocabulary.names != names:
            shown = self.vocabulary.names if isinstance(self.vocabulary, Vocabulary) else type(self.vocabulary).__name__
            raise ValueError(f"the vocabulary must name the functionals' attributes {names} in order, got {shown}")
        self._stacked = StackedFunctionals(self.functionals)

    # -- labels ---------------------------------------------------------------------------------
    @property
    def attributes(self) -> tuple[str, ...]:
        """The attribute keys, in the functionals' (and the vocabulary's) order."""
        return tuple(self.functionals.attributes_)

    @property
    def n_components(self) -> int:
        """Number of coordinates: the basis's principal components."""
        return int(self.basis.n_components)

    @property
    def score_kind(self) -> str:
        """``"human"`` or ``"predicted"``: what the functionals were trained on."""
        return self.provenance["scores"]

    @property
    def label(self) -> str:
        """One line a user can read: what this space is and how its attributes were obtained."""
        if self.score_kind == "human":
            return f"{self.provenance.get('name', 'control space')} (attributes learned from human ratings)"
        return f"{self.provenance.get('name', 'control space')} (attributes predicted by a model, not rated by people)"

    @property
    def stacked(self) -> StackedFunctionals:
        """The functionals in the fast single-point form the inverse solve uses."""
        return self._stacked

    # -- evaluation -----------------------------------------------------------------------------
    def attribute_values(self, x: np.ndarray) -> np.ndarray:
        """Normalised attribute values (..., n_attr), the sliders' [0, 1] scale, at coordinates (..., K)."""
        x = np.asarray(x, dtype=np.float64)
        return self.functionals.predict_normalised(x.reshape(-1, x.shape[-1])).reshape(*x.shape[:-1], -1)

    def mos_values(self, x: np.ndarray) -> np.ndarray:
        """Raw attribute values (..., n_attr) on the MOS scale the functionals were trained on."""
        x = np.asarray(x, dtype=np.float64)
        return self.functionals.predict(x.reshape(-1, x.shape[-1])).reshape(*x.shape[:-1], -1)

    @property
    def library_coordinates(self) -> np.ndarray:
        """Control-space coordinates (n, K) of the library materials: the L / 100 of their per-PC Lab."""
        return coordinates(self.basis.to_lab(self.library_coefficients))

    def library_index(self, name: str) -> int:
        try:
            return self.library_names.index(name)
        except ValueError:
            import difflib

            # Names that contain the one given, then names spelled like it (red-fabric2 -> red-fabric: the
            # human-rated space's MERL names and the built-in library's differ).
            close = [n for n in self.library_names if name.lower() in n.lower()]
            close += [n for n in difflib.get_close_matches(name, self.library_names, n=3, cutoff=0.75)
                      if n not in close]
            hint = f"; did you mean {', '.join(close[:5])}?" if close else ""
            raise KeyError(f"no material {name!r} in this space's library of {len(self.library_names)}{hint}") from None

    # -- persistence ----------------------------------------------------------------------------
    def fingerprint(self) -> str:
        """SHA-256 over the basis fingerprint, the hull, the functionals and the library.

        The vocabulary's texts are left out on purpose: they change no number, so a space relabelled (or
        migrated from format 1) stays the space its edits and presets were made in. Its keys are covered,
        as the functionals' attribute names.
        """
        h = hashlib.sha256(self.basis.fingerprint().encode())
        for a in (self.hull.A_, self.hull.b_, self.library_coefficients):
            h.update(np.ascontiguousarray(a).tobytes())
        for key, value in sorted(self.functionals.to_arrays().items()):
            h.update(key.encode() + np.ascontiguousarray(np.asarray(value)).tobytes())
        return h.hexdigest()

    def save(self, path: str | Path) -> None:
        """Write the whole space as one versioned ``.npz`` (atomic, no pickle)."""
        basis_meta, basis_arrays = self.basis.to_parts()
        arrays = {f"basis.{k}": v for k, v in basis_arrays.items()}
        arrays.update({f"hull.{k}": v for k, v in self.hull.to_arrays().items()})
        for key, value in self.functionals.to_arrays().items():
            value = np.asarray(value)
            # NaN pads attributes with fewer centres; store a mask so the loader's finiteness check holds.
            if value.dtype.kind == "f" and np.isnan(value).any():
                arrays[f"functionals.{key}.nan"] = np.isnan(value)
                value = np.nan_to_num(value)
            arrays[f"functionals.{key}"] = value
        arrays["library.coefficients"] = self.library_coefficients
        meta = {
            "basis": basis_meta,
            "library_names": list(self.library_names),
            "provenance": self.provenance,
            "vocabulary": self.vocabulary.to_json(),
            "fingerprint": self.fingerprint(),
        }
        save_npz(path, KIND, FORMAT_VERSION, meta, arrays)

    @classmethod
    def load(cls, path: str | Path) -> "ControlSpace":
        """Read a space written by :meth:`save`; every part is validated and the fingerprint checked.

        Raises :class:`ArtifactError` (one line naming the file and the fix) for anything damaged or foreign.
        A format-1 file (no vocabulary) is migrated as the module docstring says.
        """
        version, meta, arrays = load_npz_versions(path, KIND, (FORMAT_VERSION, *MIGRATED_VERSIONS), _SCHEMA,
                                                  optional=_OPTIONAL, extra=False)
        rebuild = "rebuild it with `python -m core build-space`"
        for key, expected in (("basis", dict), ("library_names", list), ("provenance", dict)):
            if not isinstance(meta.get(key), expected):
                raise ArtifactError(f"{path}: header field {key!r} is missing or not a JSON {expected.__name__}; {rebuild}")
        if not all(isinstance(name, str) for name in meta["library_names"]):
            raise ArtifactError(f"{path}: header field 'library_names' must hold strings; {rebuild}")
        if version < 3 and "functionals.slider_scale" in arrays:
            raise ArtifactError(f"{path}: a format-{version} control space with a slider scale, which only format 3 "
                                f"has (damaged or edited); {rebuild}")
        basis = PCSpace.from_parts(meta["basis"], _section(arrays, "basis"), source=str(path))
        n_points, n_facets = len(arrays["hull.points"]), len(arrays["hull.A"])
        if n_points > _MAX_HULL_POINTS or n_facets > _MAX_HULL_FACETS:
            raise ArtifactError(f"{path}: its hull has {n_points} points and {n_facets} facets, more than any space "
                                f"of this project ({_MAX_HULL_POINTS}, {_MAX_HULL_FACETS}); {rebuild}")
        try:
            hull = Hull.from_arrays(_section(arrays, "hull"))
            parts = _section(arrays, "functionals")
            for key in [k for k in parts if k.endswith(".nan")]:
                mask = parts.pop(key)
                if key[:-4] not in parts or mask.shape != parts[key[:-4]].shape:
                    raise ValueError(f"mask {key!r} does not match its array")
                parts[key[:-4]] = np.where(mask, np.nan, parts[key[:-4]])
            functionals = AttributeFunctionals.from_arrays(parts)
            if functionals.n_features_in_ != hull.points_.shape[1]:
                raise ValueError(f"functionals take {functionals.n_features_in_} coordinates, the hull has "
                                 f"{hull.points_.shape[1]}")
            vocabulary = _vocabulary(path, version, meta, tuple(functionals.attributes_), rebuild)
            space = cls(basis, hull, functionals, tuple(meta["library_names"]), arrays["library.coefficients"],
                        meta["provenance"], vocabulary)
        except ArtifactError:
            raise
        except (KeyError, ValueError, TypeError, IndexError, AttributeError, OverflowError) as exc:
            raise ArtifactError(f"{path}: invalid control space ({one_line(exc)[:300]}); {rebuild}") from None
        except MemoryError:
            raise ArtifactError(f"{path}: its arrays do not fit in memory; {rebuild}") from None
        if space.fingerprint() != meta.get("fingerprint"):
            raise ArtifactError(f"{path}: contents do not match the fingerprint in its header (corrupt or edited)")
        return space

    def info(self) -> dict:
        """A JSON-able summary: label, attributes, CV MSE, library size, provenance."""
        return {
            "label": self.label,
            "scores": self.score_kind,
            "attributes": list(self.attributes),
            "cv_mse": dict(zip(self.attributes, np.round(self.functionals.cv_mse_, 5).tolist())),
            "hull": {"vertices": int(len(self.hull.vertices_)), "facets": int(len(self.hull.A_))},
            "library": len(self.library_names),
            "materials": list(self.library_names),
            "basis_cells": int(len(self.basis.cells_)),
            "provenance": self.provenance,
            "fingerprint": self.fingerprint(),
        }


#: Every array of a saved space: (dtype kinds, ndim). The functionals' ``.nan`` masks are optional.
_SCHEMA = {
    **{f"basis.{name}": spec for name, spec in PCSpace._SCHEMA.items()},
    "hull.points": ("f", 2), "hull.vertices": ("iu", 1), "hull.A": ("f", 2), "hull.b": ("f", 1),
    "functionals.attributes": ("U", 1), "functionals.n_centers": ("iu", 1), "functionals.beta": ("f", 1),
    "functionals.ridge": ("f", 1), "functionals.normalize": ("b", 1), "functionals.bias": ("b", 1),
    "functionals.random_state": ("iu", 0), "functionals.cv": ("iu", 0), "functionals.centers": ("f", 3),
    "functionals.weights": ("f", 2), "functionals.intercept": ("f", 1), "functionals.cv_mse": ("f", 1),
    "functionals.lo": ("f", 1), "functionals.hi": ("f", 1),
    "library.coefficients": ("f", 3),
}
_OPTIONAL = {"functionals.centers.nan": ("b", 3), "functionals.weights.nan": ("b", 2),
             "functionals.slider_scale": ("f", 2)}
# A hull over a library of a few hundred materials has thousands of facets; checking that the facets
# contain the points costs points x facets, so far larger counts are refused as damage.
_MAX_HULL_POINTS = 100_000
_MAX_HULL_FACETS = 2_000_000


def _vocabulary(path, version: int, meta: dict, names: tuple[str, ...], rebuild: str) -> Vocabulary:
    """The vocabulary of a loaded file: its header's (format 2 on), or the paper's for a format-1 file of paper keys."""
    if version >= 2:
        try:
            vocabulary = Vocabulary.from_json(meta.get("vocabulary"), "its header field 'vocabulary'")
        except VocabularyError as exc:
            raise ArtifactError(f"{path}: {one_line(exc)[:300]}; {rebuild}") from None
        if vocabulary.names != names:
            raise ArtifactError(f"{path}: its vocabulary names {', '.join(vocabulary.names)[:200]}, its functionals "
                                f"{', '.join(names)[:200]}; {rebuild}")
        return vocabulary
    foreign = [n for n in names if n not in PAPER]
    if foreign:
        raise ArtifactError(f"{path}: a format-{version} control space with attributes outside the paper's "
                            f"({', '.join(foreign)[:200]}) and no vocabulary; rebuild it with "
                            "`python -m core build-default` or `python -m core build-space`")
    return default_for(names)


def _section(arrays: dict, prefix: str) -> dict:
    start = len(prefix) + 1
    return {k[start:]: v for k, v in arrays.items() if k.startswith(prefix + ".")}
