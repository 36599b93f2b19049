"""The closed-loop runner: one scenario in one libsumo simulation, and many scenarios over processes.

Step i of a run (t = i * dt) is the state after the (i + 1)-th ``simulationStep``. Before that step the runner inserts
the agents that appear at i (each exactly at its logged state), places the replayed agents and the ego, and sets the
logged signal states; IDM agents are moved by SUMO itself and so see the others one step late, as SUMO always does.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import shutil
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cosim.agents.params import IDMParams, apply_overrides, parse_source
from cosim.errors import CosimError
from cosim.experiment.history import SimulationHistory
from cosim.fileio import atomic_folder, atomic_write_text
from cosim.metrics import MetricOptions, compute_metrics
from cosim.planning import EgoController, Observation, VehicleGeometry, check_planner, make_planner
from cosim.scenario import load
from cosim.scenario.model import Scenario, Tracks
from cosim.sumo.network import convert
from cosim.sumo.routes import plan_routes, write_route_file, write_types_file
from cosim.sumo.session import SumoSession

AGENT_MODES = ("log", "idm")
#: Deceleration beyond which a SUMO-driven vehicle counts as emergency braking (m/s^2).
EMERGENCY_DECEL = 4.5
EGO_HISTORY_STEPS = 21


@dataclass(frozen=True)
class RunConfig:
    planner: str = "log-replay"
    agents: str = "log"
    params: str = "default"
    seed: int = 0
    corrected_metrics: bool = False  # nuPlan's quirks fixed (see cosim.metrics.closed_loop)
    overrides: tuple[tuple[str, float], ...] = ()  # sweep values on top of the source, e.g. (("s0", 2.0),)
    override_mode: str = "absolute"  # or "scale": multiply the source's values

    def check(self) -> None:
        if self.agents not in AGENT_MODES:
            raise CosimError(f"unknown agent mode {self.agents!r} (expected {' or '.join(AGENT_MODES)})")
        parse_source(self.params)
        check_planner(self.planner)
        apply_overrides({"probe": IDMParams(v0=10.0)}, self.overrides, self.override_mode)


def _fill_gaps(tracks: Tracks) -> np.ndarray:
    """(N, T, 5) x, y, yaw, speed, valid-span mask, with gaps inside each track's valid span interpolated."""
    n, steps = tracks.valid.shape
    out = np.full((n, steps, 5), np.nan)
    t = np.arange(steps)
    speed = tracks.speed
    for row in range(n):
        ok = tracks.valid[row]
        if not ok.any():
            continue
        lo, hi = np.flatnonzero(ok)[[0, -1]]
        span = t[lo:hi + 1]
        yaw = np.unwrap(tracks.yaw[row, ok])
        for k, values in enumerate((tracks.x[row, ok], tracks.y[row, ok], yaw, speed[row, ok])):
            out[row, lo:hi + 1, k] = np.interp(span, t[ok], values)
        out[row, lo:hi + 1, 4] = 1.0
    return out


def _centre(xy_front: np.ndarray, angle_deg: np.ndarray, length: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    yaw = np.radians(90.0 - angle_deg)
    yaw = (yaw + np.pi) % (2 * np.pi) - np.pi
    centre = xy_front - 0.5 * length[:, None] * np.column_stack([np.cos(yaw), np.sin(yaw)])
    return centre, yaw


def prepare_network(scenario: Scenario):
    """The scenario's SUMO network (built once, then taken from the cache)."""
    tls_connectors = scenario.traffic_lights.lane_ids if scenario.traffic_lights is not None else ()
    return convert(scenario.lane_graph, scenario.lefthand, tls_connectors, where=f"scenario {scenario.id}")


def simulate(scenario: Scenario, config: RunConfig, bundle_dir: Path | None = None, fcd: bool = False
             ) -> tuple[dict, SimulationHistory]:
    """Run one scenario closed-loop; returns the result record and the history. Writes the SUMO bundle if asked,
    with SUMO's floating-car data if ``fcd`` (opt-in: SUMO 1.28 has crashed writing it for vehicles that
    moveToXY put on a lane against its direction, which inferred maps produce).

    BLAS runs single-threaded meanwhile: the planners' matrices are small, where a second thread only adds
    overhead, and parallel runs already use one process per core.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _simulate(scenario, config, bundle_dir, fcd)


def _simulate(scenario: Scenario, config: RunConfig, bundle_dir: Path | None, fcd: bool
              ) -> tuple[dict, SimulationHistory]:
    wall0 = time.perf_counter()
    if not scenario.has_ego:
        raise CosimError("has no ego: a scene without a recorded ego can be fitted (cosim fit), not run "
                         "closed-loop", scenario.id)
    source = parse_source(config.params)
    conv0 = time.perf_counter()
    network = prepare_network(scenario)
    conversion_s = time.perf_counter() - conv0
    routes = plan_routes(scenario, network)
    agents = scenario.agents
    rows = agents.index
    driven = sorted(a for a in routes.agents if config.agents == "idm" and agents.types[rows[a]] == "vehicle")
    params = apply_overrides(source.params_for(scenario, driven), config.overrides, config.override_mode)
    planner = make_planner(config.planner, scenario)
    controller = None
    if config.planner != "log-replay":  # planned egos move as nuPlan's two-stage controller moves them
        ego0 = scenario.ego
        controller = EgoController(VehicleGeometry.scaled(float(ego0.length[0]), float(ego0.width[0])),
                                   np.array([ego0.x[0, 0], ego0.y[0, 0], ego0.yaw[0, 0], ego0.speed[0, 0]]))
    with tempfile.TemporaryDirectory(prefix="cosim-run-") as tmp:
        types_file = Path(tmp) / "vtypes.add.xml"
        write_types_file(types_file, routes, params)
        if bundle_dir is not None:
            shutil.copyfile(network.net_path, bundle_dir / "network.net.xml")
            if fcd:  # SUMO's tools/fcdReplay.py shows fcd.xml on this config in sumo-gui
                (bundle_dir / "replay.sumocfg").write_text(
                    f'<configuration><input><net-file value="network.net.xml"/></input><time><begin value="0"/>'
                    f'<end value="{scenario.num_steps * scenario.dt:.3f}"/><step-length value="{scenario.dt}"/>'
                    "</time></configuration>\n")
            write_route_file(bundle_dir / "routes.rou.xml", routes, params, scenario.dt)
        fcd_path = bundle_dir / "fcd.xml" if bundle_dir is not None and fcd else None
        result, history = _closed_loop(scenario, config, network, routes, params, types_file, planner, controller,
                                       fcd_path)
    m0 = time.perf_counter()
    metrics = compute_metrics(scenario, history, config.agents, MetricOptions(not config.corrected_metrics))
    details = metrics.pop("details")
    sumo_ego = sorted({c["victim"] if c["collider"] == "ego" else c["collider"]
                       for c in result["validity"]["collisions"] if "ego" in (c["collider"], c["victim"])})
    details["sumo_ego_collisions"] = sumo_ego
    details["collision_sources_agree"] = sumo_ego == sorted({c["id"] for c in details["collisions"]})
    result["metrics"] = metrics
    result["metric_details"] = details
    result["timing"]["metrics_ms"] = round((time.perf_counter() - m0) * 1e3, 3)
    result["timing"]["wall_s"] = round(time.perf_counter() - wall0, 4)
    result["timing"]["conversion_s"] = round(conversion_s, 4)
    return result, history


def _closed_loop(scenario: Scenario, config: RunConfig, network, routes, params, types_file: Path, planner,
                 controller, fcd_path: Path | None = None):
    """The step loop (see the module docstring); returns the result record without wall/conversion times."""
    agents = scenario.agents
    rows = agents.index
    driven = sorted(params)
    steps, dt, n = scenario.num_steps, scenario.dt, agents.num
    filled = _fill_gaps(agents)
    ego_log = np.column_stack([scenario.ego.x[0], scenario.ego.y[0], scenario.ego.yaw[0], scenario.ego.speed[0]])
    lengths = np.array([*agents.length, scenario.ego.length[0]])
    first = {a: int(np.flatnonzero(agents.valid[rows[a]])[0]) for a in routes.agents}
    last = {a: int(np.flatnonzero(agents.valid[rows[a]])[-1]) for a in routes.agents}
    replayed = [a for a in routes.agents if a not in params]
    insert_at: dict[int, list[str]] = {}
    for agent_id in routes.agents:
        insert_at.setdefault(first[agent_id], []).append(agent_id)

    horizon = round(8.0 / dt) + 1
    ego_hist = np.full((steps, 4), np.nan)
    agent_states = np.full((n, steps, 4), np.nan)
    present = np.zeros((n, steps), dtype=bool)
    plans = np.full((max(steps - 1, 0), horizon, 4), np.nan, dtype=np.float32)
    proposals = None
    collisions, teleports, insertion_failures = [], [], []
    active_pairs: set[tuple[str, str]] = set()
    placement_errors: list[float] = []  # every placement of a logged agent (vehicle-steps)
    placement_error, planner_ms, sim_s = 0.0, [], 0.0
    placed_now: dict[str, np.ndarray] = {}
    alive: set[str] = set()
    lights = scenario.traffic_lights

    with SumoSession(network, types_file, seed=config.seed, step_length=dt, fcd_path=fcd_path) as sim:
        for i in range(steps):
            if i == 0:
                target = ego_log[0]
            else:
                obs = _observation(i - 1, dt, ego_hist, agent_states, present, agents, lights)
                p0 = time.perf_counter()
                trajectory = planner.plan(obs)
                planner_ms.append((time.perf_counter() - p0) * 1e3)
                plans[i - 1, :len(trajectory.states)] = trajectory.states[:horizon]
                if trajectory.proposals is not None:
                    if proposals is None:
                        proposals = np.full((max(steps - 1, 0), *trajectory.proposals.shape), np.nan, np.float32)
                    if trajectory.proposals.shape == proposals.shape[1:]:
                        proposals[i - 1] = trajectory.proposals
                if controller is None:
                    target = _state_at(trajectory, i * dt)
                else:
                    target = controller.step(_resample(trajectory, (i - 1) * dt, horizon))
            s0 = time.perf_counter()
            placed_now.clear()
            if i == 0:
                sim.add(routes.ego, False, *target[:3])
                sim.sumo.vehicle.setSpeed("ego", float(target[3]))
            else:
                sim.place("ego", *target[:3], routes.ego.length, float(target[3]))
            placed_now["ego"] = target[:2]
            for agent_id in replayed:
                if agent_id in alive and i > last[agent_id]:
                    sim.remove(agent_id)
                    alive.discard(agent_id)
            for agent_id in insert_at.get(i, ()):
                state = filled[rows[agent_id], i]
                try:
                    sim.add(routes.agents[agent_id], agent_id in params, *state[:3])
                except sim.sumo.TraCIException as err:
                    insertion_failures.append({"step": i, "id": agent_id, "reason": str(err)})
                    continue
                alive.add(agent_id)
                placed_now[agent_id] = state[:2]
            for agent_id in replayed:
                if agent_id in alive and agent_id not in placed_now:
                    state = filled[rows[agent_id], i]
                    plan = routes.agents[agent_id]
                    sim.place(agent_id, *state[:3], plan.length, state[3], plan.lane_hints[i])
                    placed_now[agent_id] = state[:2]
            if lights is not None and network.tls_links:
                sim.set_traffic_lights(dict(zip(lights.lane_ids, lights.states[i].tolist(), strict=True)))
            sim.step()

            vs = sim.states()
            idx = np.array([rows.get(v, n) if v != "ego" else n for v in vs.ids], dtype=np.int64)
            centre, yaw = _centre(vs.xy, vs.angle_deg, lengths[idx])
            sim_s += time.perf_counter() - s0
            for k, veh_id in enumerate(vs.ids):
                state = (centre[k, 0], centre[k, 1], yaw[k], vs.speed[k])
                if veh_id == "ego":
                    ego_hist[i] = state
                else:
                    agent_states[idx[k], i] = state
                    present[idx[k], i] = True
                if veh_id in placed_now:
                    err = float(np.hypot(*(centre[k] - placed_now[veh_id])))
                    placement_error = max(placement_error, err)
                    if veh_id != "ego":
                        placement_errors.append(err)
            alive.difference_update(sim.arrived())
            teleports.extend({"step": i, "id": v} for v in sim.teleports())
            pairs = {(c, v) for c, v, _ in sim.collisions()}
            collisions.extend({"step": i, "time": round(i * dt, 3), "collider": c, "victim": v}
                              for c, v in sorted(pairs - active_pairs))
            active_pairs = pairs
            if "ego" not in vs.ids:
                raise CosimError(f"the ego left the network at step {i}", scenario.id)

    driven_rows = np.array([rows[a] for a in driven], dtype=np.int64)
    emergency = _emergency_brakes(agent_states[driven_rows], present[driven_rows], dt, driven)
    events = {"collisions": collisions, "teleports": teleports, "insertion_failures": insertion_failures,
              "emergency_brakes": emergency}
    history = SimulationHistory(dt, ego_hist, agents.ids, agent_states, present, plans, events, proposals)
    simulated_rows = np.array([rows[a] for a in routes.agents if agents.types[rows[a]] == "vehicle"], dtype=np.int64)
    result = {
        "scenario_id": scenario.id, "dataset": scenario.dataset, "city": scenario.city,
        "scenario_type": scenario.scenario_type, "config": asdict(config),
        "validity": {
            "teleports": len(teleports), "collisions": collisions, "insertion_failures": len(insertion_failures),
            "max_placement_error_m": round(placement_error, 6),
            "median_placement_error_m": round(float(np.median(placement_errors)), 6) if placement_errors else None,
            "emergency_brakes": len(emergency),
            "unmatched_agents": list(routes.unmatched),
        },
        "timing": {"steps": steps, "sim_ms_per_step": round(sim_s / max(steps, 1) * 1e3, 4),
                   "planner_ms_median": round(float(np.median(planner_ms)), 4) if planner_ms else 0.0,
                   "planner_ms_p95": round(float(np.percentile(planner_ms, 95)), 4) if planner_ms else 0.0},
        "realism": realism(agents, agent_states[simulated_rows], present[simulated_rows], simulated_rows),
    }
    return result, history


def _resample(trajectory, t0: float, count: int) -> np.ndarray:
    """(count, 4) trajectory states at t0 + k * dt of the scenario step, held at the last state past its end."""
    return np.array([_state_at(trajectory, t0 + k * trajectory.dt) for k in range(count)])


def _state_at(trajectory, t: float) -> np.ndarray:
    """Trajectory state at time t (linear interpolation, yaw unwrapped)."""
    states = trajectory.states
    u = (t - trajectory.time) / trajectory.dt
    k = int(min(max(math.floor(u), 0), len(states) - 2)) if len(states) > 1 else 0
    if len(states) == 1:
        return states[0].astype(np.float64)
    w = min(max(u - k, 0.0), 1.0)
    a, b = states[k].astype(np.float64), states[k + 1].astype(np.float64)
    dyaw = (b[2] - a[2] + np.pi) % (2 * np.pi) - np.pi
    out = a + w * (b - a)
    out[2] = a[2] + w * dyaw
    return out


def _observation(step, dt, ego_hist, agent_states, present, agents: Tracks, lights) -> Observation:
    lo = max(0, step - EGO_HISTORY_STEPS + 1)
    here = np.flatnonzero(present[:, step])
    tl = {} if lights is None else dict(zip(lights.lane_ids, lights.states[step].tolist(), strict=True))
    return Observation(step, step * dt, ego_hist[lo:step + 1].copy(), tuple(agents.ids[r] for r in here),
                       tuple(agents.types[r] for r in here), agent_states[here, step].copy(),
                       np.column_stack([agents.length[here], agents.width[here]]), tl)


def _emergency_brakes(states: np.ndarray, present: np.ndarray, dt: float, ids) -> list[dict]:
    """Onsets of decelerations harder than EMERGENCY_DECEL among SUMO-driven vehicles."""
    if states.size == 0:
        return []
    accel = np.diff(states[..., 3], axis=1) / dt
    hard = (accel < -EMERGENCY_DECEL) & present[:, 1:] & present[:, :-1]
    onset = hard & ~np.pad(hard, ((0, 0), (1, 0)))[:, :-1]
    return [{"step": int(t + 1), "id": ids[r], "decel": round(float(-accel[r, t]), 3)}
            for r, t in zip(*np.nonzero(onset), strict=True)]


def realism(agents: Tracks, states: np.ndarray, present: np.ndarray, rows: np.ndarray) -> dict:
    """ADE and FDE (m) of simulated agents against their log, over steps where both exist; means over agents."""
    log_xy = np.stack([agents.x[rows], agents.y[rows]], axis=-1)
    both = present & agents.valid[rows]
    err = np.linalg.norm(states[..., :2] - log_xy, axis=-1)
    has = both.any(axis=1)
    if not has.any():
        return {"ade_m": None, "fde_m": None, "n_agents": 0}
    ade = np.where(both, err, 0.0).sum(axis=1)[has] / both.sum(axis=1)[has]
    last = both.shape[1] - 1 - np.argmax(both[:, ::-1], axis=1)
    fde = err[np.arange(len(rows)), last][has]
    return {"ade_m": round(float(ade.mean()), 4), "fde_m": round(float(fde.mean()), 4), "n_agents": int(has.sum())}


# --------------------------------------------------------------------------------------------------- files
def run_scenario(scenario_dir: str | Path, config: RunConfig, out_root: str | Path, fcd: bool = False) -> dict:
    """Run one scenario folder and write ``out_root/<id>/`` (result.json, history.npz, network, routes, and with
    ``fcd`` SUMO's floating-car data and its replay config) atomically."""
    scenario = load(scenario_dir)
    out_root = Path(out_root)
    with atomic_folder(out_root / scenario.id) as tmp:
        result, history = simulate(scenario, config, bundle_dir=tmp, fcd=fcd)
        result["files"] = {"history": "history.npz", "network": "network.net.xml", "routes": "routes.rou.xml",
                           "scenario": str(Path(scenario_dir).resolve()),
                           **({"fcd": "fcd.xml", "replay": "replay.sumocfg"} if fcd else {})}
        history.save(tmp / "history.npz")
        (tmp / "result.json").write_text(json.dumps(result, indent=1))
    return result


def _run_job(job: tuple[int, str, RunConfig, str, bool]) -> tuple[int, dict]:
    index, folder, config, out_root, fcd = job
    return index, run_scenario(folder, config, out_root, fcd)


def run_batches(batches: list[tuple[list, RunConfig, str | Path]], workers: int = 1, progress: bool = True,
                desc: str = "run", fcd: bool = False) -> list[tuple[list[dict], dict]]:
    """Run several (scenario folders, config, output folder) batches in one pool of ``workers`` processes (one
    libsumo each); returns (results in input order, summary) per batch and writes each batch's summary.json."""
    from tqdm import tqdm

    jobs = [(i, str(d), config, str(out), fcd) for i, (dirs, config, out) in enumerate(batches) for d in dirs]
    slots: list[list[tuple[str, dict]]] = [[] for _ in batches]
    order = {(i, str(d)): k for i, (dirs, _, _) in enumerate(batches) for k, d in enumerate(dirs)}
    bar = tqdm(total=len(jobs), desc=desc, unit="scn", disable=not progress, leave=False)

    def collect(index, folder, result):
        slots[index].append((order[(index, folder)], result))
        bar.update()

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
             fcd: bool = False):
    """Run scenarios serially or in ``workers`` processes; (results in input order, summary)."""
    return run_batches([(list(scenario_dirs), config, out_root)], workers, progress,
                       desc=f"run {config.planner} {config.agents}/{config.params}", fcd=fcd)[0]


def summarize(results: list[dict], config: RunConfig) -> dict:
    """Aggregate validity and realism per city and overall."""

    def block(items: list[dict]) -> dict:
        ades = [r["realism"]["ade_m"] for r in items if r["realism"]["ade_m"] is not None]
        fdes = [r["realism"]["fde_m"] for r in items if r["realism"]["fde_m"] is not None]
        v = [r["validity"] for r in items]
        return {
            "n": len(items),
            "cls": round(100 * float(np.mean([r["metrics"]["score"] for r in items])), 2) if items else None,
            "ade_m": round(float(np.mean(ades)), 4) if ades else None,
            "fde_m": round(float(np.mean(fdes)), 4) if fdes else None,
            "collisions": sum(len(x["collisions"]) for x in v), "teleports": sum(x["teleports"] for x in v),
            "insertion_failures": sum(x["insertion_failures"] for x in v),
            "emergency_brakes": sum(x["emergency_brakes"] for x in v),
            "unmatched_agents": sum(len(x["unmatched_agents"]) for x in v),
            "max_placement_error_m": max((x["max_placement_error_m"] for x in v), default=0.0),
            "sim_ms_per_step": round(float(np.mean([r["timing"]["sim_ms_per_step"] for r in items])), 4)
            if items else None,
        }

    cities = sorted({r["city"] for r in results})
    return {"config": asdict(config), "overall": block(results),
            "cities": {c: block([r for r in results if r["city"] == c]) for c in cities},
            "scenarios": [r["scenario_id"] for r in results]}
