"""Map matching of logged paths and the departure states SUMO gets."""

import itertools
from pathlib import Path

import numpy as np
import pytest
from builders import DT, arc, curved_road, scenario, straight_road, tracks

from cosim.geometry.lanes import HEADING_WEIGHT_M_PER_RAD, MAX_MATCH_DISTANCE_M, LaneIndex, lane_sequence, match_tracks
from cosim.scenario import load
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


def _dense_lane_costs(index: LaneIndex, xy: np.ndarray, yaw: np.ndarray, seg: np.ndarray):
    """The textbook formulation: every point against every segment at once ((K, S) arrays), then each lane's least
    cost and, among its segments at that cost, the least distance and arc."""
    start, vec, owner = index.seg_start[seg], index.seg_vec[seg], index.seg_lane[seg]
    rel = xy[:, None, :] - start[None]
    sq = np.maximum((vec ** 2).sum(axis=1), 1e-12)
    t = np.clip((rel * vec[None]).sum(axis=2) / sq, 0.0, 1.0)
    dist = np.linalg.norm(rel - t[..., None] * vec[None], axis=2)
    dh = np.abs((yaw[:, None] - index.seg_heading[seg][None] + np.pi) % (2 * np.pi) - np.pi)
    cost = dist + HEADING_WEIGHT_M_PER_RAD * dh
    arc = index.seg_s0[seg][None] + t * np.sqrt(sq)[None]
    lanes = np.unique(owner)
    out = [np.empty((len(xy), len(lanes))) for _ in range(3)]
    for j, lane in enumerate(lanes):
        cols = owner == lane
        best = cost[:, cols].min(axis=1)
        at_best = cost[:, cols] == best[:, None]
        out[0][:, j] = best
        out[1][:, j] = np.where(at_best, dist[:, cols], np.inf).min(axis=1)
        out[2][:, j] = np.where(at_best, arc[:, cols], np.inf).min(axis=1)
    return lanes, *out


def test_lane_projection_equals_the_dense_points_by_segments_computation():
    """LaneIndex.project (point by point in numba) against the dense formulation over the same near segments, bit for
    bit, on points scattered around a junction map's lanes with headings of every kind (beyond +-pi too), in float64
    and float32 (tracks' dtype)."""
    graph = load(Path(__file__).resolve().parents[1] / "scenarios" / "synthetic-styles" / "PIT" / "PIT-intersection-00"
                 ).lane_graph
    index = LaneIndex.build(graph)
    rng = np.random.default_rng(3)
    points = np.concatenate([lane.centerline for lane in graph.lanes])
    for trial in range(30):
        n = int(rng.integers(1, 200))
        xy = points[rng.integers(0, len(points), n)] + rng.normal(0.0, 3.0, (n, 2))
        yaw = rng.uniform(-7.0, 7.0, n)
        if trial % 2:
            xy, yaw = xy.astype(np.float32), yaw.astype(np.float32)
        margin = MAX_MATCH_DISTANCE_M + 1.0
        seg = np.flatnonzero(np.all((index.seg_hi >= xy.min(axis=0) - margin)
                                    & (index.seg_lo <= xy.max(axis=0) + margin), axis=1))
        got = index.project(xy, yaw)
        want = _dense_lane_costs(index, xy, yaw, seg)
        assert len(got[0]) > 1
        for g, w in zip(got, want, strict=True):
            assert np.array_equal(g, w)

