"""A small synthetic control space end to end: artefact, labels, editing, colour, command line."""

import json

import numpy as np
import pytest

from core import analytic, merl
from core.artifact import ArtifactError
from core.cli import main
from core.controlspace import ControlSpace, coordinates
from core.editing import LIVE_STRIDE, adjust_colour, adjust_lightness, edit, reconstruct
from core.ratings import ATTRIBUTES


@pytest.fixture(scope="module")
def space(synthetic_space):
    return synthetic_space


@pytest.fixture(scope="module")
def space_file(space, tmp_path_factory):
    path = tmp_path_factory.mktemp("space") / "space.npz"
    space.save(path)
    return path


def test_labels_say_what_the_scores_are(space):
    assert "predicted by a model, not rated by people" in space.label
    human = ControlSpace(space.basis, space.hull, space.functionals, space.library_names, space.library_coefficients,
                         {"scores": "human"})
    assert "human ratings" in human.label
    with pytest.raises(ValueError, match="provenance"):
        ControlSpace(space.basis, space.hull, space.functionals, space.library_names, space.library_coefficients,
                     {"scores": "rated"})


def test_normalised_values_span_the_unit_interval_over_the_hull(space):
    values = space.attribute_values(space.hull.vertex_points_)
    assert values.min() >= -1e-9 and values.max() <= 1 + 1e-9


def test_save_load_round_trip(space, space_file):
    loaded = ControlSpace.load(space_file)
    assert loaded.fingerprint() == space.fingerprint()
    assert loaded.library_names == space.library_names
    x = space.hull.vertex_points_[:3]
    np.testing.assert_allclose(loaded.attribute_values(x), space.attribute_values(x), rtol=1e-12)


def test_load_rejects_a_corrupted_space(space_file, tmp_path):
    bad = tmp_path / "bad.npz"
    with np.load(space_file, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    arrays["library.coefficients"] = arrays["library.coefficients"] + 1.0
    np.savez(bad, **arrays)
    with pytest.raises(ArtifactError, match="fingerprint"):
        ControlSpace.load(bad)
    (tmp_path / "empty.npz").write_bytes(b"")
    with pytest.raises(ArtifactError):
        ControlSpace.load(tmp_path / "empty.npz")


def test_edit_reaches_a_target_inside_the_hull(space):
    lab = space.basis.to_lab(space.library_coefficients[4])
    start = space.attribute_values(coordinates(lab))
    k = space.attributes.index("metallic")
    target = float(np.clip(start[k] + 0.15, 0.05, 0.95))
    outcome = edit(space, lab, {"metallic": target})
    assert outcome.after["metallic"] == pytest.approx(target, abs=2e-3) or outcome.at_boundary
    assert space.hull.contains(coordinates(outcome.lab), tol=1e-7)
    np.testing.assert_array_equal(outcome.lab[:, 1:], lab[:, 1:])  # attribute edits leave colour alone


def test_colour_edit_leaves_attributes_alone(space):
    lab = space.basis.to_lab(space.library_coefficients[3])
    outcome = edit(space, lab, hue_shift_deg=40.0, saturation=1.5)
    np.testing.assert_array_equal(outcome.lab[:, 0], lab[:, 0])
    assert outcome.before == outcome.after
    chroma = np.hypot(outcome.lab[:, 1], outcome.lab[:, 2])
    np.testing.assert_allclose(chroma, 1.5 * np.hypot(lab[:, 1], lab[:, 2]), rtol=1e-12)
    np.testing.assert_allclose(adjust_colour(lab, 360.0)[:, 1:], lab[:, 1:], atol=1e-9)
    grey = adjust_colour(lab, saturation=0.0)
    assert np.all(grey[:, 1:] == 0)


@pytest.mark.parametrize("factor", (0.5, 2.0))
def test_lightness_scales_the_reflectance_and_matches_a_full_reprojection(space, factor):
    basis = space.basis
    c = space.library_coefficients[3]
    cells = basis.reconstruct_cells(c)
    full = basis.scale_reflectance(c, factor)
    # The change equals re-projecting the scaled reconstruction (project is affine in the mapped values).
    exact = c + basis.project(factor * cells) - basis.project(cells)
    assert np.abs(basis.to_lab(full) - basis.to_lab(exact)).max() < 0.1
    live = adjust_lightness(basis, basis.to_lab(c), factor)  # every LIVE_STRIDE-th cell only
    change = np.abs(basis.to_lab(full) - basis.to_lab(c)).max()
    assert np.abs(live - basis.to_lab(full)).max() < 0.03 * change
    # What a person sees: the reflectance scales by about the factor where there is light to scale.
    ratio = basis.reconstruct_cells(full) / np.maximum(cells, 1e-12)
    bright = cells > np.percentile(cells, 50)
    assert np.median(ratio[bright]) == pytest.approx(factor, rel=0.15)
    np.testing.assert_array_equal(basis.scale_reflectance(c, 1.0, stride=LIVE_STRIDE), c)


def test_lightness_in_an_edit_moves_L_and_reports_the_new_attributes(space):
    lab = space.basis.to_lab(space.library_coefficients[3])
    darker = edit(space, lab, lightness=0.5)
    assert darker.solve is None and np.abs(darker.lab[:, 0] - lab[:, 0]).max() > 1.0
    assert darker.after == dict(zip(space.attributes, space.attribute_values(coordinates(darker.lab)).tolist()))
    assert darker.after != darker.before
    with pytest.raises(ValueError, match="lightness"):
        edit(space, lab, lightness=0.0)
    with pytest.raises(ValueError, match="lightness"):
        adjust_lightness(space.basis, lab, float("nan"))


def test_edit_validates_targets(space):
    lab = space.basis.to_lab(space.library_coefficients[0])
    with pytest.raises(ValueError, match=r"must lie in \[0, 1\]"):
        edit(space, lab, {"glossy": 1.5})
    with pytest.raises(ValueError, match="saturation"):
        edit(space, lab, saturation=-1)


def test_reconstruct_gives_a_valid_table(space):
    table, measured = reconstruct(space, space.basis.to_lab(space.library_coefficients[0]))
    assert table.shape == (90, 90, 180, 3) and np.all(table >= 0) and measured.sum() == len(space.basis.cells_)


def test_cli_info_and_edit(space, space_file, tmp_path, capsys):
    assert main(["info", str(space_file), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["scores"] == "predicted" and info["attributes"] == list(ATTRIBUTES)
    out = tmp_path / "edited.binary"
    assert main(["edit", str(space_file), "--material", "m04", "--set", "glossy=0.6", "--hold", "metallic",
                 "--hue", "10", "--export", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["targets"] == {"glossy": 0.6}
    assert set(report["before"]) == set(ATTRIBUTES) and isinstance(report["reached"], bool)
    assert len(report["coordinates"]["after"]) == 5
    table = merl.read_binary(out)
    assert table.measured.sum() == len(space.basis.cells_)
    assert report["colour"] == {"hue_shift_deg": 10.0, "saturation": 1.0, "lightness": 1.0}
    assert "after_solve" not in report
    assert main(["edit", str(space_file), "--material", "m04", "--set", "glossy=0.6", "--lightness", "0.6",
                 "--json"]) == 0
    darker = json.loads(capsys.readouterr().out)
    assert darker["colour"]["lightness"] == 0.6 and darker["after"] != darker["after_solve"]
    assert darker["lab"] != report["lab"]
    assert main(["edit", str(space_file), "--material", "m04", "--lightness", "-1"]) == 1
    assert "--lightness -1.0: must be a number between 0.05 and 20" in capsys.readouterr().err


def test_cli_edit_errors(space_file, capsys):
    assert main(["edit", str(space_file), "--material", "nope", "--set", "glossy=0.5"]) == 1
    assert "no material 'nope'" in capsys.readouterr().err
    assert main(["edit", str(space_file), "--material", "m01", "--set", "shiny=0.5"]) == 1
    assert "unknown attribute(s) shiny" in capsys.readouterr().err
    assert main(["edit", str(space_file), "--material", "m01", "--set", "glossy"]) == 1
    assert "expected NAME=VALUE" in capsys.readouterr().err


def test_cli_project_on_a_control_space_reports_attributes(space, space_file, tmp_path, capsys):
    table = analytic.tabulate(analytic.plastic([0.5, 0.2, 0.1], 0.1))
    merl.write_binary(tmp_path / "p.binary", table)
    assert main(["project", str(space_file), str(tmp_path / "p.binary"), "--json"]) == 0
    entry = json.loads(capsys.readouterr().out)["p"]
    assert set(entry["attributes"]) == set(ATTRIBUTES) and set(entry["mos"]) == set(ATTRIBUTES)
    assert entry["scores"] == "predicted"
