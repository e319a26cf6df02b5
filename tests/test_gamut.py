"""Gamut-mapping guidance (Fig. 15) on the synthetic space: into a box or a printable hull, one attribute held."""

import json

import numpy as np
import pytest

from core.edit import gamut
from core.cli import main
from core.space.control import coordinates
from core.space.hull import Hull


def run(argv, capsys):
    """Run a sub-command through core.cli.main: exit code and everything it printed."""
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out + captured.err


@pytest.fixture(scope="module")
def coords(synthetic_space):
    return coordinates(synthetic_space.basis.to_lab(synthetic_space.library_coefficients))


def _reachable(space, box, attribute, n=20000):
    """Range of the attribute over uniform samples of the box that lie in the space's hull."""
    samples = np.random.default_rng(0).uniform(box.lo, box.hi, (n, box.dim))
    samples = samples[space.hull.contains(samples)]
    assert len(samples) > 100
    values = space.attribute_values(samples)[:, space.attributes.index(attribute)]
    return values.min(), values.max()


def test_box_mapping_keeps_the_attribute(synthetic_space, coords):
    centre = np.median(coords, axis=0)
    half = 0.6 * coords.std(axis=0)
    box = gamut.Box(centre - half, centre + half)
    lo, hi = _reachable(synthetic_space, box, "glossy")
    k = synthetic_space.attributes.index("glossy")
    values = synthetic_space.attribute_values(coords)[:, k]
    tested = 0
    for i in np.flatnonzero([not box.contains(x) for x in coords]):
        if not lo + 0.02 < values[i] < hi - 0.02:
            continue  # the box cannot show this glossiness at all
        result = gamut.gamut_map(synthetic_space, coords[i], "glossy", box)
        assert result.inside and box.contains(result.x) and synthetic_space.hull.contains(result.x)
        assert abs(result.drift) < 0.02, (i, result)
        assert result.distance > 0 and not result.was_inside
        tested += 1
    assert tested >= 3


def test_printable_hull_mapping(synthetic_space, coords):
    printable = [1, 4, 6, 9, 13, 17, 20, 24]
    hull = Hull(coords[printable])
    k = synthetic_space.attributes.index("metallic")
    values = synthetic_space.attribute_values(coords)[:, k]
    lo, hi = values[printable].min(), values[printable].max()
    # A continuous attribute over a convex set takes every value between its vertices' values.
    candidates = [i for i in range(len(coords)) if i not in printable and not hull.contains(coords[i])
                  and lo < values[i] < hi]
    assert candidates
    for i in candidates[:4]:
        result = gamut.gamut_map(synthetic_space, coords[i], "metallic", hull)
        assert result.inside and hull.contains(result.x, tol=1e-7)
        assert abs(result.drift) < 0.02 and result.method == "iso-contour"


def test_inside_stays_and_unreachable_values_report_their_drift(synthetic_space, coords):
    box = gamut.Box(coords.min(axis=0) - 1, coords.max(axis=0) + 1)
    result = gamut.gamut_map(synthetic_space, coords[3], "bright", box)
    assert result.method == "already inside" and np.array_equal(result.x, coords[3]) and result.drift == 0
    k = synthetic_space.attributes.index("bright")
    i = int(np.argmax(synthetic_space.attribute_values(coords)[:, k]))
    centre = synthetic_space.hull.vertex_points_.mean(axis=0)  # inside: the hull is convex
    tiny = gamut.Box(centre - 0.02, centre + 0.02)
    result = gamut.gamut_map(synthetic_space, coords[i], "bright", tiny)
    assert result.inside and result.method == "least drift" and result.drift < -0.05
    far = gamut.Box(coords.max(axis=0) + 1, coords.max(axis=0) + 2)
    with pytest.raises(ValueError, match="does not overlap"):
        gamut.gamut_map(synthetic_space, coords[i], "bright", far)


def test_box_validation():
    with pytest.raises(ValueError, match="exceed"):
        gamut.Box([0, 0], [1, 0])
    with pytest.raises(ValueError, match="finite"):
        gamut.Box([0, np.nan], [1, 1])


def test_cli(synthetic_space, coords, tmp_path, capsys):
    path = tmp_path / "space.npz"
    synthetic_space.save(path)
    centre, half = np.median(coords, axis=0), 0.6 * coords.std(axis=0)
    box = ",".join(f"{v:.4f}" for v in centre - half) + ":" + ",".join(f"{v:.4f}" for v in centre + half)
    code, out = run(["gamut", str(path), "--material", "m05", "--keep", "glossy", f"--box={box}", "--json"], capsys)
    assert code == 0
    report = json.loads(out)
    assert report["inside"] and report["attribute"] == "glossy" and "drift" in report
    code, out = run(["gamut", str(path), "--material", "m05", "--keep", "glossy",
                     "--printable", "m01,m04,m06,m09,m13,m17,m20,m24"], capsys)
    assert code == 0 and "inside the target set: yes" in out
    for keep, bad in (("glossy", ["--box=1,2:3"]), ("glossy", ["--printable", "m01,m02"]),
                      ("shiny", [f"--box={box}"])):
        argv = ["gamut", str(path), "--material", "m05", "--keep", keep, *bad]
        code, out = run(argv, capsys)
        assert code == 1 and out.startswith("error:") and len(out.strip().splitlines()) == 1
