# SPDX-License-Identifier: GPL-3.0-or-later
"""Starting from a Principled BSDF (core.edit.principled), without Blender.

The model checks run on a few thousand MERL cells; the start itself on the synthetic space (fast) for
the projection and hull, and on the built-in (default) space for the match figure, whose reconstruction
covers every basis cell.
"""

from __future__ import annotations

import numpy as np
import pytest

from core.edit import analytic as analytic_space
from core.errors import UsageError
from core.brdf.grid import merl_grid
from core.space.pca import basis_cells
from core.edit.principled import (
    MIN_ROUGHNESS,
    PrincipledBRDF,
    PrincipledInputs,
    ciede2000,
    into_hull,
    mean_delta_e,
    start_from_principled,
    studio_environment,
)

CELLS = basis_cells()[::397]  # ~2,600 cells spread over the basis


def test_tabulation_at_cells_equals_the_direct_evaluation():
    """The fast per-cell path and ``evaluate`` are the same formulas; the fast one casts to float32."""
    g = merl_grid()
    brdf = PrincipledBRDF(PrincipledInputs(base_color=(0.7, 0.2, 0.1), metallic=0.3, roughness=0.35,
                                           coat_weight=0.6, coat_roughness=0.2, sheen_weight=0.5))
    fast = brdf.at_cells(CELLS)
    direct = brdf.evaluate(g.wi[CELLS], g.wo[CELLS])
    np.testing.assert_allclose(fast, direct, rtol=2e-6, atol=1e-9)  # float32 rounding of each part


def test_a_metal_equals_the_cores_principled_model():
    """metallic = 1 has no diffuse and no layering: exactly the core's GGX-Schlick lobe with F0 = base colour."""
    geom = analytic_space.CellGeometry.from_cells(CELLS)
    model = analytic_space.PrincipledModel()
    p = np.array([0.9, 0.6, 0.3, 1.0, 0.4, 0.5])
    ours = PrincipledBRDF(PrincipledInputs(base_color=(0.9, 0.6, 0.3), metallic=1.0, roughness=0.4)).at_cells(CELLS)
    np.testing.assert_allclose(ours, model.evaluate(p, geom), rtol=1e-5, atol=1e-7)


def test_white_dielectric_conserves_energy_and_layers_only_add_a_lobe_where_weighted():
    from core.brdf.analytic import directional_albedo

    white = PrincipledBRDF(PrincipledInputs(base_color=(1.0, 1.0, 1.0), roughness=0.5))
    albedo = directional_albedo(white, np.array([0.0, 0.0, 1.0]), n_samples=64 * 64)
    assert np.all(albedo <= 1.0 + 1e-2) and np.all(albedo > 0.85), albedo  # quadrature error ~1e-3
    plain = PrincipledInputs(base_color=(0.5, 0.5, 0.5), roughness=0.5)
    zero_layers = PrincipledInputs(base_color=(0.5, 0.5, 0.5), roughness=0.5, coat_weight=0.0, sheen_weight=0.0,
                                   coat_roughness=0.9, sheen_roughness=0.9)
    np.testing.assert_array_equal(PrincipledBRDF(plain).at_cells(CELLS), PrincipledBRDF(zero_layers).at_cells(CELLS))
    coated = PrincipledBRDF(PrincipledInputs(base_color=(0.5, 0.5, 0.5), roughness=0.5, coat_weight=1.0,
                                             coat_roughness=0.1)).at_cells(CELLS)
    assert coated.max() > 5 * PrincipledBRDF(plain).at_cells(CELLS).max()  # the sharp coat's peak


def test_inputs_outside_the_model_are_clamped_and_said_so():
    brdf = PrincipledBRDF(PrincipledInputs(roughness=0.0, metallic=1.5, base_color=(1.2, 0.5, 0.5, 1.0)))
    assert brdf.inputs.roughness == MIN_ROUGHNESS and brdf.inputs.metallic == 1.0
    text = " ".join(brdf.notes)
    assert "perfect mirror" in text and "metallic" in text and "base color" in text
    assert PrincipledBRDF(PrincipledInputs()).notes == []  # Blender's defaults need no note (coat unused)
    with pytest.raises(UsageError, match="unknown Principled inputs"):
        PrincipledInputs.from_dict({"rougness": 0.2})
    with pytest.raises(UsageError, match="roughness must be a number"):
        PrincipledInputs(roughness="rough")


def test_ciede2000_agrees_with_scikit_image():
    """Our numpy CIEDE2000 (Blender has no scikit-image) against scikit-image's, to float rounding."""
    skimage = pytest.importorskip("skimage.color")
    rng = np.random.default_rng(1)
    a = np.column_stack([rng.uniform(0, 100, 500), rng.uniform(-90, 90, 500), rng.uniform(-90, 90, 500)])
    b = a + rng.normal(0.0, 6.0, a.shape)
    b[:20, 1:] = 0.0  # achromatic pairs take the special branch of the hue formulas
    np.testing.assert_allclose(ciede2000(a, b), skimage.deltaE_ciede2000(a, b), atol=1e-9)


def test_start_is_inside_the_hull_and_keeps_the_chromaticity(synthetic_space):
    space = synthetic_space
    start = start_from_principled(space, {"base_color": [0.05, 0.6, 0.05], "roughness": 0.3}, match=False)
    x = start.lab[:5, 0] / 100.0
    assert space.hull.contains(x, tol=1e-7)
    np.testing.assert_array_equal(start.lab[:, 1:], start.projected_lab[:, 1:])  # only L moves
    assert start.hull_distance == pytest.approx(np.linalg.norm(x - start.projected_lab[:5, 0] / 100.0), abs=1e-12)
    inside, d = into_hull(space, start.lab)
    assert d == pytest.approx(0.0, abs=1e-7)  # a point in the hull stays (up to the facets' tolerance)
    np.testing.assert_allclose(inside, start.lab, atol=1e-5)
    assert np.isnan(start.delta_e)


def test_match_figure_is_small_for_the_material_and_large_against_another(default_space):
    """The figure measures closeness: a red plastic's start is near it, far from a green metal's render."""
    red = {"base_color": [0.6, 0.03, 0.03], "roughness": 0.3}
    start = start_from_principled(default_space, red, compare_projection=True)
    assert np.isfinite(start.delta_e) and start.delta_e < 5.0, start.delta_e
    assert start.delta_e_projection <= start.delta_e + 1.0  # the hull moves a start little for a plastic
    images = start.images
    assert images["original"].shape == images["start"].shape == (32, 32, 3) and images["mask"].any()
    from core.render.imagediff import erode
    from core.render.reference import Camera, render

    other = render(PrincipledBRDF(PrincipledInputs(base_color=(0.1, 0.8, 0.2), metallic=1.0, roughness=0.2)),
                   studio_environment(), Camera(width=32, height=32), lighting_height=32, background=False)
    far = mean_delta_e(images["original"], other.image, erode(images["mask"], 1))
    assert far > 3 * start.delta_e, (far, start.delta_e)
    assert "within \N{GREEK CAPITAL LETTER DELTA}E" in start.summary()
