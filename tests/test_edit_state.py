"""EditState (core.edit.state): one owner of a material's edit, on the small synthetic control space."""

import json
import re

import numpy as np
import pytest

from core.edit import presets
from core.edit.state import FORMAT_VERSION, KIND, EditState, EditStateError, edit


@pytest.fixture(scope="module")
def space(synthetic_space):
    return synthetic_space


@pytest.fixture(scope="module")
def fingerprint(space):
    return space.fingerprint()


def _start(space, name="m03"):
    return space.basis.to_lab(space.library_coefficients[space.library_index(name)])


def test_a_new_state_is_its_start(space):
    state = EditState.from_library(space, "m03")
    np.testing.assert_array_equal(state.lab, _start(space))
    np.testing.assert_array_equal(state.apply(), _start(space))  # identity colour controls
    assert state.targets == {} and state.reached and not state.at_boundary and state.status() == ""
    values = state.start_attributes()
    assert state.sliders == {a: min(max(v, 0.0), 1.0) for a, v in values.items()}
    assert state.attributes() == values


def test_a_slider_gives_the_solve_from_the_start(space):
    state = EditState.from_library(space, "m03")
    outcome = state.set_attribute("metallic", 0.7)
    expected = edit(space, _start(space), {"metallic": 0.7})
    np.testing.assert_array_equal(state.lab, expected.lab)
    assert outcome.after == expected.after and state.reached == expected.reached
    # The slider set shows, and stays a target at, the value it was set to; the others follow the solve.
    assert state.targets == {"metallic": 0.7}
    assert state.sliders == {**{a: min(max(v, 0.0), 1.0) for a, v in expected.after.items()}, "metallic": 0.7}


def test_one_slider_value_gives_one_state_whatever_the_path(space):
    state = EditState.from_library(space, "m03")
    for value in [0.2, 0.8] * 10 + [0.2]:
        state.set_attribute("metallic", value)
    fresh = EditState.from_library(space, "m03")
    fresh.set_attribute("metallic", 0.2)
    np.testing.assert_array_equal(state.lab, fresh.lab)
    assert state.sliders == fresh.sliders


def test_sliders_set_stay_targets(space):
    state = EditState.from_library(space, "m03")
    state.set_attribute("glossy", 0.3)
    state.set_attribute("matte", 0.6)
    assert state.targets == {"glossy": 0.3, "matte": 0.6}
    # Solved together from the start, each at the value it was set to.
    together = edit(space, _start(space), {"glossy": 0.3, "matte": 0.6})
    np.testing.assert_array_equal(state.lab, together.lab)


def test_a_missed_target_leaves_the_other_sliders_where_they_were_set(space):
    # glossy 0.9 is reached from m03; matte 0.9 beside it is not, and the compromise moves glossy (0.57).
    state = EditState.from_library(space, "m03")
    state.set_attribute("glossy", 0.9)
    assert state.reached
    state.set_attribute("matte", 0.9)
    assert not state.reached and state.attributes(coloured=False)["glossy"] < 0.8
    assert state.targets == {"glossy": 0.9, "matte": 0.9} and state.sliders["glossy"] == 0.9
    assert re.search(r"glossy 0\.[0-7]\d \(target 0\.90\)", state.status())  # the status gives what was reached
    # Releasing matte brings glossy's own state back: once, glossy's target had become the 0.57 reached.
    state.release("matte")
    alone = EditState.from_library(space, "m03")
    alone.set_attribute("glossy", 0.9)
    np.testing.assert_array_equal(state.lab, alone.lab)
    assert state.reached and state.targets == {"glossy": 0.9}


def test_a_released_slider_follows_the_solve_again(space):
    state = EditState.from_library(space, "m03")
    state.set_attribute("glossy", 0.3)
    state.set_attribute("matte", 0.6)
    state.set_colour(hue_shift_deg=40.0)
    matte = state.targets["matte"]
    outcome = state.release("glossy")
    # As if matte alone had been moved (to the value its slider shows): one state for the sliders set.
    alone = EditState.from_library(space, "m03")
    alone.set_attribute("matte", matte)
    assert set(state.targets) == {"matte"} and state.targets == alone.targets
    np.testing.assert_array_equal(state.lab, alone.lab)
    assert state.sliders == alone.sliders and outcome.after == alone.solved_.after
    assert state.hue_shift_deg == 40.0  # the colour controls are kept
    kept = dict(state.targets)
    assert state.release(["glossy"]) is None and state.targets == kept  # not set: nothing to do
    # None left set: back at the start.
    assert state.release("matte") is None
    fresh = EditState.from_library(space, "m03")
    np.testing.assert_array_equal(state.lab, fresh.lab)
    assert state.targets == {} and state.sliders == fresh.sliders and state.status() == "" and state.reached
    with pytest.raises(EditStateError, match="cannot release unknown attribute 'shiny'"):
        state.release("shiny")


def test_colour_controls_act_after_the_solve_as_edit_applies_them(space):
    hold = {"glossy": 2.0}
    state = EditState.from_library(space, "m07", hold=hold)
    state.set_colour(hue_shift_deg=30.0, saturation=1.4, lightness=0.8)
    state.set_attribute("metallic", 0.6)
    outcome = state.outcome()
    expected = edit(space, _start(space, "m07"), {"metallic": 0.6}, hold, 30.0, 1.4, lightness=0.8)
    np.testing.assert_array_equal(outcome.lab, expected.lab)
    np.testing.assert_array_equal(outcome.uncoloured, expected.uncoloured)
    assert outcome.before == expected.before and outcome.after == expected.after
    assert outcome.reached == expected.reached and outcome.at_boundary == expected.at_boundary
    assert state.attributes() == expected.after
    # The colour controls alone solve nothing: the solved Lab stays, the edited one moves.
    solved = state.lab.copy()
    state.set_colour(lightness=1.5)
    np.testing.assert_array_equal(state.lab, solved)
    assert not np.allclose(state.apply(), outcome.lab)
    assert (state.hue_shift_deg, state.saturation, state.lightness) == (30.0, 1.4, 1.5)


def test_colour_only_edit_matches_edit_without_targets(space):
    state = EditState.from_library(space, "m05")
    state.set_colour(saturation=0.0)
    state.set_attributes({})
    outcome = state.outcome()
    expected = edit(space, _start(space, "m05"), {}, None, 0.0, 0.0)
    np.testing.assert_array_equal(outcome.lab, expected.lab)
    assert outcome.solve is None and outcome.after == expected.after


def test_status_says_how_the_solve_ended(space):
    state = EditState.from_library(space, "m03")
    state.set_attribute("glossy", 0.5)
    if state.reached:
        assert state.status().startswith("target reached")
    state.set_attributes({"metallic": 1.0, "matte": 1.0, "glossy": 1.0})  # contradictory: not all reachable
    assert not state.reached
    assert state.status().startswith("not reached") and "(target 1.00)" in state.status()


def test_a_missed_target_names_the_nearest_library_material_that_has_it(space):
    import numpy as np
    from core.space.control import coordinates

    library = coordinates(space.basis.to_lab(space.library_coefficients))
    values = space.attribute_values(library)
    k = space.attributes.index("glossy")
    for name in space.library_names:  # a start whose glossy slider stalls short of a value others have
        state = EditState.from_library(space, name)
        target = float(values[:, k].min()) if state.start_attributes()["glossy"] > 0.5 else float(values[:, k].max())
        state.set_attribute("glossy", min(max(target, 0.0), 1.0))
        if not state.reached:
            break
    else:
        pytest.skip("every glossy target was reached")
    other = state.reaching_material()
    wanted = state.requested_["glossy"]
    near = [i for i in range(len(library)) if abs(values[i, k] - wanted) <= 0.05]
    start = coordinates(state.start)
    assert other == space.library_names[min(near, key=lambda i: np.linalg.norm(library[i] - start))]
    assert state.status().endswith(f"; start from {other} to reach it")
    assert EditState.from_library(space, name).reaching_material() is None  # nothing asked yet


@pytest.mark.parametrize("call, message", [
    (lambda s: s.set_attribute("shiny", 0.5), "unknown attribute 'shiny'"),
    (lambda s: s.set_attribute("metallic", 1.5), r"must be a finite number in \[0, 1\]"),
    (lambda s: s.set_attribute("metallic", float("nan")), r"must be a finite number in \[0, 1\]"),
    (lambda s: s.set_colour(lightness=0.0), "lightness must be a positive number"),
    (lambda s: s.set_colour(lightness=float("nan")), "lightness must be a positive number"),
    (lambda s: s.set_colour(saturation=-1.0), r"saturation must be a number in \[0, 2\]"),
    (lambda s: s.set_colour(saturation=2.5), r"saturation must be a number in \[0, 2\]"),
    (lambda s: s.set_colour(saturation="2"), "saturation must be a number, got .2."),
    (lambda s: s.set_colour(hue_shift_deg=float("inf")), "hue_shift_deg must be a finite number"),
])
def test_bad_inputs_are_refused_before_anything_changes(space, call, message):
    state = EditState.from_library(space, "m03")
    before = state.to_dict(fingerprint="x")
    with pytest.raises(EditStateError, match=message):
        call(state)
    assert state.to_dict(fingerprint="x") == before


def test_construction_checks_start_and_hold(space):
    with pytest.raises(EditStateError, match="rows of 3 finite numbers"):
        EditState(space, np.zeros((4, 3)))
    with pytest.raises(EditStateError, match="rows of 3 finite numbers"):
        EditState(space, np.full((space.basis.n_components, 3), np.nan))
    with pytest.raises(EditStateError, match=r"hold\['glossy'\]"):
        EditState(space, _start(space), hold={"glossy": -1.0})
    with pytest.raises(KeyError):
        EditState.from_library(space, "no-such-material")


def test_round_trip_through_json(space, fingerprint):
    state = EditState.from_library(space, "m11", hold={"rough": 1.0})
    state.set_colour(-45.0, 0.7, 1.2)
    state.set_attribute("fabric", 0.4)
    data = json.loads(json.dumps(state.to_dict()))
    assert data["kind"] == KIND and data["format_version"] == FORMAT_VERSION
    assert data["space_fingerprint"] == fingerprint
    back = EditState.from_dict(space, data)
    np.testing.assert_array_equal(back.lab, state.lab)
    np.testing.assert_array_equal(back.start, state.start)
    np.testing.assert_array_equal(back.apply(), state.apply())
    assert (back.targets, back.sliders, back.hold, back.source) == (state.targets, state.sliders, state.hold, "m11")
    assert (back.reached, back.at_boundary, back.slide) == (state.reached, state.at_boundary, True)
    # Solving on from the restored state gives what solving on from the original gives.
    np.testing.assert_array_equal(back.set_attribute("soft", 0.6).lab, state.set_attribute("soft", 0.6).lab)


@pytest.mark.parametrize("change, message", [
    ({"kind": "perceptual-preset"}, "'kind' must be"),
    ({"format_version": 2}, "format_version 2 is not supported"),
    ({"space_fingerprint": "0" * 64}, "made in another control space"),
    ({"lab": [[1.0, 2.0]]}, "edited Lab must be"),
    ({"start": [[float("nan")] * 3] * 5}, "start's Lab must be"),
    ({"targets": {"shiny": 0.5}}, "unknown attribute 'shiny'"),
    ({"targets": {"metallic": True}}, r"targets\['metallic'\] must be a finite number"),
    ({"sliders": {"metallic": 2.0}}, r"sliders\['metallic'\] must be a finite number"),
    ({"colour": {"lightness": -1.0}}, "lightness must be"),
    ({"colour": "red"}, "'colour' an object"),
    ({"reached": "yes"}, "'reached' must be true or false"),
])
def test_damaged_stored_states_say_what_is_wrong(space, fingerprint, change, message):
    state = EditState.from_library(space, "m03")
    data = {**state.to_dict(fingerprint), **change}
    with pytest.raises(EditStateError, match=message):
        EditState.from_dict(space, data, where="state.json")
    with pytest.raises(EditStateError, match="state.json: must be a JSON object"):
        EditState.from_dict(space, [], where="state.json")


def test_restore_keeps_stored_sliders_and_checks_them(space):
    start = _start(space)
    restored = EditState.restore(space, start, start, source="m03", sliders={"metallic": 0.25}, targets={})
    assert restored.sliders == {"metallic": 0.25}
    default = EditState.restore(space, start, start)
    assert default.sliders == EditState(space, start).sliders


class _RecordingBaker:
    """Stands in for core.bake.lobes.CoefficientBaker: records the coefficients it is given."""

    def __init__(self):
        self.calls = []

    def __call__(self, coefficients, **kwargs):
        self.calls.append(("bake", np.array(coefficients), kwargs))
        return "bake"

    def lut(self, coefficients):
        self.calls.append(("lut", np.array(coefficients), {}))
        return np.zeros((2, 3, 4), dtype=np.float32)


def test_bake_and_lookup_pixels_are_of_the_edited_material(space):
    state = EditState.from_library(space, "m03")
    state.set_colour(lightness=0.6)
    state.set_attribute("metallic", 0.6)
    baker = _RecordingBaker()
    assert state.bake(baker, provenance={"step": 1}) == "bake"
    assert state.lut_pixels(baker).shape == (2, 3, 4)
    expected = space.basis.from_lab(state.apply())
    for kind, coefficients, kwargs in baker.calls:
        np.testing.assert_array_equal(coefficients, expected)
    assert baker.calls[0][2] == {"provenance": {"step": 1}}


def test_real_baker_bakes_the_edited_material(space):
    from core.bake.lobes import CoefficientBaker

    state = EditState.from_library(space, "m03")
    state.set_colour(saturation=0.5)
    baker = CoefficientBaker(space.basis)
    pixels = state.lut_pixels(baker)
    np.testing.assert_array_equal(pixels, baker.lut(space.basis.from_lab(state.apply())))
    assert not np.array_equal(pixels, baker.lut(space.basis.from_lab(state.lab)))  # the colour is in it


def test_presets_from_and_to_a_state(space, fingerprint, tmp_path):
    state = EditState.from_library(space, "m03")
    state.set_colour(20.0, 1.2, 0.9)
    state.set_attribute("metallic", 0.65)
    preset = presets.from_state(state, "mine", "a test", fingerprint)
    assert preset.recipe.targets.keys() >= {"metallic"}
    assert (preset.recipe.hue_shift_deg, preset.recipe.saturation, preset.recipe.lightness) == (20.0, 1.2, 0.9)
    path = tmp_path / "mine.json"
    presets.save(path, preset)
    loaded = presets.load(path, attributes=space.attributes)
    assert presets.stored_result(space, loaded) is not None  # its numbers check out
    again = presets.state_of(space, loaded)
    np.testing.assert_allclose(again.lab, state.lab, rtol=0, atol=1e-12)
    np.testing.assert_allclose(again.apply(), state.apply(), rtol=0, atol=1e-9)
    assert set(again.targets) == set(preset.recipe.targets)
    assert "start" not in json.loads(path.read_text()) and json.loads(path.read_text())["format_version"] == 1


def test_a_preset_of_an_own_start_records_it_and_applies_in_its_space_only(space, fingerprint, tmp_path):
    """An edit that started from an artist's material has no library source: its preset carries the start."""
    own = 0.5 * (space.basis.to_lab(space.library_coefficients[2]) + space.basis.to_lab(space.library_coefficients[7]))
    state = EditState(space, own, "Material (its Principled BSDF)")
    state.set_colour(saturation=1.3)
    state.set_attribute("glossy", 0.7)
    path = tmp_path / "own.json"
    presets.save(path, presets.from_state(state, "own", fingerprint=fingerprint))
    data = json.loads(path.read_text())
    assert data["format_version"] == 2 and data["source"] == "Material (its Principled BSDF)"
    np.testing.assert_array_equal(data["start"]["lab"], own)
    loaded = presets.load(path, attributes=space.attributes)
    again = presets.state_of(space, loaded)  # its stored result, checked against the recorded start
    np.testing.assert_array_equal(again.start, own)
    np.testing.assert_allclose(again.apply(), state.apply(), rtol=0, atol=1e-9)
    fresh = presets.state_of(space, presets.Preset(loaded.name, loaded.source, loaded.recipe, start=loaded.start))
    np.testing.assert_array_equal(fresh.start, own)  # without a result: the recipe solved from the same start
    assert set(fresh.targets) == set(loaded.recipe.targets) >= {"glossy"}
    elsewhere = dict(loaded.start, space_fingerprint="another space", space_label="another study's space")
    with pytest.raises(presets.PresetError, match="made in another space.*applies only there"):
        presets.state_of(space, presets.Preset("own", loaded.source, loaded.recipe, start=elsewhere))
    rebuilt = dict(elsewhere, space_label=space.label)  # the same space's name, other numbers
    with pytest.raises(presets.PresetError, match="another build of the space .*fingerprint differs"):
        presets.state_of(space, presets.Preset("own", loaded.source, loaded.recipe, start=rebuilt))
    with pytest.raises(presets.PresetError, match="library material 'm03' .* also carries a start"):
        presets.state_of(space, presets.Preset("own", "m03", loaded.recipe, start=loaded.start))
    outside = dict(loaded.start, lab=(np.asarray(own) * [[40.0, 1.0, 1.0]]).tolist())
    with pytest.raises(presets.PresetError, match="outside the space's hull"):
        presets.state_of(space, presets.Preset("own", loaded.source, loaded.recipe, start=outside))


def test_a_preset_without_result_is_solved_like_apply(space):
    recipe = presets.Recipe({"glossy": 0.8}, {"rough": 1.0}, 15.0, 1.1, 1.3)
    preset = presets.Preset("p", "m05", recipe)
    state = presets.state_of(space, preset)
    _, outcome = presets.apply(space, preset)
    np.testing.assert_array_equal(state.lab, outcome.uncoloured)
    np.testing.assert_array_equal(state.apply(), outcome.lab)
    assert set(state.targets) == {"glossy"}
    with pytest.raises(presets.PresetError, match="is for a human space"):
        presets.state_of(space, presets.Preset("p", "m05", recipe, space="human"))

