"""A small synthetic control space end to end: artefact, labels, editing, colour, command line."""

import json

import numpy as np
import pytest

from core.brdf import analytic
from core.brdf import merl
from core.artifact import ArtifactError
from core.cli import main
from core.space.control import ControlSpace, coordinates
from core.edit.state import (LIVE_STRIDE, adjust_colour, adjust_lightness, colour_adjusted, edit, luminance,
                          mean_reflectance, reconstruct, slider_path, slider_targets)
from core.perception.ratings import ATTRIBUTES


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


def test_coordinates_have_one_value_per_component_of_the_basis(space):
    lab = space.basis.to_lab(space.library_coefficients[0])
    assert space.n_components == space.basis.n_components == len(lab) == 5
    np.testing.assert_array_equal(coordinates(lab), lab[:, 0] / 100.0)
    assert coordinates(lab[:3]).shape == (3,)  # a basis of three components: three coordinates
    assert coordinates(np.stack([lab, lab])).shape == (2, 5)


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


def _luminance(basis, lab):
    # Measured over every basis cell (stride 1), independently of the every-16th-cell estimate the
    # colour controls use.
    return luminance(mean_reflectance(basis, basis.from_lab(lab), stride=1))


def _chromaticity(basis, lab):
    rgb = mean_reflectance(basis, basis.from_lab(lab), stride=1)
    return rgb / rgb.sum()


# Two of the synthetic space's most saturated materials: where a and b edits at fixed L moved the
# luminance most (up to 33% at saturation 2 before the colour controls held it). Its most saturated
# metal (m28) is left out: doubling its chroma in the log mapping puts one channel at 1e23 times the
# luminance, past the reconstruction's exp clip, which no reflectance scale brings back within 3%.
COLOURED = (0, 22)


@pytest.mark.parametrize("index", COLOURED)
def test_hue_and_saturation_keep_the_luminance(space, index):
    basis = space.basis
    lab = basis.to_lab(space.library_coefficients[index])
    y0 = _luminance(basis, lab)
    worst = 0.0
    for hue in np.arange(0.0, 360.0, 30.0):
        for saturation in (0.0, 0.5, 1.0, 1.5, 2.0):
            out = colour_adjusted(basis, lab, hue, saturation)
            worst = max(worst, abs(_luminance(basis, out) / y0 - 1.0))
    # The bar is 3%; the fixed point ends within 1e-4 on the cells it reads, and the other
    # cells add the every-16th-cell sampling error.
    assert worst < 0.03


def test_hue_and_saturation_set_the_chromaticity_of_the_chroma_edit(space):
    basis = space.basis
    lab = basis.to_lab(space.library_coefficients[0])
    grey = colour_adjusted(basis, lab, saturation=0.0)
    np.testing.assert_allclose(_chromaticity(basis, grey), [1 / 3, 1 / 3, 1 / 3], atol=5e-3)
    for hue, saturation in ((40.0, 1.5), (180.0, 1.0), (300.0, 0.5)):
        out = colour_adjusted(basis, lab, hue, saturation)
        # The chromaticity is that of the a, b rotation alone (only the luminance is restored).
        np.testing.assert_allclose(_chromaticity(basis, out),
                                   _chromaticity(basis, adjust_colour(lab, hue, saturation)), atol=5e-3)
    np.testing.assert_allclose(adjust_colour(lab, 360.0)[:, 1:], lab[:, 1:], atol=1e-9)
    assert np.all(adjust_colour(lab, saturation=0.0)[:, 1:] == 0)
    np.testing.assert_array_equal(colour_adjusted(basis, lab), lab)  # identity controls: untouched


def test_colour_edit_moves_the_attributes_little(space):
    lab = space.basis.to_lab(space.library_coefficients[3])
    outcome = edit(space, lab, hue_shift_deg=40.0, saturation=1.5)
    assert outcome.solve is None
    assert outcome.after == dict(zip(space.attributes, space.attribute_values(coordinates(outcome.lab)).tolist()))
    # Restoring the luminance moves L, so the attributes move by what that luminance change alone would
    # move them: compare with a pure lightness edit by the luminance ratio the a, b edit alone had.
    basis = space.basis
    ratio = _luminance(basis, adjust_colour(lab, 40.0, 1.5)) / _luminance(basis, lab)
    relit = edit(space, lab, lightness=1.0 / ratio)
    moved = max(abs(outcome.after[a] - outcome.before[a]) for a in space.attributes)
    relit_moved = max(abs(relit.after[a] - relit.before[a]) for a in space.attributes)
    assert moved < 2.0 * relit_moved + 0.01


@pytest.mark.parametrize("index", COLOURED)
@pytest.mark.parametrize("factor", (0.1, 0.5, 2.0, 4.0))
def test_lightness_scales_luminance_and_keeps_chromaticity(space, index, factor):
    # 0.1 to 4 takes the coefficients' L across the CIELab cube-root threshold (core/brdf/colour.py).
    basis = space.basis
    lab = basis.to_lab(space.library_coefficients[index])
    out = adjust_lightness(basis, lab, factor)
    assert _luminance(basis, out) / _luminance(basis, lab) == pytest.approx(factor, rel=0.03)
    np.testing.assert_allclose(_chromaticity(basis, out), _chromaticity(basis, lab), atol=5e-3)


def test_lightness_every_16th_cell_matches_all_cells(space):
    basis = space.basis
    lab = basis.to_lab(space.library_coefficients[3])
    for factor in (0.5, 2.0):
        full = colour_adjusted(basis, lab, lightness=factor, stride=1)
        live = adjust_lightness(basis, lab, factor)  # every LIVE_STRIDE-th cell only
        change = np.abs(full - lab).max()
        assert np.abs(live - full).max() < 0.03 * change
    np.testing.assert_array_equal(basis.scale_reflectance(basis.from_lab(lab), 1.0, stride=LIVE_STRIDE),
                                  basis.from_lab(lab))
    with pytest.raises(ValueError, match="factor"):
        basis.scale_reflectance(basis.from_lab(lab), [1.0, -1.0, 1.0])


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


def test_a_slider_value_gives_one_state_whatever_the_path(space):
    lab = space.basis.to_lab(space.library_coefficients[4])
    first = slider_path(space, lab, "metallic", [0.2, 0.8])
    cycles = slider_path(space, lab, "metallic", [0.2, 0.8] * 100)
    # Solved from the start each time: the same computation in one process, so equal to rounding.
    np.testing.assert_allclose(coordinates(cycles[-2].lab), coordinates(first[0].lab), atol=1e-12)
    np.testing.assert_allclose(coordinates(cycles[-1].lab), coordinates(first[1].lab), atol=1e-12)
    # The targets of a later solve: every slider set so far, the latest values winning.
    assert slider_targets({"metallic": 0.2, "glossy": 0.5}, {"metallic": 0.8}) == {"metallic": 0.8, "glossy": 0.5}


def test_edit_validates_targets(space):
    lab = space.basis.to_lab(space.library_coefficients[0])
    with pytest.raises(ValueError, match=r"must lie in \[0, 1\]"):
        edit(space, lab, {"glossy": 1.5})
    with pytest.raises(ValueError, match="saturation"):
        edit(space, lab, saturation=-1)
    # Beyond 2 the luminance cannot be held (core.limits.SATURATION): refused, not a silently wrong colour.
    with pytest.raises(ValueError, match=r"saturation must be a number in \[0, 2\]"):
        edit(space, lab, saturation=2.5)
    with pytest.raises(ValueError, match=r"saturation must be a number in \[0, 2\]"):
        colour_adjusted(space.basis, lab, 30.0, 2.01)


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
    assert "after_solve" in report  # the hue moved L after the solve, so the attributes too
    assert main(["edit", str(space_file), "--material", "m04", "--set", "glossy=0.6", "--json"]) == 0
    assert "after_solve" not in json.loads(capsys.readouterr().out)  # no colour option: the solve's values
    assert main(["edit", str(space_file), "--material", "m04", "--set", "glossy=0.6", "--lightness", "0.6",
                 "--json"]) == 0
    darker = json.loads(capsys.readouterr().out)
    assert darker["colour"]["lightness"] == 0.6 and darker["after"] != darker["after_solve"]
    assert darker["lab"] != report["lab"]
    assert main(["edit", str(space_file), "--material", "m04", "--lightness", "-1"]) == 1
    assert "--lightness -1.0: must be a number between 0.05 and 20" in capsys.readouterr().err


def test_cli_edit_marks_holds_and_says_when_they_stopped_the_target(space, space_file, capsys):
    from core.edit.state import EditState

    # A target the edit reaches without holds, and a heavy hold on another attribute that stops it.
    for name in space.library_names:
        free = EditState.from_library(space, name)
        free.set_attributes({"glossy": 0.95})
        held = EditState.from_library(space, name, hold={"matte": 1000.0})
        held.set_attributes({"glossy": 0.95})
        if free.reached and not held.reached:
            break
    else:
        pytest.skip("no library material whose glossy target a matte hold stops")
    argv = ["edit", str(space_file), "--material", name, "--set", "glossy=0.95"]
    assert main([*argv, "--hold", "matte=1000"]) == 0
    out = capsys.readouterr().out
    assert "<- held (weight 1000)" in out and "holding matte stopped it (without the holds it is reached" in out
    assert main([*argv, "--hold", "matte=1000", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["hold"] == {"matte": 1000.0}


def test_cli_edit_names_a_material_that_has_a_missed_target(space, space_file, capsys):
    from core.edit.state import EditState

    glossy = space.attribute_values(coordinates(space.basis.to_lab(space.library_coefficients)))[
        :, space.attributes.index("glossy")]
    for name in space.library_names:  # a start whose glossy slider stalls short of a value others have
        state = EditState.from_library(space, name)
        target = round(float(np.clip(glossy.min() if state.start_attributes()["glossy"] > 0.5 else glossy.max(),
                                     0.0, 1.0)), 3)
        state.set_attribute("glossy", target)
        if not state.reached and state.reaching_material() is not None:
            break
    else:
        pytest.skip("no start misses a target another library material has")
    argv = ["edit", str(space_file), "--material", name, "--set", f"glossy={target}"]
    assert main([*argv, "--json"]) == 0
    other = json.loads(capsys.readouterr().out)["reaching_material"]
    assert other is not None and other == state.reaching_material()
    assert main(argv) == 0
    assert f"; {other} has the values asked for (--material {other})" in capsys.readouterr().out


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


def test_the_colour_benchmark_reports_every_control(space, tmp_path, capsys):
    from benchmarks import bench_colour
    from core import limits

    path = tmp_path / "space.npz"
    space.save(path)
    limit = limits.SATURATION
    assert bench_colour.main([str(path), "--every", "10"]) == 0
    out = capsys.readouterr().out
    for line in ("1. luminance after saturation", "s = 2.5:", "2. largest attribute move", "f = 0.5: Bright"):
        assert line in out, out
    assert limits.SATURATION == limit  # the benchmark lifted the limit only while it ran


def test_cli_edit_says_when_nothing_is_edited_and_exports_only_merl_files(space_file, tmp_path, capsys):
    assert main(["edit", str(space_file), "--material", "m04"]) == 0
    assert "nothing edited: these are the material's own values" in capsys.readouterr().out
    assert main(["edit", str(space_file), "--material", "m04", "--set", "glossy=0.6"]) == 0
    assert "nothing edited" not in capsys.readouterr().out
    assert main(["edit", str(space_file), "--material", "m04", "--export", str(tmp_path / "x.png")]) == 1
    assert "name the file with .binary (e.g. x.binary)" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_cli_project_keeps_files_that_share_a_name(space_file, tmp_path, capsys):
    # A material's measured and neural files, or two folders' copies, share a stem: each keeps its result.
    files = []
    for folder, value in (("a", "0.3"), ("b", "0.8")):
        (tmp_path / folder).mkdir()
        files.append(tmp_path / folder / "x.binary")
        assert main(["edit", str(space_file), "--material", "m04", "--set", f"glossy={value}",
                     "--export", str(files[-1])]) == 0
    capsys.readouterr()
    assert main(["project", str(space_file), *map(str, files), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert list(result) == [str(f) for f in files]
    assert result[str(files[0])]["attributes"]["glossy"] < result[str(files[1])]["attributes"]["glossy"]
    assert main(["project", str(space_file), str(files[0]), str(files[0]), "--json"]) == 0
    assert list(json.loads(capsys.readouterr().out)) == ["x"]  # one file named twice keeps its name
    assert main(["similarity", str(space_file), *map(str, files), "--json"]) == 0
    compared = json.loads(capsys.readouterr().out)
    assert (compared["a"], compared["b"]) == (str(files[0]), str(files[1]))


def test_a_missed_target_from_far_outside_the_hull_says_so(space):
    from core.edit.state import OUTSIDE_NOTE, EditState

    inside = EditState.from_library(space, "m04")
    assert inside.start_outside() < 1e-9 and inside.outside_note() == ""  # a library material: on the hull
    far = inside.start.copy()
    far[0, 0] += 100.0  # L of the first component: 1 (L / 100) more, beyond the library there
    state = EditState(space, far, "far")
    assert state.start_outside() > OUTSIDE_NOTE
    state.set_attributes({"glossy": 1.0 if state.start_attributes()["glossy"] < 0.5 else 0.0})
    if state.reached:
        pytest.skip("the far start reached its target on this space")
    assert "outside the space's real materials, where its attributes are extrapolated" in state.status()


def test_printed_slider_values_never_read_minus_zero():
    from core.cli.common import shown

    assert shown(-0.0036) == " 0.00" and shown(-0.11) == "-0.11" and shown(0.456) == " 0.46"


@pytest.mark.parametrize("argv, message", [
    (["edit", "{space}", "--materal", "m04"], "unrecognized option --materal (did you mean --material?)"),
    (["--verison"], "unrecognized option --verison (did you mean --version?)"),
    (["project", "{space}", "x.binary", "--jsn"], "unrecognized option --jsn (did you mean --json?)"),
    (["edit", "{space}", "--material", "m04", "--export", "a.binary", "--export=b.binary"],
     "--export is given twice (--export a.binary, then --export=b.binary); give it once"),
    (["edit", "{space}", "--mat", "m04", "--ma", "m05"], "--material is given twice"),
    (["eidt", "{space}", "--json"], "invalid choice: 'eidt'"),  # a mistyped command, named as argparse does
])
def test_a_mistyped_option_is_named_before_any_missing_argument(space_file, capsys, argv, message):
    # argparse alone said "one of the arguments --material --file is required" or "COMMAND required".
    with pytest.raises(SystemExit) as exit_:
        main([a.format(space=space_file) for a in argv])
    assert exit_.value.code == 2 and message in capsys.readouterr().err


def test_abbreviated_options_and_negative_values_still_parse(space_file, capsys, tmp_path, monkeypatch):
    assert main(["edit", str(space_file), "--mat", "m04", "--set", "glossy=0.6", "--set", "rough=0.4",
                 "--hue", "-30", "--js"]) == 0  # --set takes many
    assert json.loads(capsys.readouterr().out)["colour"]["hue_shift_deg"] == -30.0
    # argparse reads a token with a space as a value, even one that begins with "--"
    monkeypatch.chdir(tmp_path)
    assert main(["edit", str(space_file), "--material", "m04", "--export", "--odd name.binary"]) == 0
    assert (tmp_path / "--odd name.binary").is_file()


def test_an_unknown_material_is_answered_with_names_spelled_like_it(space_file, capsys):
    assert main(["edit", str(space_file), "--material", "m044"]) == 1
    err = capsys.readouterr().err
    assert "no material 'm044' in this space's library" in err and "did you mean m04" in err
    assert f"`python -m core info {space_file}` lists them" in err and len(err.strip().splitlines()) == 1
