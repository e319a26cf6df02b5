"""Preset files: the shipped recipes, validation, round trip and application."""

import json
from pathlib import Path

import numpy as np
import pytest

from core.edit import presets
from core.perception.ratings import ATTRIBUTES

SHIPPED = sorted((Path(__file__).resolve().parents[1] / "presets").glob("*.json"))


def test_presets_are_shipped_for_the_paper_and_the_builtin_library():
    names = [p.name for p in SHIPPED]
    assert any(n.startswith("paper-fig01") for n in names) and sum(n.startswith("paper-fig12") for n in names) == 3
    assert sum(n.startswith("builtin-") for n in names) >= 4


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_presets_validate(path):
    preset = presets.load(path, attributes=ATTRIBUTES)
    assert preset.recipe.targets and preset.space in ("human", "predicted")


def test_builtin_presets_name_materials_of_the_builtin_library():
    from core.brdf.library import procedural_library

    names = {m.name for m in procedural_library()}
    for path in SHIPPED:
        preset = presets.load(path)
        if preset.space == "predicted":
            assert preset.source in names, preset.source


def _write(tmp_path, data):
    path = tmp_path / "p.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(
    "change, message",
    [
        ({"kind": "other"}, "'kind' must be"),
        ({"format_version": 3}, "format_version 3 is not supported"),
        ({"format_version": True}, "format_version True is not supported"),
        ({"start": {"lab": [[0, 0, 0]] * 5, "space_fingerprint": "x"}}, "'start' needs format_version 2"),
        ({"format_version": 2, "start": {"lab": [[0, 0]] * 5, "space_fingerprint": "x"}}, "start.lab"),
        ({"format_version": 2, "start": {"lab": [[0, 0, 0]] * 5}}, "start.space_fingerprint"),
        ({"format_version": 2, "start": []}, "'start' must be an object"),
        ({"source": ""}, "'source' must be a non-empty string"),
        ({"space": "rated"}, "'space' must be one of"),
        ({"recipe": {"targets": {"metallic": 1.5}}}, r"recipe.targets.metallic must be a number in \[0.0, 1.0\]"),
        ({"recipe": {"targets": {"shiny": 0.5}}}, "unknown attribute 'shiny'"),
        ({"recipe": {"targets": {}, "saturation": -1}}, "recipe.saturation"),
        ({"recipe": {"targets": {}, "saturation": 2.5}}, r"recipe.saturation must be a number in \[0.0, 2.0\]"),
        ({"recipe": {"targets": {}, "lightness": 21}}, r"recipe.lightness must be a number in \[0.05, 20.0\]"),
        ({"recipe": {"targets": {}, "hue_shift_deg": 361}}, "recipe.hue_shift_deg"),
        ({"recipe": {"targets": {}, "lightness": 10**400}}, r"got 1000000000000000000000000000000000000\.\.\.; see"),
        ({"result": {"lab": [[1, 2]]}}, "result.lab"),
    ],
)
def test_bad_presets_say_what_is_wrong(tmp_path, change, message):
    data = json.loads(SHIPPED[0].read_text())
    data.update(change)
    with pytest.raises(presets.PresetError, match=message):
        presets.load(_write(tmp_path, data), attributes=ATTRIBUTES)


@pytest.mark.parametrize("hue, held", [(270.0, -90.0), (-200.0, 160.0), (180.0, 180.0), (-45.0, -45.0)])
def test_a_preset_hue_beyond_half_a_turn_is_the_same_rotation_in_the_sliders_range(tmp_path, hue, held):
    # The add-on's hue property and the CLI hold -180..180 degrees; a preset's 270 is the rotation of -90.
    data = json.loads(SHIPPED[0].read_text())
    data["recipe"]["hue_shift_deg"] = hue
    assert presets.load(_write(tmp_path, data), attributes=ATTRIBUTES).recipe.hue_shift_deg == held


def test_unreadable_preset(tmp_path):
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(presets.PresetError, match="not valid JSON"):
        presets.load(tmp_path / "bad.json")


def test_apply_save_load_round_trip(synthetic_space, tmp_path):
    preset = presets.Preset("test", "m03", presets.Recipe({"glossy": 0.7}, {"metallic": 1.0}, 15.0, 1.2), "predicted")
    applied, outcome = presets.apply(synthetic_space, preset)
    assert applied.result["space_fingerprint"] == synthetic_space.fingerprint()
    presets.save(tmp_path / "t.json", applied)
    loaded = presets.load(tmp_path / "t.json", attributes=ATTRIBUTES)
    assert loaded == applied
    np.testing.assert_allclose(presets.result_lab(synthetic_space, loaded), outcome.lab)


def test_apply_refuses_a_preset_for_another_kind_of_space(synthetic_space):
    preset = presets.Preset("x", "m01", presets.Recipe({"glossy": 0.5}), "human")
    with pytest.raises(presets.PresetError, match="for a human space"):
        presets.apply(synthetic_space, preset)
