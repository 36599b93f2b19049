"""Planner benchmarks: planning-call latency with 10 / 50 / 100 agents and the wall time of a 15-s closed loop.

    python tools/bench_planners.py [--calls 60]

Runs on one core (BLAS and numba threads pinned to 1). Baselines in the same process: nuPlan's IDM planner on the
same observations, and the same 15-s scenario with the log-replay ego. Targets (issue 5): PDM-Closed median
<= 10 ms with 50 agents; a 15-s closed-loop scenario in <= 2 s.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from benchscenes import platoon_scenario, road  # noqa: E402

from cosim.core import Scenario  # noqa: E402
from cosim.experiment.runner import RunConfig, simulate  # noqa: E402
from cosim.geometry import VehicleGeometry  # noqa: E402
from cosim.planning.base import Observation, PlannerInit  # noqa: E402
from cosim.planning.idm_planner import IDMPlanner  # noqa: E402
from cosim.planning.nuplan_idm import NuPlanIDMPlanner  # noqa: E402
from cosim.planning.pdm import PDMClosedPlanner  # noqa: E402

DT = 0.1


def observation(n_agents: int, step: int, rng: np.random.Generator) -> Observation:
    """The ego at x = 200 on L0 at 10 m/s; agents on the three lanes within 50 m, at 6-12 m/s."""
    ego = np.array([200.0 + 10.0 * step * DT, 0.0, 0.0, 10.0])
    x = ego[0] + rng.uniform(-50.0, 50.0, n_agents)
    lane = rng.integers(0, 3, n_agents)
    x = np.where((lane == 0) & (np.abs(x - ego[0]) < 8.0), x + 16.0, x)  # nobody inside the ego
    states = np.column_stack([x, 3.2 * lane, np.zeros(n_agents), rng.uniform(6.0, 12.0, n_agents)])
    past = np.repeat(states[:, None], 20, axis=1)  # standing still for 2 s
    return Observation(step, step * DT, np.array([ego - [1.0, 0, 0, 0], ego]), tuple(f"a{i}" for i in range(n_agents)),
                       ("vehicle",) * n_agents, states, np.tile([4.5, 1.9], (n_agents, 1)), {}, past,
                       np.ones((n_agents, 20), dtype=bool))


def latency(factory, n_agents: int, calls: int) -> tuple[float, float]:
    """Median and p95 (ms) of ``calls`` planning calls of ``factory(init, geometry)`` (a planner class or any
    callable like one) on fresh observations of ``n_agents`` agents, 0.1 s apart."""
    return interleaved_latency([factory], n_agents, calls)[0]


def interleaved_latency(factories, n_agents: int, calls: int) -> list[tuple[float, float]]:
    """``latency`` of several planners at once, each observation planned by every one in turn: a VM whose speed
    drifts over minutes (this project's 2-core VM did, by 2x) slows them alike, so their ratios hold where those of
    separate runs would not."""
    rng = np.random.default_rng(n_agents)
    planners = [make(PlannerInit(road(speed=15.0), ("L0",), None, DT), VehicleGeometry.scaled(5.176, 2.297))
                for make in factories]
    first = observation(n_agents, 0, rng)
    for planner in planners:
        planner.plan(first)  # paths, numba kernels
    times: list[list[float]] = [[] for _ in planners]
    for step in range(1, calls + 1):
        obs = observation(n_agents, step, rng)
        for planner, out in zip(planners, times, strict=True):
            t0 = time.perf_counter()
            planner.plan(obs)
            out.append((time.perf_counter() - t0) * 1e3)
    return [(statistics.median(t), float(np.percentile(t, 95))) for t in times]


def closed_loop_scenario() -> Scenario:
    return platoon_scenario(50, 151, speed=9.0, spacing=30.0, stagger=10.0, ego_x0=45.0, ego_size=(5.176, 2.297),
                            road_speed=15.0, scenario_id="bench-15s")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=60, help="planning calls per figure")
    args = parser.parse_args()
    os.environ.setdefault("COSIM_CACHE", tempfile.mkdtemp(prefix="cosim-bench-"))
    print(f"machine: {os.cpu_count()} cores (benchmark pinned to one), python {sys.version.split()[0]}\n")
    print("| figure | PDM-Closed | idm-pdm (same process, same observations) | ratio | nuPlan's IDM planner (idm) | "
          "target |")
    print("|---|---|---|---|---|---|")
    for n in (10, 50, 100):
        pdm_med, pdm_p95 = latency(PDMClosedPlanner, n, args.calls)
        idm_med, idm_p95 = latency(IDMPlanner, n, args.calls)
        nuplan_med, nuplan_p95 = latency(NuPlanIDMPlanner, n, args.calls)
        target = "median <= 10 ms" if n == 50 else ""
        print(f"| planning call, {n} agents: median / p95 (ms) | {pdm_med:.2f} / {pdm_p95:.2f} | "
              f"{idm_med:.2f} / {idm_p95:.2f} | {pdm_med / idm_med:.1f} | {nuplan_med:.2f} / {nuplan_p95:.2f} | "
              f"{target} |")
    scenario = closed_loop_scenario()
    simulate(scenario, RunConfig(planner="pdm-closed", agents="idm"))  # warm caches
    walls = {}
    for planner in ("pdm-closed", "log-replay"):
        runs = []
        for _ in range(3):
            t0 = time.perf_counter()
            simulate(scenario, RunConfig(planner=planner, agents="idm"))
            runs.append(time.perf_counter() - t0)
        walls[planner] = statistics.median(runs)
    print(f"| 15-s closed loop, 50 IDM agents (s) | {walls['pdm-closed']:.2f} | {walls['log-replay']:.2f} "
          f"(log-replay ego) | {walls['pdm-closed'] / walls['log-replay']:.1f} | | <= 2 s |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
