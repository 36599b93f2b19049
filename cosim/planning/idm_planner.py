"""``idm-pdm``: IDM along PDM-Closed's route centerline behind the lead agent of PDM's constant-velocity forecasts.

Not nuPlan's IDM planner (that is ``idm``, cosim.planning.nuplan_idm): this one plans 80 steps of 0.1 s on the
centerline that PDM-Closed builds (extended 150 m past the route), finds its leader in the forecast corridor as
PDM's proposals do, and takes nuPlan's IDM-planner parameters (a 1.0, b 3.0, s0 1 m, T 1.5 s, exponent 4).
"""

from __future__ import annotations

import numpy as np

from cosim.geometry.frames import VehicleGeometry
from cosim.geometry.map import MetricMap
from cosim.geometry.paths import Path
from cosim.planning.base import Observation, PlannerInit, Trajectory
from cosim.planning.centerline import centerline
from cosim.planning.pdm import PDMParams, make_forecast, unroll

#: nuPlan's idm_planner.yaml: min gap 1 m, headway 1.5 s, a 1.0 m/s^2, b 3.0 m/s^2, exponent 4; leader every step.
IDM_PLANNER = PDMParams(speed_fractions=(1.0,), lateral_offsets=(0.0,), accel=1.0, decel=3.0, exponent=4.0,
                        leader_every=1, fallback_speed=10.0)


class IDMPlanner:
    """Follows the route centerline at the speed limit (at least its current speed), braking for the lead agent."""

    name = "idm-pdm"

    def __init__(self, init: PlannerInit, geometry: VehicleGeometry, params: PDMParams = IDM_PLANNER) -> None:
        self.init = init
        self.geometry = geometry
        self.params = params
        self.map = MetricMap(init.lane_graph)
        self.path: Path | None = None
        self.lanes: list[int] = []
        self.v0: float | None = None

    def plan(self, obs: Observation) -> Trajectory:
        p, g = self.params, self.geometry
        center = obs.ego_history[-1]
        rear = g.center_to_rear(center[:3])
        if self.path is None:
            self.path, self.lanes = centerline(self.init.lane_graph, self.map, self.init.route, rear[:2], rear[2])
            limit = self.map.lanes[self.lanes[0]].speed_limit or p.fallback_speed
            self.v0 = max(limit, float(center[3]), 0.5)
        forecast = make_forecast(obs, center, p, set(), [], p.output_steps + 1)
        s0 = np.array([float(self.path.project(rear[:2])[0])])
        progress, speed = unroll([self.path], np.array([0]), np.array([self.v0]), s0, float(center[3]), forecast, g,
                                 p.output_steps, p)
        speed = np.maximum(speed, 0.0)
        progress = s0[0] + np.r_[0.0, np.cumsum(speed[0, :-1] * p.dt)]  # no reversing
        poses = self.path.interpolate(progress)
        return Trajectory(obs.time, p.dt, g.rear_to_center(np.column_stack([poses, speed[0]])))
