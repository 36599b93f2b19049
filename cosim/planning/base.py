"""The planner contract: an observation in, an 8-s trajectory out, every 0.1 s.

Planners are built once per scenario from a :class:`PlannerInit` (map, route, goal) and never see future log states;
the log-replay planner is the one exception by definition (it is the expert).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from cosim.scenario.model import LaneGraph

HORIZON_S = 8.0


@dataclass(frozen=True)
class PlannerInit:
    lane_graph: LaneGraph
    route: tuple[str, ...]
    goal: np.ndarray | None
    dt: float


@dataclass(frozen=True)
class Observation:
    """What a planner sees at one step.

    ego_history: (H, 4) x, y, yaw, speed of the ego box centre, oldest first, the current state last (H <= 21).
    agent_ids (M,), agent_kinds (M,), agent_states (M, 4) x, y, yaw, speed, agent_sizes (M, 2) length, width: the
    agents present now.
    traffic_lights: source connector id -> TL_* code at this step.
    """

    step: int
    time: float
    ego_history: np.ndarray
    agent_ids: tuple[str, ...]
    agent_kinds: tuple[str, ...]
    agent_states: np.ndarray
    agent_sizes: np.ndarray
    traffic_lights: dict[str, int]


@dataclass(frozen=True)
class Trajectory:
    """states: (K, 4) x, y, yaw, speed of the ego box centre at time + k * dt, k = 0..K-1 (k = 0 is now).

    proposals: (J, L, 2) x, y of every candidate the planner weighed (PDM-Closed's simulated proposals), for
    renders; None for planners without candidates.
    """

    time: float
    dt: float
    states: np.ndarray
    proposals: np.ndarray | None = None


class Planner(Protocol):
    name: str

    def plan(self, observation: Observation) -> Trajectory: ...
