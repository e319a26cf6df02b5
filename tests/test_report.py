"""The analysis report on the synthetic space: page, figures, and the pieces that need rating data."""

import argparse
import json
import re
import sys

import numpy as np
import pytest

from core.report import paper as report
from core.space.control import coordinates
from core.upstream.published import FIG8_PEARSON
from core.perception.ratings import ATTRIBUTES, RatingsTable

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _check_png(path):
    from matplotlib.image import imread

    assert path.read_bytes()[:8] == PNG_SIGNATURE
    image = imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert image[..., :3].std() > 0.01  # not a blank canvas


@pytest.fixture(scope="module")
def built(synthetic_space, tmp_path_factory):
    before = _pyplot_figures()
    out = tmp_path_factory.mktemp("report")
    result = report.build_report(out, synthetic_space)
    assert _pyplot_figures() == before  # the report never touches pyplot's global state
    return out, result


def _pyplot_figures():
    # Matplotlib itself may import pyplot (Axes.boxplot does); what must not happen is a figure
    # registered with pyplot's global manager.
    plt = sys.modules.get("matplotlib.pyplot")
    return () if plt is None else tuple(plt.get_fignums())


def test_page_references_existing_valid_pngs(built):
    out, result = built
    page = (out / "index.html").read_text(encoding="utf-8")
    sources = re.findall(r"<img src='([^']+)'", page)
    assert set(sources) == {"fig6_slices.png", "fig7_mean.png", "fig8_correlation.png", "fig11_paths.png"}
    for name in sources:
        _check_png(out / name)
    assert sorted(p.name for p in out.glob("*.png")) == sorted(sources)


def test_page_says_what_is_missing(built):
    out, result = built
    page = (out / "index.html").read_text(encoding="utf-8")
    assert "Missing or substituted" in page and "no rating data" in page and "Fig. 5" in page
    assert "predicted" in page and result.fig8["n_stated"] == len(FIG8_PEARSON)
    assert -1 <= result.fig8["pearson_r_all_entries"] <= 1


def test_figures_that_need_ratings(synthetic_space, tmp_path):
    # Stand-in rating data: MERL-like names, random scores and variances, the library's coordinates.
    names = ["alum-bronze", "blue-fabric", "red-plastic", "yellow-paint", "black-phenolic", "cherry-235"] * 5
    stimuli = [f"{n}{i}_5PCs" if i else f"{n}_5PCs" for i, n in enumerate(names)]
    rng = np.random.default_rng(0)
    mos = RatingsTable(stimuli, ATTRIBUTES, rng.uniform(0, 1, (30, 14)))
    x = coordinates(synthetic_space.basis.to_lab(synthetic_space.library_coefficients))
    data = report.RatingData(mos, positions=x, variance=rng.uniform(0, 0.2, (30, 14)))
    result = report.build_report(tmp_path, synthetic_space, data)
    files = {name for name, _ in result.figures}
    assert {"fig5_cv.png", "fig7_mean.png", "fig7_agreement.png"} <= files and not result.missing
    for name in files:
        _check_png(tmp_path / name)
    caption = dict(result.figures)["fig5_cv.png"]
    assert "20 centres" in caption and "30 centres" not in caption  # 30 centres exceed a training fold of 24


def test_paper_fig8_transcription():
    m = report.paper_fig8()
    assert m.shape == (14, 14) and np.allclose(m, m.T) and np.all(np.diag(m) == 1)
    for (a, b), value in FIG8_PEARSON.items():
        assert m[ATTRIBUTES.index(a), ATTRIBUTES.index(b)] == value


@pytest.mark.parametrize("name, cluster", [
    ("gold-metallic-paint2", "paint"), ("specular-violet-phenolic", "phenolic/acrylic"), ("pink-felt", "fabric"),
    ("white-fabric2", "fabric"), ("pvc", "plastic"), ("black-soft-plastic", "plastic"), ("alum-bronze", "metallic"),
    ("two-layer-silver", "metallic"), ("alumina-oxide", "other"), ("cherry-235", "other"), ("pure-rubber", "other")])
def test_cluster_rules(name, cluster):
    assert report.cluster_of(name) == cluster


def test_rating_variance(tmp_path):
    def survey(images, ratings):
        entries = {str(k + 1): {"image": f"{img}.png", "answers": {a: str(r) for a, r in zip(ATTRIBUTES, rows)}}
                   for k, (img, rows) in enumerate(zip(images, ratings))}
        entries.update({"12": "token", "13": "list"})
        return entries

    filler = ["x"] * 10
    good = [[1] * 14] + [[3] * 14] * 10
    (tmp_path / "a.json").write_text(json.dumps(survey(["s1"] + filler, good)))
    (tmp_path / "b.json").write_text(json.dumps(survey(["s1"] + filler, [[5] * 14] + [[3] * 14] * 10)))
    control = [[5] * 14] * 11  # fails the control image: dropped
    (tmp_path / "c.json").write_text(json.dumps(survey(["blue-fabric_5PCs"] + ["s1"] * 10, control)))
    (tmp_path / "d.json").write_text("null")
    variance = report.rating_variance(tmp_path, ["s1", "x"], ATTRIBUTES)
    # s1 got 1 and 5, i.e. normalised 0 and 1: variance 0.25; x always 3.
    assert np.allclose(variance[0], 0.25) and np.allclose(variance[1], 0.0)


def test_cli_without_data_needs_a_space(monkeypatch, tmp_path, capsys, synthetic_space):
    from core.cli import CliError
    from core.cli import report as report_cli

    monkeypatch.setenv("MATERIAL_APPEARANCE_DATA", str(tmp_path / "nowhere"))
    parser = argparse.ArgumentParser()
    report_cli.add_cli(parser.add_subparsers())
    args = parser.parse_args(["report", "--out", str(tmp_path / "r")])
    with pytest.raises(CliError, match="--space"):
        args.func(args)
