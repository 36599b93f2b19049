"""Fitting benchmarks: a per-log fit of 50 (fitted) agents x 200 steps, and the city-level fit of the shipped set.

    python tools/bench_behavior.py

One core (numba and BLAS threads pinned to 1). Baseline in the same process: a single IDM rollout of the same log
(one grid point), so the ratio is the cost of the search. Targets (issue 6): <= 2 s for the per-log fit over at
least 5,000 grid points; <= 60 s for the city-level fit of the whole shipped set.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from benchscenes import platoon_scenario  # noqa: E402

from cosim.behavior.fit import DEFAULT_GRID, fit, fit_logs, grid_points  # noqa: E402
from cosim.behavior.idm import following_data, rollout_errors  # noqa: E402
from cosim.scenario import find_scenarios, load  # noqa: E402

SHIPPED = Path(__file__).resolve().parents[1] / "scenarios" / "synthetic-cities"


def main() -> int:
    print(f"machine: {os.cpu_count()} cores (benchmark pinned to one), python {sys.version.split()[0]}\n")
    # 53 vehicles on three lanes: the three front ones follow nobody, so 50 are fitted
    scenario = platoon_scenario(53, 200, speed=10.0, spacing=30.0, stagger=10.0, ego_x0=20.0, ego_size=(4.5, 1.8),
                                road_speed=20.0, scenario_id="bench-fit")
    data = following_data(scenario)
    mask = data.identifiable()
    rollout_errors(np.array([[10.0, 1.0, 1.5, 1.0, 2.0]]), data, mask)  # compile / load the kernel
    t0 = time.perf_counter()
    rollout_errors(np.array([[10.0, 1.0, 1.5, 1.0, 2.0]]), data, mask)
    one = time.perf_counter() - t0
    t0 = time.perf_counter()
    fit_logs([data])
    per_log = time.perf_counter() - t0
    n_grid = len(grid_points(DEFAULT_GRID))
    print("| figure | fit | baseline (same process) | ratio | target |")
    print("|---|---|---|---|---|")
    print(f"| per-log fit, {int(mask.sum())} agents x 200 steps, {n_grid} + 2 x 243 grid points (s) | {per_log:.2f} | "
          f"{one * 1e3:.2f} ms (one rollout) | {per_log / one:.0f} | <= 2 s |")
    scenarios = [load(f) for f in find_scenarios([SHIPPED])]
    t0 = time.perf_counter()
    doc = fit(scenarios, "city", progress=False)
    city = time.perf_counter() - t0
    agents = sum(v["n_agents"] for v in doc["params"].values())
    print(f"| city-level fit, shipped set ({len(scenarios)} logs, {agents} agents) (s) | {city:.1f} | - | - | "
          f"<= 60 s |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
