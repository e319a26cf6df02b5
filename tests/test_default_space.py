"""The embedded default: built offline from committed code, labelled as predicted everywhere."""

import json

import numpy as np
import pytest

from core import presets
from core.cli import main
from core.controlspace import ControlSpace, coordinates
from core.editing import edit
from core.ratings import ATTRIBUTES


def test_built_from_committed_code_and_labelled_predicted(default_space):
    assert default_space.score_kind == "predicted"
    assert "predicted by a model, not rated by people" in default_space.label
    assert "predicted by" in default_space.provenance["ratings"]["source"]
    assert "human" not in default_space.label.replace("human mean opinion", "")
    assert len(default_space.library_names) == 100 and default_space.attributes == ATTRIBUTES


def test_rebuild_is_bit_for_bit_identical(default_space, tmp_path):
    from core.spaces import build_default_space

    default_space.save(tmp_path / "a.npz")
    build_default_space(log=lambda message: None).save(tmp_path / "b.npz")
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()


def test_cli_output_says_predicted(default_space, tmp_path, capsys):
    path = tmp_path / "default.npz"
    default_space.save(path)
    assert main(["info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["scores"] == "predicted" and "predicted" in info["label"]
    assert main(["edit", str(path), "--material", "red-fabric", "--set", "metallic=0.9", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["scores"] == "predicted" and "predicted" in report["space"]


def test_presets_made_with_it_record_the_label(default_space):
    preset = presets.load(next(p for p in presets_dir().glob("builtin-*.json")))
    applied, _ = presets.apply(default_space, preset)
    assert "predicted" in applied.result["space_label"]


def presets_dir():
    from pathlib import Path

    return Path(__file__).resolve().parents[1] / "presets"


@pytest.mark.parametrize("attribute", ["metallic", "glossy", "rough", "fabric"])
def test_raising_an_attribute_raises_it(default_space, attribute):
    k = default_space.attributes.index(attribute)
    rose = 0
    for name in ("red-fabric", "gold-rough", "white-ceramic", "black-rubber", "blue-plastic-matte"):
        lab = default_space.basis.to_lab(default_space.library_coefficients[default_space.library_index(name)])
        before = default_space.attribute_values(coordinates(lab))[k]
        target = min(before + 0.2, 1.0)
        outcome = edit(default_space, lab, {attribute: target})
        rose += outcome.reached or outcome.after[attribute] > before + 0.5 * (target - before)
    assert rose >= 4


def test_saved_default_space_loads(default_space, tmp_path):
    default_space.save(tmp_path / "d.npz")
    loaded = ControlSpace.load(tmp_path / "d.npz")
    np.testing.assert_array_equal(loaded.library_coefficients, default_space.library_coefficients)


def test_a_slider_value_gives_one_state_after_100_cycles(default_space):
    # The case: metallic 0.2 <-> 0.8, 100 times. Solved from the start material each time (as
    # the add-on does), each state is the same computation in one process: equal to rounding (1e-12
    # in L / 100 units; chained solves from the last state drifted 0.515 and kept growing).
    from core.editing import slider_path

    lab = default_space.basis.to_lab(default_space.library_coefficients[default_space.library_index("red-fabric")])
    first = slider_path(default_space, lab, "metallic", [0.2, 0.8])
    cycles = slider_path(default_space, lab, "metallic", [0.2, 0.8] * 100)
    for a, b in ((cycles[-2], first[0]), (cycles[-1], first[1])):
        np.testing.assert_allclose(coordinates(a.lab), coordinates(b.lab), atol=1e-12)
    assert abs(cycles[-1].after["metallic"] - 0.8) < 2e-3 and abs(cycles[-2].after["metallic"] - 0.2) < 2e-3


def test_metallic_is_not_flat_over_the_fabrics(default_space):
    # The logistic link put every library fabric at a metallic logit of -2.4 to -2.9, where it is nearly
    # flat; functionals fitted on those scores had |grad| 0.011-0.055 there, the lowest 4% of the library
    # median (0.29). Fitted on the logits, every fabric keeps well over 15% of the median.
    x = coordinates(default_space.basis.to_lab(default_space.library_coefficients))
    k = default_space.attributes.index("metallic")
    g = np.linalg.norm(default_space.functionals.gradient_normalised(x)[:, k], axis=-1)
    fabrics = [i for i, n in enumerate(default_space.library_names) if "fabric" in n]
    assert len(fabrics) >= 10 and g[fabrics].min() > 0.15 * np.median(g)
    assert "logit" in default_space.provenance["ratings"]["functional_scale"]
