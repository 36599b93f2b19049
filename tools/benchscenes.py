"""Hand-built scenes shared by the benchmark scripts: a straight multi-lane road with a platoon on every lane."""

from __future__ import annotations

import numpy as np

from cosim.core import Lane, LaneGraph, Scenario, Tracks

DT = 0.1


def road(n_lanes: int = 3, length: float = 3000.0, speed: float = 20.0) -> LaneGraph:
    """Lanes L0 (y = 0), L1 (y = 3.2), ... towards +x, lateral neighbours of each other."""
    return LaneGraph(tuple(
        Lane(f"L{i}", np.array([[0.0, 3.2 * i], [length, 3.2 * i]]), 3.2, speed,
             left=f"L{i + 1}" if i + 1 < n_lanes else None, right=f"L{i - 1}" if i > 0 else None)
        for i in range(n_lanes)))


def platoon_scenario(n_agents: int, steps: int, speed: float, spacing: float, stagger: float, ego_x0: float,
                     ego_size: tuple[float, float], road_speed: float, scenario_id: str) -> Scenario:
    """n agents spread over three lanes, ``spacing`` apart (lane i shifted by i * stagger), all at ``speed``,
    and an ego on L0 at ``ego_x0``: constant-speed logs of ``steps`` steps."""
    t = np.arange(steps) * DT
    lane, slot = np.arange(n_agents) % 3, np.arange(n_agents) // 3
    x = (60.0 + slot * spacing + lane * stagger)[:, None] + speed * t[None]
    zeros = np.zeros((n_agents, steps))
    agents = Tracks(tuple(f"a{k}" for k in range(n_agents)), ("vehicle",) * n_agents, np.full(n_agents, 4.5),
                    np.full(n_agents, 1.8), x, np.repeat(3.2 * lane[:, None], steps, axis=1), zeros,
                    np.full((n_agents, steps), speed), zeros, np.ones((n_agents, steps), dtype=bool))
    ego = Tracks(("ego",), ("vehicle",), np.array([ego_size[0]]), np.array([ego_size[1]]),
                 (ego_x0 + speed * t)[None], np.zeros((1, steps)), np.zeros((1, steps)), np.full((1, steps), speed),
                 np.zeros((1, steps)), np.ones((1, steps), bool))
    return Scenario(scenario_id, "bench", "BENCH", "bench", DT, road(speed=road_speed), ego, agents, route=("L0",))
