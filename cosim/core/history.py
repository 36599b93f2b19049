"""SimulationHistory: everything a closed-loop run produced, as the metrics will read it."""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.errors import CosimError


@dataclass(frozen=True)
class SimulationHistory:
    """One run, T steps of dt, N scenario agents (rows in the scenario's agent order), H plan points.

    ego: (T, 4) x, y, yaw, speed of the simulated ego box centre.
    agent_states: (N, T, 4) the same for each agent, NaN where absent; agent_present: (N, T) bool.
    plans: (T - 1, H, 4) float32 the planner's trajectory at each planning step (x, y, yaw, speed).
    events: {"collisions": [...], "teleports": [...], "insertion_failures": [...], "emergency_brakes": [...]}.
    proposals: (T - 1, J, L, 2) float32 x, y of the candidates the planner weighed at each step (NaN where it gave
    none), or None for planners without candidates.
    world: (T - 1, N, W, 3) float32 x, y, yaw of each agent as the planner's world model predicted it for its chosen
    proposal, every 0.5 s (NaN where it predicted nothing), or None for planners without a world model.
    """

    dt: float
    ego: np.ndarray
    agent_ids: tuple[str, ...]
    agent_states: np.ndarray
    agent_present: np.ndarray
    plans: np.ndarray
    events: dict
    proposals: np.ndarray | None = None
    world: np.ndarray | None = None

    def save(self, path: Path) -> None:
        extra = {} if self.proposals is None else {"proposals": self.proposals}
        if self.world is not None:
            extra["world"] = self.world
        np.savez_compressed(path, dt=np.float64(self.dt), ego=self.ego,
                            agent_ids=np.array(self.agent_ids, dtype=np.str_), agent_states=self.agent_states,
                            agent_present=self.agent_present, plans=self.plans,
                            events=np.array(json.dumps(self.events)), **extra)

    @staticmethod
    def load(path: Path) -> SimulationHistory:
        try:
            with np.load(path, allow_pickle=False) as npz:
                return SimulationHistory(
                    float(npz["dt"]), npz["ego"], tuple(str(s) for s in npz["agent_ids"]), npz["agent_states"],
                    npz["agent_present"], npz["plans"], json.loads(str(npz["events"])),
                    npz["proposals"] if "proposals" in npz.files else None,
                    npz["world"] if "world" in npz.files else None)
        except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
            raise CosimError(f"corrupt history: {err}", path) from None
