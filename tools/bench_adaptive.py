"""AdaptiveDriver latency: median and p95 planning call of each world source beside PDM-Closed, in the same process,
on the same observations, at 10 / 50 / 100 agents.

    python tools/bench_adaptive.py [--calls 60]

Runs on one core (BLAS, numba and torch threads pinned to 1), each set-up's calls interleaved with PDM-Closed's on
the same observations (the ratio is of the same minutes). Observations are bench_planners.py's (a three-lane
road, agents within 50 m at 6-12 m/s); each call is 0.1 s after the previous one, so the BehaviorNet worlds refresh
their prediction on every tenth call (included in the figures: it is what the p95 shows). adaptive-driver runs with
its default lane-change proposals (20 on this road where PDM-Closed has 15: the route needs no lane change, so none
is delayed) and, for the default world, also without; and PDM-Closed with the same lane-change proposals and no
world, the share of the ratio that is the proposals'. Target (issue 17): adaptive-driver's median at most 1.25x
PDM-Closed's.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from bench_planners import interleaved_latency  # noqa: E402
from benchscenes import platoon_scenario  # noqa: E402

from cosim.planning.adaptive import AdaptiveDriver  # noqa: E402
from cosim.planning.pdm import PDMClosedPlanner, PDMParams  # noqa: E402
from cosim.planning.worlds import FixedWorld, WorldOptions, WorldParams, make_world  # noqa: E402

#: name -> (world options, lane changes)
SETUPS = {
    "adaptive-driver constant-velocity, no lane changes": (WorldOptions("constant-velocity"), False),
    "adaptive-driver default, no lane changes": (WorldOptions("default"), False),
    "adaptive-driver default": (WorldOptions("default"), True),
    "adaptive-driver truth (per-agent parameters)": (WorldOptions("truth"), True),
    "adaptive-driver city-net": (WorldOptions("city-net", model="shipped:city"), True),
    "adaptive-driver log-net": (WorldOptions("log-net", model="shipped:log"), True),
    "adaptive-driver agent-net": (WorldOptions("agent-net", model="shipped:agent"), True),
    "adaptive-driver ensemble (top 3)": (WorldOptions("ensemble", model="shipped:log"), True),
}


def factory(name: str, n_agents: int):
    """A planner factory (init, geometry) for bench_planners.latency: adaptive-driver with the world ``name``."""
    options, lane_change = SETUPS[name]
    if options.world == "truth":  # every agent its own parameters, as a synthetic log's truth gives them
        rng = np.random.default_rng(7)
        rows = {f"a{i}": np.array([rng.uniform(10, 15), rng.uniform(1, 3), rng.uniform(0.6, 1.8),
                                   rng.uniform(0.7, 2.2), rng.uniform(1, 3)]) for i in range(n_agents)}
        world = FixedWorld(WorldParams(np.full(5, np.nan), rows))
    else:
        world = make_world(options, platoon_scenario(1, 2, 10.0, 30.0, 0.0, 200.0, (5.176, 2.297), 15.0, "bench"))
    return lambda init, geometry: AdaptiveDriver(init, geometry, world, options, PDMParams(lane_change=lane_change))


def with_lane_changes(init, geometry) -> PDMClosedPlanner:
    return PDMClosedPlanner(init, geometry, PDMParams(lane_change=True))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=60, help="planning calls per figure")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"machine: {os.cpu_count()} cores (benchmark pinned to one), python {sys.version.split()[0]}, "
          f"torch {torch.__version__}\n")
    print("| planner (world) | agents | median ms | p95 ms | PDM-Closed's median, same calls | median / PDM-Closed's |")
    print("|---|---|---|---|---|---|")
    for n in (10, 50, 100):
        # the lane-change proposals' own cost, without a world: what adaptive-driver's default adds to PDM-Closed
        # before any rollout
        (med, p95), (base, _) = interleaved_latency([with_lane_changes, PDMClosedPlanner], n, args.calls)
        print(f"| pdm-closed --lane-change on (no world) | {n} | {med:.2f} | {p95:.2f} | {base:.2f} | "
              f"{med / base:.2f} |")
        for name in SETUPS:
            (med, p95), (base, _) = interleaved_latency([factory(name, n), PDMClosedPlanner], n, args.calls)
            print(f"| {name} | {n} | {med:.2f} | {p95:.2f} | {base:.2f} | {med / base:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
