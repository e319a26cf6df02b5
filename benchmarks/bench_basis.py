"""Benchmark: building the PC basis and moving between coefficients and full-resolution BRDFs.

    MATERIAL_APPEARANCE_DATA=../shared/upstream python benchmarks/bench_basis.py

Prints wall-clock times and ratios measured in this run (no stored baselines).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.upstream import store as data  # noqa: E402
from core.space.basis import evaluate_nbrdf_folder  # noqa: E402
from core.space.pca import PCSpace, basis_cells  # noqa: E402
from core.upstream.layout import NBRDF, Upstream  # noqa: E402


def _median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args()
    root = data.resolve_data_dir((NBRDF,))

    start = time.perf_counter()
    cells = basis_cells()
    names, values = evaluate_nbrdf_folder(Upstream(root).nbrdf_dir, cells)
    t_eval = time.perf_counter() - start
    start = time.perf_counter()
    space = PCSpace().fit(values, cells, names=names)
    t_fit = time.perf_counter() - start

    one = values[0]
    coefficients = space.project(one)
    t_project = _median_time(lambda: space.project(one), args.repeat)
    t_cells = _median_time(lambda: space.reconstruct_cells(coefficients), args.repeat)
    t_table = _median_time(lambda: space.reconstruct(coefficients), args.repeat)

    print(f"basis cells                          {len(cells):>10d}")
    print(f"evaluate {len(names)} neural reconstructions  {t_eval:10.2f} s")
    print(f"fit the 5-component basis            {t_fit:10.2f} s")
    print(f"evaluate + fit                       {t_eval + t_fit:10.2f} s")
    print(f"project one BRDF (baseline)          {t_project * 1e3:10.2f} ms")
    print(f"reconstruct at basis cells           {t_cells * 1e3:10.2f} ms   ratio {t_cells / t_project:5.2f} x projection")
    print(f"reconstruct full MERL table          {t_table * 1e3:10.2f} ms   ratio {t_table / t_project:5.2f} x projection")
    return 0


if __name__ == "__main__":
    sys.exit(main())
