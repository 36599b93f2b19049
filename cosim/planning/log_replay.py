"""The expert: drives the ego exactly along its log."""

from __future__ import annotations

import numpy as np

from cosim.core.scenario import Scenario
from cosim.planning.base import HORIZON_S, Observation, Trajectory


class LogReplayPlanner:
    """Returns the logged ego states from now on (held at the last one past the log's end)."""

    name = "log-replay"

    def __init__(self, scenario: Scenario) -> None:
        ego = scenario.ego
        self._states = np.column_stack([ego.x[0], ego.y[0], ego.yaw[0], ego.speed[0]])
        self._dt = scenario.dt
        self._horizon = round(HORIZON_S / scenario.dt) + 1

    def plan(self, observation: Observation) -> Trajectory:
        idx = np.minimum(observation.step + np.arange(self._horizon), len(self._states) - 1)
        return Trajectory(observation.time, self._dt, self._states[idx])
