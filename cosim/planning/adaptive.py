"""AdaptiveDriver: PDM-Closed whose proposals are scored against a reactive IDM world (cosim.planning.world)
with per-agent parameters from a world source (cosim.planning.worlds): an oracle, the truth, or BehaviorNet.

Everything but the world is PDM-Closed's: centerline, 15 proposals, tracker simulation, scorer, emergency brake,
output. Per world, each proposal's IDM unrolling and the agents' reaction to it are rolled out together
(``coupled``, the default) or the agents react to PDM's own unrolling (``fixed``); the scorer then sees every
rolled-out agent where its proposal's world put it, and every other agent (pedestrians, statics, vehicles on no lane
or without parameters) at constant velocity. With several worlds (``ensemble``) a proposal's score is the
probability-weighted mean of its scores, or its worst world's (``--ensemble worst``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cosim.core.scenario import TL_RED
from cosim.geometry.frames import VehicleGeometry
from cosim.planning.base import Observation, PlannerInit, Trajectory
from cosim.planning.pdm import (
    Occupancy,
    PDMClosedPlanner,
    PDMParams,
    WorldPlan,
    leader_inputs,
    map_steps,
    scored_steps,
    unroll_behind,
)
from cosim.planning.world import (
    EgoInputs,
    Reactive,
    Rollout,
    WorldMap,
    agent_poses,
    rollout,
    select_reactive,
    speed_bound,
)
from cosim.planning.worlds import WorldOptions, WorldSource

#: The world also rolls out the vehicles up to this far from the ego (beyond PDM's 50 m), as leaders of the others.
WORLD_RADIUS_M = 100.0
MAX_FAR_VEHICLES = 50


class AdaptiveDriver(PDMClosedPlanner):
    """PDM-Closed with a reactive world model (see the module docstring)."""

    name = "adaptive-driver"

    def __init__(self, init: PlannerInit, geometry: VehicleGeometry, world: WorldSource,
                 options: WorldOptions | None = None, params: PDMParams | None = None) -> None:
        super().__init__(init, geometry, params or PDMParams(lane_change=True))  # lane changes on by default
        self.world = world
        self.options = options or WorldOptions()
        self.world_map = WorldMap(init.lane_graph)
        #: the chosen world's rollout at the last step (for renders): its reactive agents and their rollout
        self.last_rollout: tuple[Reactive, Rollout] | None = None

    def plan(self, obs: Observation) -> Trajectory:
        worlds = self.world.worlds(obs)
        if not worlds:
            return super().plan(obs)
        p, g = self.params, self.geometry
        c = self._context(obs)
        f = c.forecast
        real = np.array([k != "red_light" for k in f.kinds], dtype=bool)
        row_of = {a: i for i, a in enumerate(obs.agent_ids)}
        # the world holds the forecast's agents (the ones scored) and the vehicles beyond PDM's radius that may lead
        # them (a queue's head, the traffic ahead), up to WORLD_RADIUS_M
        ego_xy = obs.ego_history[-1, :2]
        taken = set(f.ids) | self.collided
        dist = np.hypot(obs.agent_states[:, 0] - ego_xy[0], obs.agent_states[:, 1] - ego_xy[1])
        far = [int(i) for i in np.argsort(dist, kind="stable") if dist[i] <= WORLD_RADIUS_M
               and obs.agent_kinds[i] == "vehicle" and obs.agent_ids[i] not in taken][:MAX_FAR_VEHICLES]
        ids = (*f.ids, *(obs.agent_ids[i] for i in far))
        kinds = (*f.kinds, *(obs.agent_kinds[i] for i in far))
        states = np.zeros((len(ids), 4))
        for n, agent in enumerate(f.ids):
            if real[n]:
                states[n] = obs.agent_states[row_of[agent]]
        states[len(f.ids):] = obs.agent_states[far] if far else np.zeros((0, 4))
        lengths = np.r_[f.length, obs.agent_sizes[far, 0] if far else []]
        widths = np.r_[f.width, obs.agent_sizes[far, 1] if far else []]
        in_world = np.r_[real, np.ones(len(far), dtype=bool)]
        red_lanes = {self._lane_index[lane] for lane, state in obs.traffic_lights.items()
                     if state == TL_RED and lane in self._lane_index}
        steps = p.output_steps
        s_start = c.s_start[c.path_of]
        fixed = None
        if self.options.unroll == "fixed":  # PDM's unrolling behind every forecast agent at constant velocity
            fixed = unroll_behind(leader_inputs(c.paths, c.path_of, c.v0, c.s_start, f, g, steps, p, c.ego_lateral),
                                  s_start, c.v_start, c.v0, steps)
        chosen = []
        for weight, world in worlds:
            rows = world.rows(ids)
            rows[~in_world] = np.nan
            chosen.append((weight, select_reactive(self.world_map, ids, kinds, states, lengths, widths, rows)))
        # the coupled unrolling follows the rolled-out agents as they are rolled out: PDM's corridor leaders are
        # needed only for the forecast agents some world keeps at constant velocity
        everywhere = set.intersection(*(set(r.rows.tolist()) for _, r in chosen))
        kept = np.array([n for n in range(len(f.ids)) if n not in everywhere], dtype=np.int64)
        base = leader_inputs(c.paths, c.path_of, c.v0, c.s_start, f.subset(kept), g, steps, p, c.ego_lateral)
        # worlds of the same agents (an ensemble's) differ in parameters only: they share the rollout's geometry
        same_agents = all(np.array_equal(r.rows, chosen[0][1].rows) for _, r in chosen)
        speed = max(speed_bound(r) for _, r in chosen) if same_agents else None
        tables = {} if same_agents else None
        plans, rolls = [], []
        for weight, reactive in chosen:
            corridor = base.corridor.copy()
            corridor[:, np.isin(kept, reactive.rows)] = False  # led from the rollout instead
            lead = replace(base, corridor=corridor)
            ego = EgoInputs(c.paths, c.path_of, s_start, c.v_start, c.v0, lead, fixed, c.ego_lateral)
            cv = np.setdiff1d(np.flatnonzero(real), reactive.rows)
            roll = rollout(self.world_map, reactive, ego, g, f.x[cv], f.y[cv], f.yaw[cv], f.speed[cv], f.length[cv],
                           f.width[cv], red_lanes, steps, speed, tables)
            scored = np.flatnonzero(reactive.rows < len(f.ids))  # the others only lead
            plans.append(WorldPlan(float(weight), roll.ego_progress, roll.ego_speed,
                                   _occupancy(f, reactive, roll, scored, scored_steps(p)),
                                   roll.close_cut_in))
            rolls.append((reactive, roll, scored))
        total = sum(plan.weight for plan in plans)
        plans = [replace(plan, weight=plan.weight / total) for plan in plans]
        trajectory = self._decide(obs, c, plans, self.options.ensemble)
        reactive, roll, scored = rolls[self.last_world]
        self.last_rollout = (reactive, roll)
        return self._with_world(trajectory, ids, scored)

    def _with_world(self, trajectory: Trajectory, ids: tuple[str, ...], scored: np.ndarray) -> Trajectory:
        """The trajectory with the chosen world's prediction of the scored agents (reactive indices ``scored``)
        for the chosen proposal, every 0.5 s over the proposal horizon (for renders)."""
        if not len(scored) or self.last_best is None:
            return trajectory
        reactive, roll = self.last_rollout
        every = round(0.5 / self.params.dt)
        best_roll = replace(roll, agent_s=roll.agent_s[self.last_best: self.last_best + 1])
        x, y, yaw = agent_poses(reactive, best_roll, scored, np.arange(0, self.params.proposal_steps + 1, every))
        world = np.stack([x[0], y[0], yaw[0]], axis=-1)
        return replace(trajectory, world=world.astype(np.float32),
                       world_ids=tuple(ids[r] for r in reactive.rows[scored]))


def _occupancy(forecast, reactive: Reactive, roll: Rollout, scored: np.ndarray, last_step: int) -> Occupancy:
    """The forecast's occupancy maps up to ``last_step`` (the scorer's last) with its reactive agents (``scored``,
    indices into the R) moved to where each proposal's rollout put them: (J, N, M)."""
    base = forecast.occupancy(last_step)
    j_count = roll.agent_s.shape[0]
    x, y, yaw = (np.repeat(a, j_count, axis=0) for a in (base.x, base.y, base.yaw))
    speed = np.repeat(np.repeat(base.speed, x.shape[2], axis=2), j_count, axis=0)
    if len(scored):
        steps = map_steps(forecast.x.shape[1])[: x.shape[2]]
        steps = steps[steps < roll.agent_s.shape[2]]  # the maps the rollout reaches (all, as PDM's steps are)
        rows, maps = reactive.rows[scored], len(steps)
        x[:, rows, :maps], y[:, rows, :maps], yaw[:, rows, :maps] = agent_poses(reactive, roll, scored, steps)
        speed[:, rows, :maps] = roll.agent_v[:, scored][..., steps]
    return Occupancy(x, y, yaw, speed, ttc_from_step=True)
