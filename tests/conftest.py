# SPDX-License-Identifier: GPL-3.0-or-later
"""Shared pytest fixtures.

Blender fixtures (keep this section to fixtures for tests that drive the real ``bpy`` wheel):

- ``bpy_available``: session; skips the test when ``import bpy`` fails in a fresh interpreter.
- ``extension_zip``: session; the development zip (``tools/build_extension.py --dev``: Blender's
  ``blender_ext.py build`` + ``validate``, no bundled wheels) built once into a temporary folder, so
  every Blender test installs an archive built the way the users' zips are.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import blender_helpers
from core.upstream.layout import DATASETS, Upstream

# --------------------------------------------------------------------------------------------
# Blender fixtures


@pytest.fixture(scope="session")
def bpy_available() -> None:
    """Skip (with the reason) unless the bpy wheel imports in a subprocess."""
    error = blender_helpers.bpy_import_error()
    if error is not None:
        pytest.skip("bpy wheel not usable: {:s}".format(error))


@pytest.fixture(scope="session")
def extension_zip(bpy_available: None, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Build and validate the development zip (``--dev``: no bundled wheels) once per session; return its path.

    The venv's Python, which is the ``bpy`` wheel's, already has scipy & co., so the wheel-less zip
    is enough here and needs no network (the release zips are tested in tests/test_packaging.py).
    Built into a temporary folder rather than ``dist/`` so tests never touch the working tree.
    """
    out_dir = tmp_path_factory.mktemp("extension_dist")
    cmd = [sys.executable, str(blender_helpers.REPO_ROOT / "tools" / "build_extension.py"), "--dev",
           "--output-dir", str(out_dir)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if proc.returncode != 0:
        pytest.fail("building the extension failed (exit code {:d}):\n{:s}\n{:s}".format(
            proc.returncode, proc.stdout, proc.stderr), pytrace=False)
    zip_path = Path(proc.stdout.strip().splitlines()[-1])
    assert zip_path.is_file(), "build_extension.py printed {!r}, which is not a file".format(str(zip_path))
    return zip_path


# --------------------------------------------------------------------------------------------
# Upstream-data fixtures (tests marked ``upstream`` skip when MATERIAL_APPEARANCE_DATA is unset)


@pytest.fixture(scope="session")
def upstream_dir() -> Path:
    """The upstream data folder named by MATERIAL_APPEARANCE_DATA; skips the test when it is unset."""
    import os

    from core.upstream import store as data

    if not os.environ.get(data.ENV_VAR):
        pytest.skip(f"{data.ENV_VAR} is not set (point it at a folder laid out like shared/upstream)")
    return data.resolve_data_dir(DATASETS)


@pytest.fixture(scope="session")
def merl_basis(upstream_dir: Path):
    """The 5-component basis built from the 100 neural MERL reconstructions, once per session (~15 s)."""
    from core.space.basis import build_from_nbrdf

    return build_from_nbrdf(Upstream(upstream_dir).nbrdf_dir)


# --------------------------------------------------------------------------------------------
# A small synthetic control space (analytic materials, scores that depend smoothly on coordinates)


def make_synthetic_space(scores: str = "predicted", n: int = 30):
    """A control space on 30 analytic materials (names m00..m29) over a subset of cells; ~2 s."""
    import numpy as np

    from core.brdf import analytic
    from core.space.control import ControlSpace, coordinates, hull_range
    from core.perception.functionals import AttributeFunctionals
    from core.brdf.grid import merl_grid
    from core.space.hull import Hull
    from core.space.pca import PCSpace, basis_cells
    from core.perception.ratings import ATTRIBUTES

    rng = np.random.default_rng(0)
    g = merl_grid()
    cells = basis_cells()[::97]
    cells = cells[g.cos_product[cells] >= 0.01]
    lobes = []
    for i in range(n):
        albedo = rng.uniform(0.05, 0.8, 3)
        alpha = rng.uniform(0.02, 0.6)
        metal = analytic.Microfacet("ggx", alpha, analytic.Conductor.metal(("gold", "silver", "copper")[i % 3]))
        lobes.append(metal if i % 2 else analytic.plastic(albedo, alpha))
    values = np.stack([lobe.evaluate(g.wi[cells], g.wo[cells]) for lobe in lobes])
    basis = PCSpace().fit(values, cells, names=[f"m{i:02d}" for i in range(n)])
    x = coordinates(basis.to_lab(basis.training_coefficients_))
    z = (x - x.mean(axis=0)) / x.std(axis=0)
    Y = 1 / (1 + np.exp(-(z @ rng.normal(size=(5, len(ATTRIBUTES)))) / 2))
    functionals = AttributeFunctionals(n_centers=6, betas=(0.5,), ridges=(0.03,)).fit(x, Y, ATTRIBUTES)
    hull = Hull(x)
    functionals.set_range(*hull_range(functionals, hull))
    return ControlSpace(basis, hull, functionals, basis.training_names_, basis.training_coefficients_,
                        {"name": "synthetic test space", "scores": scores})


@pytest.fixture(scope="session")
def synthetic_space():
    """A small predicted-score control space for tests that need one (see make_synthetic_space)."""
    return make_synthetic_space()


@pytest.fixture(scope="session")
def default_space():
    """The embedded default control space, built once per session from committed code (~25 s)."""
    from core.space.build import build_default_space

    return build_default_space(log=lambda message: None)


def even_path_share(space, every: int) -> tuple[int, float]:
    """(paths, share of them in even steps) over every ``every``-th library material of ``space``: issue 13's
    measure, as ``benchmarks/bench_uniformity.py --every`` takes it (every attribute's slider from the
    material's value to 0.9 and to 0.1 in 8 equal steps, each solved from the start; even when the
    largest coordinate step is at most twice the median; paths shorter than 0.05 skipped)."""
    from benchmarks.bench_uniformity import coordinate_steps

    ratios = [p["ratio"] for p in coordinate_steps(space, 8, False, None, lambda _: None, every) if "ratio" in p]
    return len(ratios), sum(r <= 2.0 for r in ratios) / len(ratios)


def make_custom_space(base, names=("warm", "wet", "dusty")):
    """A control space of another study: ``base``'s basis, hull and library, functionals for ``names`` (~1 s).

    Its scores are ``base``'s first ``len(names)`` attributes at the library's coordinates, renamed: what
    matters is that the keys are not the paper's, so the space brings its own vocabulary.
    """
    from core.perception.functionals import AttributeFunctionals
    from core.perception.vocabulary import Attribute, Vocabulary
    from core.space.control import ControlSpace, coordinates, hull_range

    x = coordinates(base.basis.to_lab(base.library_coefficients))
    scores = base.functionals.predict(x)[:, :len(names)]
    functionals = AttributeFunctionals(n_centers=6, betas=(0.5,), ridges=(0.03,)).fit(x, scores, names)
    functionals.set_range(*hull_range(functionals, base.hull))
    groups = ("Feel", "Feel", "Surface")
    vocabulary = Vocabulary(tuple(
        Attribute(n, n.capitalize() + "-looking", groups[i % 3], f"How {n} the material looks to the study's raters.",
                  n[:3].upper() if i == 0 else "")
        for i, n in enumerate(names)))
    return ControlSpace(base.basis, base.hull, functionals, base.library_names, base.library_coefficients,
                        {"name": "custom study space", "scores": "human"}, vocabulary)


@pytest.fixture(scope="session")
def custom_space(synthetic_space):
    """A 3-attribute control space (warm, wet, dusty) with its own vocabulary (see make_custom_space)."""
    return make_custom_space(synthetic_space)
