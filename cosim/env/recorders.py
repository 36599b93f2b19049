"""Event recorders of the closed loop: what went wrong (or was notable) in SUMO, step by step.

Each recorder observes the :class:`StepFrame` after every ``simulationStep``; ``events()`` is its list of event
records (saved in the history) and ``validity()`` its entries of the run's validity record.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cosim.sumo.session import SumoSession

#: Deceleration beyond which a SUMO-driven vehicle's step counts as an emergency brake event (m/s^2). Not SUMO's
#: braking limit (cosim.core.SUMO_EMERGENCY_DECEL): a threshold for reporting hard braking.
EMERGENCY_BRAKE_EVENT_DECEL = 4.5


@dataclass(frozen=True)
class StepFrame:
    """SUMO's state after step ``step``: vehicle ids (M,), box centres (M, 2), and the box centres the environment
    put vehicles at for this step (``placed``: ego, insertions, replayed agents)."""

    step: int
    time: float
    sim: SumoSession
    ids: tuple[str, ...]
    centre: np.ndarray
    placed: dict[str, np.ndarray]


class Collisions:
    """Every new colliding pair SUMO reports (a pair in contact over several steps counts once, at its start)."""

    def __init__(self) -> None:
        self._events: list[dict] = []
        self._active: set[tuple[str, str]] = set()

    def observe(self, frame: StepFrame) -> None:
        pairs = {(c, v) for c, v, _ in frame.sim.collisions()}
        self._events.extend({"step": frame.step, "time": round(frame.time, 3), "collider": c, "victim": v}
                            for c, v in sorted(pairs - self._active))
        self._active = pairs

    def events(self) -> list[dict]:
        return self._events

    def validity(self) -> dict:
        return {"collisions": self._events}


class Teleports:
    """Vehicles SUMO teleported (never expected: teleporting is switched off)."""

    def __init__(self) -> None:
        self._events: list[dict] = []

    def observe(self, frame: StepFrame) -> None:
        self._events.extend({"step": frame.step, "id": v} for v in frame.sim.teleports())

    def events(self) -> list[dict]:
        return self._events

    def validity(self) -> dict:
        return {"teleports": len(self._events)}


class InsertionFailures:
    """Agents SUMO refused to insert, and vehicles past the end of their log removed to make room for a logged one
    (the environment notes both as they happen)."""

    def __init__(self) -> None:
        self._events: list[dict] = []
        self._cleared: list[dict] = []

    def note(self, step: int, agent_id: str, reason: str) -> None:
        self._events.append({"step": step, "id": agent_id, "reason": reason})

    def note_cleared(self, step: int, removed: str, for_agent: str) -> None:
        self._cleared.append({"step": step, "removed": removed, "for": for_agent})

    def observe(self, frame: StepFrame) -> None:
        """Nothing to read back: failures are noted at insertion."""

    def events(self) -> list[dict]:
        return self._events

    def cleared(self) -> list[dict]:
        return self._cleared

    def validity(self) -> dict:
        return {"insertion_failures": len(self._events), "continuations_removed": len(self._cleared)}


class PlacementErrors:
    """How far SUMO put each placed vehicle from where it was told to (m): the largest of all placements, the ego's
    included, and the median over the logged agents' (vehicle-steps)."""

    def __init__(self) -> None:
        self._max = 0.0
        self._agents: list[float] = []

    def observe(self, frame: StepFrame) -> None:
        for k, veh_id in enumerate(frame.ids):
            if veh_id in frame.placed:
                err = float(np.hypot(*(frame.centre[k] - frame.placed[veh_id])))
                self._max = max(self._max, err)
                if veh_id != "ego":
                    self._agents.append(err)

    def events(self) -> None:
        return None

    def validity(self) -> dict:
        median = round(float(np.median(self._agents)), 6) if self._agents else None
        return {"max_placement_error_m": round(self._max, 6), "median_placement_error_m": median}


def emergency_brakes(states: np.ndarray, present: np.ndarray, dt: float, ids) -> list[dict]:
    """Onsets of decelerations harder than EMERGENCY_BRAKE_EVENT_DECEL of (R, T, 4) states of SUMO-driven vehicles
    (rows named by ``ids``), ordered by vehicle, then time."""
    if states.size == 0:
        return []
    accel = np.diff(states[..., 3], axis=1) / dt
    hard = (accel < -EMERGENCY_BRAKE_EVENT_DECEL) & present[:, 1:] & present[:, :-1]
    onset = hard & ~np.pad(hard, ((0, 0), (1, 0)))[:, :-1]
    return [{"step": int(t + 1), "id": ids[r], "decel": round(float(-accel[r, t]), 3)}
            for r, t in zip(*np.nonzero(onset), strict=True)]
