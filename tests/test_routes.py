"""Map matching of logged paths and the departure states SUMO gets."""

import itertools

import numpy as np
import pytest
from builders import DT, arc, curved_road, scenario, straight_road, tracks

from cosim.geometry.lanes import LaneIndex, lane_sequence, match_tracks
from cosim.sumo.network import convert
from cosim.sumo.routes import plan_vehicle


def _along(points: np.ndarray, speed: float, steps: int):
    """Constant-speed motion along a polyline: x, y, yaw, vx, vy arrays."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    u = np.arange(steps) * speed * DT
    x, y = np.interp(u, s, points[:, 0]), np.interp(u, s, points[:, 1])
    yaw = np.unwrap(np.arctan2(np.gradient(y), np.gradient(x)))
    return x, y, yaw, speed * np.cos(yaw), speed * np.sin(yaw)


def test_path_through_connector_onto_curve():
    graph = curved_road()
    path = np.vstack([[[-60.0, -100.0]], arc(0.0, 0.0, 100.0, -np.pi / 2, -np.pi / 4, 30)])
    row = _along(path, 8.0, 120)
    index = LaneIndex.build(graph)
    track = tracks(["a"], [row])
    (match,) = match_tracks(index, track)
    assert lane_sequence(graph, index, match) == ["A0", "C0", "R0"]
    network = convert(graph)
    plan = plan_vehicle(network, graph, index, track, 0, match, "vehicle")
    assert plan.edges[:2] == (network.edge_of(network.source_to_sumo["A0"][0]),
                              network.edge_of(network.source_to_sumo["R0"][0]))
    # SUMO's departPos is the front bumper: centre at x = -60 plus half of 4.5 m from A0's start at x = -100
    assert plan.depart_pos == pytest.approx(40.0 + 2.25, abs=0.01)
    assert plan.depart_speed == pytest.approx(8.0)


def test_lane_change_stays_on_one_edge_and_noise_does_not_flip_lanes():
    graph = straight_road(2, 600.0)
    steps = 150
    rng = np.random.default_rng(0)
    x = 100.0 + np.arange(steps) * 10.0 * DT
    y = np.where(np.arange(steps) < 60, 0.0, np.clip((np.arange(steps) - 60) * 0.16, 0.0, 3.2))
    y = y + rng.normal(0.0, 0.3, steps)
    row = (x, y, np.zeros(steps), np.full(steps, 10.0), np.zeros(steps))
    index = LaneIndex.build(graph)
    (match,) = match_tracks(index, tracks(["a"], [row]), fronts=False)
    lanes = [index.lane_ids[i] for i in match.lane]
    assert lanes[:55] == ["L0"] * 55 and lanes[-40:] == ["L1"] * 40
    assert sum(a != b for a, b in itertools.pairwise(lanes)) == 1  # one change, no flicker


def test_track_far_from_every_lane_is_unmatched():
    graph = straight_road(2, 600.0)
    steps = 30
    row = (np.linspace(100, 130, steps), np.full(steps, 40.0), np.zeros(steps), np.full(steps, 10.0),
           np.zeros(steps))
    index = LaneIndex.build(graph)
    track = tracks(["p"], [row])
    assert match_tracks(index, track) == [None]
    assert plan_vehicle(convert(graph), graph, index, track, 0, None, "vehicle") is None


@pytest.mark.parametrize("n_lanes", [20, 30, 40])
def test_tracks_along_long_lane_chains_match_every_step_to_its_lane(n_lanes):
    """A 10-m lane after another, n_lanes of them, and a track driving the whole chain at 10 m/s: every step is on
    the lane that holds it (the old cap of 24 candidate lanes per track lost the rest)."""
    from cosim.core import Lane, LaneGraph, Tracks

    lanes = tuple(Lane(f"c{k}", np.array([[10.0 * k, 0.0], [10.0 * k + 10.0, 0.0]]), 3.5, 10.0,
                       predecessors=(f"c{k - 1}",) if k else (), successors=(f"c{k + 1}",) if k + 1 < n_lanes else ())
                  for k in range(n_lanes))
    graph = LaneGraph(lanes)
    steps = 10 * n_lanes
    x = np.arange(steps) + 0.5  # 1 m per step, never on a lane boundary
    zeros = np.zeros((1, steps))
    track = Tracks(("t",), ("vehicle",), np.array([4.0]), np.array([1.8]), x[None], zeros, zeros,
                   np.full((1, steps), 10.0), zeros, np.ones((1, steps), dtype=bool))
    index = LaneIndex.build(graph)
    (match,) = match_tracks(index, track, fronts=False)
    got = [index.lane_ids[lane] for lane in match.lane]
    assert got == [f"c{int(v // 10)}" for v in x]
    assert lane_sequence(graph, index, match) == [f"c{k}" for k in range(n_lanes)]


def test_importers_give_the_ego_its_expert_route_and_goal():
    """A logged ego that starts in L0 and changes to L1 gets the route (L0, L1) and its last pose as goal; a
    scenario that has a route keeps it."""
    from cosim.io.common import with_expert_route

    steps = 150
    t = np.arange(steps) * 0.1
    x = 20.0 + 12.0 * t
    y = np.clip((t - 6.0) / 3.0, 0.0, 1.0) * 3.2  # L0 (y 0) to L1 (y 3.2) between 6 s and 9 s
    ego = (x, y, np.zeros(steps), np.full(steps, 12.0), np.zeros(steps))
    bare = scenario(straight_road(2, 600.0), ego)
    assert bare.route == () and bare.goal is None
    routed = with_expert_route(bare)
    assert routed.route == ("L0", "L1")
    np.testing.assert_allclose(routed.goal, [x[-1], y[-1], 0.0])
    assert with_expert_route(routed) is routed
