"""The driver-style world: synthetic logs whose behaviour varies within a city in a known way, on layouts where the
ego must interact.

The shipped synthetic cities give every city one IDM profile. Here a small set of driver-style prototypes (STYLES,
each a full IDM parameter set with v0 as a factor of the speed limit) is shared by all cities, and each city is a
mixture over them (CITY_MIXTURES: the paper's four cities and two more, so that leave-one-city-out has unseen cities
with their own mixtures). A log draws its style from its city's mixture, shifted by its layout (calmer where the
road is an expressway: LAYOUT_CALMING), and every vehicle in it drives that style with per-agent log-normal noise
on s0, T, a and b (sigma 0.10, as the city world; v0 is the style's, see SyntheticConfig).

Layouts (STYLE_LAYOUTS), all at 50 km/h so that every style's v0 lies inside the fitting grid:
free flow (``street``, ``intersection``, ``signal``), where the ego is a vehicle present throughout, and
interactive ones, where the ego is a SUMO vehicle of the log's style with a route that needs interaction (its route
and timing are the expert's, so log replay is the expert): ``exit-low|medium|high`` (two lane changes to an exit
through light to heavy traffic), ``merge`` (from an on-ramp with a 72-m acceleration lane into a dense main
line), ``cutin`` (the ego's neighbour lane ends and its drivers merge late, near its end, ahead of the ego),
``stopgo`` (dense traffic before a three-to-one narrowing, where a wave maker stops the leading car of every lane
every 7 s: stop-and-go waves), ``queue`` (a signal with queues).

A log's defining event is checked on the recording (``defining_events``); a log without it is simulated again with
the next seed (at most MAX_ATTEMPTS times), so every log of a layout is of that layout. The ground truth (style,
parameters, agents) is in each scenario's metadata and in the set's ``ground_truth.json``.
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass

import numpy as np

from cosim.core.params import PARAM_NAMES, IDMParams
from cosim.core.scenario import Scenario
from cosim.errors import CosimError
from cosim.io.synthetic import (
    LAYOUT_DEMAND,
    RecordedLog,
    SyntheticConfig,
    Vehicle,
    WaveMaker,
    draw_vehicles,
    perturb,
    record_log,
    vehicle_length,
)

#: Every road of the style world has this limit (m/s); styles set v0 as a factor of it.
SPEED_LIMIT = 13.89


@dataclass(frozen=True)
class Style:
    """A driver-style prototype: v0 as a factor of the speed limit, the other IDM parameters in their units."""

    v0_factor: float
    s0: float
    T: float
    a: float
    b: float

    def params(self, speed_limit: float = SPEED_LIMIT) -> IDMParams:
        return IDMParams(round(self.v0_factor * speed_limit, 4), self.s0, self.T, self.a, self.b)


#: The prototypes, inside the fitting grid (v0 10.4-13.9 m/s at 50 km/h, s0 1-3 m, T 0.6-1.8 s, a 0.6-2.2,
#: b 0.75-3 m/s^2), from the closest and hardest-braking driver to the slowest to accelerate. No factor exceeds 1:
#: SUMO's and cosim's IDM drive at min(v0, the lane's limit), so a desired speed above the limit would not show.
STYLES: dict[str, Style] = {
    "tailgater": Style(1.00, 1.0, 0.6, 2.0, 3.0),
    "aggressive": Style(1.00, 1.5, 0.9, 2.2, 2.5),
    "nominal": Style(0.95, 2.0, 1.2, 1.5, 2.0),
    "relaxed": Style(0.90, 2.5, 1.5, 1.2, 1.5),
    "cautious": Style(0.85, 3.0, 1.8, 1.0, 1.25),
    "hesitant": Style(0.80, 2.5, 1.5, 0.7, 1.0),
    "sluggish": Style(0.75, 2.0, 1.2, 0.6, 0.75),
}

#: Each city's mixture over the styles (weights sum to 1).
CITY_MIXTURES: dict[str, dict[str, float]] = {
    "PIT": {"tailgater": 0.30, "aggressive": 0.25, "nominal": 0.20, "relaxed": 0.10, "cautious": 0.05,
            "hesitant": 0.05, "sluggish": 0.05},
    "BOS": {"tailgater": 0.10, "aggressive": 0.30, "nominal": 0.30, "relaxed": 0.15, "cautious": 0.10,
            "hesitant": 0.05},
    "SIN": {"aggressive": 0.05, "nominal": 0.20, "relaxed": 0.25, "cautious": 0.30, "hesitant": 0.15,
            "sluggish": 0.05},
    "LAS": {"tailgater": 0.10, "nominal": 0.15, "relaxed": 0.20, "cautious": 0.05, "hesitant": 0.25,
            "sluggish": 0.25},
    "ROM": {"tailgater": 0.35, "aggressive": 0.35, "nominal": 0.15, "hesitant": 0.10, "sluggish": 0.05},
    "OSL": {"nominal": 0.25, "relaxed": 0.25, "cautious": 0.35, "hesitant": 0.05, "sluggish": 0.10},
}

#: Per layout, the factor on the weights of the tailgater and aggressive styles (then renormalised): expressway
#: layouts are driven more calmly than downtown streets.
LAYOUT_CALMING: dict[str, float] = {"merge": 0.6, "stopgo": 0.6, "exit-low": 0.6, "exit-medium": 0.6,
                                    "exit-high": 0.6}
CALMED = ("tailgater", "aggressive")


@dataclass(frozen=True)
class StyleLayout:
    """A layout of the style world: its network (``networks/<network>.*.xml``), its demand (routes and vehicles per
    second), where background vehicles enter (SUMO departLane) and how eagerly they make strategic lane changes
    (SUMO's lcStrategic; None: its default) and, for interactive layouts, the ego's route and where it enters
    (lane, position in metres along its first edge) and the wave maker."""

    network: str
    demand: tuple[tuple[tuple[str, ...], float], ...]
    depart_lane: str = "best"
    ego_route: tuple[str, ...] | None = None
    ego_lane: str = "best"
    ego_pos: float = 0.0
    waves: WaveMaker | None = None
    lc_strategic: float | None = None

    @property
    def interactive(self) -> bool:
        return self.ego_route is not None


def _exit(rate: float) -> StyleLayout:
    return StyleLayout("exit", ((("x1", "x2"), rate), (("x1", "xoff"), 0.05)), "random", ("x1", "xoff"), "2", 430.0)


STYLE_LAYOUTS: dict[str, StyleLayout] = {
    "street": StyleLayout("street", ((("t1", "t2"), 0.50),)),
    "intersection": StyleLayout("intersection", tuple(LAYOUT_DEMAND["intersection"])),
    "signal": StyleLayout("signal", ((("g1", "g2"), 0.30),)),
    "exit-low": _exit(0.25),
    "exit-medium": _exit(0.55),
    "exit-high": _exit(0.85),
    "merge": StyleLayout("ramp", ((("q1", "q2", "q3"), 0.80), (("qr", "q2", "q3"), 0.06)), "random",
                         ("qr", "q2", "q3"), "0", 200.0),
    "cutin": StyleLayout("lanedrop", ((("d1", "d2"), 0.50),), "random", ("d1", "d2"), "0", 300.0,
                         lc_strategic=0.05),
    "stopgo": StyleLayout("bottleneck", ((("b1", "b2"), 0.80),), "random", ("b1", "b2"), "1", 400.0,
                          WaveMaker("b1", 470.0, period_s=7.0, hold_s=1.5)),
    "queue": StyleLayout("signal", ((("g1", "g2"), 0.65),), "best", ("g1", "g2"), "best", 250.0),
}
#: How often a log is simulated again (next seed) when its defining event did not happen.
MAX_ATTEMPTS = 10  # the seeds of log k are 10 k .. 10 k + 9 (split_jobs), so retries never reach the next log
#: The designated ego enters this long before the recording starts (s).
EGO_LEAD_S = 1.0


def style_weights(city: str, layout: str) -> dict[str, float]:
    """The city's mixture shifted by the layout's calming, renormalised (every style, 0 where absent)."""
    if city not in CITY_MIXTURES:
        raise CosimError(f"unknown style-world city {city!r} (expected one of {', '.join(CITY_MIXTURES)})")
    if layout not in STYLE_LAYOUTS:
        raise CosimError(f"unknown style-world layout {layout!r} (expected one of {', '.join(STYLE_LAYOUTS)})")
    calm = LAYOUT_CALMING.get(layout, 1.0)
    raw = {s: CITY_MIXTURES[city].get(s, 0.0) * (calm if s in CALMED else 1.0) for s in STYLES}
    total = sum(raw.values())
    return {s: w / total for s, w in raw.items()}


def draw_style(city: str, layout: str, rng: np.random.Generator) -> str:
    weights = style_weights(city, layout)
    names = list(weights)
    return names[int(rng.choice(len(names), p=np.array([weights[n] for n in names])))]


def defining_events(scenario: Scenario) -> dict[str, float]:
    """What the log's layout is about, measured on its recording (positions, speeds, the ego's lanes):
    ``ego_lane_changes`` (changes between parallel lanes of one edge on the ego's route), ``ego_took_exit``,
    ``ego_merged`` (left the ramp for the main line), ``cut_ins`` (agents that moved into the ego's lane within
    40 m ahead of it), ``stop_and_go`` (the ego's stops, below 1 m/s, each after it was going: faster than 3 m/s
    at the start, or 2 m/s above its last low),
    ``ego_stopped`` (the ego stood still, speed < 0.3 m/s, for at least 1 s)."""
    route = scenario.route
    edges = [lane.rsplit("_", 1)[0] for lane in route if not lane.startswith(":")]
    lane_changes = sum(1 for a, b in itertools.pairwise(route)
                       if not a.startswith(":") and not b.startswith(":") and a.rsplit("_", 1)[0] ==
                       b.rsplit("_", 1)[0])
    speed = np.hypot(scenario.ego.vx[0], scenario.ego.vy[0])
    stop_and_go, low, going = 0, float(speed[0]), bool(speed[0] > 3.0)  # a stop counts once the ego was going
    for v in speed:
        low = min(low, v)
        if v < 1.0 and going:
            stop_and_go, going, low = stop_and_go + 1, False, v
        elif v > low + 2.0:
            going = True
    still = speed < 0.3
    runs = np.diff(np.r_[0, still.astype(int), 0])
    longest = int((np.flatnonzero(runs == -1) - np.flatnonzero(runs == 1)).max()) if still.any() else 0
    return {"ego_lane_changes": lane_changes, "ego_took_exit": "xoff" in edges,
            "ego_merged": "qr" in edges and any(lane in route for lane in ("q2_1", "q2_2", "q3_0", "q3_1")),
            "cut_ins": _cut_ins(scenario), "stop_and_go": stop_and_go,
            "ego_stopped": longest * scenario.dt >= 1.0}


def _cut_ins(scenario: Scenario) -> int:
    """Agents that were beside the ego's path and then on it, within 40 m ahead of the ego (lateral offset from the
    ego's own path from more than 2.5 m to less than 1 m)."""
    from cosim.geometry.paths import Path

    e, a = scenario.ego, scenario.agents
    heading = float(e.yaw[0, -1])
    ahead_point = [e.x[0, -1] + 60.0 * np.cos(heading), e.y[0, -1] + 60.0 * np.sin(heading)]
    path = Path.from_points(np.vstack([np.column_stack([e.x[0], e.y[0]]), ahead_point]))  # and 60 m on past its end
    ego_s = path.project(np.column_stack([e.x[0], e.y[0]]))[0]
    count = 0
    for i in range(len(a.ids)):
        steps = np.flatnonzero(a.valid[i])
        if len(steps) < 2:
            continue
        s, lateral, _ = path.project(np.column_stack([a.x[i, steps], a.y[i, steps]]))
        ahead = (s - ego_s[steps] > 0.0) & (s - ego_s[steps] < 40.0)
        beside = ahead & (np.abs(lateral) > 2.5) & (np.abs(lateral) < 5.0)
        on = ahead & (np.abs(lateral) < 1.0)
        if beside.any() and on[np.argmax(beside):].any():
            count += 1
    return count


def has_defining_event(layout: str, events: dict) -> bool:
    """Whether a log shows what its layout is for (free-flow layouts always do)."""
    if layout.startswith("exit-"):
        return events["ego_took_exit"] and events["ego_lane_changes"] >= 2
    return {"merge": events["ego_merged"], "cutin": events["cut_ins"] >= 1, "stopgo": events["stop_and_go"] >= 1,
            "queue": events["ego_stopped"]}.get(layout, True)


def generate_style_log(city: str, layout: str, seed: int, scenario_id: str, config: SyntheticConfig | None = None
                       ) -> Scenario:
    """Simulate and record one log of the style world (seeds seed, seed + 1, ... until its defining event shows)."""
    config = config or SyntheticConfig()
    spec = STYLE_LAYOUTS.get(layout)
    style_weights(city, layout)  # checks both names
    last = None
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng(seed + attempt)
        style = draw_style(city, layout, rng)
        log_params = STYLES[style].params()
        vehicles = draw_vehicles(list(spec.demand), log_params, config, rng, spec.depart_lane, spec.lc_strategic)
        ego_id = None
        if spec.interactive:
            ego_id = "ego_0"
            ego_params = perturb(log_params, config.agent_noise_sigma, rng, config.spread)
            vehicles.append(Vehicle(ego_id, spec.ego_route, round(config.warmup_s - EGO_LEAD_S, 1), ego_params,
                                    vehicle_length(rng), 1.85, spec.ego_lane,
                                    f"{spec.ego_pos:.1f}", "max"))
            vehicles.sort(key=lambda v: (v.depart, v.id))
        log = RecordedLog(city, layout, spec.network, seed + attempt, scenario_id, f"styles_{layout}", ego_id,
                          spec.waves)
        truth = {"style": style, "log": log_params.to_dict(), "mixture": CITY_MIXTURES[city]}
        try:
            scenario = record_log(log, vehicles, config, rng, truth, {"interactive": spec.interactive})
        except CosimError as err:
            last = str(err)
            continue
        events = defining_events(scenario)
        if has_defining_event(layout, events):
            scenario.metadata["events"] = {k: (bool(v) if isinstance(v, bool | np.bool_) else int(v))
                                           for k, v in events.items()}
            scenario.metadata["attempts"] = attempt + 1
            return scenario
        last = f"no defining event ({events})"
    raise CosimError(f"{scenario_id}: {MAX_ATTEMPTS} simulations of layout {layout!r} from seed {seed} did not "
                     f"give a valid log (last: {last})")


def ground_truth(scenarios: list[Scenario]) -> dict:
    """The ``ground_truth.json`` document of a style-world set (the shape DESIGN.md gives)."""
    return {
        "styles": {name: asdict(style) for name, style in STYLES.items()},
        "speed_limit": SPEED_LIMIT,
        "cities": {city: {"mixture": mixture} for city, mixture in CITY_MIXTURES.items()},
        "layout_calming": LAYOUT_CALMING,
        "logs": {s.id: {"city": s.city, "layout": s.metadata["layout"], "style": s.metadata["truth"]["style"],
                        "interactive": s.metadata["interactive"], "params": s.metadata["truth"]["log"],
                        "seed": s.metadata["seed"], "events": s.metadata["events"]} for s in scenarios},
        "agents": {s.id: s.metadata["truth"]["agents"] for s in scenarios},
    }


def _log_job(job: tuple[str, str, int, str, SyntheticConfig]) -> Scenario | str:
    """A log, or the one-line reason it could not be made (the set goes on without it)."""
    try:
        return generate_style_log(*job)
    except CosimError as err:
        return str(err)


def build_style_set(out, jobs: list[tuple[str, str, int, str]], config: SyntheticConfig | None = None,
                    workers: int = 1, progress: bool = True) -> dict:
    """Write ``out/<city>/<scenario_id>/`` for every (city, layout, seed, scenario_id) job and
    ``out/ground_truth.json``, in ``workers`` processes; built in a temporary folder and swapped in whole. A log
    that could not be made (MAX_ATTEMPTS simulations without its defining event) is left out and listed under
    ``"failed"`` in the ground truth."""
    import json
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from pathlib import Path

    from tqdm import tqdm

    from cosim.fileio import atomic_folder
    from cosim.scenario import save

    if len({j[3] for j in jobs}) != len(jobs):
        raise CosimError("scenario ids of a style set must be unique")
    full = [(*job, config or SyntheticConfig()) for job in jobs]
    scenarios, failed = [], []
    with atomic_folder(Path(out)) as tmp:
        bar = tqdm(total=len(jobs), desc="style-world logs", unit="log", disable=not progress)
        pool = (ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) if workers > 1
                else None)
        try:
            made = (pool.map(_log_job, full, chunksize=max(1, min(8, len(full) // (4 * workers)))) if pool
                    else map(_log_job, full))
            for scenario in made:
                if isinstance(scenario, str):
                    failed.append(scenario)
                else:
                    save(scenario, tmp / scenario.city / scenario.id)
                    scenarios.append(_light(scenario))
                bar.update()
        finally:
            if pool is not None:
                pool.shutdown()
        bar.close()
        truth = {**ground_truth(scenarios), "failed": failed}
        (tmp / "ground_truth.json").write_text(json.dumps(truth, indent=1))
    return truth


@dataclass(frozen=True)
class _Meta:
    """The part of a Scenario that ground_truth reads (the arrays need not stay in memory)."""

    id: str
    city: str
    metadata: dict


def _light(scenario: Scenario) -> _Meta:
    return _Meta(scenario.id, scenario.city, scenario.metadata)


def split_jobs(n_logs: int, seed: int, cities=None, layouts=None) -> list[tuple[str, str, int, str]]:
    """``n_logs`` jobs cycling through every city x layout; log k gets simulation seed ``seed * 100_000 + 10 * k``
    (its retries take the next seeds), so sets of different seeds share no log and the same seed gives the same
    set."""
    cities = list(cities or CITY_MIXTURES)
    layouts = list(layouts or STYLE_LAYOUTS)
    combos = [(c, lay) for lay in layouts for c in cities]
    jobs = []
    for k in range(n_logs):
        city, layout = combos[k % len(combos)]
        jobs.append((city, layout, seed * 100_000 + 10 * k, f"{city}-{layout}-s{seed}-{k:05d}"))
    return jobs


def prototype_profiles(speed_limit: float = SPEED_LIMIT) -> dict[str, np.ndarray]:
    """Each prototype's IDM parameters as a (5,) row in PARAM_NAMES order (v0 at ``speed_limit``): the profiles
    Eq. 1's cost and the least-error classifiers compare a log against."""
    return {name: np.array([getattr(style.params(speed_limit), k) for k in PARAM_NAMES])
            for name, style in STYLES.items()}


def nearest_style(params: dict) -> str:
    """The prototype nearest to fitted parameters (v0 as a factor of the limit, capped at 1 as the drivers' desired
    speed is), in units of each parameter's spread over the prototypes."""
    names = list(STYLES)
    proto = np.array([[STYLES[n].v0_factor, STYLES[n].s0, STYLES[n].T, STYLES[n].a, STYLES[n].b] for n in names])
    x = np.array([min(params["v0"] / SPEED_LIMIT, 1.0), params["s0"], params["T"], params["a"], params["b"]])
    scale = proto.std(axis=0)
    return names[int(np.argmin((((proto - x) / scale) ** 2).sum(axis=1)))]
