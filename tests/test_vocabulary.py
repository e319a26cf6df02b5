"""The vocabulary is data: its type, the paper's instance, and a control space saving, loading and migrating it."""

import json

import numpy as np
import pytest

from core.artifact import ArtifactError
from core.perception import ratings
from core.perception.vocabulary import PAPER, Attribute, Vocabulary, VocabularyError, default_for
from core.space.control import FORMAT_VERSION, ControlSpace

# ---------------------------------------------------------------------------------------------
# The type and the paper's vocabulary


def test_the_paper_vocabulary_is_the_fourteen_in_three_groups():
    assert PAPER.names == ratings.ATTRIBUTES and len(PAPER) == 14
    assert PAPER.groups() == (
        ("Material-like", ("plastic", "rubber", "metallic", "fabric", "ceramic")),
        ("Visual", ("soft", "hard", "matte", "glossy", "bright", "rough")),
        ("Reflections", ("refstrng", "refsharp", "reftint")),
    )
    assert [PAPER[n].shown_label for n in ("refstrng", "refsharp", "reftint", "glossy")] == \
        ["Strength", "Sharpness", "Tint", "Glossy"]
    # The ratings module's views read the same data.
    assert ratings.ATTRIBUTE_LABELS == {a.name: a.label for a in PAPER}
    assert ratings.ATTRIBUTE_TOOLTIPS == {a.name: a.description for a in PAPER}


def test_json_round_trip_and_groups_in_first_appearance_order():
    v = Vocabulary((Attribute("wet", "Wet", "B", "How wet."), Attribute("warm", "Warm", "A", "How warm.", "W"),
                    Attribute("dusty", "Dusty", "B", "How dusty.")))
    assert Vocabulary.from_json(json.loads(json.dumps(v.to_json()))) == v
    assert v.groups() == (("B", ("wet", "dusty")), ("A", ("warm",)))
    assert v.index("dusty") == 2 and "warm" in v and "cold" not in v
    assert v.subset(["dusty", "wet"]).names == ("dusty", "wet")
    with pytest.raises(KeyError, match="no attribute 'cold'"):
        v["cold"]


@pytest.mark.parametrize("data, message", [
    ({"name": "x"}, "JSON list"),
    ([], "1 to 64 attributes"),
    ([{"name": "Warm", "label": "W", "group": "G", "description": "d"}], "lower-case identifier"),
    ([{"name": "warm", "label": "W", "group": "G"}], "missing field"),
    ([{"name": "warm", "label": "W", "group": "G", "description": "d", "colour": 1}], "unknown field"),
    ([{"name": "warm", "label": "", "group": "G", "description": "d"}], "label of 'warm'"),
    ([{"name": "warm", "label": "W", "group": "G", "description": 3}], "description of 'warm' must be a string"),
    ([{"name": "warm", "label": "W\nX", "group": "G", "description": "d"}], "one line"),
    ([{"name": "warm", "label": "W", "group": "G", "description": "d"}] * 2, "appears twice"),
    (["warm"], "not an object"),
])
def test_a_malformed_vocabulary_is_refused_in_one_line(data, message):
    with pytest.raises(VocabularyError, match=message) as info:
        Vocabulary.from_json(data, "test.json")
    assert str(info.value).startswith("test.json: ") and "\n" not in str(info.value)


def test_default_for_takes_the_papers_entries_and_makes_plain_ones():
    assert default_for(("glossy", "metallic")) == PAPER.subset(("glossy", "metallic"))
    mixed = default_for(("glossy", "very_wet"))
    assert mixed["glossy"] == PAPER["glossy"]
    assert mixed["very_wet"].label == "Very wet" and mixed["very_wet"].group == "Attributes"


# ---------------------------------------------------------------------------------------------
# A control space's file


def _rewrite_header(src, dst, edit):
    """Copy the archive ``src`` to ``dst`` with its JSON header changed by ``edit(header)``."""
    with np.load(src, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    header = json.loads(bytes(arrays["__header__"]).decode())
    edit(header)
    arrays["__header__"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    np.savez(dst, **arrays)


def test_a_space_without_a_vocabulary_gets_the_papers(synthetic_space):
    assert synthetic_space.vocabulary == PAPER  # all 14 keys, in the paper's order
    assert synthetic_space.n_components == synthetic_space.basis.n_components == 5


def test_a_custom_vocabulary_is_saved_and_loaded(custom_space, tmp_path):
    path = tmp_path / "custom.npz"
    custom_space.save(path)
    loaded = ControlSpace.load(path)
    assert loaded.vocabulary == custom_space.vocabulary and loaded.attributes == ("warm", "wet", "dusty")
    assert loaded.vocabulary.groups() == (("Feel", ("warm", "wet")), ("Surface", ("dusty",)))
    assert loaded.vocabulary["warm"].shown_label == "WAR"
    assert loaded.fingerprint() == custom_space.fingerprint()
    with np.load(path, allow_pickle=False) as f:
        assert json.loads(bytes(f["__header__"]).decode())["format_version"] == FORMAT_VERSION == 3


def test_the_vocabulary_must_name_the_functionals_attributes(custom_space):
    with pytest.raises(ValueError, match="must name the functionals' attributes"):
        ControlSpace(custom_space.basis, custom_space.hull, custom_space.functionals, custom_space.library_names,
                     custom_space.library_coefficients, custom_space.provenance, PAPER)


def test_a_format_1_space_of_paper_keys_is_migrated(synthetic_space, tmp_path):
    new = tmp_path / "new.npz"
    synthetic_space.save(new)

    def as_version_1(header):
        header["format_version"] = 1
        del header["meta"]["vocabulary"]
    _rewrite_header(new, tmp_path / "old.npz", as_version_1)
    old = ControlSpace.load(tmp_path / "old.npz")
    assert old.vocabulary == PAPER and old.fingerprint() == synthetic_space.fingerprint()


def test_a_format_1_space_of_other_keys_says_how_to_rebuild(custom_space, tmp_path):
    new = tmp_path / "new.npz"
    custom_space.save(new)

    def as_version_1(header):
        header["format_version"] = 1
        del header["meta"]["vocabulary"]
    _rewrite_header(new, tmp_path / "old.npz", as_version_1)
    with pytest.raises(ArtifactError) as info:
        ControlSpace.load(tmp_path / "old.npz")
    message = str(info.value)
    assert "warm, wet, dusty" in message and "python -m core build-default" in message
    assert "python -m core build-space" in message and "\n" not in message


@pytest.mark.parametrize("case", ("missing", "malformed", "other_names", "version_4"))
def test_a_damaged_vocabulary_is_refused(custom_space, tmp_path, case):
    new = tmp_path / "new.npz"
    custom_space.save(new)

    def edit(header):
        meta = header["meta"]
        if case == "missing":
            del meta["vocabulary"]
        elif case == "malformed":
            meta["vocabulary"][0]["name"] = "Warm!"
        elif case == "other_names":
            meta["vocabulary"][0]["name"] = "cold"
        else:
            header["format_version"] = FORMAT_VERSION + 1
    _rewrite_header(new, tmp_path / "bad.npz", edit)
    expected = {"missing": "a vocabulary is a JSON list", "malformed": "lower-case identifier",
                "other_names": "its vocabulary names cold, wet, dusty", "version_4": "reads version 3, 2 or 1"}[case]
    with pytest.raises(ArtifactError, match=expected) as info:
        ControlSpace.load(tmp_path / "bad.npz")
    assert "\n" not in str(info.value) and ("build-space" in str(info.value) or case == "version_4")
