"""nuPlan's IDM planner (``--planner idm``) against hand-computed cases of nuPlan's rules: forward-Euler IDM at
0.5 s behind the path's end or the nearest occupant of the corridor (polygon distance, speed projected on the ego's
heading), target velocity max(limit, ego speed), a 40-m occupancy radius, a breadth-first route."""

import math

import numpy as np
import pytest

from cosim.core import Lane, LaneGraph
from cosim.geometry import VehicleGeometry
from cosim.planning.base import Observation, PlannerInit
from cosim.planning.nuplan_idm import NuPlanIDMParams, NuPlanIDMPlanner

GEOMETRY = VehicleGeometry.scaled(5.176, 2.297)
P = NuPlanIDMParams()


def _road(limit=8.0, length=500.0):
    return LaneGraph((Lane("L", np.array([[0.0, 0.0], [length, 0.0]]), 3.5, limit),))


def _obs(ego_x, ego_v, agents=()):
    """agents: (kind, x, y, yaw, speed, length, width)."""
    states = np.array([a[1:5] for a in agents], dtype=float).reshape(-1, 4)
    sizes = np.array([a[5:7] for a in agents], dtype=float).reshape(-1, 2)
    past = np.repeat(states[:, None], 20, axis=1)
    return Observation(0, 0.0, np.array([[ego_x, 0.0, 0.0, ego_v]]), tuple(f"a{i}" for i in range(len(agents))),
                       tuple(a[0] for a in agents), states, sizes, {}, past, np.ones((len(agents), 20), bool))


def _textbook(v, v0, gap, lead_v=0.0):
    """One nuPlan forward-Euler IDM step of 0.5 s: (new speed), acceleration clamped to [-b, a], speed >= 0."""
    s_star = P.min_gap + v * P.headway + v * (v - lead_v) / (2 * math.sqrt(P.accel * P.decel))
    accel = P.accel * (1 - (v / v0) ** 4 - (s_star / max(gap, P.min_gap)) ** 2)
    return max(v + P.interval * min(max(-P.decel, accel), P.accel), 0.0)


def test_free_road_follows_the_path_end_with_the_limit_as_target():
    planner = NuPlanIDMPlanner(PlannerInit(_road(limit=8.0), ("L",), None, 0.1), GEOMETRY)
    traj = planner.plan(_obs(10.0, 4.0))
    assert traj.dt == P.interval and traj.states.shape == (P.samples + 1, 4)
    progress, v = 10.0, 4.0
    for k in range(P.samples):
        assert traj.states[k, 0] == pytest.approx(progress) and traj.states[k, 3] == pytest.approx(v)
        gap = (500.0 - progress) - GEOMETRY.length / 2  # the path's end leads, with half the ego's length behind it
        progress, v = progress + P.interval * v, _textbook(v, 8.0, gap)


def test_target_velocity_is_the_egos_speed_where_it_exceeds_the_limit():
    planner = NuPlanIDMPlanner(PlannerInit(_road(limit=8.0), ("L",), None, 0.1), GEOMETRY)
    planner.plan(_obs(10.0, 12.0))
    assert planner.target_velocity == 12.0


def test_the_nearest_occupant_leads_at_its_polygon_distance_with_its_projected_speed():
    planner = NuPlanIDMPlanner(PlannerInit(_road(limit=10.0), ("L",), None, 0.1), GEOMETRY)
    # a car 30 m ahead (centre), 4 m long, driving 6 m/s along the lane; another crossing it at 90 degrees farther on
    traj = planner.plan(_obs(10.0, 8.0, [("vehicle", 40.0, 0.0, 0.0, 6.0, 4.0, 1.8),
                                         ("vehicle", 45.0, 0.0, math.pi / 2, 6.0, 4.0, 1.8)]))
    gap = (40.0 - 2.0) - (10.0 + GEOMETRY.length / 2)
    assert traj.states[1, 3] == pytest.approx(_textbook(8.0, 10.0, gap, lead_v=6.0))
    crossing = planner.plan(_obs(10.0, 8.0, [("vehicle", 40.0, 0.0, math.pi / 2, 6.0, 4.0, 1.8)]))
    gap = (40.0 - 0.9) - (10.0 + GEOMETRY.length / 2)  # its side faces the ego; its speed projects to 0
    assert crossing.states[1, 3] == pytest.approx(_textbook(8.0, 10.0, gap, lead_v=0.0))


def test_static_objects_do_not_move_and_far_agents_are_not_seen():
    planner = NuPlanIDMPlanner(PlannerInit(_road(limit=10.0), ("L",), None, 0.1), GEOMETRY)
    static = planner.plan(_obs(10.0, 8.0, [("static", 40.0, 0.0, 0.0, 6.0, 4.0, 1.8)]))
    gap = 38.0 - (10.0 + GEOMETRY.length / 2)
    assert static.states[1, 3] == pytest.approx(_textbook(8.0, 10.0, gap, lead_v=0.0))
    far = planner.plan(_obs(10.0, 8.0, [("vehicle", 55.0, 0.0, 0.0, 0.0, 4.0, 1.8)]))  # centre 45 m away
    assert far.states[1, 3] == pytest.approx(_textbook(8.0, 10.0, 490.0 - GEOMETRY.length / 2))


def test_breadth_first_route_keeps_to_the_route_at_a_fork():
    a = Lane("A", np.array([[0.0, 0.0], [50.0, 0.0]]), 3.5, 10.0, successors=("B1", "B2"))
    b1 = Lane("B1", np.array([[50.0, 0.0], [100.0, 0.0]]), 3.5, 10.0, predecessors=("A",), successors=("C",))
    b2 = Lane("B2", np.array([[50.0, 0.0], [100.0, 30.0]]), 3.5, 10.0, predecessors=("A",))
    c = Lane("C", np.array([[100.0, 0.0], [150.0, 0.0]]), 3.5, 10.0, predecessors=("B1",))
    planner = NuPlanIDMPlanner(PlannerInit(LaneGraph((a, b1, b2, c)), ("A", "B1", "C"), None, 0.1), GEOMETRY)
    planner.plan(_obs(5.0, 5.0))
    assert [planner.map.lanes[i].id for i in planner.lanes] == ["A", "B1", "C"]
    assert planner.path.length == pytest.approx(150.0)
