"""Sweep throughput: PDM-Closed 15-s closed-loop scenarios per hour per core, 1 vs 2 workers, local pool vs Ray.

    python tools/bench_sweep.py [--jobs 60] [--no-ray]

The shipped synthetic logs are cut to 15 s (151 steps, nuPlan's scenario length) and run with PDM-Closed against
IDM agents with their true parameters, through the full sweep engine (config expansion, process pool or Ray,
results store). Wall time includes starting the workers (spawned processes import cosim and compile the numba
kernels once each). The baseline is the 1-worker local sweep in the same process. Targets (issue 7): >= 2,000
scenarios per hour per core (nuPlan with PDM-Closed: about 140-210), >= 1.8x with 2 workers.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "scenarios" / "synthetic-cities"
STEPS = 151


def _cut(tracks, steps: int, rows: np.ndarray):
    """The first ``steps`` steps of the tracks in ``rows`` (a boolean mask)."""
    return replace(tracks, ids=tuple(np.array(tracks.ids, dtype=object)[rows]),
                   types=tuple(np.array(tracks.types, dtype=object)[rows]), length=tracks.length[rows],
                   width=tracks.width[rows], **{k: getattr(tracks, k)[rows, :steps]
                                                for k in ("x", "y", "yaw", "vx", "vy", "valid")})


def _fifteen_second_set(out: Path, count: int) -> list[Path]:
    from cosim.core.scenario import TrafficLights
    from cosim.scenario import find_scenarios, load, save

    folders = []
    for folder in find_scenarios([SHIPPED])[:count]:
        s = load(folder)
        agents = _cut(s.agents, STEPS, s.agents.valid[:, :STEPS].any(axis=1))
        lights = None if s.traffic_lights is None else \
            TrafficLights(s.traffic_lights.lane_ids, s.traffic_lights.states[:STEPS])
        ego = _cut(s.ego, STEPS, np.ones(1, dtype=bool))
        goal = None if s.goal is None else np.array([ego.x[0, -1], ego.y[0, -1], ego.yaw[0, -1]])
        cut = replace(s, ego=ego, agents=agents, traffic_lights=lights, goal=goal)
        folders.append(save(cut, out / s.id))
    return folders


def _sweep(folders, db: Path, workers: int, backend: str) -> float:
    from cosim.experiment.runner import RunConfig
    from cosim.sweep.config import SweepConfig
    from cosim.sweep.execute import run_sweep

    config = SweepConfig("bench", tuple(str(f) for f in folders), ("pdm-closed",), ("idm",), ("truth",), (0,), (),
                         "absolute", 600.0)
    assert all(j.config == RunConfig("pdm-closed", "idm", "truth") for j in config.jobs())
    t0 = time.perf_counter()
    counts = run_sweep(config, db, workers=workers, backend=backend, progress=False)
    wall = time.perf_counter() - t0
    if counts["failed"]:
        raise SystemExit(f"{counts['failed']} jobs failed in the {backend} sweep with {workers} workers")
    return wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--jobs", type=int, default=60, help="scenarios per sweep (default 60: the shipped set)")
    parser.add_argument("--no-ray", action="store_true", help="skip the Ray comparison")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="cosim-bench-sweep-") as tmp:
        tmp = Path(tmp)
        folders = _fifteen_second_set(tmp / "scenarios", args.jobs)
        from cosim.experiment.runner import prepare_network
        from cosim.scenario import load

        for folder in folders:  # networks cached once, as in any sweep after its first pass
            prepare_network(load(folder))
        rows = []
        for backend, workers in (("local", 1), ("local", 2), *([] if args.no_ray else [("ray", 2)])):
            wall = _sweep(folders, tmp / f"{backend}-{workers}.sqlite", workers, backend)
            rows.append((backend, workers, wall, len(folders) / wall * 3600 / workers))
        if not args.no_ray:
            import ray

            ray.shutdown()
    base = rows[0][2]
    print(f"PDM-Closed, IDM agents (truth), {len(folders)} synthetic 15-s scenarios per sweep, networks cached\n")
    print("| backend | workers | wall s | scenarios / hour / core | speed-up vs 1 local worker |")
    print("|---|---|---|---|---|")
    for backend, workers, wall, rate in rows:
        print(f"| {backend} | {workers} | {wall:.1f} | {rate:,.0f} | {base / wall:.2f}x |")
    if not args.no_ray:
        local2 = next(r for r in rows if r[0] == "local" and r[1] == 2)[2]
        ray2 = next(r for r in rows if r[0] == "ray")[2]
        print(f"\nRay overhead against the local pool (2 workers): {100 * (ray2 / local2 - 1):+.0f} % wall time")


if __name__ == "__main__":
    main()
