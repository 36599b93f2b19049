"""Log replay's per-step cost on a busy scene (issue 14, item 7), with a bare libsumo baseline in the same run.

    python tools/bench_replay.py [SCENARIO ...] [--repeats 3]

Without arguments the busiest shipped scenario (most vehicles SUMO carries) is used; pass converted real scenarios
(e.g. scen/nusc) to pick the busiest among them. Each variant replays the log (``--planner log-replay --agents
log``) and times every step of the environment, the part of it spent in ``vehicle.moveToXY`` (placing the ego and
every replayed agent) and in ``simulationStep``; the baseline is the same network and vehicles with SUMO doing
nothing but ``simulationStep`` (the same session's steps, measured apart). Variants: SUMO's default map matching
(moveToXY's ``matchThreshold`` of 100 m) and cosim's (``SumoSession.match_threshold_m``).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _busiest(paths: list[Path]) -> Path:
    from cosim.scenario import find_scenarios, load

    folders = find_scenarios(paths)
    if not folders:
        raise SystemExit(f"no scenarios under {', '.join(map(str, paths))}")
    return max(folders, key=lambda f: int(sum(t == "vehicle" for t in load(f).agents.types)))


def _replay(folder: Path, threshold: float) -> dict:
    """One log replay: per-step milliseconds of the whole step, of moveToXY and of simulationStep."""
    import libsumo

    from cosim.env.env import ClosedLoopEnv
    from cosim.experiment.runner import RunConfig
    from cosim.scenario import load
    from cosim.sumo.session import SumoSession

    scenario = load(folder)
    timers = {"move": 0.0, "step": 0.0}
    original_move, original_step = libsumo.vehicle.moveToXY, libsumo.simulationStep

    def move(*args, **kwargs):
        t0 = time.perf_counter()
        original_move(*args, **kwargs)
        timers["move"] += time.perf_counter() - t0

    def step(*args, **kwargs):
        t0 = time.perf_counter()
        original_step(*args, **kwargs)
        timers["step"] += time.perf_counter() - t0

    saved = SumoSession.match_threshold_m
    SumoSession.match_threshold_m = threshold
    libsumo.vehicle.moveToXY, libsumo.simulationStep = move, step
    try:
        with ClosedLoopEnv() as env:
            env.reset(scenario, RunConfig("log-replay", "log", "default"))
            ego, totals = scenario.ego, []
            for i in range(1, scenario.num_steps):
                t0 = time.perf_counter()
                env.step(np.array([ego.x[0, i], ego.y[0, i], ego.yaw[0, i], ego.speed[0, i]]))
                totals.append(time.perf_counter() - t0)
            carried = len(env.sim.sumo.vehicle.getIDList())
            outcome = env.close()
    finally:
        libsumo.vehicle.moveToXY, libsumo.simulationStep = original_move, original_step
        SumoSession.match_threshold_m = saved
    steps = len(totals)
    return {"step_ms": 1e3 * sum(totals) / steps, "move_ms": 1e3 * timers["move"] / steps,
            "sumo_ms": 1e3 * timers["step"] / steps, "vehicles_at_end": carried,
            "max_placement_m": outcome.validity["max_placement_error_m"], "teleports": outcome.validity["teleports"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenarios", nargs="*", type=Path, default=[ROOT / "scenarios"])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT))
    from cosim.scenario import load
    from cosim.sumo.session import SumoSession

    folder = _busiest(args.scenarios)
    scenario = load(folder)
    print(f"scene {scenario.id}: {scenario.agents.num} agents ({sum(t == 'vehicle' for t in scenario.agents.types)} "
          f"vehicles), {scenario.num_steps} steps")
    variants = (("SUMO's default matching (100 m)", 100.0),
                (f"cosim ({SumoSession.match_threshold_m:g} m)", SumoSession.match_threshold_m))
    rows = []
    for name, threshold in variants:
        runs = [_replay(folder, threshold) for _ in range(args.repeats)]
        med = {k: statistics.median(r[k] for r in runs) for k in ("step_ms", "move_ms", "sumo_ms")}
        rows.append((name, med, runs[0]))
    base = rows[0][1]["step_ms"]
    print("| variant | ms per step | in moveToXY | in simulationStep (bare libsumo) | vs default | max placement m "
          "| teleports |")
    print("|---|---|---|---|---|---|---|")
    for name, med, run in rows:
        print(f"| {name} | {med['step_ms']:.2f} | {med['move_ms']:.2f} | {med['sumo_ms']:.2f} | "
              f"{base / med['step_ms']:.2f}x | {run['max_placement_m']:.3f} | {run['teleports']} |")


if __name__ == "__main__":
    main()
