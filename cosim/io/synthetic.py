"""Synthetic city logs: SUMO IDM traffic with known per-vehicle parameters, recorded as canonical Scenarios.

Each log: one built-in layout, traffic entering by a seeded Poisson process, every vehicle with its own IDM
parameters = city profile (the paper's Table I) x a per-log style offset x per-agent noise (log-normal factors on
s0, T, a and b; the desired speed v0 is the city's, see SyntheticConfig). Signal programmes start at a random
point of their cycle.
After a warm-up, ``record_s`` seconds are recorded at the scenario step; one vehicle present throughout is the ego,
and the agents are the vehicles that come within ``radius_m`` of it (valid while they are). Positions get Gaussian
measurement noise. The true parameters (agent, log, city) stay in ``metadata["truth"]``.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.core.params import LIMITS, IDMParams
from cosim.core.scenario import TL_GREEN, TL_RED, TL_UNKNOWN, TL_YELLOW, Scenario, Tracks, TrafficLights
from cosim.errors import CosimError
from cosim.geometry.frames import box_centre, sumo_angle_to_yaw
from cosim.sumo.layouts import build_layout
from cosim.sumo.network import lane_graph_from_net
from cosim.sumo.routes import idm_vtype_xml

#: The paper's Table I: optimised city IDM parameters (v0, s0, T, a, b).
CITY_PROFILES: dict[str, IDMParams] = {
    "default": IDMParams(10.0, 1.0, 1.5, 1.0, 2.0),
    "PIT": IDMParams(10.0, 2.0, 0.5, 1.5, 3.0),
    "BOS": IDMParams(10.0, 1.0, 1.5, 2.0, 3.5),
    "SIN": IDMParams(10.0, 2.5, 1.5, 2.0, 1.0),
    "LAS": IDMParams(10.0, 1.0, 0.5, 1.5, 0.5),
}
LEFTHAND_CITIES = frozenset({"SIN"})
#: Recorded lane changes take 3 s of gradual lateral motion instead of SUMO's default jump of a lane width in one
#: step. (Not used in cosim's own sessions: with vehicles placed by moveToXY it crashed SUMO 1.28 on real logs.)
LANE_CHANGE_ARGS = ("--lanechange.duration", "3.0")

#: Entry routes per layout: (edges, vehicles per second).
LAYOUT_DEMAND: dict[str, list[tuple[tuple[str, ...], float]]] = {
    "straight3": [(("s1", "s2"), 0.55)],
    "onramp": [(("m1", "m2", "m3"), 0.40), (("r1", "m2", "m3"), 0.12)],
    "intersection": [
        ((f"{a}_in", f"{b}_out"), rate)
        for a, turns in {"w": "ens", "e": "wsn", "s": "nwe", "n": "sew"}.items()
        for b, rate in zip(turns, (0.06, 0.02, 0.02), strict=True)
    ],
    "arterial": [(("a1", "a2", "a3"), 0.40)],
    "signal": [(("g1", "g2"), 0.30)],
}


@dataclass(frozen=True)
class SyntheticConfig:
    """How the logs are made. ``log_style_sigma`` and ``agent_noise_sigma`` are the log-normal spreads of the
    per-log style and the per-agent noise, applied to the parameters in ``spread``.

    v0 is left out of ``spread`` by default: a city's drivers share its desired speed, as cosim's own sessions give
    every agent of one parameter set one speedFactor. A desired-speed spread makes any one-theta-per-log/city fit
    (Eq. 1) trade a for speed persistence, since a small a keeps each simulated car near its own logged speed
    instead of the shared v0: with the 8 %/10 % spread on v0 too, three seeds of the shipped layouts gave city fits
    with a at 0.25-0.75 of its truth in 14 of 15 cities (1 of 15 recovered, against 15 of 15 without).
    """

    record_s: float = 20.0
    warmup_s: float = 80.0
    dt: float = 0.1
    noise_sigma_m: float = 0.05
    radius_m: float = 100.0
    log_style_sigma: float = 0.08
    agent_noise_sigma: float = 0.10
    spread: tuple[str, ...] = ("s0", "T", "a", "b")


def _perturb(base: IDMParams, sigma: float, rng: np.random.Generator, names: tuple[str, ...]) -> IDMParams:
    """Multiply each parameter in ``names`` by a log-normal factor, clipped to the plausible ranges."""
    values = base.to_dict()
    for name in names:
        lo, hi = LIMITS[name]
        values[name] = float(np.clip(values[name] * math.exp(rng.normal(0.0, sigma)), lo, hi))
    return IDMParams(**values)


def _tl_code(char: str) -> int:
    return {"g": TL_GREEN, "y": TL_YELLOW, "r": TL_RED, "s": TL_RED, "u": TL_RED}.get(char.lower(), TL_UNKNOWN)


def generate_log(city: str, layout: str, seed: int, scenario_id: str, config: SyntheticConfig = SyntheticConfig()
                 ) -> Scenario:
    """Simulate and record one synthetic log."""
    if city not in CITY_PROFILES:
        raise CosimError(f"unknown city profile {city!r} (expected one of {', '.join(CITY_PROFILES)})")
    rng = np.random.default_rng(seed)
    lefthand = city in LEFTHAND_CITIES
    net_path = build_layout(layout, lefthand)
    graph = lane_graph_from_net(net_path)
    connectors = {lane.id for lane in graph.lanes if lane.is_connector}  # keyed by their first internal lane
    log_params = _perturb(CITY_PROFILES[city], config.log_style_sigma, rng, config.spread)
    vehicles = _draw_vehicles(layout, log_params, config, rng)
    truth = {v[0]: v[3].to_dict() for v in vehicles}
    size = {v[0]: (v[4], v[5]) for v in vehicles}
    frames, tl_frames = _record(net_path, vehicles, size, connectors, seed, config, rng)

    ego_id = _pick_ego(frames, rng)
    if ego_id is None:
        raise CosimError(f"no vehicle was present during the whole recording of {scenario_id}")
    agents = _agent_tracks(frames, ego_id, size, config, rng)
    steps = len(frames)
    ego_rows = np.array([frames[t][ego_id][:4] for t in range(steps)]).T
    ego_noise = rng.normal(0.0, config.noise_sigma_m, size=(2, steps)) if config.noise_sigma_m > 0 else 0.0
    ego_rows[:2] += ego_noise
    ex, ey, eyaw, espeed = ego_rows
    ego = Tracks(("ego",), ("vehicle",), np.array([size[ego_id][0]]), np.array([size[ego_id][1]]), ex[None],
                 ey[None], eyaw[None], (espeed * np.cos(eyaw))[None], (espeed * np.sin(eyaw))[None],
                 np.ones((1, steps), dtype=bool))
    route = _lane_route([frames[t][ego_id][4] for t in range(steps)], graph)
    lights = None
    if tl_frames and tl_frames[0]:
        tl_ids = tuple(sorted(tl_frames[0]))
        lights = TrafficLights(tl_ids, np.array([[f[c] for c in tl_ids] for f in tl_frames], dtype=np.int8))
    metadata = {
        "layout": layout, "seed": seed, "noise_sigma_m": config.noise_sigma_m, "ego_source_id": ego_id,
        "truth": {"city": CITY_PROFILES[city].to_dict(), "log": log_params.to_dict(),
                  "ego": truth[ego_id], "agents": {v: truth[v] for v in agents.ids}},
    }
    return Scenario(scenario_id, "synthetic", city, f"synthetic_{layout}", config.dt, graph, ego, agents,
                    route=route, goal=np.array([ex[-1], ey[-1], eyaw[-1]]), traffic_lights=lights,
                    lefthand=lefthand, metadata=metadata)


#: A vehicle of a synthetic log: id, route edges, departure time (s), parameters, length, width.
Vehicle = tuple[str, tuple[str, ...], float, IDMParams, float, float]


def _draw_vehicles(layout: str, log_params: IDMParams, config: SyntheticConfig, rng: np.random.Generator
                   ) -> list[Vehicle]:
    """Poisson arrivals on every route of the layout's demand, each driver drawn around the log's parameters."""
    total_s = config.warmup_s + config.record_s
    vehicles: list[Vehicle] = []
    for k, (edges, rate) in enumerate(LAYOUT_DEMAND[layout]):
        t = rng.exponential(1.0 / rate)
        while t < total_s:
            params = _perturb(log_params, config.agent_noise_sigma, rng, config.spread)
            length = float(np.clip(rng.normal(4.6, 0.35), 3.6, 5.6))
            vehicles.append((f"v{k}_{len(vehicles)}", edges, round(t, 1), params, length, 1.85))
            t += rng.exponential(1.0 / rate) + 0.5
    vehicles.sort(key=lambda v: (v[2], v[0]))
    return vehicles


def _record(net_path: Path, vehicles: list[Vehicle], size: dict[str, tuple[float, float]], connectors: set[str],
            seed: int, config: SyntheticConfig, rng: np.random.Generator
            ) -> tuple[list[dict[str, tuple[float, float, float, float, str]]], list[dict[str, int]]]:
    """SUMO's IDM traffic after the warm-up: per recorded step each vehicle's box centre, yaw, speed and lane, and
    the signal state of every connector."""
    import libsumo

    with tempfile.TemporaryDirectory() as tmp:
        types_file = Path(tmp) / "types.add.xml"
        types_file.write_text(_types_xml(vehicles))
        libsumo.start(["sumo", "-n", str(net_path), "-a", str(types_file), "--step-length", str(config.dt),
                       "--seed", str(seed), "--no-step-log", "true", "--no-warnings", "true",
                       "--time-to-teleport", "-1", "--collision.action", "warn", "--duration-log.disable", "true",
                       *LANE_CHANGE_ARGS])
    try:
        for veh_id, edges, depart, _p, _length, _width in vehicles:
            libsumo.route.add(f"r_{veh_id}", list(edges))
            libsumo.vehicle.add(veh_id, f"r_{veh_id}", f"idm_{veh_id}", depart=f"{depart:.1f}", departLane="best",
                                departSpeed="desired")
        _shift_signals(rng)
        for _ in range(round(config.warmup_s / config.dt)):
            libsumo.simulationStep()
        frames: list[dict[str, tuple[float, float, float, float, str]]] = []
        tl_frames: list[dict[str, int]] = []
        for _ in range(round(config.record_s / config.dt)):
            libsumo.simulationStep()
            frame = {}
            for veh_id in libsumo.vehicle.getIDList():
                xf, yf = libsumo.vehicle.getPosition(veh_id)
                yaw = sumo_angle_to_yaw(libsumo.vehicle.getAngle(veh_id))
                frame[veh_id] = (*box_centre(xf, yf, yaw, size[veh_id][0]), yaw, libsumo.vehicle.getSpeed(veh_id),
                                 libsumo.vehicle.getLaneID(veh_id))
            frames.append(frame)
            tl = {}
            for tls in libsumo.trafficlight.getIDList():
                state = libsumo.trafficlight.getRedYellowGreenState(tls)
                for link_index, links in enumerate(libsumo.trafficlight.getControlledLinks(tls)):
                    for _in_lane, _out_lane, via in links:
                        if via in connectors:
                            tl[via] = _tl_code(state[link_index])
            tl_frames.append(tl)
    finally:
        libsumo.close()
    return frames, tl_frames


def _agent_tracks(frames, ego_id: str, size: dict[str, tuple[float, float]], config: SyntheticConfig,
                  rng: np.random.Generator) -> Tracks:
    """Every other vehicle while within the recording radius of the ego, with measurement noise on positions."""
    steps = len(frames)
    ego_xy = np.array([f[ego_id][:2] for f in frames])
    ids = sorted({v for f in frames for v in f if v != ego_id}, key=lambda v: (int(v.split("_")[1]), v))
    n = len(ids)
    arr = np.zeros((5, n, steps))
    valid = np.zeros((n, steps), dtype=bool)
    row = {v: i for i, v in enumerate(ids)}
    for t, frame in enumerate(frames):
        for veh_id, (x, y, yaw, speed, _lane) in frame.items():
            if veh_id == ego_id or math.hypot(x - ego_xy[t, 0], y - ego_xy[t, 1]) > config.radius_m:
                continue
            i = row[veh_id]
            arr[:, i, t] = (x, y, yaw, speed * math.cos(yaw), speed * math.sin(yaw))
            valid[i, t] = True
    keep = valid.any(axis=1)
    ids = [v for v, k in zip(ids, keep, strict=True) if k]
    arr, valid = arr[:, keep], valid[keep]
    noise = rng.normal(0.0, config.noise_sigma_m, size=(2, *valid.shape)) if config.noise_sigma_m > 0 else 0.0
    arr[:2] += noise
    arr[:, ~valid] = 0.0
    return Tracks(tuple(ids), ("vehicle",) * len(ids), np.array([size[v][0] for v in ids]),
                  np.array([size[v][1] for v in ids]), arr[0], arr[1], arr[2], arr[3], arr[4], valid)


def _shift_signals(rng: np.random.Generator) -> None:
    """Start every signal programme at a random point of its cycle, so that the logs of a layout (same warm-up) do
    not all record the same phases."""
    import libsumo

    for tls in libsumo.trafficlight.getIDList():
        durations = [phase.duration for phase in libsumo.trafficlight.getAllProgramLogics(tls)[0].phases]
        at = float(rng.uniform(0.0, sum(durations)))
        index = 0
        while at >= durations[index]:
            at -= durations[index]
            index += 1
        libsumo.trafficlight.setPhase(tls, index)
        libsumo.trafficlight.setPhaseDuration(tls, durations[index] - at)


def _types_xml(vehicles) -> str:
    return "\n".join(["<additional>", *(idm_vtype_xml(f"idm_{v[0]}", v[3], v[4], v[5]) for v in vehicles),
                      "</additional>"])


def _pick_ego(frames, rng: np.random.Generator) -> str | None:
    """A vehicle present in every frame; among those, the one nearest the middle of the traffic at mid-record."""
    always = set(frames[0])
    for frame in frames[1:]:
        always &= set(frame)
    if not always:
        return None
    mid = frames[len(frames) // 2]
    centre = np.mean([v[:2] for v in mid.values()], axis=0)
    ranked = sorted(always, key=lambda v: (math.hypot(mid[v][0] - centre[0], mid[v][1] - centre[1]), v))
    return ranked[int(rng.integers(0, min(3, len(ranked))))]


def _lane_route(lane_ids: list[str], graph) -> tuple[str, ...]:
    """Distinct lanes the ego drove on, internal lanes replaced by the connector that contains them."""
    by_id = graph.by_id
    route: list[str] = []
    for lane_id in lane_ids:
        if lane_id not in by_id:  # a later internal lane of a split connector: part of the previous connector
            continue
        if not route or route[-1] != lane_id:
            route.append(lane_id)
    return tuple(route)


def build_city_set(out: Path, seed: int = 2026, logs_per_layout: int = 3, layouts=None,
                   config: SyntheticConfig = SyntheticConfig(), progress: bool = True) -> dict:
    """Write ``out/<city>/<scenario_id>/`` for every city profile and layout, plus ``out/ground_truth.json``.

    Log k of (city, layout) is simulated with seed ``seed * 1000 + its index in the set``, so the same seed rebuilds
    the same content. The set is built in a temporary folder and swapped in at the end.
    """
    import json

    from tqdm import tqdm

    from cosim.fileio import atomic_folder
    from cosim.scenario import save
    from cosim.sumo.layouts import LAYOUTS

    layouts = tuple(layouts or LAYOUTS)
    jobs = [(city, layout, k) for city in CITY_PROFILES for layout in layouts for k in range(logs_per_layout)]
    truth: dict = {"seed": seed, "cities": {c: p.to_dict() for c, p in CITY_PROFILES.items()}, "logs": {}}
    with atomic_folder(Path(out)) as tmp:
        for index, (city, layout, k) in enumerate(tqdm(jobs, desc="synthetic logs", disable=not progress)):
            scenario_id = f"{city}-{layout}-{k:02d}"
            scenario = generate_log(city, layout, seed * 1000 + index, scenario_id, config)
            save(scenario, tmp / city / scenario_id)
            truth["logs"][scenario_id] = scenario.metadata["truth"]["log"]
        (tmp / "ground_truth.json").write_text(json.dumps(truth, indent=1))
    return truth
