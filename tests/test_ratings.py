"""Raw surveys -> mean opinion scores, the ratings CSV format, and the attribute correlations.

Every filtering rule is pinned on small survey folders written here (``tmp_path``); the ``upstream`` tests
check the real surveys (via MATERIAL_APPEARANCE_DATA) against the authors' 346-stimulus matrix and Fig. 8.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np
import pytest

from core.cli import mos as mos_cli
from core.perception import ratings
from core.perception.ratings import ATTRIBUTES, RatingsTable
from core.upstream.layout import SERRANO, Upstream

CONTROL = "blue-fabric_5PCs"
FILLERS = tuple(f"9{i:02d}" for i in range(10))  # stimuli padding each survey to its 11 rated entries

# ---------------------------------------------------------------------------------------------------------------
# Building synthetic survey folders


def entry(image: str, **ratings: int) -> dict:
    """One rated entry; attributes not given are rated 3. The control attributes default to 1 on the control."""
    answers = {a: "3" for a in ATTRIBUTES}
    if image == CONTROL:
        answers.update(glossy="1", metallic="1", refsharp="1")
    answers.update({a: str(v) for a, v in ratings.items()})
    return {"image": f"{image}.png", "answers": answers}


def survey(*entries: dict, control: dict | None = None, extra: dict | None = None) -> dict:
    """A finished survey: the given entries, a passing control (unless ``control`` is given or the entries
    contain it), fillers up to 11 rated entries, then token and listID (entries 12 and 13)."""
    rated = list(entries)
    if not any(e["image"] == f"{CONTROL}.png" for e in rated):
        rated.append(control if control is not None else entry(CONTROL))
    fillers = iter(FILLERS)
    while len(rated) < 11:
        rated.append(entry(next(fillers)))
    assert len(rated) == 11
    out = {str(k): e for k, e in enumerate(rated, start=1)}
    out["12"] = {"token": "tok"}
    out["13"] = {"listID": "list_001.txt"}
    out.update(extra or {})
    return out


def write_study(root: Path, surveys: list, names: list[str] | None = None) -> Path:
    """Write surveys as ``root/surveys/pNNN.json`` (a dict is JSON-encoded, a str written as is); return it."""
    folder = root / "surveys"
    folder.mkdir(parents=True, exist_ok=True)
    for i, s in enumerate(surveys):
        (folder / f"p{i:03d}.json").write_text(s if isinstance(s, str) else json.dumps(s), encoding="utf-8")
    if names is not None:
        (root / "names.txt").write_text("\n".join(f"{n}.png" for n in names), encoding="utf-8")
    return folder


def column_surveys(stimulus: str, attribute: str, values, **fixed: int) -> list[dict]:
    """One survey per value: each participant rates ``stimulus`` with ``attribute`` = value (others 3)."""
    return [survey(entry(stimulus, **{attribute: v}, **fixed)) for v in values]


def mos_of(table: RatingsTable, stimulus: str, attribute: str) -> float:
    return float(table.row(stimulus)[table.attributes.index(attribute)])


# ---------------------------------------------------------------------------------------------------------------
# Rules, one by one


@pytest.mark.parametrize("attribute", ["glossy", "metallic", "refsharp"])
@pytest.mark.parametrize("value", [4, 5])
def test_control_image_failure_drops_the_participant(tmp_path, attribute, value):
    good = column_surveys("001", "plastic", [1, 1, 1, 1, 1])
    bad = survey(entry("001", plastic=5), control=entry(CONTROL, **{attribute: value}))
    table, report = ratings.compute_mos(write_study(tmp_path, [*good, bad]))
    assert report.participants == 6 and report.participants_kept == 5
    assert report.participants_dropped_control == ("p005.json",)
    # The dropped participant's ratings count nowhere: 001 keeps its 5 ratings of 1 and MOS 0.
    assert mos_of(table, "001", "plastic") == 0.0


@pytest.mark.parametrize("ratings_on_control", [{"glossy": 3, "metallic": 3, "refsharp": 3},
                                                {"refstrng": 5}, {"matte": 5, "bright": 5, "soft": 4}])
def test_control_image_passes_otherwise(tmp_path, ratings_on_control):
    # refstrng is not screened: the authors' script read the metallic answer in its place.
    surveys = [survey(entry("001"), control=entry(CONTROL, **ratings_on_control))]
    surveys += [survey(entry("001")) for _ in range(4)]
    _, report = ratings.compute_mos(write_study(tmp_path, surveys))
    assert report.participants_dropped_control == ()


def test_control_failure_on_a_repeated_presentation_drops(tmp_path):
    # Ten real surveys show the control twice; failing either presentation drops the participant.
    twice = survey(entry(CONTROL), entry("001"), entry(CONTROL, glossy=4))
    _, report = ratings.compute_mos(write_study(tmp_path, [twice] + [survey(entry("001"))] * 5))
    assert report.participants_dropped_control == ("p000.json",)


def test_repeated_presentations_count_twice(tmp_path):
    # As in the authors' script, an image shown twice to a participant gives two ratings: 4 participants give
    # the 5 ratings 001 needs, and both presentations enter its mean.
    twice = survey(entry("001", plastic=5), entry("001", plastic=5))
    others = column_surveys("001", "plastic", [1, 2, 5])
    table, report = ratings.compute_mos(write_study(tmp_path, [twice, *others]))
    assert "001" in table.stimuli and report.repeated_presentations == 1
    assert mos_of(table, "001", "plastic") == pytest.approx(((5 + 5 + 1 + 2 + 5) / 5 - 1) / 4)


def test_fewer_than_five_ratings_drops_the_stimulus_counted_after_screening(tmp_path):
    five = column_surveys("001", "plastic", [3] * 5)
    four = column_surveys("002", "plastic", [3] * 4)
    # 003 is rated by 5 participants, but one fails the control: 4 ratings remain, so it is dropped.
    screened = column_surveys("003", "plastic", [3] * 4)
    screened.append(survey(entry("003"), control=entry(CONTROL, metallic=5)))
    names = ["001", "002", "003", "004", CONTROL, *FILLERS]
    table, report = ratings.compute_mos(write_study(tmp_path, [*five, *four, *screened], names=names))
    assert "001" in table.stimuli
    # 004 is in names.txt but never rated: dropped with the stimuli rated too few times.
    assert set(report.stimuli_dropped_few_ratings) >= {"002", "003", "004"}
    assert "002" not in table.stimuli and "003" not in table.stimuli


def _confusing_surveys(stimulus: str, n_attributes: int, values) -> list[dict]:
    """Six participants whose ratings of ``stimulus`` on the first ``n_attributes`` attributes are ``values``."""
    attrs = [a for a in ATTRIBUTES if a not in ratings.CONTROL_ATTRIBUTES][:n_attributes]
    return [survey(entry(stimulus, **{a: v for a in attrs})) for v in values]


def test_interquartile_rule_more_than_four_attributes_with_iqr_at_least_three(tmp_path):
    # (1,1,1,1,4,4): MATLAB/hazen quartiles 1 and 4, IQR exactly 3 (numpy's default would give 1 and 3.25).
    spread = [1, 1, 1, 1, 4, 4]
    surveys = _confusing_surveys("005", 5, spread) + _confusing_surveys("004", 4, spread)
    surveys += _confusing_surveys("wide", 5, [1, 1, 3, 5, 5])  # hazen quartiles 1 and 5: IQR 4
    surveys += _confusing_surveys("under", 5, [1, 2, 3, 4, 5])  # hazen quartiles 1.75 and 4.25: IQR 2.5
    table, report = ratings.compute_mos(write_study(tmp_path, surveys))
    assert set(report.stimuli_dropped_confusing) == {"005", "wide"}
    assert "004" in table.stimuli  # exactly 4 confusing attributes is not "more than 4"
    assert "under" in table.stimuli


def test_quartiles_are_matlab_prctile_hand_computed():
    # MATLAB puts the i-th of n sorted values at percentile 100 (i - 0.5) / n. For n = 5, p = 25 falls at
    # i = 1.75 and p = 75 at i = 4.25; for n = 6 at i = 2 and i = 5.
    q1, q3 = ratings._quartiles(np.array([[1.0, 1, 1, 2, 4], [1, 2, 3, 4, 5]]), axis=1)
    np.testing.assert_allclose(q1, [1.0, 1 + 0.75 * (2 - 1)])
    np.testing.assert_allclose(q3, [2 + 0.25 * (4 - 2), 4 + 0.25 * (5 - 4)])
    q1, q3 = ratings._quartiles(np.array([1.0, 1, 1, 1, 4, 4, np.nan]), axis=0)  # NaN padding is ignored
    assert (q1, q3) == (1.0, 4.0)
    # Clamped outside the outermost plotting positions (MATLAB does the same).
    q1, q3 = ratings._quartiles(np.array([1.0, 5.0]), axis=0)
    assert (q1, q3) == (1.0, 5.0)


def test_outliers_outside_tukey_fences_are_discarded(tmp_path):
    # 001: five 3s and one 1: Q1 = Q3 = 3, fences [3, 3], the 1 is discarded -> MOS (3 - 1) / 4 = 0.5.
    # 002: (1,1,1,2,4): hazen Q1 = 1, Q3 = 2.5, fences [-1.25, 4.75] keep the 4 -> mean 1.8, MOS 0.2
    #      (numpy's default quartiles, 1 and 2, would discard it and give 0.0625).
    # 003: all 2s: Q1 = Q3 = 2, fences [2, 2] are inclusive, so every rating stays -> MOS 0.25.
    surveys = (column_surveys("001", "bright", [3, 3, 3, 3, 3, 1]) + column_surveys("002", "bright", [1, 1, 1, 2, 4])
               + column_surveys("003", "bright", [2] * 5))
    table, report = ratings.compute_mos(write_study(tmp_path, surveys))
    assert mos_of(table, "001", "bright") == 0.5
    assert mos_of(table, "002", "bright") == pytest.approx(0.2)
    assert mos_of(table, "003", "bright") == 0.25
    assert report.ratings_discarded_outliers == 1


def test_only_the_first_eleven_entries_count(tmp_path):
    # Entries past 11 are never counted, even when one holds an image: neither as a rating nor as a control.
    extra = {"12": entry("001", plastic=5), "14": entry(CONTROL, glossy=5), "15": {"listID": "list_001.txt"}}
    s = survey(entry("001", plastic=1), extra=extra)
    table, report = ratings.compute_mos(write_study(tmp_path, [s] + column_surveys("001", "plastic", [1] * 4)))
    assert report.participants_dropped_control == ()
    assert mos_of(table, "001", "plastic") == 0.0  # the 5 in entry 12 would raise it


def test_empty_incomplete_and_non_json_files_are_skipped(tmp_path):
    folder = write_study(tmp_path, column_surveys("001", "plastic", [2] * 5))
    (folder / "null.json").write_text("null")
    unfinished = survey(entry("001", plastic=5))
    del unfinished["12"], unfinished["13"]  # no token: the participant never finished
    (folder / "unfinished.json").write_text(json.dumps(unfinished))
    (folder / "token_count.m").write_text("list = dir('*.json');")
    (folder / "tokens.xls").write_bytes(b"\xd0\xcf\x11\xe0")
    table, report = ratings.compute_mos(folder)
    assert report.ignored_files == ("token_count.m", "tokens.xls")
    assert report.empty_surveys == ("null.json",) and report.incomplete_surveys == ("unfinished.json",)
    assert report.participants == 5 and mos_of(table, "001", "plastic") == 0.25


def test_the_data_stores_verified_stamp_is_not_a_survey(tmp_path):
    # fetch-data stamps a verified dataset folder with a hidden .verified.json beside surveys/: the dataset
    # folder once read as a folder of one (incomplete) survey.
    from core.upstream import store

    dataset = tmp_path / "serrano2016"
    folder = write_study(dataset, column_surveys("001", "plastic", [2] * 5))
    store.mark_verified(tmp_path, "serrano2016")
    (folder / store.STAMP_NAME).write_text("{}")  # a stray hidden file among the surveys is not one either
    assert (dataset / store.STAMP_NAME).is_file()
    for given in (dataset, folder):
        table, report = ratings.compute_mos(given)
        assert report.participants == 5 and report.incomplete_surveys == () and mos_of(table, "001", "plastic") == 0.25
        assert report.ignored_files == (store.STAMP_NAME,)


@pytest.mark.parametrize("mutate, message", [
    (lambda s: s["3"]["answers"].pop("rough"), "entry 3: no rating for ['rough']"),
    (lambda s: s["2"]["answers"].update(glossy="6"), "entry 2: glossy: rating '6'"),
    (lambda s: s["4"]["answers"].update(soft=""), "entry 4: soft: rating ''"),
    (lambda s: s.update({"5": {"token": "x"}}), "entry 5: expected"),
    (lambda s: s["1"].update(answers=[3] * 14), "entry 1: 'answers' must be an object"),
])
def test_malformed_survey_raises_naming_file_and_entry(tmp_path, mutate, message):
    bad = survey(entry("001"))
    mutate(bad)
    folder = write_study(tmp_path, [bad])
    with pytest.raises(ValueError, match="p000.json") as info:
        ratings.compute_mos(folder)
    assert message in str(info.value)


def test_unreadable_json_and_unknown_images_raise(tmp_path):
    folder = write_study(tmp_path / "a", ['{"1": {"image": '])
    with pytest.raises(ValueError, match="p000.json: not valid JSON.*survey"):
        ratings.compute_mos(folder)
    folder = write_study(tmp_path / "b", column_surveys("001", "plastic", [3] * 5), names=["002", CONTROL])
    with pytest.raises(ValueError, match=r"are not in the stimulus list \S*names.txt \(2 names\), e\.g\. \['001'"):
        ratings.compute_mos(folder)
    with pytest.raises(ValueError, match=r"no survey files"):
        ratings.compute_mos(tmp_path)
    with pytest.raises(FileNotFoundError):
        ratings.compute_mos(tmp_path / "nowhere")


def test_names_and_attributes_files_fix_the_order(tmp_path):
    folder = write_study(tmp_path, column_surveys("002", "plastic", [3] * 5), names=["002", "001", CONTROL, *FILLERS])
    # attributes.txt beside the surveys fixes the columns; ratings are looked up by key, not position.
    order = list(reversed(ATTRIBUTES))
    (tmp_path / "attributes.txt").write_text("\n".join(order) + "\n")
    table = ratings.mos_from_surveys(tmp_path)  # the dataset folder works as well as surveys/
    assert table.attributes == tuple(order)
    assert table.stimuli[:2] == ("002", CONTROL)  # names.txt order; 001 was never rated
    assert table.provenance["counts"]["stimuli_kept"] == len(table.stimuli)
    with pytest.raises(ValueError, match="refsharp"):
        ratings.compute_mos(folder, attributes=[a for a in ATTRIBUTES if a != "refsharp"])
    with pytest.raises(ValueError, match="distinct keys"):
        ratings.compute_mos(folder, attributes=["plastic", "shiny"])


def test_mos_is_mean_rating_mapped_to_unit_interval(tmp_path):
    # Ratings 1..5 map to (r - 1) / 4; six raters of 001 on hard: 1,2,3,4,5,5 (no outliers: IQR 3).
    table, _ = ratings.compute_mos(write_study(tmp_path, column_surveys("001", "hard", [1, 2, 3, 4, 5, 5])))
    assert mos_of(table, "001", "hard") == pytest.approx((20 / 6 - 1) / 4)
    assert mos_of(table, "001", "soft") == 0.5  # everyone rated 3
    assert table.complete and np.all((table.scores >= 0) & (table.scores <= 1))


def test_attribute_names_labels_and_tooltips():
    assert ATTRIBUTES == ("plastic", "rubber", "metallic", "fabric", "ceramic", "soft", "hard", "matte", "glossy",
                          "bright", "rough", "refstrng", "refsharp", "reftint")
    assert tuple(ratings.ATTRIBUTE_LABELS) == ATTRIBUTES == tuple(ratings.ATTRIBUTE_TOOLTIPS)
    assert ratings.ATTRIBUTE_LABELS["refsharp"] == "Sharpness of reflections"
    assert ratings.ATTRIBUTE_LABELS["plastic"] == "Plastic-like"
    for tip in ratings.ATTRIBUTE_TOOLTIPS.values():
        assert tip.endswith(".") and tip.count(". ") == 0  # one sentence each


# ---------------------------------------------------------------------------------------------------------------
# RatingsTable


def small_table(**kw) -> RatingsTable:
    scores = np.array([[0.1, 0.2, 0.3], [0.4, np.nan, 0.6], [1.0, 0.0, 1 / 3]])
    return RatingsTable(("a", "b", "c"), ("glossy", "matte", "plastic"), scores, kw or {"study": "unit test"})


def test_table_helpers():
    t = small_table()
    assert t.shape == (3, 3) and len(t) == 3 and not t.complete
    np.testing.assert_array_equal(t.column("matte"), [0.2, np.nan, 0.0])
    np.testing.assert_array_equal(t.row("c"), [1.0, 0.0, 1 / 3])
    sub = t.subset(["c", "a"], ["plastic"])
    assert sub.stimuli == ("c", "a") and sub.attributes == ("plastic",) and sub.provenance == t.provenance
    np.testing.assert_array_equal(sub.scores, [[1 / 3], [0.3]])
    assert t.as_dict()["b"] == {"glossy": 0.4, "plastic": 0.6}
    with pytest.raises(KeyError, match="zzz"):
        t.subset(["a", "zzz"])
    with pytest.raises(KeyError, match="rough"):
        t.column("rough")
    with pytest.raises(ValueError):
        t.scores[0, 0] = 0.5  # read-only


@pytest.mark.parametrize("stimuli, attributes, scores, match", [
    (("a", "a"), ("glossy",), [[0.1], [0.2]], "duplicate stimulus"),
    (("a",), ("glossy", "shiny"), [[0.1, 0.2]], "unknown attributes"),
    (("a",), ("glossy", "glossy"), [[0.1, 0.2]], "duplicate attributes"),
    (("a",), ("glossy",), [[1.5]], r"\[0, 1\]"),
    (("a",), ("glossy",), [[np.inf]], r"\[0, 1\]"),
    (("a", "b"), ("glossy",), [[0.1]], "shape"),
    ((" a",), ("glossy",), [[0.1]], "whitespace"),
])
def test_table_validation(stimuli, attributes, scores, match):
    with pytest.raises(ValueError, match=match):
        RatingsTable(stimuli, attributes, np.array(scores))


def test_attribute_correlation():
    rng = np.random.default_rng(0)
    x = rng.random((50, 3))
    x[:, 2] = 1 - x[:, 0]  # perfectly anti-correlated with the first
    t = RatingsTable(tuple(map(str, range(50))), ("glossy", "matte", "rough"), x)
    c = ratings.attribute_correlation(t)
    np.testing.assert_allclose(c, np.corrcoef(x.T), atol=1e-12)
    assert c[0, 2] == pytest.approx(-1)
    # With unrated pairs, each entry uses the stimuli rated on both attributes.
    y = x.copy()
    y[:5, 1] = np.nan
    cn = ratings.attribute_correlation(RatingsTable(t.stimuli, t.attributes, y))
    assert cn[0, 1] == pytest.approx(np.corrcoef(x[5:, 0], x[5:, 1])[0, 1])
    assert cn[0, 2] == pytest.approx(-1) and np.allclose(np.diag(cn), 1)


# ---------------------------------------------------------------------------------------------------------------
# Ratings CSV


@pytest.mark.parametrize("layout", ["long", "wide"])
def test_csv_round_trip_is_exact(tmp_path, layout):
    t = small_table(study="unit", counts={"kept": np.int64(3)}, files=("x", "y"))
    if layout == "wide":
        t = t.subset(attributes=["glossy", "plastic"])
    path = tmp_path / "r.csv"
    ratings.write_ratings_csv(path, t, layout=layout)
    text = path.read_text()
    assert text.splitlines()[0] == ratings.VERSION_LINE
    header = text.splitlines()[2]
    assert header == ("stimulus,attribute,score" if layout == "long" else "stimulus,glossy,plastic")
    back = ratings.read_ratings_csv(path)
    assert back.stimuli == t.stimuli and back.provenance == {"study": "unit", "counts": {"kept": 3},
                                                              "files": ["x", "y"]}
    # Attributes come back in paper order (plastic before glossy before matte).
    order = [a for a in ATTRIBUTES if a in t.attributes]
    assert back.attributes == tuple(order)
    np.testing.assert_array_equal(back.scores, t.subset(attributes=order).scores)  # bit-exact, NaN included


def test_wide_layout_refuses_unrated_pairs(tmp_path):
    with pytest.raises(ValueError, match="layout='long'"):
        ratings.write_ratings_csv(tmp_path / "r.csv", small_table(), layout="wide")
    assert not (tmp_path / "r.csv").exists()
    with pytest.raises(ValueError, match="layout"):
        ratings.write_ratings_csv(tmp_path / "r.csv", small_table(), layout="tall")


def test_plain_csv_from_another_study_reads(tmp_path):
    # No version line, a byte-order mark, CRLF, free notes, blank lines and spaces: all fine.
    path = tmp_path / "theirs.csv"
    path.write_bytes("\ufeff# exported from our study\r\n\r\nstimulus, attribute, score\r\n"
                     "mat1, glossy, 0.25\r\nmat2,glossy,1\r\n\r\nmat1,rough,0\r\n".encode())
    t = ratings.read_ratings_csv(path)
    assert t.stimuli == ("mat1", "mat2") and t.attributes == ("glossy", "rough")
    np.testing.assert_array_equal(t.scores, [[0.25, 0.0], [1.0, np.nan]])
    assert t.provenance == {"source_file": str(path)}


def _csv(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    return path


@pytest.mark.parametrize("body, match", [
    ("stimulus,attribute,score\na,shiny,0.5\n", r"line 2: unknown attribute 'shiny'"),
    ("stimulus,attribute,score\na,glossy,1.5\n", r"line 2: score 1.5 is outside \[0, 1\]"),
    ("stimulus,attribute,score\na,glossy,-0.1\n", r"line 2: score -0.1 is outside"),
    ("stimulus,attribute,score\na,glossy,0.5\nb,glossy,0.5\na,glossy,0.7\n",
     r"line 4: duplicate rating of \(a, glossy\), first given on line 2"),
    ("stimulus,attribute,score\na,glossy,\n", r"line 2: missing score"),
    ("stimulus,attribute,score\na,glossy\n", r"line 2: expected 3 fields"),
    ("stimulus,attribute,score\n,glossy,0.5\n", r"line 2: missing stimulus name"),
    ("stimulus,attribute,score\na,,0.5\n", r"line 2: missing attribute"),
    ("stimulus,attribute,score\na,glossy,high\n", r"line 2: score 'high' is not a number"),
    ("stimulus,attribute,score\na,glossy,nan\n", r"line 2: score 'nan' is not finite"),
    ("stimulus,attribute,score\n", r"line 1: the header is followed by no ratings"),
    ("stimulus,glossy,shiny\na,0.1,0.2\n", r"line 1: unknown attribute 'shiny'"),
    ("stimulus,glossy,glossy\na,0.1,0.2\n", r"line 1: attribute 'glossy' appears more than once"),
    ("stimulus,glossy,matte\na,0.1,\n", r"line 2: missing score"),
    ("stimulus,glossy,matte\na,0.1\n", r"line 2: expected 3 fields, got 2"),
    ("stimulus,glossy,matte\na,0.1,0.2\n\na,0.3,0.4\n",
     r"line 4: duplicate row for stimulus 'a', first given on line 2"),
    ("stimulus,glossy\na,2\n", r"line 2: score 2.0 is outside"),
    ("name,glossy\na,0.2\n", r"line 1: header 'name,glossy' must be"),
    ("# just a note\n", r"no header line"),
    ("# perceptual-materials ratings v2\nstimulus,glossy\na,0.2\n", r"line 1: .*v2.* not a version this code reads"),
    ("# note\n# perceptual-materials ratings v1\nstimulus,glossy\na,0.2\n", r"line 2: .* as the first line"),
    ("# perceptual-materials ratings v1\n# provenance: [1]\nstimulus,glossy\na,0.2\n", r"line 2: provenance must"),
    ("# perceptual-materials ratings v1\n# provenance: {oops\nstimulus,glossy\na,0.2\n", r"line 2: not valid JSON.*provenance"),
])
def test_csv_validation_errors_name_lines(tmp_path, body, match):
    path = _csv(tmp_path, body)
    with pytest.raises(ValueError, match=match) as info:
        ratings.read_ratings_csv(path)
    assert str(path) in str(info.value)


def test_csv_lists_every_problem_at_once(tmp_path):
    rows = "".join(f"s{i},glossy,{1 + i}\n" for i in range(12))
    path = _csv(tmp_path, "# perceptual-materials ratings v1\nstimulus,attribute,score\ns0,rough,x\n" + rows)
    with pytest.raises(ValueError) as info:
        ratings.read_ratings_csv(path)
    msg = str(info.value)
    assert "line 3: score 'x'" in msg and "line 5: score 2.0" in msg and "more problem(s)" in msg
    assert "line 4:" not in msg  # s0,glossy,1 is valid


# ---------------------------------------------------------------------------------------------------------------
# Command line


def _cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="core")
    mos_cli.add_cli(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_writes_wide_csv_and_reports(tmp_path, capsys):
    folder = write_study(tmp_path, column_surveys("001", "plastic", [1, 2, 3, 4, 5]))
    out = tmp_path / "out" / "mos.csv"
    assert _cli(["mos", str(folder), "--out", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert lines[0] == ratings.VERSION_LINE and lines[2] == "stimulus," + ",".join(ATTRIBUTES)
    assert len(lines) == 3 + len(ratings.read_ratings_csv(out).stimuli)
    err = capsys.readouterr().err
    assert "participants: 5" in err and "kept" in err


def test_cli_error_is_one_line(tmp_path, capsys):
    assert _cli(["mos", str(tmp_path / "nowhere"), "--out", str(tmp_path / "mos.csv")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "mos.csv").exists()


# ---------------------------------------------------------------------------------------------------------------
# The real surveys


@pytest.fixture(scope="module")
def real():
    from core.upstream import store as data

    if not os.environ.get(data.ENV_VAR):
        pytest.skip(f"{data.ENV_VAR} is not set")
    folder = Upstream(data.resolve_data_dir((SERRANO,))).surveys_dir
    return ratings.compute_mos(folder)


@pytest.mark.upstream
def test_real_surveys_reproduce_the_authors_matrix(real):
    table, report = real
    assert table.shape == (346, 14) and table.attributes == ATTRIBUTES
    assert (report.merl_kept, report.synthesized_kept) == (82, 264)
    assert sum(map(ratings.is_merl, table.stimuli)) == 82
    assert table.complete and table.scores.min() >= 0 and table.scores.max() <= 1
    assert table.stimuli[0] == "001" and CONTROL in table.stimuli  # the control is a stimulus too
    # Each filtering step, as counted on the published data.
    assert report.survey_files == 405 and report.ignored_files == ("token_count.m", "tokens.xls")
    assert report.participants == 405 and len(report.participants_dropped_control) == 103
    assert report.participants_kept == 302 and report.stimuli_rated == 400
    assert len(report.stimuli_dropped_few_ratings) == 28 and len(report.stimuli_dropped_confusing) == 26


@pytest.mark.upstream
@pytest.mark.parametrize("name, value, kept", [
    ("CONTROL_ATTRIBUTES", ("glossy", "metallic", "refsharp", "refstrng"), 339),  # the authors' intent, not code
    ("CONTROL_FAIL_RATINGS", (5,), 373),
    ("MIN_RATINGS", 6, 308),
    ("MAX_CONFUSING_ATTRIBUTES", 3, 320),  # ">= 4 attributes" instead of "> 4"
    ("CONFUSING_IQR", 2.5, 300),
])
def test_real_count_depends_on_each_rule(real, monkeypatch, name, value, kept):
    # Guards the test above: every rule, read any other way, changes the published count.
    monkeypatch.setattr(ratings, name, value)
    _, report = ratings.compute_mos(real[0].provenance["survey_dir"])
    assert report.stimuli_kept == kept


@pytest.mark.upstream
def test_real_correlations_match_fig8(real):
    table, _ = real
    c = ratings.attribute_correlation(table)
    i = ATTRIBUTES.index
    fig8 = {("glossy", "matte"): -0.91, ("refstrng", "refsharp"): 0.94, ("glossy", "refstrng"): 0.92,
            ("hard", "soft"): -0.85, ("rough", "matte"): 0.74, ("metallic", "rubber"): -0.71}
    for (a, b), expected in fig8.items():
        assert c[i(a), i(b)] == pytest.approx(expected, abs=0.05), (a, b)
    np.testing.assert_allclose(c, c.T)


@pytest.mark.upstream
def test_real_table_round_trips_through_the_cli_csv(real, tmp_path):
    table, _ = real
    path = tmp_path / "mos.csv"
    ratings.write_ratings_csv(path, table, layout="wide")
    back = ratings.read_ratings_csv(path)
    assert back.stimuli == table.stimuli and back.attributes == table.attributes
    np.testing.assert_array_equal(back.scores, table.scores)
    assert back.provenance["counts"]["stimuli_kept"] == 346
