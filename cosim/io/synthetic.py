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

#: How long a designated ego may wait for SUMO to find room for its insertion after the warm-up (s).
EGO_WAIT_S = 30.0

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


def perturb(base: IDMParams, sigma: float, rng: np.random.Generator, names: tuple[str, ...]) -> IDMParams:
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
    log_params = perturb(CITY_PROFILES[city], config.log_style_sigma, rng, config.spread)
    vehicles = draw_vehicles(LAYOUT_DEMAND[layout], log_params, config, rng)
    return record_log(RecordedLog(city, layout, layout, seed, scenario_id, f"synthetic_{layout}"), vehicles, config,
                      rng, {"city": CITY_PROFILES[city].to_dict(), "log": log_params.to_dict()})


@dataclass(frozen=True)
class WaveMaker:
    """Stop-and-go waves on demand: every ``period_s`` the vehicle nearest downstream of ``pos_m`` on each lane of
    ``edge`` (never the ego) brakes to a stop within ``brake_s``, stands for ``hold_s`` and drives on under IDM
    again; the followers' reactions travel upstream as a wave."""

    edge: str
    pos_m: float
    period_s: float = 12.0
    brake_s: float = 3.0
    hold_s: float = 1.5


@dataclass(frozen=True)
class RecordedLog:
    """What names one synthetic log: its city (left-hand traffic where the city drives on the left), the layout it
    is of and the network that layout runs on, the simulation seed, its id and scenario type; ``ego_id``: the
    vehicle that is the ego (None: one present throughout, picked at random); ``waves``: stop-and-go waves made
    during the warm-up and the recording."""

    city: str
    layout: str
    network: str
    seed: int
    scenario_id: str
    scenario_type: str
    ego_id: str | None = None
    waves: WaveMaker | None = None


def record_log(log: RecordedLog, vehicles: list[Vehicle], config: SyntheticConfig, rng: np.random.Generator,
               truth: dict, metadata: dict | None = None) -> Scenario:
    """Simulate ``vehicles`` on the log's network and record the Scenario; ``truth`` (log-level ground truth) gains
    the ego's and every agent's parameters, ``metadata`` adds keys of the caller's."""
    lefthand = log.city in LEFTHAND_CITIES
    net_path = build_layout(log.network, lefthand)
    graph = lane_graph_from_net(net_path)
    connectors = {lane.id for lane in graph.lanes if lane.is_connector}  # keyed by their first internal lane
    params = {v.id: v.params.to_dict() for v in vehicles}
    size = {v.id: (v.length, v.width) for v in vehicles}
    frames, tl_frames, scripted = _record(net_path, vehicles, size, connectors, log.seed, config, rng, log.ego_id,
                                          log.waves)

    ego_id = log.ego_id or _pick_ego(frames, rng)
    if ego_id is None:
        raise CosimError(f"no vehicle was present during the whole recording of {log.scenario_id}")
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
        "layout": log.layout, "seed": log.seed, "noise_sigma_m": config.noise_sigma_m, "ego_source_id": ego_id,
        "truth": {**truth, "ego": params[ego_id], "agents": {v: params[v] for v in agents.ids}}, **(metadata or {}),
    }
    if log.waves is not None:  # the agents the wave maker drove at times: test devices, not drivers to fit
        metadata["scripted_agents"] = sorted(set(agents.ids) & scripted)
    return Scenario(log.scenario_id, "synthetic", log.city, log.scenario_type, config.dt, graph, ego, agents,
                    route=route, goal=np.array([ex[-1], ey[-1], eyaw[-1]]), traffic_lights=lights,
                    lefthand=lefthand, metadata=metadata)


@dataclass(frozen=True)
class Vehicle:
    """A vehicle of a synthetic log: route edges, departure time (s), IDM parameters, box size (m), and where it
    enters (SUMO's departLane, departPos and departSpeed values); ``lc_strategic``: SUMO's eagerness for strategic
    lane changes (None: SUMO's default)."""

    id: str
    edges: tuple[str, ...]
    depart: float
    params: IDMParams
    length: float
    width: float
    depart_lane: str = "best"
    depart_pos: str = "base"
    depart_speed: str = "desired"
    lc_strategic: float | None = None


def vehicle_length(rng: np.random.Generator) -> float:
    """A car's length (m): normal around 4.6 m, sigma 0.35, within 3.6-5.6 m."""
    return float(np.clip(rng.normal(4.6, 0.35), 3.6, 5.6))


def draw_vehicles(demand: list[tuple[tuple[str, ...], float]], log_params: IDMParams, config: SyntheticConfig,
                   rng: np.random.Generator, depart_lane: str = "best", lc_strategic: float | None = None
                   ) -> list[Vehicle]:
    """Poisson arrivals on every route of a layout's demand, each driver drawn around the log's parameters."""
    total_s = config.warmup_s + config.record_s
    vehicles: list[Vehicle] = []
    for k, (edges, rate) in enumerate(demand):
        t = rng.exponential(1.0 / rate)
        while t < total_s:
            params = perturb(log_params, config.agent_noise_sigma, rng, config.spread)
            length = vehicle_length(rng)
            vehicles.append(Vehicle(f"v{k}_{len(vehicles)}", edges, round(t, 1), params, length, 1.85, depart_lane,
                                    lc_strategic=lc_strategic))
            t += rng.exponential(1.0 / rate) + 0.5
    vehicles.sort(key=lambda v: (v.depart, v.id))
    return vehicles


def _record(net_path: Path, vehicles: list[Vehicle], size: dict[str, tuple[float, float]], connectors: set[str],
            seed: int, config: SyntheticConfig, rng: np.random.Generator, ego_id: str | None = None,
            waves: WaveMaker | None = None
            ) -> tuple[list[dict[str, tuple[float, float, float, float, str]]], list[dict[str, int]], set[str]]:
    """SUMO's IDM traffic after the warm-up: per recorded step each vehicle's box centre, yaw, speed and lane, and
    the signal state of every connector; and the vehicles the wave maker braked. With a designated ``ego_id`` the
    recording starts once the ego is in the network (SUMO may hold its insertion back until there is room) and ends
    early where the ego leaves it."""
    import libsumo

    with tempfile.TemporaryDirectory() as tmp:
        types_file = Path(tmp) / "types.add.xml"
        types_file.write_text(_types_xml(vehicles))
        libsumo.start(["sumo", "-n", str(net_path), "-a", str(types_file), "--step-length", str(config.dt),
                       "--seed", str(seed), "--no-step-log", "true", "--no-warnings", "true",
                       "--time-to-teleport", "-1", "--collision.action", "warn", "--duration-log.disable", "true",
                       *LANE_CHANGE_ARGS])
    try:
        for v in vehicles:
            libsumo.route.add(f"r_{v.id}", list(v.edges))
            libsumo.vehicle.add(v.id, f"r_{v.id}", f"idm_{v.id}", depart=f"{v.depart:.1f}", departLane=v.depart_lane,
                                departPos=v.depart_pos, departSpeed=v.depart_speed)
        _shift_signals(rng)
        step = _Stepper(waves, config.dt, ego_id)
        for _ in range(round(config.warmup_s / config.dt)):
            step()
        waited = 0
        while ego_id is not None and ego_id not in libsumo.vehicle.getIDList():
            if waited * config.dt > EGO_WAIT_S:
                raise CosimError(f"the ego could not enter the network within {EGO_WAIT_S:g} s", net_path)
            step()
            waited += 1
        frames: list[dict[str, tuple[float, float, float, float, str]]] = []
        tl_frames: list[dict[str, int]] = []
        for _ in range(round(config.record_s / config.dt)):
            step()
            if ego_id is not None and ego_id not in libsumo.vehicle.getIDList():
                break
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
    return frames, tl_frames, step.scripted


class _Stepper:
    """One SUMO step at a time, with the wave maker's braking and releases where there is one."""

    def __init__(self, waves: WaveMaker | None, dt: float, ego_id: str | None):
        self.waves, self.dt, self.ego_id, self.k = waves, dt, ego_id, 0
        self.stops: dict[int, list[str]] = {}  # step -> vehicles to stop there
        self.releases: dict[int, list[str]] = {}  # step -> vehicles to hand back to IDM there
        self.scripted: set[str] = set()  # every vehicle the wave maker has braked

    def __call__(self) -> None:
        import libsumo

        w = self.waves
        if w is not None:
            present = set(libsumo.vehicle.getIDList())
            for veh in self.stops.pop(self.k, []):
                if veh in present:
                    libsumo.vehicle.setSpeed(veh, 0.0)
            for veh in self.releases.pop(self.k, []):
                if veh in present:
                    libsumo.vehicle.setSpeed(veh, -1)
            if self.k % round(w.period_s / self.dt) == round(w.period_s / self.dt) - 1:
                for index in range(libsumo.edge.getLaneNumber(w.edge)):
                    lane = f"{w.edge}_{index}"
                    ahead = [(libsumo.vehicle.getLanePosition(v), v) for v in libsumo.lane.getLastStepVehicleIDs(lane)
                             if v != self.ego_id and libsumo.vehicle.getLanePosition(v) > w.pos_m]
                    if ahead:
                        veh = min(ahead)[1]
                        libsumo.vehicle.slowDown(veh, 0.0, w.brake_s)
                        self.scripted.add(veh)
                        self.stops.setdefault(self.k + round(w.brake_s / self.dt), []).append(veh)
                        self.releases.setdefault(self.k + round((w.brake_s + w.hold_s) / self.dt), []).append(veh)
        libsumo.simulationStep()
        self.k += 1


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
    return "\n".join(["<additional>", *(idm_vtype_xml(f"idm_{v.id}", v.params, v.length, v.width, v.lc_strategic)
                                        for v in vehicles),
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
