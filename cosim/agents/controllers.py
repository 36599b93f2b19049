"""Agent controllers: who moves each background agent once the closed-loop environment has put it into SUMO.

The environment inserts every agent SUMO can carry at its first logged step, exactly at its logged state, and then,
each step, asks every controller to ``retire`` the agents it is done with and to ``move`` the ones it drives from
outside. A controller whose ``sumo_driven`` is True leaves its agents to SUMO's own car-following model (their
vTypes carry the parameters); the others are placed by the controller.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from cosim.core.scenario import Tracks
from cosim.sumo.routes import VehiclePlan
from cosim.sumo.session import SumoSession


class AgentController(Protocol):
    """Drives a set of agents (``agent_ids``) inside one SUMO session."""

    name: str
    agent_ids: tuple[str, ...]
    sumo_driven: bool

    def retire(self, step: int, sim: SumoSession, alive: set[str]) -> None:
        """Remove from SUMO (and from ``alive``) the agents that leave before ``step``."""

    def move(self, step: int, sim: SumoSession, alive: set[str], placed: dict[str, np.ndarray]) -> None:
        """Set the state of the live agents it moves for ``step`` (not those already in ``placed``), and record
        each placement's box centre in ``placed``."""


def fill_gaps(tracks: Tracks) -> np.ndarray:
    """(N, T, 5) x, y, yaw, speed, valid-span mask, with gaps inside each track's valid span interpolated."""
    n, steps = tracks.valid.shape
    out = np.full((n, steps, 5), np.nan)
    t = np.arange(steps)
    speed = tracks.speed
    for row in range(n):
        ok = tracks.valid[row]
        if not ok.any():
            continue
        lo, hi = np.flatnonzero(ok)[[0, -1]]
        span = t[lo:hi + 1]
        yaw = np.unwrap(tracks.yaw[row, ok])
        for k, values in enumerate((tracks.x[row, ok], tracks.y[row, ok], yaw, speed[row, ok])):
            out[row, lo:hi + 1, k] = np.interp(span, t[ok], values)
        out[row, lo:hi + 1, 4] = 1.0
    return out


class LogReplay:
    """Moves its agents along their logs (gaps interpolated) and removes each after its last logged step."""

    name = "log-replay"
    sumo_driven = False

    def __init__(self, agent_ids: Sequence[str], tracks: Tracks, filled: np.ndarray,
                 plans: dict[str, VehiclePlan]) -> None:
        """filled: (N, T, 5) ``fill_gaps(tracks)``; plans: each agent's SUMO route plan (lane hints)."""
        self.agent_ids = tuple(agent_ids)
        self._rows = {a: tracks.index[a] for a in self.agent_ids}
        self._last = {a: int(np.flatnonzero(tracks.valid[self._rows[a]])[-1]) for a in self.agent_ids}
        self._filled = filled
        self._plans = plans

    def retire(self, step: int, sim: SumoSession, alive: set[str]) -> None:
        for agent_id in self.agent_ids:
            if agent_id in alive and step > self._last[agent_id]:
                sim.remove(agent_id)
                alive.discard(agent_id)

    def move(self, step: int, sim: SumoSession, alive: set[str], placed: dict[str, np.ndarray]) -> None:
        for agent_id in self.agent_ids:
            if agent_id in alive and agent_id not in placed:
                state = self._filled[self._rows[agent_id], step]
                plan = self._plans[agent_id]
                sim.place(agent_id, *state[:3], plan.length, state[3], plan.lane_hints[step])
                placed[agent_id] = state[:2]


class SumoIDM:
    """Leaves its agents to SUMO's IDM once inserted (per-vehicle parameters in their vTypes)."""

    name = "sumo-idm"
    sumo_driven = True

    def __init__(self, agent_ids: Sequence[str]) -> None:
        self.agent_ids = tuple(agent_ids)

    def retire(self, step: int, sim: SumoSession, alive: set[str]) -> None:
        """SUMO-driven agents leave when their route ends (SUMO reports them as arrived)."""

    def move(self, step: int, sim: SumoSession, alive: set[str], placed: dict[str, np.ndarray]) -> None:
        """SUMO moves them."""
