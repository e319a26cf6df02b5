"""Materials of the validation: a reference BRDF with its bake and Principled baseline; HDRIs by name."""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import closing
from dataclasses import dataclass, field

from .. import reference as render_mod
from ...bake.lobes import Bake, BakeBasis, bake_error, fit, fit_principled
from ...space.basis import one_blas_thread
from ...forked import forked_map


# --------------------------------------------------------------------------------------------------
# Materials


@dataclass
class MaterialCase:
    """One material to validate: its reference BRDF, its bake and its Principled baseline.

    ``brdf``: the reference ``f(wi, wo) -> (N, 3)`` in 1/sr (local frame), e.g. :func:`.render.merl_brdf`
    of a table; ``bake``: its :class:`.bake.Bake`; ``principled``: :func:`.bake.fit_principled`'s dict
    (``base_color``, ``metallic``, ``roughness``, ``specular_ior_level`` are what Blender gets);
    ``info``: JSON-able extras for the report (e.g. the bake's relative error).
    """

    name: str
    brdf: Callable
    bake: Bake
    principled: dict
    info: dict = field(default_factory=dict)


def select_materials(names, spec: str | int | None = "all") -> list[str]:
    """The materials ``spec`` selects from ``names`` (in ``names``' order).

    ``"all"`` (or None): all; an integer N (or its string): N materials spread evenly over the list
    (indices ``round(k (len - 1) / (N - 1))``, so 1 gives the first, 2 the first and last); otherwise a
    comma-separated list of names, each of which must be in ``names`` (``ValueError`` naming the unknown).
    """
    names = list(names)
    if spec is None or str(spec).strip().lower() == "all":
        return names
    text = str(spec).strip()
    if text.isdigit():
        count = int(text)
        if count < 1:
            raise ValueError("--materials N needs N >= 1")
        if count >= len(names):
            return names
        if count == 1:
            return names[:1]
        picks = sorted({int(round(k * (len(names) - 1) / (count - 1))) for k in range(count)})
        return [names[i] for i in picks]
    wanted = [w.strip() for w in text.split(",") if w.strip()]
    unknown = [w for w in wanted if w not in names]
    if unknown:
        raise ValueError(f"unknown material(s) {', '.join(unknown)}; known: {', '.join(names)}")
    return wanted


def merl_cases(space, names=None, log=None, workers: int = 0) -> list[MaterialCase]:
    """Cases for training materials of a PC space, as the survey showed them: 5-component reconstructions.

    For each name (default: all of ``space.training_names_``) the table is
    ``space.reconstruct(space.training_coefficients_[i])`` (1/sr; cells outside the basis are 0, as in
    the survey's renders); the bake and the baseline are fitted on the space's cells
    (:meth:`.bake.BakeBasis.for_space`). The reference is the table itself, nearest cell.

    The fits (mostly the baseline's least squares, ~1-2 s a material) run in ``workers`` processes
    (:func:`core.forked.forked_map`; 0: one per CPU core); each fit depends on its material alone, so the
    cases are the same whichever process fitted them.
    """
    names = list(space.training_names_) if names is None else list(names)
    # Closed at once on an error: a map left open would keep its queued fits running.
    with closing(forked_map(_fit_case, range(len(names)), workers, _FIT_STATE,
                            space=space, basis=BakeBasis.for_space(space), names=names)) as results:
        fitted = dict(_logged(results, names, log))
    cases = []
    for k, name in enumerate(names):
        bake, principled, info = fitted[k]
        table, _ = space.reconstruct(space.training_coefficients_[info["index"]])
        cases.append(MaterialCase(name, render_mod.merl_brdf(table), bake, principled, info))
    return cases


#: What the forked fitting workers inherit (set just before the pool starts, cleared after).
_FIT_STATE: dict = {}


def _fit_case(k: int):
    """``(k, (bake, baseline parameters, info))`` for the k-th name of :data:`_FIT_STATE`."""
    space, basis, name = _FIT_STATE["space"], _FIT_STATE["basis"], _FIT_STATE["names"][k]
    i = list(space.training_names_).index(name)
    table, _ = space.reconstruct(space.training_coefficients_[i])
    start = time.perf_counter()
    # One BLAS thread: the fits run one per core, and BLAS threads on top only spin (a serial fit on
    # two cores took 9.1 s for 8 materials with OpenBLAS threads, 6.0 s without).
    with one_blas_thread():
        bake = fit(table, basis, provenance={"material": name, "source": "5-component reconstruction"})
        principled = fit_principled(table, basis)
        bake_rel, _ = bake_error(bake, table, basis)
    info = {
        "index": i,
        "bake_relative_error": float(bake_rel),
        "principled_relative_error": float(principled["relative_error"]),
        "fit_seconds": round(time.perf_counter() - start, 2),
    }
    return k, (bake, principled, info)


def _logged(results, names, log):
    """Pass ``(k, fitted)`` pairs through, logging one progress line per fitted material."""
    for done, (k, fitted) in enumerate(results, 1):
        if log:
            _, principled, info = fitted
            log(f"[{done}/{len(names)}] fitted {names[k]}: relative error bake {info['bake_relative_error']:.3f}, "
                f"Principled {principled['relative_error']:.3f}")
        yield k, fitted

