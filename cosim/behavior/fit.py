"""IDM parameters fitted to logs, the paper's Eq. 1: theta* = argmin sum of squared position errors.

Three levels: ``agent`` (each agent its own theta, its leader replaying the log, drawn to its log's theta by a
prior, see fit_agents), ``log`` (one theta for all agents of a scenario, simulated together) and
``city`` (one theta for all logs of a city). The search is a full grid
(DEFAULT_GRID: 7,350 combinations around nuPlan's defaults) followed by REFINE_ROUNDS rounds of a 3^5 grid of half
the spacing around the best point, confined to the grid's bounds. Agents that never move or never follow anyone are
left out and counted.

Every entry of a fit file carries ``n_agents``, ``follow_s`` (agent-seconds of following a leader or a signal),
``error`` (position RMSE, m) and ``reliable`` (RELIABLE_RULE). An entry without a single identifiable agent has no
parameters at all (``"fitted": false``): a grid search over nothing would return its first corner.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from cosim.behavior import DEFAULT_WINDOW_S
from cosim.behavior.idm import FollowingData, ego_gaps, following_data, rollout_errors
from cosim.core.params import PARAM_NAMES
from cosim.core.scenario import Scenario

DEFAULT_GRID: dict[str, tuple[float, ...]] = {
    "v0": (6.0, 8.0, 10.0, 12.0, 14.0, 16.0),
    "s0": (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5),
    "T": (0.3, 0.6, 0.9, 1.2, 1.5, 1.8, 2.1),
    "a": (0.5, 1.0, 1.5, 2.0, 2.5),
    "b": (0.5, 1.25, 2.0, 2.75, 3.5),
}
REFINE_ROUNDS = 2
#: Agent-level fits: the log-normal prior around the log's theta (see fit_agents).
PRIOR_SIGMA = 0.10
PRIOR_WEIGHT = 0.10
LEVELS = ("agent", "log", "city")
#: When a fit counts as reliable, per level: at least so many fitted agents following a leader or a signal for at
#: least so many agent-seconds in all, and no parameter at the edge of the grid (the optimum may lie beyond).
MIN_RELIABLE_AGENTS = {"agent": 1, "log": 3, "city": 3}
MIN_RELIABLE_FOLLOW_S = {"agent": 5.0, "log": 20.0, "city": 20.0}
RELIABLE_RULE = ("reliable: at least 3 fitted agents (1 per agent-level entry) following a leader or a signal for "
                 "at least 20 agent-seconds in all (5 per agent), and no parameter at the edge of the search grid")


#: How close a fit must come to known true parameters to count as recovering them: absolute for s0 (m) and T (s),
#: relative for v0, a and b.
RECOVERY_TOLERANCE = {"v0": ("relative", 0.10), "s0": ("absolute", 0.5), "T": ("absolute", 0.25),
                      "a": ("relative", 0.30), "b": ("relative", 0.30)}


def recovered(fitted: dict, truth: dict) -> dict[str, bool]:
    """Per parameter, whether ``fitted`` lies within RECOVERY_TOLERANCE of ``truth``."""
    out = {}
    for name, (kind, tol) in RECOVERY_TOLERANCE.items():
        bound = tol * abs(truth[name]) if kind == "relative" else tol
        out[name] = abs(fitted[name] - truth[name]) <= bound + 1e-9
    return out


def grid_points(grid: dict[str, tuple[float, ...]]) -> np.ndarray:
    """(G, 5) every combination, columns in PARAM_NAMES order."""
    return np.array(list(itertools.product(*(grid[name] for name in PARAM_NAMES))), dtype=np.float64)


def _spacing(grid: dict[str, tuple[float, ...]]) -> np.ndarray:
    return np.array([np.diff(grid[name]).min() if len(grid[name]) > 1 else 0.0 for name in PARAM_NAMES])


def _bounds(grid: dict[str, tuple[float, ...]]) -> tuple[np.ndarray, np.ndarray]:
    return (np.array([min(grid[name]) for name in PARAM_NAMES]), np.array([max(grid[name]) for name in PARAM_NAMES]))


def _refined(center: np.ndarray, step: np.ndarray, grid: dict[str, tuple[float, ...]]) -> np.ndarray:
    """The 3^5 grid of +-step around center, without the points outside the grid's bounds."""
    offsets = np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=5)))
    points = center[None] + offsets * step[None]
    lo, hi = _bounds(grid)
    return points[np.all((points >= lo - 1e-12) & (points <= hi + 1e-12), axis=1)]


@dataclass(frozen=True)
class Fit:
    """One fitted parameter set, or none where no agent could inform one (params None)."""

    params: np.ndarray | None  # (5,) in PARAM_NAMES order
    error_m: float | None  # RMSE of positions over the fitted agents' counted steps
    n_agents: int
    follow_s: float  # agent-seconds of following a leader or a signal among the fitted agents
    at_bound: tuple[str, ...] = ()  # parameters at the edge of the search grid

    def reliable(self, level: str) -> bool:
        """RELIABLE_RULE."""
        return (self.params is not None and self.n_agents >= MIN_RELIABLE_AGENTS[level]
                and self.follow_s >= MIN_RELIABLE_FOLLOW_S[level] - 1e-9 and not self.at_bound)

    def to_dict(self, level: str) -> dict:
        quality = {"n_agents": self.n_agents, "follow_s": round(self.follow_s, 1), "reliable": self.reliable(level)}
        if self.params is None:
            return {"fitted": False, "error": None, **quality}
        return {**{k: round(float(v), 4) for k, v in zip(PARAM_NAMES, self.params, strict=True)}, "fitted": True,
                "error": round(self.error_m, 4), **quality, "at_bound": list(self.at_bound)}


def _at_bound(params: np.ndarray, grid: dict[str, tuple[float, ...]]) -> tuple[str, ...]:
    lo, hi = _bounds(grid)
    return tuple(name for name, v, a, b in zip(PARAM_NAMES, params, lo, hi, strict=True)
                 if a < b and (abs(v - a) < 1e-9 or abs(v - b) < 1e-9))


def _follow_s(data: FollowingData, mask: np.ndarray) -> float:
    following = ((data.leader != -1) | np.isfinite(data.stops())) & data.valid
    return float(following[mask].sum() * data.dt)


def _search(cost, grid: dict[str, tuple[float, ...]]) -> tuple[np.ndarray, float]:
    """Grid search then refinement; cost maps (G, 5) points to (G,) summed squared errors."""
    points = grid_points(grid)
    values = cost(points)
    best = int(np.argmin(values))
    center, value = points[best], float(values[best])
    step = _spacing(grid) / 2
    for _ in range(REFINE_ROUNDS):
        points = _refined(center, step, grid)
        values = cost(points)
        best = int(np.argmin(values))
        if values[best] < value:
            center, value = points[best], float(values[best])
        step = step / 2
    return center, value


def log_cost(rows: np.ndarray, data: FollowingData, window_s: float = 0.0,
             mask: np.ndarray | None = None) -> np.ndarray:
    """(G,) Eq. 1's cost of each parameter row (G, 5) on one log, as a log-level fit sums it: the squared position
    errors of its identifiable agents (``mask``, default ``data.identifiable()``), each rolled out behind its
    replayed-or-simulated leader, restarting from the log every window_s seconds (0: one rollout)."""
    mask = data.identifiable() if mask is None else mask
    return rollout_errors(rows, data, mask, window=_window(data.dt, window_s))[:, mask].sum(axis=1)


def fit_logs(datas: list[FollowingData], grid=DEFAULT_GRID, window_s: float = 0.0) -> tuple[Fit, int]:
    """One theta for all identifiable agents of ``datas`` (log or city level); also the number left out.

    window_s > 0: rollouts restart from the log every window_s seconds, in each log's own steps.
    """
    masks = [d.identifiable() for d in datas]
    steps = sum(int(d.counted_steps()[m].sum()) for d, m in zip(datas, masks, strict=True))
    n = int(sum(m.sum() for m in masks))
    left_out = int(sum((~m).sum() for m in masks))
    if n == 0:
        return Fit(None, None, 0, 0.0), left_out

    def cost(points):
        return sum(log_cost(points, d, window_s, m) for d, m in zip(datas, masks, strict=True))

    center, value = _search(cost, grid)
    follow = sum(_follow_s(d, m) for d, m in zip(datas, masks, strict=True))
    return Fit(center, float(np.sqrt(value / max(steps, 1))), n, follow, _at_bound(center, grid)), left_out


def fit_agents(data: FollowingData, grid=DEFAULT_GRID, prior: np.ndarray | None = None
               ) -> tuple[dict[str, Fit], int]:
    """Each identifiable agent its own theta, its leader replaying the log, one rollout over its whole track.

    prior (5,): the log's theta, to which each agent's fit is drawn (a log-normal prior, MAP): the agent minimises
    its squared error plus PRIOR_WEIGHT x (its squared error at the prior) x sum(((ln theta - ln prior) / PRIOR_SIGMA)
    ** 2). One car's few seconds rarely pin all five parameters; the prior settles the directions its data leave
    free, where an unconstrained fit takes any value that suits the recorded leader's motion and then drives worse
    once SUMO simulates its leader too. Whole-track rollouts: the leader replays the log, so no other agent's
    discrete event can shift this one, and a window would leave its long-run speed unseen.
    """
    mask = data.identifiable()
    coarse = grid_points(grid)
    all_errors = rollout_errors(coarse, data, mask, leaders_from_log=True)  # independent columns
    if prior is not None:
        prior = np.asarray(prior, dtype=np.float64)
        prior_errors = rollout_errors(prior[None], data, mask, leaders_from_log=True)[0]

    def penalty(points: np.ndarray, i: int) -> np.ndarray:
        if prior is None:
            return np.zeros(len(points))
        z = (np.log(points) - np.log(prior)[None]) / PRIOR_SIGMA
        return PRIOR_WEIGHT * prior_errors[i] * (z * z).sum(axis=1)

    fits = {}
    for i in np.flatnonzero(mask):
        only = np.zeros_like(mask)
        only[i] = True
        costs = all_errors[:, i] + penalty(coarse, i)
        best = int(np.argmin(costs))
        center, value, sse = coarse[best], float(costs[best]), float(all_errors[best, i])
        if prior is not None and prior_errors[i] <= value:
            center, value, sse = prior, float(prior_errors[i]), float(prior_errors[i])
        step = _spacing(grid) / 2
        for _ in range(REFINE_ROUNDS):
            points = _refined(center, step, grid)
            errors = rollout_errors(points, data, only, leaders_from_log=True)[:, i]
            costs = errors + penalty(points, i)
            j = int(np.argmin(costs))
            if costs[j] < value:
                center, value, sse = points[j], float(costs[j]), float(errors[j])
            step = step / 2
        fits[data.ids[i]] = Fit(center, float(np.sqrt(sse / max(int(data.counted_steps()[i].sum()), 1))), 1,
                                _follow_s(data, only), _at_bound(center, grid))
    return fits, int((~mask).sum())


def ego_min_gap(scenario: Scenario) -> float | None:
    """The ego's minimum logged net gap to its lead vehicle over the log (the paper's Fig. 1); None if it never
    follows a vehicle."""
    gaps = ego_gaps(scenario)
    return float(np.nanmin(gaps)) if np.isfinite(gaps).any() else None


def vehicle_min_gaps(data: FollowingData) -> np.ndarray:
    """Per agent that follows a vehicle (another agent or the ego) at some step, its minimum logged net gap: Fig. 1
    over every following vehicle instead of the ego alone."""
    following = data.valid & (data.leader != -1)
    gaps = np.where(following, data.gap_log, np.inf).min(axis=1)
    return gaps[np.isfinite(gaps)]


def following_datas(scenarios: list[Scenario], progress: bool = True) -> list[FollowingData]:
    """Every scenario's following data (the fits' input, also what ``--report`` reads), with a progress bar."""
    from tqdm import tqdm

    return [following_data(s) for s in tqdm(scenarios, desc="following data", disable=not progress, leave=False)]


def _fit_group(level: str, key: str, datas: list[FollowingData], grid, window_s: float
               ) -> tuple[dict[str, dict], int]:
    """One unit of a fit (a log's agents, a log, a city; ``key`` its scenario id or city): its PARAMS.json entries
    and the agents left out. A module-level function so that worker processes can run it."""
    if level == "agent":
        (data,) = datas
        fits, out = fit_agents(data, grid, prior=fit_logs([data], grid, window_s)[0].params)
        return {f"{key}/{agent}": f.to_dict(level) for agent, f in fits.items()}, out
    f, out = fit_logs(datas, grid, window_s)
    return {key: f.to_dict(level)}, out


def fit(scenarios: list[Scenario], level: str, grid=DEFAULT_GRID, progress: bool = True,
        window_s: float = DEFAULT_WINDOW_S,
        datas: list[FollowingData] | None = None, workers: int = 1) -> dict:
    """The PARAMS.json document: {"level", "grid", "params": {KEY: {v0, s0, T, a, b, fitted, error, n_agents,
    follow_s, reliable, at_bound}}, "reliable_rule", "unreliable": count, ...} (see the module docstring).

    window_s > 0 restarts every rollout from the log every window_s seconds (errors then measure car following
    over windows instead of the drift over a whole log, see DEFAULT_WINDOW_S); 0: one rollout per log. ``datas``: the
    scenarios' following data where already computed. ``workers`` > 1 fits the units (logs, cities) in as many
    processes; every unit is fitted alone, so the document does not depend on it.
    """
    from tqdm import tqdm

    if datas is None:
        datas = following_datas(scenarios, progress)
    if level in ("agent", "log"):
        groups = [(level, s.id, [d]) for s, d in zip(scenarios, datas, strict=True)]
    else:
        groups = [(level, city, [d for s, d in zip(scenarios, datas, strict=True) if s.city == city])
                  for city in sorted({s.city for s in scenarios})]
    bar = tqdm(total=len(groups), desc=f"fit {level}s", disable=not progress, leave=False)
    if workers > 1 and len(groups) > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(min(workers, len(groups)), mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = [pool.submit(_fit_group, *g, grid, window_s) for g in groups]
            for future in futures:
                future.add_done_callback(lambda _: bar.update())
            done = [future.result() for future in futures]
    else:
        done = []
        for g in groups:
            done.append(_fit_group(*g, grid, window_s))
            bar.update()
    bar.close()
    params: dict[str, dict] = {}
    for entries, _ in done:
        params.update(entries)
    return {"level": level, "grid": {k: list(v) for k, v in grid.items()}, "refine_rounds": REFINE_ROUNDS,
            "window_s": window_s, "left_out_agents": sum(out for _, out in done), "reliable_rule": RELIABLE_RULE,
            "unreliable": sum(not p["reliable"] for p in params.values()),
            "unfitted": sum(not p["fitted"] for p in params.values()), "params": params}


def _window(dt: float, window_s: float) -> int:
    """The rollout window in steps of dt (0: one rollout over the whole log)."""
    return round(window_s / dt) if window_s > 0 else 0
