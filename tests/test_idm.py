"""Per-vehicle IDM in SUMO through the project's vTypes, against the textbook model."""

import math

import numpy as np
import pytest
from builders import straight_road

from cosim.core import IDMParams
from cosim.sumo.network import convert
from cosim.sumo.routes import RoutePlan, VehiclePlan, vtype_id, write_types_file
from cosim.sumo.session import SumoSession

LENGTH = 4.5


def equilibrium_gap(p: IDMParams, v: float) -> float:
    """Textbook IDM steady-state net gap at speed v behind a leader at the same speed."""
    return (p.s0 + v * p.T) / math.sqrt(1.0 - (v / p.v0) ** 4)


def idm_accel(p: IDMParams, v: float, dv: float, gap: float) -> float:
    """Textbook IDM (delta 4) with SUMO's clip of the dynamic term at zero."""
    s_star = p.s0 + max(0.0, v * p.T + v * dv / (2.0 * math.sqrt(p.a * p.b)))
    return p.a * (1.0 - (v / p.v0) ** 4 - (s_star / gap) ** 2)


def _plan(veh_id, edge, lane, pos, speed, kind="vehicle"):
    return VehiclePlan(veh_id, (edge,), 0, lane, pos, speed, LENGTH, 1.8, kind, ("",))


class Road:
    """A 3 km two-lane road with externally driven leaders and IDM followers."""

    def __init__(self, tmp_path, vehicles, params):
        self.network = convert(straight_road(2, 3000.0, speed=30.0))
        self.edge = self.network.edge_of(self.network.source_to_sumo["L0"][0])
        self.plans = {v[0]: _plan(v[0], self.edge, *v[1:]) for v in vehicles}
        ego = _plan("ego", self.edge, 0, 5.0, 0.0, kind="ego")
        self.routes = RoutePlan(ego, {k: v for k, v in self.plans.items()}, ())
        self.params = params
        self.types = tmp_path / "types.add.xml"
        write_types_file(self.types, self.routes, params)

    def lane_y(self, lane):
        return lane * 3.2


def _run(road: Road, steps: int, leader_speed: float, on_step=None):
    """Leaders (vehicles without params) drive at leader_speed; returns positions and speeds (steps, n)."""
    ids = list(road.plans)
    xs, vs = np.zeros((steps, len(ids))), np.zeros((steps, len(ids)))
    with SumoSession(road.network, road.types) as sim:
        sim.add(road.routes.ego, False, 2.75, 0.0, 0.0)
        leader_x = {}
        for veh_id, plan in road.plans.items():
            centre = plan.depart_pos - LENGTH / 2
            if veh_id not in road.params:
                leader_x[veh_id] = centre
            sim.add(plan, veh_id in road.params, centre, road.lane_y(plan.depart_lane), 0.0)
        sim.step()
        for k in range(steps):
            for veh_id in leader_x:
                leader_x[veh_id] += leader_speed * 0.1
                sim.place(veh_id, leader_x[veh_id], road.lane_y(road.plans[veh_id].depart_lane), 0.0, LENGTH,
                          leader_speed)
            if on_step is not None:
                on_step(k, sim)
            sim.step()
            for j, veh_id in enumerate(ids):
                xs[k, j] = sim.sumo.vehicle.getPosition(veh_id)[0] - LENGTH / 2
                vs[k, j] = sim.sumo.vehicle.getSpeed(veh_id)
            assert not sim.collisions()
    return ids, xs, vs


def test_followers_settle_at_their_own_equilibrium_gaps_and_type_changes_stay_private(tmp_path):
    f1 = IDMParams(v0=12.0, s0=2.0, T=1.0, a=1.2, b=2.5)
    f2 = IDMParams(v0=12.0, s0=4.0, T=2.0, a=0.8, b=1.5)
    f3 = IDMParams(v0=12.0, s0=2.0, T=1.0, a=1.2, b=2.5)  # same as f1, on the other lane; its type gets changed
    v = 8.0
    road = Road(tmp_path, [("lead0", 0, 400.0, v), ("F1", 0, 380.0, v), ("F2", 0, 350.0, v),
                           ("lead1", 1, 400.0, v), ("F3", 1, 380.0, v)],
                {"F1": f1, "F2": f2, "F3": f3})
    changed = IDMParams(v0=12.0, s0=3.0, T=2.5, a=1.2, b=2.5)

    def change_type(k, sim):
        if k == 900:  # after F3 settled: a type-wide change of F3's vType
            sim.sumo.vehicletype.setTau(vtype_id(road.plans["F3"]), changed.T)
            sim.sumo.vehicletype.setMinGap(vtype_id(road.plans["F3"]), changed.s0)

    ids, xs, vs = _run(road, 2400, v, change_type)
    col = {veh_id: j for j, veh_id in enumerate(ids)}
    gap = {
        "F1": xs[:, col["lead0"]] - xs[:, col["F1"]] - LENGTH,
        "F2": xs[:, col["F1"]] - xs[:, col["F2"]] - LENGTH,
        "F3": xs[:, col["lead1"]] - xs[:, col["F3"]] - LENGTH,
    }
    for veh_id, p in (("F1", f1), ("F2", f2)):
        assert gap[veh_id][-1] == pytest.approx(equilibrium_gap(p, v), rel=0.01)
        assert gap[veh_id][890] == pytest.approx(equilibrium_gap(p, v), rel=0.01)
        assert vs[-1, col[veh_id]] == pytest.approx(v, abs=0.01)
    assert gap["F3"][890] == pytest.approx(equilibrium_gap(f3, v), rel=0.01)
    assert gap["F3"][-1] == pytest.approx(equilibrium_gap(changed, v), rel=0.01)
    assert equilibrium_gap(changed, v) > 1.5 * equilibrium_gap(f3, v)  # the change was big enough to see


def test_interaction_term_uses_each_vehicles_own_a_and_b(tmp_path):
    """An approaching follower's acceleration equals textbook IDM with its own a and b (SUMO caches sqrt(ab))."""
    p = IDMParams(v0=20.0, s0=2.0, T=1.2, a=2.5, b=4.0)
    road = Road(tmp_path, [("lead", 0, 300.0, 6.0), ("F", 0, 240.0, 14.0)], {"F": p})
    ids, xs, vs = _run(road, 60, 6.0)
    lead, f = ids.index("lead"), ids.index("F")
    errors, sensitivity = [], []
    other_ab = IDMParams(v0=p.v0, s0=p.s0, T=p.T, a=p.a, b=1.0)
    for k in range(1, 59):
        gap = xs[k, lead] - xs[k, f] - LENGTH
        dv = vs[k, f] - vs[k, lead]
        expected = idm_accel(p, vs[k, f], dv, gap)
        errors.append(abs((vs[k + 1, f] - vs[k, f]) / 0.1 - expected))
        sensitivity.append(abs(idm_accel(other_ab, vs[k, f], dv, gap) - expected))
    assert max(errors) < 1e-3
    assert max(sensitivity) > 0.1  # a wrong sqrt(a*b) would have been caught
