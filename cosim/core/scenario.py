"""The canonical Scenario: what every importer produces and everything downstream reads.

All arrays are numpy, in metres, seconds and radians, in one metric frame (a map's UTM frame for real logs).
Yaw is counter-clockwise from the +x axis. Positions are box centres (not SUMO's front bumper).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

#: Traffic-light states as stored per step and lane connector (nuPlan's encoding).
TL_GREEN, TL_YELLOW, TL_RED, TL_UNKNOWN = 0, 1, 2, 3

#: Agent types a Scenario may carry; only vehicles are driven by SUMO's car-following model.
AGENT_TYPES = ("vehicle", "pedestrian", "bicycle", "static")


@dataclass(frozen=True)
class Lane:
    """One lane or lane connector of the lane graph.

    centerline: (P, 2) float64, P >= 2, in driving direction.
    left / right: ids of the lateral neighbours driving the same direction, or None.
    is_connector: True for lanes inside an intersection that join two roads (nuPlan lane connectors).
    polygon: (K, 2) float64, K >= 3, the lane's outline from the source's own boundaries (CommonRoad bounds, AV2
    lane boundaries, nuPlan and nuScenes lane polygons, Waymo boundary lines, ScenarioNet Waymo widths), so that
    lanes tile the road as in the source; None where the source has none (the metrics and planners then buffer the
    centerline by half the width).
    """

    id: str
    centerline: np.ndarray
    width: float
    speed_limit: float
    predecessors: tuple[str, ...] = ()
    successors: tuple[str, ...] = ()
    left: str | None = None
    right: str | None = None
    is_connector: bool = False
    polygon: np.ndarray | None = None

    @cached_property
    def length(self) -> float:
        """Arc length of the centerline in metres."""
        return float(np.linalg.norm(np.diff(self.centerline, axis=0), axis=1).sum())


@dataclass(frozen=True)
class LaneGraph:
    """Lanes plus the optional map polygons some sources have (each polygon (K, 2) float64)."""

    lanes: tuple[Lane, ...]
    crosswalks: tuple[np.ndarray, ...] = ()
    drivable_areas: tuple[np.ndarray, ...] = ()

    @cached_property
    def by_id(self) -> dict[str, Lane]:
        return {lane.id: lane for lane in self.lanes}


@dataclass(frozen=True)
class Tracks:
    """N tracked objects over T steps.

    ids, types: N strings each. length, width: (N,) float64 box size in metres.
    x, y, yaw, vx, vy: (N, T) float64 box centre, heading and global-frame velocity.
    valid: (N, T) bool; values at invalid steps carry no meaning.
    """

    ids: tuple[str, ...]
    types: tuple[str, ...]
    length: np.ndarray
    width: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    valid: np.ndarray

    @property
    def num(self) -> int:
        return len(self.ids)

    @property
    def speed(self) -> np.ndarray:
        """(N, T) speed magnitude."""
        return np.hypot(self.vx, self.vy)

    @cached_property
    def index(self) -> dict[str, int]:
        return {track_id: i for i, track_id in enumerate(self.ids)}

    @staticmethod
    def empty(num_steps: int) -> Tracks:
        zeros = np.zeros((0, num_steps))
        return Tracks((), (), np.zeros(0), np.zeros(0), zeros, zeros, zeros, zeros, zeros,
                      np.zeros((0, num_steps), dtype=bool))


@dataclass(frozen=True)
class TrafficLights:
    """Logged signal states per lane connector: lane_ids (L,), states (T, L) int8 of TL_* codes."""

    lane_ids: tuple[str, ...]
    states: np.ndarray


@dataclass(frozen=True)
class History:
    """The logged past before a scenario's first step, at the scenario's dt (H steps, oldest first).

    ego: (1, H) Tracks (or 0 rows for an ego-less scenario); agents: the scenario's agents, same ids and order,
    (N, H) arrays. Simulation starts at the scenario's step 0; the history is input for predictors (LaneGCN-style
    models encode 2 s of past) and is never simulated.
    """

    ego: Tracks
    agents: Tracks

    @property
    def num_steps(self) -> int:
        return int(self.agents.x.shape[1])


@dataclass(frozen=True)
class Scenario:
    """A recorded driving scene at a fixed step dt.

    ego: a Tracks with one row (id "ego") valid at every step, or no row for a scene without a recorded ego
    (such scenes can be fitted and inspected, not run closed-loop).
    route: lane ids the ego follows, in order. goal: (3,) x, y, yaw or None.
    lefthand: True where traffic drives on the left (Singapore, ...).
    metadata: free JSON-serialisable data (e.g. ground-truth IDM parameters of synthetic logs).
    history: the logged past before step 0, where the source has it (nuPlan's 2 s), else None.
    """

    id: str
    dataset: str
    city: str
    scenario_type: str
    dt: float
    lane_graph: LaneGraph
    ego: Tracks
    agents: Tracks
    route: tuple[str, ...] = ()
    goal: np.ndarray | None = None
    traffic_lights: TrafficLights | None = None
    lefthand: bool = False
    metadata: dict[str, Any] = field(default_factory=dict)
    history: History | None = None

    @property
    def num_steps(self) -> int:
        return int(self.ego.x.shape[1])

    @property
    def has_ego(self) -> bool:
        return self.ego.num == 1

    @property
    def scripted_agents(self) -> frozenset[str]:
        """Agents a test device drove at times in the log (``metadata["scripted_agents"]``: the driver-style world's
        wave maker brakes them): the closed loop replays them in every agent mode and fits use them as leaders
        only."""
        return frozenset(self.metadata.get("scripted_agents", ()))
