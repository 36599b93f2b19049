"""Benchmarks of the foundation: SUMO step cost, a whole closed-loop run, network conversion.

    python tools/bench_foundation.py [--repeats 5]

Each figure comes with a baseline measured in the same process, on the same inputs:
* step cost at 10 / 100 / 1000 IDM agents: ``simulationStep`` alone vs. step plus the state read-back the runner does;
* a 20-s, 50-agent IDM run with a cached network (``simulate``): vs. a bare libsumo loop that starts the same network,
  inserts the same vehicles and steps 200 times;
* conversion of a lane graph (cold cache): vs. netconvert alone on the same plain XML.
* all closed-loop metrics of a 15-s, 50-agent run: vs. the SUMO simulation of that run (so the ratio is what scoring
  adds to a run).
Targets: <= 1 ms/step at 100 agents incl. read-back, <= 0.3 s for the 20-s run, <= 0.3 s conversion (issue 2);
<= 20 ms for the metrics of a 15-s scenario with 50 agents (issue 4).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from benchscenes import platoon_scenario, road

from cosim.core import IDMParams, Scenario
from cosim.experiment.runner import RunConfig, simulate
from cosim.sumo.layouts import build_layout
from cosim.sumo.network import NETCONVERT_FLAGS, convert, lane_graph_from_net, plan_plain_xml, run_netconvert
from cosim.sumo.routes import RoutePlan, VehiclePlan, write_types_file
from cosim.sumo.session import SumoSession

DT = 0.1


def _platoon(network, n: int, spacing: float, speed: float):
    """n IDM vehicles on 3 lanes, ``spacing`` metres apart, as vehicle plans with their params."""
    edge = network.edge_of(network.source_to_sumo["L0"][0])
    plans, params = {}, {}
    for k in range(n):
        lane, slot = k % 3, k // 3
        veh_id = f"v{k}"
        plans[veh_id] = VehiclePlan(veh_id, (edge,), 0, lane, 20.0 + slot * spacing, speed, 4.5, 1.8, "vehicle",
                                    ("",))
        params[veh_id] = IDMParams(v0=speed * (1.1 + 0.1 * (k % 5) / 5), s0=2.0, T=1.2, a=1.2, b=2.0)
    ego = VehiclePlan("ego", (edge,), 0, 0, 5.0, 0.0, 4.5, 1.8, "ego", ("",))
    return RoutePlan(ego, plans, ()), params


def bench_steps(n: int, steps: int, repeats: int) -> tuple[float, float]:
    """Median ms per step over blocks: (step only, step + read-back of every vehicle's state)."""
    network = convert(road(3, 12000.0))
    routes, params = _platoon(network, n, 30.0, 12.0)
    with tempfile.TemporaryDirectory() as tmp:
        types = Path(tmp) / "types.add.xml"
        write_types_file(types, routes, params)
        with SumoSession(network, types) as sim:
            sim.add(routes.ego, False, 2.75, 0.0, 0.0)
            for plan in routes.agents.values():
                sim.add(plan, True, plan.depart_pos - 2.25, 3.2 * plan.depart_lane, 0.0)
            sim.step()
            bare, full = [], []
            for _ in range(repeats):
                t0 = time.perf_counter()
                for _ in range(steps):
                    sim.step()
                bare.append((time.perf_counter() - t0) / steps * 1e3)
                t0 = time.perf_counter()
                for _ in range(steps):
                    sim.step()
                    sim.states()
                full.append((time.perf_counter() - t0) / steps * 1e3)
    return statistics.median(bare), statistics.median(full)


def _run_scenario(n_agents: int = 50, steps: int = 200) -> Scenario:
    return platoon_scenario(n_agents, steps, speed=10.0, spacing=35.0, stagger=0.0, ego_x0=20.0, ego_size=(4.5, 1.8),
                            road_speed=20.0, scenario_id="bench50")


def bench_run(repeats: int) -> tuple[float, float]:
    """Median wall seconds: (cosim simulate, bare libsumo loop with the same network and vehicles)."""
    import libsumo

    scenario = _run_scenario()
    config = RunConfig(agents="idm", params="v0=12,s0=2,T=1.2,a=1.2,b=2.0")
    simulate(scenario, config)  # warm the network cache and imports
    ours = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulate(scenario, config)
        ours.append(time.perf_counter() - t0)
    network = convert(scenario.lane_graph)
    edge = network.edge_of(network.source_to_sumo["L0"][0])
    bare = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        libsumo.start(["sumo", "-n", str(network.net_path), "--step-length", "0.1", "--no-step-log", "true"])
        libsumo.route.add("r", [edge])
        for k in range(scenario.agents.num + 1):
            libsumo.vehicle.add(f"v{k}", "r", departLane=str(k % 3), departPos=str(20 + 35 * (k // 3)),
                                departSpeed="10")
        for _ in range(scenario.num_steps):
            libsumo.simulationStep()
        libsumo.close()
        bare.append(time.perf_counter() - t0)
    return statistics.median(ours), statistics.median(bare)


def bench_metrics(repeats: int) -> tuple[float, float]:
    """Median ms: (compute_metrics on a 15-s 50-agent history, the SUMO part of that run)."""
    from cosim.metrics import MetricMap, compute_metrics

    scenario = _run_scenario(50, 150)
    result, history = simulate(scenario, RunConfig(agents="idm", params="v0=12,s0=2,T=1.2,a=1.2,b=2.0"))
    metric_map = MetricMap(scenario.lane_graph)
    compute_metrics(scenario, history, "idm", metric_map=metric_map)
    ours = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        compute_metrics(scenario, history, "idm", metric_map=MetricMap(scenario.lane_graph))
        ours.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(ours), result.timing["sim_ms_per_step"] * scenario.num_steps


def bench_conversion(repeats: int) -> tuple[float, float, int]:
    """Median seconds with a cold cache: (cosim convert, netconvert alone on the same plain XML), lane count."""
    graph = lane_graph_from_net(build_layout("intersection"))
    ours, bare = [], []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            convert(graph, cache=Path(tmp))
            ours.append(time.perf_counter() - t0)
            plan = plan_plain_xml(graph)
            for name, text in (("n.nod.xml", plan.nodes_xml), ("e.edg.xml", plan.edges_xml),
                               ("c.con.xml", plan.connections_xml)):
                (Path(tmp) / name).write_text(text)
            t0 = time.perf_counter()
            run_netconvert(["-n", f"{tmp}/n.nod.xml", "-e", f"{tmp}/e.edg.xml", "-x", f"{tmp}/c.con.xml",
                            "-o", f"{tmp}/x.net.xml", *NETCONVERT_FLAGS], tmp)
            bare.append(time.perf_counter() - t0)
    return statistics.median(ours), statistics.median(bare), len(graph.lanes)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5, help="blocks / runs per figure (median reported)")
    parser.add_argument("--steps", type=int, default=200, help="steps per timing block")
    args = parser.parse_args()
    os.environ.setdefault("COSIM_CACHE", tempfile.mkdtemp(prefix="cosim-bench-"))
    print(f"machine: {os.cpu_count()} cores, python {sys.version.split()[0]}\n")
    print("| figure | cosim | baseline (same process) | ratio | target |")
    print("|---|---|---|---|---|")
    for n in (10, 100, 1000):
        bare, full = bench_steps(n, args.steps, args.repeats)
        target = "<= 1 ms" if n == 100 else ""
        print(f"| ms/step, {n} IDM agents, incl. read-back | {full:.3f} | {bare:.3f} (step only) | "
              f"{full / bare:.2f} | {target} |")
    ours, bare = bench_run(args.repeats)
    print(f"| 20-s run, 50 IDM agents, cached net (s) | {ours:.3f} | {bare:.3f} (bare libsumo loop) | "
          f"{ours / bare:.2f} | <= 0.3 s |")
    ours, sim_ms = bench_metrics(args.repeats)
    print(f"| all metrics, 15-s scenario, 50 agents (ms) | {ours:.1f} | {sim_ms:.1f} (its SUMO simulation) | "
          f"{ours / sim_ms:.2f} | <= 20 ms |")
    ours, bare, lanes = bench_conversion(args.repeats)
    print(f"| conversion, intersection ({lanes} lanes), cold cache (s) | {ours:.3f} | {bare:.3f} (netconvert "
          f"alone) | {ours / bare:.2f} | <= 0.3 s |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
