"""Hand-built scenarios for tests: straight and curved roads with tracks whose motion is known in closed form."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from cosim.core import Lane, LaneGraph, Scenario, Tracks

DT = 0.1
#: The real recorded data beside the checkout (or where $COSIM_SHARED_DATA points).
SHARED_DATA = Path(os.environ.get("COSIM_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def needs_data(folder: str):
    """Skip a test, with the reason, where ``SHARED_DATA/folder`` is absent."""
    where = SHARED_DATA / folder
    return pytest.mark.skipif(not where.is_dir(), reason=f"real data not found at {where} (set COSIM_SHARED_DATA)")


def straight_road(n_lanes: int = 2, length: float = 600.0, width: float = 3.2, speed: float = 20.0) -> LaneGraph:
    """Lanes L0 (rightmost, y = 0), L1 (y = width), ... driving towards +x."""
    lanes = []
    for i in range(n_lanes):
        lanes.append(Lane(
            id=f"L{i}", centerline=np.array([[0.0, i * width], [length / 2, i * width], [length, i * width]]),
            width=width, speed_limit=speed,
            left=f"L{i + 1}" if i + 1 < n_lanes else None, right=f"L{i - 1}" if i > 0 else None))
    return LaneGraph(tuple(lanes))


def arc(cx: float, cy: float, r: float, a0: float, a1: float, n: int = 40) -> np.ndarray:
    t = np.linspace(a0, a1, n)
    return np.column_stack([cx + r * np.cos(t), cy + r * np.sin(t)])


def curved_road() -> LaneGraph:
    """A straight approach, a junction connector, then two concentric quarter-circle lanes (radius 100 and 103.2)."""
    approach = Lane("A0", np.array([[-100.0, -100.0], [-5.0, -100.0]]), 3.2, 15.0, successors=("C0",))
    connector = Lane("C0", np.array([[-5.0, -100.0], [-2.0, -100.0], [0.0, -100.0]]), 3.2, 8.0,
                     predecessors=("A0",), successors=("R0",), is_connector=True)
    inner = Lane("R1", arc(0.0, 0.0, 96.8, -np.pi / 2, 0.0), 3.2, 15.0, right="R0")
    outer = Lane("R0", arc(0.0, 0.0, 100.0, -np.pi / 2, 0.0), 3.2, 15.0, predecessors=("C0",), left="R1")
    return LaneGraph((approach, connector, outer, inner))


def track_from_speeds(x0: float, y: float, speeds: np.ndarray, dt: float = DT):
    """Positions along +x from a speed profile, integrated like SUMO (x += v_new * dt after the first step)."""
    x = x0 + np.concatenate([[0.0], np.cumsum(speeds[1:] * dt)])
    zeros = np.zeros_like(x)
    return x, np.full_like(x, y), zeros, speeds.astype(float), zeros


def tracks(ids, rows, length=4.5, width=1.8, valid=None) -> Tracks:
    """rows: list of (x, y, yaw, vx, vy) arrays, one tuple per track."""
    n, steps = len(rows), len(rows[0][0])
    stack = [np.array([r[k] for r in rows], dtype=float).reshape(n, steps) for k in range(5)]
    valid = np.ones((n, steps), dtype=bool) if valid is None else valid
    return Tracks(tuple(ids), ("vehicle",) * n, np.full(n, length), np.full(n, width), *stack, valid)


def scenario(graph: LaneGraph, ego_row, agent_ids=(), agent_rows=(), scenario_id="hand", metadata=None,
             **kwargs) -> Scenario:
    ego = tracks(["ego"], [ego_row])
    steps = len(ego_row[0])
    agents = tracks(list(agent_ids), list(agent_rows)) if agent_rows else Tracks.empty(steps)
    return Scenario(scenario_id, "test", kwargs.pop("city", "TEST"), "hand", DT, graph, ego, agents,
                    metadata=metadata or {}, **kwargs)
