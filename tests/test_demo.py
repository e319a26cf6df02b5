"""Tests of the headless demo (core.report.demo): files written, summary validated, PNGs readable, honest labelling."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import struct

import numpy as np
import pytest

from core.cli import demo as demo_cli
from core.report import demo

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """Run ``demo --quick`` once into a fresh folder (that does not exist yet); return (rc, folder, stdout)."""
    out = tmp_path_factory.mktemp("demo") / "out"
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        rc = demo_cli.main(["--out", str(out), "--quick"])
    return rc, out, buffer.getvalue()


def _png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, f"{path.name} is not a PNG"
    assert data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    assert data.rstrip(b"\x00")[-8:-4] == b"IEND", f"{path.name} is truncated"
    return width, height


def test_writes_every_file(quick_run):
    rc, out, stdout = quick_run
    assert rc == 0
    for name in ("summary.json", *demo.PLOTS):
        assert (out / name).is_file(), name
        assert str(out / name) in stdout  # stdout says where the files are
    assert not list(out.glob(".*.tmp"))  # atomic writes leave no temporaries behind


def test_pngs_are_valid_and_sensibly_sized(quick_run):
    _, out, _ = quick_run
    for name in demo.PLOTS:
        width, height = _png_size(out / name)
        assert 400 <= width <= 4000 and 300 <= height <= 4000, (name, width, height)
        assert (out / name).stat().st_size > 10_000, name  # a blank figure compresses to a few kB


def test_summary_validates(quick_run):
    _, out, _ = quick_run
    summary = json.loads((out / "summary.json").read_text())
    assert summary["kind"] == "demo-summary"
    assert summary["format_version"] == 1
    assert summary["quick"] is True and summary["seed"] == 2016
    families = summary["library"]["families"]
    assert set(families) == set(demo.FAMILIES)
    assert summary["library"]["size"] == sum(families.values()) == len(summary["materials"])
    ratio = np.array(summary["basis"]["explained_variance_ratio"])
    assert ratio.shape == (5,) and np.all(ratio > 0) and np.all(np.diff(ratio) <= 0) and ratio.sum() <= 1
    for m in summary["materials"]:
        for key in ("L", "a", "b"):
            assert len(m[key]) == 5 and np.all(np.isfinite(m[key])), (m["name"], key)
        assert 0 <= m["relative_rmse"] < 1.5, m["name"]
    assert set(summary["timings_s"]) >= {"library_s", "tabulate_s", "fit_s", "plots_s", "total_s"}


def test_summary_is_labelled_analytic_not_human_rated(quick_run):
    _, out, _ = quick_run
    summary = json.loads((out / "summary.json").read_text())
    assert summary["data_source"] == "analytic"
    assert summary["measured"] is False
    assert summary["human_rated"] is False
    assert "analytic" in summary["text"].lower() and "not from human ratings" in summary["text"]


def test_add_cli_registers_the_demo_command():
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command", required=True)
    demo_cli.add_cli(sub)
    args = parser.parse_args(["demo", "--out", "somewhere", "--quick", "--seed", "3"])
    assert args.func is demo_cli.cmd_demo
    assert args.quick and args.seed == 3 and str(args.out) == "somewhere"


def test_out_that_is_a_file_is_a_one_line_error(tmp_path, capsys):
    target = tmp_path / "taken"
    target.write_text("not a folder")
    assert demo_cli.main(["--out", str(target), "--quick"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error:") and "not a directory" in err
