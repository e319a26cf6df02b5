"""Does editing on the default (predicted) space behave sensibly? Raise each attribute by 0.2 everywhere.

    python benchmarks/bench_default_edits.py [SPACE.npz]

For every material of the space's library and every attribute, the attribute's slider is raised by 0.2
(capped at 1) through the inverse solve; the edited BRDF is reconstructed and scored again by the
predictor itself, from the BRDF, independently of the functionals. Printed per attribute: how often
the predictor's score rose, by how much on average, and how far the other 13 predicted scores moved.
Without an argument the default space is built first (about a minute).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.space.control import ControlSpace, coordinates  # noqa: E402
from core.edit.state import edit  # noqa: E402
from core.perception.predictor import load_default, statistic_cells  # noqa: E402
from core.space.build import build_default_space  # noqa: E402


def main() -> int:
    space = ControlSpace.load(sys.argv[1]) if len(sys.argv) > 1 else build_default_space(log=lambda m: None)
    predictor = load_default()
    cells = statistic_cells()
    rows = space.basis.rows_of(cells)

    def predicted(lab):
        values = space.basis.reconstruct_cells(space.basis.from_lab(lab), rows)
        return predictor.predict_brdf(values[None], cells)[0]

    attributes = space.attributes
    rose = np.zeros(len(attributes))
    gain = np.zeros(len(attributes))
    others = np.zeros(len(attributes))
    reached = np.zeros(len(attributes))
    start = time.perf_counter()
    n = len(space.library_names)
    for coefficients in space.library_coefficients:
        lab = space.basis.to_lab(coefficients)
        before = predicted(lab)
        values = space.attribute_values(coordinates(lab))
        for k, attribute in enumerate(attributes):
            outcome = edit(space, lab, {attribute: min(values[k] + 0.2, 1.0)})
            after = predicted(outcome.lab)
            delta = after - before
            rose[k] += delta[k] > 0
            gain[k] += delta[k]
            others[k] += np.mean(np.abs(np.delete(delta, k)))
            reached[k] += outcome.reached
    print(f"{space.label}: {n} materials x {len(attributes)} attributes, slider +0.2 "
          f"({time.perf_counter() - start:.1f} s)")
    print(f"{'attribute':<10} {'rose':>6} {'mean gain':>10} {'others |moved|':>15} {'target reached':>15}")
    for k, attribute in enumerate(attributes):
        print(f"{attribute:<10} {rose[k] / n:6.1%} {gain[k] / n:+10.3f} {others[k] / n:15.3f} {reached[k] / n:15.1%}")
    print(f"{'all':<10} {rose.sum() / (n * len(attributes)):6.1%} {gain.sum() / (n * len(attributes)):+10.3f} "
          f"{others.sum() / (n * len(attributes)):15.3f} {reached.sum() / (n * len(attributes)):15.1%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
