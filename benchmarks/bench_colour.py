"""What do the colour controls keep? Luminance and attributes under hue, saturation and lightness.

    python benchmarks/bench_colour.py SPACE.npz [--every N]

For every ``--every``-th library material of the space, each colour control is applied alone (in 4, all
three together), as the
add-on, the presets and the command line apply it (:func:`core.edit.state.colour_adjusted`), and printed:

1. Luminance (:func:`core.edit.state.mean_reflectance`, every basis cell) after saturation 2, 2.25,
   2.5 and 3 at hues 0, 120 and -120 degrees, against the material's: how many edits moved it by more
   than 3%, and the worst factor. (2 is the sliders' limit, :data:`core.limits.SATURATION`; the larger
   values go through the same code with the limit lifted, to show why it is there.)
2. Attributes under saturation 0, 0.5, 1.5 and 2 at hues 0, 90 and 180: per edit the largest move of
   any normalised attribute; its median, the share of edits over 0.05 and over 0.2, and the largest.
3. Attributes under lightness 0.5 and 2: Bright's median move, the share of materials where Bright moves
   most, and the largest move of the other attributes (median and max).
4. Luminance under all three at once, at the ends of their ranges (hues 90 and 180, saturation 0 and 2,
   lightness 0.05 and 20): the luminance against the material's times the lightness, per lightness.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from unittest import mock

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core import limits  # noqa: E402
from core.edit import state  # noqa: E402
from core.space.control import ControlSpace, coordinates  # noqa: E402


def luminance_of(space: ControlSpace, lab: np.ndarray) -> float:
    """CIE Y of the direction-averaged reflectance of per-PC Lab (K, 3), over every basis cell."""
    return float(state.luminance(state.mean_reflectance(space.basis, space.basis.from_lab(lab), stride=1)))


def attribute_moves(space: ControlSpace, labs: np.ndarray, **controls) -> np.ndarray:
    """Per material, the attribute moves (n, n_attr) of one colour edit ``controls``."""
    out = np.stack([state.colour_adjusted(space.basis, lab, **controls) for lab in labs])
    return space.attribute_values(coordinates(out)) - space.attribute_values(coordinates(labs))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("space", help="control space .npz")
    parser.add_argument("--every", type=int, default=1, help="only every N-th library material (1: all)")
    args = parser.parse_args(argv)
    space = ControlSpace.load(args.space)
    labs = space.basis.to_lab(space.library_coefficients)[:: max(1, args.every)]
    print(f"{space.label}: {len(labs)} library materials")

    print("\n1. luminance after saturation s (hues 0, 120, -120 degrees):")
    before = np.array([luminance_of(space, lab) for lab in labs])
    with mock.patch.object(limits, "SATURATION", (0.0, np.inf)):  # past the limit, to show why it is there
        for saturation in (2.0, 2.25, 2.5, 3.0):
            factors = np.array([luminance_of(space, state.colour_adjusted(space.basis, lab, hue, saturation)) / y
                                for hue in (0.0, 120.0, -120.0) for lab, y in zip(labs, before)])
            worst = float(np.max(np.maximum(factors, 1.0 / factors)))
            print(f"  s = {saturation}: {int(np.sum(np.abs(factors - 1.0) > 0.03))} of {len(factors)} edits "
                  f"moved it by more than 3%; worst factor {worst:.4g}")

    print("\n2. largest attribute move per edit, under saturation s (hues 0, 90, 180 degrees):")
    for saturation in (0.0, 0.5, 1.5, 2.0):
        moves = np.concatenate([np.abs(attribute_moves(space, labs, hue_shift_deg=hue, saturation=saturation))
                                .max(axis=1) for hue in (0.0, 90.0, 180.0)])
        print(f"  s = {saturation}: median {np.median(moves):.3f}, over 0.05 on {100 * np.mean(moves > 0.05):.0f}%, "
              f"over 0.2 on {100 * np.mean(moves > 0.2):.0f}%, max {moves.max():.3f} ({len(moves)} edits)")

    print("\n3. attributes under lightness f:")
    k = space.attributes.index("bright") if "bright" in space.attributes else None
    for lightness in (0.5, 2.0):
        moves = attribute_moves(space, labs, lightness=lightness)
        if k is None:
            print(f"  f = {lightness}: largest move median {np.median(np.abs(moves).max(axis=1)):.3f}")
            continue
        others = np.abs(np.delete(moves, k, axis=1)).max(axis=1)
        print(f"  f = {lightness}: Bright moves by a median {np.median(moves[:, k]):+.3f} and moves most on "
              f"{100 * np.mean(np.abs(moves[:, k]) >= others):.0f}% of materials; the largest other move: "
              f"median {np.median(others):.3f}, max {others.max():.3f}")

    print("\n4. luminance under hue, saturation and lightness together (hues 90, 180; s 0, 2):")
    for lightness in (0.05, 20.0):
        factors = np.array([luminance_of(space, state.colour_adjusted(space.basis, lab, hue, saturation, lightness))
                            / (lightness * y) for hue in (90.0, 180.0) for saturation in (0.0, 2.0)
                            for lab, y in zip(labs, before)])
        worst = float(np.max(np.maximum(factors, 1.0 / factors)))
        print(f"  f = {lightness}: {int(np.sum(np.abs(factors - 1.0) > 0.03))} of {len(factors)} edits off by more "
              f"than 3%; worst factor {worst:.4g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
