"""The closed-loop runner: a planner drives the ego through the closed-loop environment, the metrics score the run;
and many scenarios over processes.

At step i >= 1 the planner sees the observation of step i - 1 and returns a trajectory; the ego's state at step i is
that trajectory at time i * dt (log replay) or where nuPlan's two-stage controller (LQR tracker + kinematic bicycle
model) takes the ego following it (every other planner).
"""

from __future__ import annotations

import json
import math
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import replace
from pathlib import Path

import numpy as np

from cosim.agents.sources import apply_overrides, parse_source
from cosim.core.history import SimulationHistory
from cosim.core.params import IDMParams
from cosim.core.run import RunConfig, RunResult, results_revision
from cosim.core.scenario import Scenario
from cosim.env import ClosedLoopEnv, EnvOutcome, check_agent_mode
from cosim.errors import CosimError
from cosim.fileio import atomic_folder, atomic_write_text, content_hash
from cosim.geometry.frames import wrap_angle
from cosim.metrics import MetricOptions, compute_metrics, realism
from cosim.planning import check_lane_change, check_planner, make_planner
from cosim.planning.base import Trajectory
from cosim.planning.worlds import WorldOptions, check_world
from cosim.scenario import load

HORIZON_S = 8.0


def check_config(config: RunConfig) -> None:
    """A one-line error unless every name in ``config`` resolves (planner, agent mode, source, overrides)."""
    check_agent_mode(config.agents)
    parse_source(config.params)
    check_planner(config.planner)
    options = world_options(config)
    if options is not None:
        check_world(options)
    elif config.world:
        raise CosimError(f"--world applies to --planner adaptive-driver only, not {config.planner}")
    check_lane_change(config.planner, config.lane_change)
    apply_overrides({"probe": IDMParams(v0=10.0)}, config.overrides, config.override_mode)


def world_options(config: RunConfig) -> WorldOptions | None:
    """AdaptiveDriver's world options of a run configuration (None for the other planners); the world defaults to
    nuPlan's reactive-agent parameters."""
    if config.planner != "adaptive-driver":
        return None
    return WorldOptions(config.world or "default", config.fits, config.clusters, config.model, config.ensemble,
                        unroll=config.unroll)


def simulate(scenario: Scenario, config: RunConfig, bundle_dir: Path | None = None, fcd: bool = False
             ) -> tuple[RunResult, SimulationHistory]:
    """Run one scenario closed-loop and score it; writes the SUMO bundle into ``bundle_dir`` if given (with SUMO's
    floating-car data if ``fcd``).

    BLAS runs single-threaded meanwhile: the planners' matrices are small, where a second thread only adds
    overhead, and parallel runs already use one process per core.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _simulate(scenario, config, bundle_dir, fcd)


def _simulate(scenario: Scenario, config: RunConfig, bundle_dir: Path | None, fcd: bool
              ) -> tuple[RunResult, SimulationHistory]:
    wall0 = time.perf_counter()
    with ClosedLoopEnv(bundle_dir, fcd) as env:
        obs = env.reset(scenario, config)
        drive = EgoDriver(scenario, config.planner, world_options(config), config.lane_change)
        while not env.done:
            obs = env.step(drive.next_state(obs))
        outcome = env.close()
    history = SimulationHistory(scenario.dt, outcome.ego, scenario.agents.ids, outcome.agent_states,
                                outcome.agent_present, drive.plans, outcome.events, drive.proposals, drive.world)
    m0 = time.perf_counter()
    metrics = compute_metrics(scenario, history, config.agents, MetricOptions(not config.corrected_metrics))
    details = metrics.pop("details")
    sumo_ego = sorted({c["victim"] if c["collider"] == "ego" else c["collider"]
                       for c in outcome.validity["collisions"] if "ego" in (c["collider"], c["victim"])})
    details["sumo_ego_collisions"] = sumo_ego
    details["collision_sources_agree"] = sumo_ego == sorted({c["id"] for c in details["collisions"]})
    timing = {**_timing(outcome, scenario.num_steps, drive.planner_ms),
              "metrics_ms": round((time.perf_counter() - m0) * 1e3, 3),
              "wall_s": round(time.perf_counter() - wall0, 4), "conversion_s": round(outcome.conversion_s, 4)}
    rows = outcome.simulated_rows
    result = RunResult(scenario.id, scenario.dataset, scenario.city, scenario.scenario_type, config,
                       outcome.validity, timing,
                       realism(scenario.agents, outcome.agent_states[rows], outcome.agent_present[rows], rows),
                       metrics, details, warnings=outcome.warnings,
                       revision=results_revision(config.planner, config.lane_change))
    return result, history


def _timing(outcome: EnvOutcome, steps: int, planner_ms: list[float]) -> dict:
    return {"steps": steps, "sim_ms_per_step": round(outcome.sim_s / max(steps, 1) * 1e3, 4),
            "planner_ms_median": round(float(np.median(planner_ms)), 4) if planner_ms else 0.0,
            "planner_ms_p95": round(float(np.percentile(planner_ms, 95)), 4) if planner_ms else 0.0}


class EgoDriver:
    """The ego's side of the closed loop: plans on each observation and turns the plan into the next ego state;
    keeps every plan, the proposals it weighed and the planning times."""

    def __init__(self, scenario: Scenario, planner_name: str, world: WorldOptions | None = None,
                 lane_change: str = "") -> None:
        steps, dt = scenario.num_steps, scenario.dt
        self.planner = make_planner(planner_name, scenario, world, lane_change)
        self.dt = dt
        self.horizon = round(HORIZON_S / dt) + 1
        self.plans = np.full((max(steps - 1, 0), self.horizon, 4), np.nan, dtype=np.float32)
        self.proposals: np.ndarray | None = None
        self.world: np.ndarray | None = None
        self._agent_row = {agent_id: i for i, agent_id in enumerate(scenario.agents.ids)}
        self.planner_ms: list[float] = []
        self.controller = None
        if planner_name != "log-replay":  # planned egos move as nuPlan's two-stage controller moves them
            from cosim.geometry.frames import VehicleGeometry
            from cosim.planning.control import EgoController

            ego0 = scenario.ego
            self.controller = EgoController(VehicleGeometry.scaled(float(ego0.length[0]), float(ego0.width[0])),
                                            np.array([ego0.x[0, 0], ego0.y[0, 0], ego0.yaw[0, 0], ego0.speed[0, 0]]))

    def next_state(self, obs) -> np.ndarray:
        """(4,) the ego's box-centre state at step obs.step + 1."""
        p0 = time.perf_counter()
        trajectory = self.planner.plan(obs)
        self.planner_ms.append((time.perf_counter() - p0) * 1e3)
        k = obs.step
        if abs(trajectory.dt - self.dt) < 1e-9:
            self.plans[k, :len(trajectory.states)] = trajectory.states[:self.horizon]
        else:  # stored on the scenario's steps, as every plan is
            self.plans[k] = _resample(trajectory, trajectory.time, self.horizon, self.dt)
        if trajectory.proposals is not None:
            if self.proposals is None:
                self.proposals = np.full((len(self.plans), *trajectory.proposals.shape), np.nan, np.float32)
            if trajectory.proposals.shape == self.proposals.shape[1:]:
                self.proposals[k] = trajectory.proposals
        if trajectory.world is not None:
            if self.world is None:
                self.world = np.full((len(self.plans), len(self._agent_row), *trajectory.world.shape[1:]), np.nan,
                                     np.float32)
            rows = [self._agent_row.get(agent_id, -1) for agent_id in trajectory.world_ids]
            keep = [i for i, row in enumerate(rows) if row >= 0]
            self.world[k, [rows[i] for i in keep]] = trajectory.world[keep]
        if self.controller is None:
            return _state_at(trajectory, (k + 1) * self.dt)
        return self.controller.step(_resample(trajectory, k * self.dt, self.horizon, self.dt))


def _resample(trajectory: Trajectory, t0: float, count: int, dt: float) -> np.ndarray:
    """(count, 4) trajectory states at t0 + k * dt (the scenario's step), held at the last state past its end:
    ``_state_at`` for every k at once (the same arithmetic, element by element)."""
    states = trajectory.states.astype(np.float64)
    if len(states) == 1:
        return np.repeat(states, count, axis=0)
    u = (t0 + np.arange(count) * dt - trajectory.time) / trajectory.dt
    k = np.clip(np.floor(u), 0, len(states) - 2).astype(np.int64)
    w = np.clip(u - k, 0.0, 1.0)
    a, b = states[k], states[k + 1]
    out = a + w[:, None] * (b - a)
    out[:, 2] = a[:, 2] + w * wrap_angle(b[:, 2] - a[:, 2])
    return out


def _state_at(trajectory: Trajectory, t: float) -> np.ndarray:
    """Trajectory state at time t (linear interpolation, yaw unwrapped)."""
    states = trajectory.states
    u = (t - trajectory.time) / trajectory.dt
    k = int(min(max(math.floor(u), 0), len(states) - 2)) if len(states) > 1 else 0
    if len(states) == 1:
        return states[0].astype(np.float64)
    w = min(max(u - k, 0.0), 1.0)
    a, b = states[k].astype(np.float64), states[k + 1].astype(np.float64)
    dyaw = wrap_angle(b[2] - a[2])
    out = a + w * (b - a)
    out[2] = a[2] + w * dyaw
    return out


# --------------------------------------------------------------------------------------------------- files
def run_scenario(scenario_dir: str | Path, config: RunConfig, out_root: str | Path, fcd: bool = False) -> RunResult:
    """Run one scenario folder and write ``out_root/<id>/`` (result.json, history.npz, network, routes, and with
    ``fcd`` SUMO's floating-car data and its replay config) atomically."""
    scenario = load(scenario_dir)
    out_root = Path(out_root)
    with atomic_folder(out_root / scenario.id) as tmp:
        result, history = simulate(scenario, config, bundle_dir=tmp, fcd=fcd)
        result = replace(result, files={"history": "history.npz", "network": "network.net.xml",
                                        "routes": "routes.rou.xml", "scenario": str(Path(scenario_dir).resolve()),
                                        "scenario_hash": content_hash(scenario_dir),
                                        **({"inputs_hash": digest} if (digest := inputs_hash(config)) else {}),
                                        **({"fcd": "fcd.xml", "replay": "replay.sumocfg"} if fcd else {})})
        history.save(tmp / "history.npz")
        (tmp / "result.json").write_text(json.dumps(result.to_dict(), indent=1))
    return result


def _run_job(job: tuple[int, str, RunConfig, str, bool]) -> tuple[int, RunResult]:
    index, folder, config, out_root, fcd = job
    return index, run_scenario(folder, config, out_root, fcd)


def world_input_files(world: str, fits: str = "", clusters: str = "", model: str = "") -> tuple[Path, ...]:
    """The files a world reads (the oracles' fits and clusters, a net's checkpoint), so that a run or a sweep job is
    keyed by their content: a refitted file or a retrained checkpoint under the same name makes its runs anew."""
    from cosim.planning.worlds import NET_WORLDS

    if world in ("city-oracle", "log-oracle"):
        return tuple(Path(f) for f in (fits, clusters if world == "log-oracle" else "") if f)
    if world in NET_WORLDS and model:
        from cosim.agents.sources import parse_source

        return parse_source(f"model:{model}").input_files()
    return ()


def inputs_hash(config: RunConfig) -> str:
    """A content hash of the files ``config`` reads besides the scenario (the IDM agents' ``file:`` or ``model:``
    parameters, the world's fits, clusters or checkpoint), "" where it reads none: a run made before such a file
    was refitted or retrained is not handed back as current."""
    import hashlib

    from cosim.agents.sources import parse_source

    files = [*(parse_source(config.params).input_files() if config.agents == "idm" else ()),
             *world_input_files(config.world, config.fits, config.clusters, config.model)]
    if not files:
        return ""
    return hashlib.sha256(" ".join(content_hash(f) for f in files).encode()).hexdigest()[:20]


def finished_run(scenario_dir: str | Path, config: RunConfig, out_root: str | Path) -> RunResult | None:
    """The result of this scenario and config already in ``out_root`` (result.json and history.npz, same config,
    the scenario's files and the other inputs (:func:`inputs_hash`) unchanged since, made at the planner's current
    results revision), or None."""
    try:
        scenario_id = json.loads((Path(scenario_dir) / "scenario.json").read_text())["id"]
    except (OSError, json.JSONDecodeError, KeyError, TypeError):
        return None
    folder = Path(out_root) / str(scenario_id)
    if not (folder / "result.json").is_file() or not (folder / "history.npz").is_file():
        return None
    try:
        result = RunResult.load(folder / "result.json")
    except CosimError:
        return None
    files = result.files or {}
    try:
        same_input = (files.get("scenario_hash") == content_hash(scenario_dir)
                      and files.get("inputs_hash", "") == inputs_hash(config))
    except (CosimError, OSError):  # an input gone or broken: run again, and let the run say what is wrong
        return None
    current = result.revision == results_revision(config.planner, config.lane_change)
    return result if result.config == config and same_input and current else None


def run_batches(batches: list[tuple[list, RunConfig, str | Path]], workers: int = 1, progress: bool = True,
                desc: str = "run", fcd: bool = False, reuse: bool = False) -> list[tuple[list[RunResult], dict]]:
    """Run several (scenario folders, config, output folder) batches in one pool of ``workers`` processes (one
    libsumo each); returns (results in input order, summary) per batch and writes each batch's summary.json.
    With ``reuse``, a scenario whose finished run of the same config is already in its output folder is not run
    again."""
    from tqdm import tqdm

    jobs = [(i, str(d), config, str(out), fcd) for i, (dirs, config, out) in enumerate(batches) for d in dirs]
    slots: list[list[tuple[int, RunResult]]] = [[] for _ in batches]
    order = {(i, str(d)): k for i, (dirs, _, _) in enumerate(batches) for k, d in enumerate(dirs)}
    bar = tqdm(total=len(jobs), desc=desc, unit="scn", disable=not progress, leave=False)

    def collect(index, folder, result):
        slots[index].append((order[(index, folder)], result))
        bar.update()

    if reuse:
        kept = []
        for job in jobs:
            previous = finished_run(job[1], job[2], job[3])
            if previous is None:
                kept.append(job)
            else:
                collect(job[0], job[1], previous)
        jobs = kept

    if workers <= 1:
        for job in jobs:
            collect(job[0], job[1], _run_job(job)[1])
    else:  # a worker that dies (SUMO can crash) raises BrokenProcessPool here instead of hanging the pool
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(_run_job, job): job for job in jobs}
            try:
                for future in as_completed(futures):
                    index, result = future.result()
                    collect(index, futures[future][1], result)
            except BrokenProcessPool:
                running = [futures[f][1] for f in futures if not f.done() or f.exception() is not None]
                raise CosimError(f"a worker process crashed (SUMO died) while running one of {running[:3]}") \
                    from None
    bar.close()
    out = []
    for (_, config, root), slot in zip(batches, slots, strict=True):
        results = [r for _, r in sorted(slot, key=lambda item: item[0])]
        summary = summarize(results, config)
        atomic_write_text(Path(root) / "summary.json", json.dumps(summary, indent=1))
        out.append((results, summary))
    return out


def run_many(scenario_dirs, config: RunConfig, out_root: str | Path, workers: int = 1, progress: bool = True,
             fcd: bool = False) -> tuple[list[RunResult], dict]:
    """Run scenarios serially or in ``workers`` processes; (results in input order, summary)."""
    return run_batches([(list(scenario_dirs), config, out_root)], workers, progress,
                       desc=f"run {config.planner} {config.agents}/{config.params}", fcd=fcd)[0]


def summarize(results: list[RunResult], config: RunConfig) -> dict:
    """Aggregate validity and realism per city and overall."""

    def block(items: list[RunResult]) -> dict:
        ades = [r.realism["ade_m"] for r in items if r.realism["ade_m"] is not None]
        fdes = [r.realism["fde_m"] for r in items if r.realism["fde_m"] is not None]
        v = [r.validity for r in items]
        return {
            "n": len(items),
            "cls": round(100 * float(np.mean([r.score for r in items])), 2) if items else None,
            "ade_m": round(float(np.mean(ades)), 4) if ades else None,
            "fde_m": round(float(np.mean(fdes)), 4) if fdes else None,
            "collisions": sum(len(x["collisions"]) for x in v), "teleports": sum(x["teleports"] for x in v),
            "insertion_failures": sum(x["insertion_failures"] for x in v),
            "emergency_brakes": sum(x["emergency_brakes"] for x in v),
            "unmatched_agents": sum(len(x["unmatched_agents"]) for x in v),
            "max_placement_error_m": max((x["max_placement_error_m"] for x in v), default=0.0),
            "sim_ms_per_step": round(float(np.mean([r.timing["sim_ms_per_step"] for r in items])), 4)
            if items else None,
        }

    cities = sorted({r.city for r in results})
    return {"config": config.to_dict(), "overall": block(results),
            "cities": {c: block([r for r in results if r.city == c]) for c in cities},
            "scenarios": [r.scenario_id for r in results]}
