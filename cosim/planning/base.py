"""The planner contract: an observation in, an 8-s trajectory out, every 0.1 s.

Planners are built once per scenario from a :class:`PlannerInit` (map, route, goal) and never see future log states;
the log-replay planner is the one exception by definition (it is the expert).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from cosim.core.scenario import LaneGraph

HORIZON_S = 8.0


@dataclass(frozen=True)
class PlannerInit:
    """What a planner knows of its scenario before the first step: the map, the ego's route (lane ids) and goal
    ((3,) x, y, yaw or None), the step.

    city and scenario_id name the scenario. Only oracle world models (which by definition read the scenario's own
    fitted or true behaviour) may use them; a planner that keys anything else on them is cheating.
    """

    lane_graph: LaneGraph
    route: tuple[str, ...]
    goal: np.ndarray | None
    dt: float
    city: str = ""
    scenario_id: str = ""


@dataclass(frozen=True)
class Observation:
    """What a planner sees at one step.

    ego_history: (H, 4) x, y, yaw, speed of the ego box centre, oldest first, the current state last (H <= 21).
    agent_ids (M,), agent_kinds (M,), agent_states (M, 4) x, y, yaw, speed, agent_sizes (M, 2) length, width: the
    agents present now.
    traffic_lights: source connector id -> TL_* code at this step.
    agent_history (M, 20, 4): each present agent's last 2 s (x, y, yaw, speed, oldest first, now last; before step
    0 the scenario's logged history where it has one), NaN where agent_history_valid (M, 20) is False (the agent
    was absent, or the time was before the recording).
    """

    step: int
    time: float
    ego_history: np.ndarray
    agent_ids: tuple[str, ...]
    agent_kinds: tuple[str, ...]
    agent_states: np.ndarray
    agent_sizes: np.ndarray
    traffic_lights: dict[str, int]
    agent_history: np.ndarray
    agent_history_valid: np.ndarray


@dataclass(frozen=True)
class Trajectory:
    """states: (K, 4) x, y, yaw, speed of the ego box centre at time + k * dt, k = 0..K-1 (k = 0 is now).

    proposals: (J, L, 2) x, y of every candidate the planner weighed (PDM-Closed's simulated proposals), for
    renders; None for planners without candidates.
    world: (A, W, 3) x, y, yaw of the agents world_ids as the planner's world model predicted them for the chosen
    proposal, every 0.5 s from now (AdaptiveDriver's reactive rollout, for renders); None for the others.
    """

    time: float
    dt: float
    states: np.ndarray
    proposals: np.ndarray | None = None
    world: np.ndarray | None = None
    world_ids: tuple[str, ...] = ()


class Planner(Protocol):
    name: str

    def plan(self, observation: Observation) -> Trajectory: ...
