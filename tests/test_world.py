"""AdaptiveDriver's reactive world model and its world sources, against hand-computed IDM and PDM-Closed itself."""

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from builders import DT, straight_road

import cosim.learning.world as net_world
import cosim.planning.world as world_module
from cosim.core.params import SUMO_EMERGENCY_DECEL
from cosim.errors import CosimError
from cosim.experiment.runner import RunConfig, check_config, simulate
from cosim.geometry import VehicleGeometry
from cosim.planning.adaptive import AdaptiveDriver
from cosim.planning.base import Observation, PlannerInit
from cosim.planning.pdm import PDMClosedPlanner, PDMParams, unroll
from cosim.planning.world import agent_poses
from cosim.planning.worlds import FixedWorld, WorldOptions, WorldParams, make_world
from cosim.scenario import load

GEOMETRY = VehicleGeometry.scaled(5.176, 2.297)
STYLES = Path(__file__).resolve().parents[1] / "scenarios" / "synthetic-styles"


def _obs(ego_center, agents=()):
    """agents: (id, x, y, yaw, speed, length, width), all vehicles."""
    history = np.array([ego_center, ego_center], dtype=float)
    ids = tuple(a[0] for a in agents)
    states = np.array([a[1:5] for a in agents], dtype=float).reshape(len(agents), 4)
    sizes = np.array([a[5:7] for a in agents], dtype=float).reshape(len(agents), 2)
    past = np.full((len(ids), 20, 4), np.nan)
    past[:, -1] = states
    return Observation(0, 0.0, history, ids, ("vehicle",) * len(ids), states, sizes, {}, past,
                       ~np.isnan(past[..., 0]))


def _driver(per_agent: dict[str, tuple], graph=None, route=("L0",), unroll="coupled", lane_change=False
            ) -> AdaptiveDriver:
    graph = graph or straight_road(2, 1000.0, speed=15.0)
    world = FixedWorld(WorldParams(np.full(5, np.nan), {a: np.array(p, dtype=float) for a, p in per_agent.items()}))
    return AdaptiveDriver(PlannerInit(graph, route, None, DT), GEOMETRY, world, WorldOptions("truth", unroll=unroll),
                          PDMParams(lane_change=lane_change))


def _textbook(v, desired, a, b, s0, headway, gap=math.inf, lead_v=0.0):
    """Treiber's IDM (exponent 4) with SUMO's emergency-deceleration cap and no negative speeds: the next speed."""
    free = 1 - (v / desired) ** 4
    interaction = 0.0
    if math.isfinite(gap):
        s_star = s0 + max(0.0, v * headway + v * (v - lead_v) / (2 * math.sqrt(a * b)))
        interaction = (s_star / gap) ** 2
    return max(0.0, v + max(a * (free - interaction), -SUMO_EMERGENCY_DECEL) * DT)


def test_rollout_is_sumos_idm_for_a_leader_and_its_follower():
    """Two agents on lane L0 beside the ego's lane (4 m apart: no proposal covers L0): the leader drives free
    towards min(v0, limit), the follower IDM behind it; every step equals the textbook IDM integrated as SUMO
    integrates it (x += v_new dt)."""
    leader_p, follower_p = (11.0, 2.0, 1.2, 1.5, 2.0), (20.0, 1.5, 0.8, 2.0, 3.0)  # follower's v0 above the limit
    driver = _driver({"lead": leader_p, "follow": follower_p}, straight_road(2, 1000.0, width=4.0, speed=15.0),
                     ("L1",))
    driver.plan(_obs([380.0, 4.0, 0.0, 5.0], [("lead", 400.0, 0.0, 0.0, 6.0, 4.0, 1.8),
                                               ("follow", 380.0, 0.0, 0.0, 14.0, 5.0, 2.0)]))
    reactive, roll = driver.last_rollout
    lead_row, follow_row = (list(reactive.rows).index(i) for i in (0, 1))
    xl, vl, xf, vf = 400.0, 6.0, 380.0, 14.0
    for k in range(1, roll.agent_s.shape[2]):
        gap = (xl - 2.0) - (xf + 2.5)
        new_vl = _textbook(vl, min(11.0, 15.0), 1.5, 2.0, 2.0, 1.2)
        new_vf = _textbook(vf, min(20.0, 15.0), 2.0, 3.0, 1.5, 0.8, gap, vl)
        xl, vl, xf, vf = xl + new_vl * DT, new_vl, xf + new_vf * DT, new_vf
        for j in range(roll.agent_s.shape[0]):  # the ego is far behind: every proposal's world is the same
            assert roll.agent_v[j, lead_row, k] == pytest.approx(vl, abs=1e-9)
            assert roll.agent_v[j, follow_row, k] == pytest.approx(vf, abs=1e-9)
            assert roll.agent_s[j, follow_row, k] == pytest.approx(xf, abs=1e-6)
    assert vf < 14.0 - 3.0  # it did brake for the slower leader


def test_a_standing_vehicle_stays_standing_for_the_start_delay_and_then_drives_sumos_idm():
    """A car standing (0 m/s) on a free lane beside the ego's and one creeping at 0.5 m/s behind it: the standing one
    keeps its place for START_DELAY_S (1 s), then starts with the textbook IDM from standstill; the creeping one
    drives the textbook IDM behind it from the first step."""
    params = (11.0, 2.0, 1.2, 1.5, 2.0)
    driver = _driver({"stands": params, "creeps": params}, straight_road(2, 1000.0, width=4.0, speed=15.0), ("L1",))
    driver.plan(_obs([380.0, 4.0, 0.0, 5.0], [("stands", 440.0, 0.0, 0.0, 0.0, 4.0, 1.8),
                                               ("creeps", 400.0, 0.0, 0.0, 0.5, 4.0, 1.8)]))
    _, roll = driver.last_rollout
    stands, creeps = (int(np.flatnonzero(roll.agent_s[0, :, 0] == x)[0]) for x in (440.0, 400.0))
    xs, vs, xc, vc = 440.0, 0.0, 400.0, 0.5
    for k in range(1, roll.agent_s.shape[2]):
        new_vc = _textbook(vc, 11.0, 1.5, 2.0, 2.0, 1.2, (xs - 2.0) - (xc + 2.0), vs)
        if k > round(1.0 / DT):
            vs = _textbook(vs, 11.0, 1.5, 2.0, 2.0, 1.2)
            xs += vs * DT
        xc, vc = xc + new_vc * DT, new_vc
        assert roll.agent_s[0, stands, k] == pytest.approx(xs, abs=1e-6)
        assert roll.agent_s[0, creeps, k] == pytest.approx(xc, abs=1e-6)
    assert roll.agent_s[0, stands, round(1.0 / DT)] == 440.0 < roll.agent_s[0, stands, round(1.0 / DT) + 1]


def test_the_ego_keeps_its_gap_to_a_car_standing_ahead_in_a_free_lane():
    """The ego at 1 m/s 1.5 m behind a car standing in its lane with nothing beyond it (as one that waits for a gap
    in the next lane, which the world cannot know): over the first 2 s every proposal's unrolling stays at least
    0.8 m behind where the car stands (the ego's s0 is 1 m). Planning for a car that pulls away at once, they closed
    to 0.38 m, and the tracker's slow stop from creeping speed covered the rest (OSL-cutin-s8-00107)."""
    driver = _driver({"waits": (13.0, 2.0, 1.0, 1.5, 2.0)})
    front = GEOMETRY.length / 2 + GEOMETRY.rear_axle_to_center
    rear_of_car = 100.0 + front + 1.5
    driver.plan(_obs([100.0 + GEOMETRY.rear_axle_to_center, 0.0, 0.0, 1.0],
                     [("waits", rear_of_car + 2.25, 0.0, 0.0, 0.0, 4.5, 1.8)]))
    _, roll = driver.last_rollout
    ego_front = roll.ego_progress[:, : round(2.0 / DT) + 1] + front
    assert (rear_of_car - ego_front).min() >= 0.8


def test_an_agent_behind_brakes_for_the_egos_proposal():
    """A car 25 m behind the slow ego at 14 m/s: in the rollout it brakes for whichever proposal the ego drives,
    harder behind the slow proposals, and never reaches the ego; at constant velocity it would."""
    driver = _driver({"behind": (15.0, 2.0, 1.2, 1.5, 2.0)})
    driver.plan(_obs([100.0, 0.0, 0.0, 4.0], [("behind", 75.0, 0.0, 0.0, 14.0, 4.5, 1.8)]))
    reactive, roll = driver.last_rollout
    assert list(reactive.rows) == [0]
    front = GEOMETRY.length / 2 + GEOMETRY.rear_axle_to_center
    ego_rear = roll.ego_progress - (front - GEOMETRY.length)  # rear bumper arc (the path is the lane, x = arc)
    gap = ego_rear[:, :41] - (roll.agent_s[:, 0, :41] + 2.25)
    assert gap.min() > 0.0  # no proposal is rear-ended in its world
    slowest, fastest = 0, 4  # centerline proposals at 0.2 and 1.0 of the limit
    assert roll.agent_v[slowest, 0, 30] < 10.0  # it braked hard behind the slow proposal
    assert roll.agent_v[slowest, 0, 30] < roll.agent_v[fastest, 0, 30] - 1.0
    assert ego_rear[slowest, 30] < 75.0 + 14.0 * 3.0 + 2.25  # constant velocity would have hit the ego by 3 s


def test_agents_a_proposal_cannot_reach_are_rolled_out_as_if_every_proposal_were_checked(monkeypatch):
    """Three lanes, the ego in the middle one behind a slow car, cars ahead of and behind it in every lane: a
    proposal copies an agent's rollout from an earlier proposal where neither can influence it. The rollout must
    equal the one where every proposal rolls out every agent itself, bit for bit, and copying must happen (the
    lane-keeping proposals do not reach the neighbour lanes' cars behind the ego)."""
    agents, params = [], {}
    for lane in range(3):
        for n, (dx, v) in enumerate(((-30.0, 12.0), (-12.0, 11.0), (25.0, 6.0), (60.0, 9.0))):
            name = f"c{lane}{n}"
            agents.append((name, 200.0 + dx + lane, lane * 3.2, 0.0, v, 4.5, 1.8))
            params[name] = (13.0 + lane, 2.0, 1.0 + 0.2 * n, 1.5, 2.0)
    obs = _obs([200.0, 3.2, 0.0, 10.0], agents)
    graph = straight_road(3, 1000.0, speed=15.0)
    copying = _driver(params, graph, ("L1",), lane_change=True)
    copying.plan(obs)
    _, copied = copying.last_rollout
    tables_of = world_module._tables
    sources = []

    def every_proposal_itself(*args):
        tables = tables_of(*args)
        sources.append(tables["source"].copy())
        return {**tables, "source": np.full_like(tables["source"], -1)}

    monkeypatch.setattr(world_module, "_tables", every_proposal_itself)
    checking = _driver(params, graph, ("L1",), lane_change=True)
    checking.plan(obs)
    _, full = checking.last_rollout
    source = sources[0]
    partly = (source >= 0).any(axis=0) & ((source < 0).sum(axis=0) > 1)  # copied by some proposals, not by others
    assert partly.any() and len(copying.last_context.paths) > 3
    for name in ("ego_progress", "ego_speed", "agent_s", "agent_v", "close_cut_in"):
        assert np.array_equal(getattr(copied, name), getattr(full, name)), name


def test_the_ego_brakes_for_a_reactive_leader_as_pdm_does_for_one_on_rails():
    """A car standing 40 m ahead that will pull away slowly (a = 0.5) once the start delay (1 s) is over: the
    coupled unrolling follows it as it is rolled out, so no proposal's front passes its rear, and the fast proposals
    gain on where it was at rest."""
    driver = _driver({"ahead": (15.0, 2.0, 1.2, 0.5, 2.0)})
    driver.plan(_obs([100.0, 0.0, 0.0, 10.0], [("ahead", 140.0, 0.0, 0.0, 0.0, 4.5, 1.8)]))
    _, roll = driver.last_rollout
    front = GEOMETRY.length / 2 + GEOMETRY.rear_axle_to_center
    assert (roll.ego_progress[:5] + front < roll.agent_s[:5, 0] - 2.25).all()
    assert roll.agent_s[4, 0, -1] == pytest.approx(140.0 + 0.5 * 0.5 * 7.0 ** 2, abs=2.0)  # a t^2 / 2 while slow
    assert (roll.ego_progress[4, -1] + front) > 140.0 - 2.25  # past the car's initial rear: it drove on behind it


def _closed_loop(folder: Path, config: RunConfig):
    result, history = simulate(load(folder), config)
    return result, history


@pytest.mark.parametrize("name", ["PIT/PIT-merge-00", "BOS/BOS-cutin-00"])
def test_constant_velocity_world_is_pdm_closed_bit_for_bit(name):
    pdm = _closed_loop(STYLES / name, RunConfig(planner="pdm-closed", agents="idm", params="truth"))
    cv = _closed_loop(STYLES / name, RunConfig(planner="adaptive-driver", agents="idm", params="truth",
                                               world="constant-velocity", lane_change="off"))
    assert pdm[0].metrics == cv[0].metrics
    assert np.array_equal(pdm[1].ego, cv[1].ego)
    assert np.array_equal(pdm[1].plans, cv[1].plans, equal_nan=True)


def test_world_sources_read_the_scenarios_own_fit_truth_and_cluster(tmp_path):
    scenario = load(STYLES / "PIT" / "PIT-merge-00")
    city = tmp_path / "city.json"
    city.write_text(json.dumps({"level": "city", "params": {"PIT": {"v0": 12.0, "s0": 2.5, "T": 0.7, "a": 1.4,
                                                                     "b": 2.2}}}))
    log = tmp_path / "log.json"
    log.write_text(json.dumps({"level": "log", "params": {scenario.id: {"v0": 9.0, "s0": 1.5, "T": 1.1, "a": 0.9,
                                                                         "b": 1.7}}}))
    clusters = tmp_path / "clusters.json"
    clusters.write_text(json.dumps({"labels": {scenario.id: 1}, "centroids": [
        {"v0": 1, "s0": 1, "T": 1, "a": 1, "b": 1}, {"v0": 13.0, "s0": 3.0, "T": 1.8, "a": 1.0, "b": 1.25}]}))
    obs = _obs([0.0, 0.0, 0.0, 0.0])
    for options, expected in [(WorldOptions("city-oracle", fits=str(city)), [12.0, 2.5, 0.7, 1.4, 2.2]),
                              (WorldOptions("log-oracle", fits=str(log)), [9.0, 1.5, 1.1, 0.9, 1.7]),
                              (WorldOptions("log-oracle", fits=str(log), clusters=str(clusters)),
                               [13.0, 3.0, 1.8, 1.0, 1.25])]:
        [(weight, world)] = make_world(options, scenario).worlds(obs)
        assert weight == 1.0 and world.default.tolist() == expected
    [(_, truth)] = make_world(WorldOptions("truth"), scenario).worlds(obs)
    agent, params = next(iter(scenario.metadata["truth"]["agents"].items()))
    assert truth.rows((agent,))[0].tolist() == [params[k] for k in ("v0", "s0", "T", "a", "b")]
    assert np.isnan(truth.rows(("not-an-agent",))).all()  # unknown agents stay at constant velocity
    # a synthetic log without background traffic has a truth: no agent to give parameters (a low-density log)
    empty = replace(scenario, metadata={**scenario.metadata, "truth": {**scenario.metadata["truth"], "agents": {}}})
    [(_, truth)] = make_world(WorldOptions("truth"), empty).worlds(obs)
    assert np.isnan(truth.rows((agent,))).all()
    with pytest.raises(CosimError, match="needs ground-truth parameters"):
        make_world(WorldOptions("truth"), replace(scenario, metadata={}))
    [(_, default)] = make_world(WorldOptions("default"), scenario).worlds(obs)
    assert np.isnan(default.default[0]) and default.default[1:].tolist() == [1.0, 1.5, 1.0, 2.0]
    with pytest.raises(CosimError, match="no log entry"):
        make_world(WorldOptions("log-oracle", fits=str(log)), load(STYLES / "BOS" / "BOS-merge-00"))
    with pytest.raises(CosimError, match="not a --level city fit file"):
        make_world(WorldOptions("city-oracle", fits=str(log)), scenario)
    unfitted = tmp_path / "unfitted.json"  # a log the fit found nothing to fit in has no cluster: the defaults
    unfitted.write_text(json.dumps({"level": "log", "params": {scenario.id: {"fitted": False}}}))
    [(_, world)] = make_world(WorldOptions("log-oracle", fits=str(unfitted), clusters=str(clusters)),
                              load(STYLES / "PIT" / "PIT-merge-00")).worlds(obs)
    assert world.default[1:].tolist() == [1.0, 1.5, 1.0, 2.0]


def test_truth_keeps_the_cars_a_test_device_drove_at_constant_velocity():
    """The wave maker's cars (scripted_agents) replay their log in the closed loop and never yield: the truth world
    gives them no parameters (constant velocity) and every other car its own. (With their true parameters the world
    had one brake for the ego, which then changed lanes in front of it and was hit: SIN-stopgo-s7-00170 of the
    seed-7 split. With their parameters but never yielding, 2b3230d, truth lost 1.85 points on the 60 stop-and-go
    logs of a seed-9 split: IDM has them pull away where the wave maker stops them.)"""
    scenario = load(STYLES / "PIT" / "PIT-stopgo-00")
    scripted = sorted(scenario.scripted_agents)
    drivers = sorted(set(scenario.metadata["truth"]["agents"]) - set(scripted))
    assert scripted and drivers
    [(_, truth)] = make_world(WorldOptions("truth"), scenario).worlds(_obs([0.0, 0.0, 0.0, 0.0]))
    assert np.isnan(truth.rows(tuple(scripted))).all()
    for agent in drivers:
        p = scenario.metadata["truth"]["agents"][agent]
        assert truth.rows((agent,))[0].tolist() == [p[k] for k in ("v0", "s0", "T", "a", "b")]


@pytest.mark.parametrize("config, message", [
    (RunConfig(planner="adaptive-driver", world="sideways"), "unknown world 'sideways'"),
    (RunConfig(planner="adaptive-driver", world="city-oracle"), "needs --fits"),
    (RunConfig(planner="adaptive-driver", world="log-net"), "needs --model"),
    (RunConfig(planner="adaptive-driver", world="city-oracle", fits="/no/such.json"), "no such file"),
    (RunConfig(planner="pdm-closed", world="truth"), "adaptive-driver only"),
    (RunConfig(planner="adaptive-driver", world="log-net", model="shipped:agent"), "needs a model of the log head"),
    (RunConfig(planner="adaptive-driver", world="agent-net", model="/no/such/model"), "not a model directory"),
    (RunConfig(planner="idm", lane_change="on"), "applies to pdm-closed and adaptive-driver"),
])
def test_bad_world_options_are_refused_in_one_line(config, message):
    with pytest.raises(CosimError, match=message):
        check_config(config)


def _merge_road():
    """An acceleration lane A (y = 0, ends at x = 200) beside the main lane M (y = 3.5) that continues as M2: the
    route (A, M, M2) needs the lane change into M before A ends."""
    from cosim.core import Lane, LaneGraph

    lanes = (Lane("A", np.array([[0.0, 0.0], [200.0, 0.0]]), 3.5, 15.0, left="M"),
             Lane("M", np.array([[0.0, 3.5], [200.0, 3.5]]), 3.5, 15.0, successors=("M2",), right="A"),
             Lane("M2", np.array([[200.0, 3.5], [1000.0, 3.5]]), 3.5, 15.0, predecessors=("M",)))
    return LaneGraph(lanes)


@pytest.mark.parametrize("style, ahead", [("yielding", True), ("not yielding", False)])
def test_a_merge_goes_ahead_of_a_yielding_driver_and_behind_one_that_will_not_yield(style, ahead):
    """The ego on the ending lane at 12 m/s, a car in the target lane 7 m behind it (2.2 m bumper to bumper) at
    12 m/s. A yielding driver (v0 8 m/s, a 0.6) drops back: with its true parameters the planner merges ahead of
    it; one that will not yield (v0 15 m/s, a 4) comes up alongside before the ego is in its lane: the planner does
    not merge ahead of it and ends behind it. At constant velocity the car is the same in both cases, and merging
    ahead looks safe."""
    params = {"yielding": (8.0, 2.0, 1.5, 0.6, 1.5), "not yielding": (15.0, 1.0, 0.5, 4.0, 3.0)}[style]  # v0 s0 T a b
    obs = _obs([150.0, 0.0, 0.0, 12.0], [("car", 143.0, 3.5, 0.0, 12.0, 4.5, 1.8)])
    driver = _driver({"car": params}, _merge_road(), ("A", "M", "M2"), lane_change=True)
    driver.plan(obs)
    best = int(np.argmax(driver.last_scores))
    _, roll = driver.last_rollout
    c = driver.last_context
    rear_axle = c.paths[c.path_of[best]].interpolate(roll.ego_progress[best, 40])[0]  # the paths run along +x
    ego_front = rear_axle + GEOMETRY.length / 2 + GEOMETRY.rear_axle_to_center
    car = roll.agent_s[best, 0, 40]  # M starts at x = 0
    if ahead:
        assert best >= 15  # a lane-change proposal (the acceleration lane ends)
        assert ego_front - GEOMETRY.length > car + 2.25  # the ego's rear ahead of the car's front after 4 s
    else:
        assert ego_front < car - 2.25  # the ego's front behind the car's rear after 4 s
    cv = _driver({}, _merge_road(), ("A", "M", "M2"), lane_change=True)  # no parameters: constant velocity
    cv.plan(obs)
    assert int(np.argmax(cv.last_scores)) >= 15  # the car keeps 12 m/s: merging ahead looks safe either way


def test_a_lane_change_that_moves_in_just_ahead_of_a_car_is_ruled_out():
    """The ego on the ending lane at 12 m/s, a car in the target lane at the same speed with its front 1 m behind the
    ego's rear: the lane changes at the ego's own speed enter its lane less than CUT_IN_MARGIN_M ahead of it, and
    are scored 0 whatever the car would do (the tracked ego trails the world's ideal path); lane changes that speed
    up enough are not, nor is staying. With the car 40 m behind, no lane change that starts now is ruled out (a slow
    delayed one, which lets the car close in first, may be)."""
    from cosim.planning.world import CUT_IN_MARGIN_M

    assert CUT_IN_MARGIN_M > 1.0
    rear = 150.0 - GEOMETRY.length / 2
    for car_x, close in ((rear - 1.0 - 2.25, True), (rear - 40.0, False)):
        obs = _obs([150.0, 0.0, 0.0, 12.0], [("car", car_x, 3.5, 0.0, 12.0, 4.5, 1.8)])
        driver = _driver({"car": (15.0, 1.0, 0.5, 4.0, 3.0)}, _merge_road(), ("A", "M", "M2"), lane_change=True)
        driver.plan(obs)
        _, roll = driver.last_rollout
        flagged = np.flatnonzero(roll.close_cut_in)
        assert not (flagged < 15).any()  # the 15 proposals along the ego's own lane never move in on anyone
        if close:
            assert len(flagged) and (driver.last_scores[flagged] == 0).all()
            assert len(flagged) < len(roll.close_cut_in) - 15  # the fastest lane changes get clear in time
        else:
            assert not np.isin(flagged, np.flatnonzero(driver.last_context.path_of == 3)).any()


def _smootherstep(u):
    u = np.clip(u, 0.0, 1.0)
    return u ** 3 * (u * (6 * u - 15) + 10)


@pytest.mark.parametrize("ego_x", [175.0, 100.0])
def test_a_lane_change_ends_before_the_ending_lane_does_and_a_delayed_one_drives_on_first(ego_x):
    """The ego's lane A ends at x = 200; the ego at 12 m/s. Near the end (x = 175) a transition of max(20 m, 4 s x
    12 m/s) = 48 m would put its box beside A's end: it ends where the front bumper reaches x = 200 instead, and a
    delayed lane change (24 m on first) has no room; farther back (x = 100) both are offered, the delayed one on A
    for 24 m and then 48 m of transition. In between, the offset from M is the quintic smootherstep's."""
    from cosim.planning.lanechange import delay_m

    driver = _driver({}, _merge_road(), ("A", "M", "M2"), lane_change=True)
    driver.plan(_obs([ego_x, 0.0, 0.0, 12.0]))
    c = driver.last_context
    rear_axle = ego_x - GEOMETRY.rear_axle_to_center
    room = 200.0 - rear_axle - (GEOMETRY.rear_axle_to_center + GEOMETRY.length / 2)
    expected = [(0.0, min(48.0, room))] if ego_x > 150 else [(0.0, 48.0), (24.0, 48.0)]
    assert delay_m(12.0) == 24.0 and len(c.paths) == 3 + len(expected)
    for path, (delay, length) in zip(c.paths[3:], expected, strict=True):
        x, y = path.points[:, 0], path.points[:, 1]
        start = rear_axle + delay
        np.testing.assert_allclose(y, 3.5 - 3.5 * (1.0 - _smootherstep((x - start) / length)), atol=1e-9)
        assert x.max() > 200.0 and (y[x >= start + length] == 3.5).all()  # in M once the transition is done


@pytest.mark.parametrize("lane_change", [True, False])
def test_with_lane_changes_the_front_bumper_stops_short_of_the_ending_lanes_end(lane_change):
    """The ego at 5 m/s on lane A, 20 m before its end (x = 200), nobody about. PDM stands a leader at the path's
    end with half the ego's length as rear length, and the gap runs from the rear axle: over 8 s its unrolling
    along A stops with the front bumper rear_axle_to_center - s0 past the end (PDM-Closed keeps that, for parity).
    With lane changes, where the ego may have to wait at an acceleration lane's end for a gap, the front bumper
    stops s0 (1 m) short of it, on the road; in AdaptiveDriver's coupled rollout too (a car far behind in M makes
    the world reactive)."""
    s0, to_front = PDMParams().s0, GEOMETRY.rear_axle_to_center + GEOMETRY.length / 2
    expected = 200.0 - s0 if lane_change else 200.0 - s0 + GEOMETRY.rear_axle_to_center
    obs = _obs([180.0, 0.0, 0.0, 5.0], [("car", 20.0, 3.5, 0.0, 5.0, 4.5, 1.8)])
    pdm = PDMClosedPlanner(PlannerInit(_merge_road(), ("A", "M", "M2"), None, DT), GEOMETRY,
                           PDMParams(lane_change=lane_change))
    pdm.plan(obs)
    c = pdm.last_context
    progress, _ = unroll(c.paths, c.path_of, c.v0, c.s_start, c.v_start, c.forecast, GEOMETRY, 80, pdm.params,
                         c.ego_lateral)
    along_a = c.path_of == 0
    front = progress[along_a, -1] + to_front  # IDM closes on s0 from above: the slowest target is still creeping
    assert (front <= expected + 1e-6).all() and (front[1:] >= expected - 0.1).all() and front[0] >= expected - 0.3
    if lane_change:
        driver = _driver({"car": (5.0, 2.0, 1.5, 1.0, 2.0)}, _merge_road(), ("A", "M", "M2"), lane_change=True)
        driver.plan(obs)
        _, roll = driver.last_rollout
        assert (roll.ego_progress[driver.last_context.path_of == 0, -1] + to_front <= 200.0 - 0.95).all()


def test_a_delayed_lane_change_lets_a_car_beside_the_ego_pass_and_moves_in_behind_it():
    """The ego on the ending lane at 12 m/s, a car beside it in the target lane keeping 12 m/s (its v0): every lane
    change that starts now enters beside it (scored 0), the slower delayed ones move in behind it, and one of them
    is chosen (staying is worth less as the lane's end nears)."""
    driver = _driver({"car": (12.0, 2.0, 1.5, 1.0, 2.0)}, _merge_road(), ("A", "M", "M2"), lane_change=True)
    driver.plan(_obs([100.0, 0.0, 0.0, 12.0], [("car", 100.0, 3.5, 0.0, 12.0, 4.5, 1.8)]))
    c, scores = driver.last_context, driver.last_scores
    _, roll = driver.last_rollout
    now, delayed = np.flatnonzero(c.path_of == 3), np.flatnonzero(c.path_of == 4)
    assert (scores[now] == 0).all() and int(np.argmax(scores)) in delayed
    best = int(np.argmax(scores))
    rear_axle = c.paths[4].interpolate(roll.ego_progress[best, 40])[0]
    assert rear_axle + GEOMETRY.rear_axle_to_center + GEOMETRY.length / 2 < roll.agent_s[best, 0, 40] - 2.25


def test_a_delayed_lane_change_is_only_the_fallback_for_one_that_starts_now():
    """The same ending lane with nobody about: lane changes that start now score above 0, so every delayed one is
    scored 0 (offered side by side, the delayed ones score higher here: the tracker follows a straight start more
    comfortably, and the ego would put the lane change off step after step). Where the route needs no lane change
    (an overtake) none is delayed."""
    driver = _driver({}, _merge_road(), ("A", "M", "M2"), lane_change=True)
    driver.plan(_obs([100.0, 0.0, 0.0, 12.0]))
    c, scores = driver.last_context, driver.last_scores
    now, delayed = c.path_of == 3, c.path_of == 4
    assert delayed.sum() == 5 and scores[now].max() > 0 and (scores[delayed] == 0).all()
    unruled = _driver({}, _merge_road(), ("A", "M", "M2"), lane_change=True)
    unruled._delayed_as_fallback = lambda scores, path_of: scores  # without the rule
    unruled.plan(_obs([100.0, 0.0, 0.0, 12.0]))
    assert unruled.last_scores[delayed].max() > unruled.last_scores[now].max()
    overtake = _driver({}, lane_change=True)  # two lanes that both go on: the route needs no lane change
    overtake.plan(_obs([100.0, 0.0, 0.0, 12.0]))
    assert len(overtake.last_context.paths) == 4  # three along the ego's lane, one lane change that starts now


@pytest.mark.parametrize("car_y, followed", [(3.2, True), (4.2, False)])
def test_a_car_of_the_next_lane_that_the_straddling_egos_box_overlaps_is_followed(car_y, followed):
    """Lane changes on, two 3.2-m lanes: the ego's rear axle 1.5 m left of its lane's centre (its box, 2.3 m wide,
    reaches 0.85 m into the left lane), a car standing 30 m ahead in the left lane. Centred in that lane (its box
    from y = 2.3) it overlaps the ego's strip (up to y = 2.65): every proposal along the ego's lane stops behind it,
    in PDM's unrolling behind the forecast and in the reactive world's coupled one. A metre farther left (from
    y = 3.3) it does not, and they drive past it, as PDM-Closed's corridors alone have them do."""
    car = ("car", 130.0, car_y, 0.0, 0.0, 4.5, 1.8)
    front = GEOMETRY.length / 2 + GEOMETRY.rear_axle_to_center
    rear_axle_y = 1.5
    ego = [100.0 + GEOMETRY.rear_axle_to_center, rear_axle_y, 0.0, 8.0]
    init = PlannerInit(straight_road(2, 1000.0, speed=15.0), ("L0",), None, DT)
    pdm = PDMClosedPlanner(init, GEOMETRY, PDMParams(lane_change=True))
    pdm.plan(_obs(ego, [car]))
    c = pdm.last_context
    progress, _ = unroll(c.paths, c.path_of, c.v0, c.s_start, c.v_start, c.forecast, GEOMETRY, 80, pdm.params,
                         c.ego_lateral)
    driver = _driver({"car": (0.01, 2.0, 1.5, 1.0, 2.0)}, lane_change=True)  # v0 0.01 m/s: it stays
    driver.plan(_obs(ego, [car]))
    staying = np.flatnonzero(c.path_of < 3)
    # the lane's centre and PDM's offsets 1 m right and left of it; the lane change starts where the ego is
    assert c.ego_lateral[:3] == pytest.approx([1.5, 2.5, 0.5]) and np.isnan(c.ego_lateral[3:]).all()
    for ends in (progress[staying, -1], driver.last_rollout[1].ego_progress[staying, -1]):
        assert ((ends + front < 130.0 - 2.25) == followed).all()


def test_a_cut_in_needs_the_margin_and_the_closing_speeds_time_to_collision():
    """By hand: 1.5 m at equal speeds (the metre the tracked ego trails its ideal path, and half a metre more), and
    0.95 s (nuPlan's time-to-collision bound) of a faster vehicle's closing speed on top; a slower vehicle needs only
    the margin."""
    from cosim.planning.world import CUT_IN_MARGIN_M, CUT_IN_TTC_S, cut_in_unsafe

    assert (CUT_IN_MARGIN_M, CUT_IN_TTC_S) == (1.5, 0.95)
    for gap, closing, unsafe in ((1.4, 0.0, True), (1.6, 0.0, False), (1.6, -5.0, False), (4.3, 3.0, True),
                                 (4.4, 3.0, False), (0.0, -2.0, True)):
        assert cut_in_unsafe(gap, closing, CUT_IN_MARGIN_M, CUT_IN_TTC_S) == unsafe, (gap, closing)


def test_sweep_configs_choose_worlds_and_keep_the_keys_of_older_jobs(tmp_path):
    import hashlib

    from cosim.sweep.config import load_config

    folder = STYLES / "PIT" / "PIT-merge-00"
    (tmp_path / "fits.json").write_text(json.dumps({"level": "city", "params": {"PIT": {
        "v0": 12.0, "s0": 2.5, "T": 0.7, "a": 1.4, "b": 2.2}}}))
    config = tmp_path / "sweep.toml"
    config.write_text(f'scenarios = ["{folder}"]\nplanners = ["pdm-closed", "adaptive-driver"]\n'
                      'worlds = ["truth", "city-oracle"]\nfits = "fits.json"\nparams = ["truth"]\n')
    jobs = load_config(config).jobs()
    worlds = sorted((job.config.planner, job.config.world) for job in jobs)
    assert worlds == [("adaptive-driver", "city-oracle"), ("adaptive-driver", "truth"), ("pdm-closed", "")]
    oracle = next(job for job in jobs if job.config.world == "city-oracle")
    assert oracle.config.fits == str(tmp_path / "fits.json") and str(tmp_path / "fits.json") in dict(oracle.inputs)
    plain = next(job for job in jobs if job.config.planner == "pdm-closed")
    before = {"planner": "pdm-closed", "agents": "idm", "params": "truth", "seed": 0, "corrected_metrics": False,
              "overrides": [], "override_mode": "absolute"}  # a job's config as stores wrote it before worlds
    doc = json.dumps({"scenario": folder.name, "config": before, "inputs": [digest for _, digest in plain.inputs]},
                     sort_keys=True)
    assert plain.key == hashlib.sha256(doc.encode()).hexdigest()[:20]  # no path in it (schema 3)
    assert oracle.key == load_config(config).jobs()[jobs.index(oracle)].key


def test_the_run_keeps_the_worlds_prediction_where_the_agents_were(tmp_path):
    """history.world holds, per step, the chosen world's prediction of the agents it rolled out: at +0 s it is
    where the agent was at that step (snapped to its lane), and it survives save / load."""
    from cosim.core.history import SimulationHistory

    _, history = _closed_loop(STYLES / "BOS" / "BOS-cutin-00",
                              RunConfig(planner="adaptive-driver", agents="idm", params="truth", world="truth"))
    assert history.world is not None and history.world.shape[1:] == (len(history.agent_ids), 9, 3)
    k = 60
    rows = np.flatnonzero(np.isfinite(history.world[k, :, 0, 0]))
    assert len(rows) > 0
    # the plan of step k was made on the observation of step k (the runner's step k + 1 is its result)
    gap = np.hypot(*(history.world[k, rows, 0, :2] - history.agent_states[rows, k, :2]).T)
    assert gap.max() < 0.5
    history.save(tmp_path / "h.npz")
    assert np.array_equal(SimulationHistory.load(tmp_path / "h.npz").world, history.world, equal_nan=True)


def _log_observation(scenario, step: int) -> Observation:
    """The observation a planner gets at ``step`` of a log, built from the log itself."""
    ego, agents = scenario.ego, scenario.agents
    speed = np.hypot(agents.vx, agents.vy)
    ego_speed = np.hypot(ego.vx[0], ego.vy[0])
    history = np.column_stack([ego.x[0], ego.y[0], ego.yaw[0], ego_speed])[max(0, step - 20):step + 1]
    present = np.flatnonzero(agents.valid[:, step])
    window = slice(step - 19, step + 1)
    past = np.stack([agents.x[present, window], agents.y[present, window], agents.yaw[present, window],
                     speed[present, window]], axis=-1)
    valid = agents.valid[present, window]
    past[~valid] = np.nan
    return Observation(step, step * scenario.dt, history, tuple(agents.ids[i] for i in present),
                       tuple(agents.types[i] for i in present), past[:, -1], np.column_stack(
                           [agents.length[present], agents.width[present]]), {}, past, valid)


@pytest.mark.parametrize("leaders", [False, True])
def test_the_planners_sample_of_a_log_is_the_logs_own_sample(leaders):
    """What a net world feeds BehaviorNet from the planner's observation equals the sample training read from the
    log at that anchor (with and without the leader channels), so a model sees in the planner what it learnt on."""
    from cosim.learning.graph import scene_nodes
    from cosim.learning.samples import SampleSettings, scenario_samples

    scenario = load(STYLES / "PIT" / "PIT-merge-00")
    settings = SampleSettings(leaders=leaders)
    nodes = scene_nodes(scenario.lane_graph)
    size = np.array([[float(scenario.ego.length[0]), float(scenario.ego.width[0])]])
    logged = {s.time: s for s in scenario_samples(scenario, settings, nodes)}
    for step in (30, 60):
        mine = net_world.observation_sample(_log_observation(scenario, step), nodes, settings, size, scenario.id,
                                            scenario.city)
        theirs = logged[round(step * scenario.dt, 6)]
        assert mine.actor_ids == theirs.actor_ids and len(mine.actor_ids) > 5
        assert mine.actor_hist.shape[2] == (6 if leaders else 3)
        for name in ("actor_hist", "actor_ctr", "actor_attr", "lane_ctr", "lane_vec", "lane_edges"):
            assert np.allclose(getattr(mine, name), getattr(theirs, name), atol=1e-5), name
        if leaders:
            assert mine.actor_hist[:, :, 5].any()


def test_behaviornet_worlds_refresh_every_second_and_the_ensemble_weighs_the_top_clusters(monkeypatch):
    import cosim.learning.world as net_world

    scenario = load(STYLES / "ROM" / "ROM-cutin-00")
    calls = []
    real = net_world.predict_samples
    monkeypatch.setattr(net_world, "predict_samples", lambda model, samples: calls.append(1) or real(model, samples))
    source = make_world(WorldOptions("ensemble", model="shipped:log", top_k=3), scenario)
    for step in (20, 25, 29, 30, 35, 40):
        worlds = source.worlds(_log_observation(scenario, step))
    assert len(calls) == 3  # at 2.0 s, 3.0 s and 4.0 s
    weights = [w for w, _ in worlds]
    assert len(weights) == 3 and sum(weights) == pytest.approx(1.0) and weights == sorted(weights, reverse=True)
    centroids = {tuple(np.round(c, 6)) for c in source.model.space.params}
    assert all(tuple(np.round(world.default, 6)) in centroids for _, world in worlds)
    agent_world = make_world(WorldOptions("agent-net", model="shipped:agent"), scenario)
    [(_, params)] = agent_world.worlds(_log_observation(scenario, 20))
    obs = _log_observation(scenario, 20)
    assert set(params.per_agent) <= set(obs.agent_ids) and len(params.per_agent) > 0
    lo, hi = agent_world.model.space.ranges[:, 0], agent_world.model.space.ranges[:, 1]
    rows = np.stack(list(params.per_agent.values()))
    assert (rows >= lo - 1e-3).all() and (rows <= hi + 1e-3).all()  # inside the fitting grid's ranges


def test_an_agent_off_its_lane_centre_keeps_its_offset_and_the_ego_brakes_for_it():
    """A slower car 1.45 m off its lane's centre towards the ego's lane (its box reaches 0.5 m into the ego's path;
    still matched to its own lane, 1.55 m from the ego's): SUMO keeps a vehicle's lateral position until it
    changes lanes, so the world keeps it there (y = 1.45 on every step, not its centerline's 0) and the chosen
    plan stays behind it (the car drives at its v0 of 8 m/s: free road, constant speed)."""
    graph = straight_road(2, 1000.0, width=3.0, speed=15.0)
    driver = _driver({"car": (8.0, 2.0, 1.2, 1.5, 2.0)}, graph, ("L1",))
    plan = driver.plan(_obs([100.0, 3.0, 0.0, 15.0], [("car", 114.0, 1.45, 0.0, 8.0, 4.5, 1.8)]))
    reactive, roll = driver.last_rollout
    _, y, _ = agent_poses(reactive, roll)
    assert np.allclose(y, 1.45, atol=1e-9)
    time = np.arange(len(plan.states)) * plan.dt
    car_rear = 114.0 + 8.0 * time - 4.5 / 2
    ego_front = plan.states[:, 0] + GEOMETRY.length / 2
    assert (ego_front < car_rear).all(), float((ego_front - car_rear).max())


def test_an_agent_does_not_brake_for_an_ego_crossing_its_lane():
    """The ego stands across a crossing lane (its front bumper 0.4 m from that lane's centerline, heading 90 degrees
    off it): SUMO puts the ego on its own lane, so the crossing car does not see it as a leader and drives on
    (SUMO's car 2677 did so on USA_Lanker-2_8_T-1 and the ego hit it); the world keeps it at its 8 m/s, its v0."""
    from cosim.core import Lane, LaneGraph

    graph = LaneGraph((Lane("H", np.array([[-100.0, 0.0], [100.0, 0.0]]), 3.2, 15.0),
                       Lane("V", np.array([[20.0, -100.0], [20.0, 100.0]]), 3.2, 15.0)))
    ego_x = 20.0 - 0.4 - GEOMETRY.length / 2
    driver = _driver({"car": (8.0, 2.0, 1.2, 1.5, 2.0)}, graph, ("H",))
    driver.plan(_obs([ego_x, 0.0, 0.0, 0.0], [("car", 20.0, -12.0, math.pi / 2, 8.0, 4.5, 1.8)]))
    _, roll = driver.last_rollout
    assert np.allclose(roll.agent_v, 8.0, atol=1e-9)


def _brute_projection(qx, qy, points, margin):
    """Every point's nearest segment of the polyline by a full scan (the first where several are nearest): arc,
    signed lateral offset (left positive), segment heading; NaN beyond ``margin``."""
    start, seg = points[:-1], np.diff(points, axis=0)
    arc0 = np.r_[0.0, np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))][:-1]
    rel = np.stack([qx, qy], axis=1)[:, None] - start[None]  # (Q, S, 2)
    t = np.clip((rel * seg[None]).sum(axis=2) / (seg ** 2).sum(axis=1), 0.0, 1.0)
    d2 = ((rel - t[..., None] * seg[None]) ** 2).sum(axis=2)
    s = np.argmin(d2, axis=1)
    rows = np.arange(len(qx))
    cross = seg[s, 0] * rel[rows, s, 1] - seg[s, 1] * rel[rows, s, 0]
    out = (arc0[s] + t[rows, s] * np.hypot(seg[s, 0], seg[s, 1]), np.copysign(np.sqrt(d2[rows, s]), cross),
           np.arctan2(seg[s, 1], seg[s, 0]))
    far = d2[rows, s] >= margin ** 2
    return tuple(np.where(far, np.nan, x) for x in out)


def test_the_worlds_projection_finds_the_first_nearest_segment_as_a_full_scan_does():
    """The rollout's geometry tables project runs of points on polylines, each search starting from the previous
    point's segment: on a hairpin whose two legs are 2 m apart (a point midway is as near to both: the first leg
    is taken, though the point before it was nearest the second leg) and on random wiggly polylines, arc, lateral
    offset and heading equal a full scan's."""
    hairpin = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 2.0], [0.0, 2.0]])
    rng = np.random.default_rng(3)
    wiggly = [np.cumsum(np.c_[rng.uniform(0.5, 3.0, 60), rng.normal(0.0, 1.5, 60)], axis=0) for _ in range(3)]
    lines = [hairpin, *wiggly]
    qx = np.r_[5.0, 5.0, 5.0, 12.0, 40.0, rng.uniform(-5.0, 120.0, 400)]
    qy = np.r_[1.9, 1.0, 0.2, 1.0, 40.0, rng.uniform(-20.0, 60.0, 400)]
    order = np.r_[np.arange(5), 5 + np.argsort(qx[5:])]  # runs along x, as the tables' queries come
    qx, qy = qx[order], qy[order]
    first = np.r_[0, np.cumsum([len(line) for line in lines])]
    arcs = [np.r_[0.0, np.cumsum(np.hypot(*np.diff(line, axis=0).T))] for line in lines]
    stacked = np.concatenate(lines)
    arc, lat, head = world_module._project(qx, qy, stacked[:, 0].copy(), stacked[:, 1].copy(), np.concatenate(arcs),
                                           first.astype(np.int64), 15.0)
    for p, line in enumerate(lines):
        expected = _brute_projection(qx, qy, line, 15.0)
        for got, want in zip((arc[p], lat[p], head[p]), expected, strict=True):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    assert (arc[0, 1], lat[0, 1], head[0, 1]) == (5.0, 1.0, 0.0)  # midway in the hairpin: its first leg, left
    assert np.isnan(arc[0, 4])  # farther than the margin from the hairpin


def test_an_agent_near_its_lanes_end_drives_on_into_the_next_lane():
    """A path reaches well past the end of the agent's first lane wherever on it the agent is (a car 10 m before
    the end of a 500-m lane drives on at its speed, it does not stop at the lane's end)."""
    from cosim.core import Lane, LaneGraph

    graph = LaneGraph((Lane("A", np.array([[0.0, 0.0], [500.0, 0.0]]), 3.5, 15.0, successors=("B",)),
                       Lane("B", np.array([[500.0, 0.0], [1000.0, 0.0]]), 3.5, 15.0, predecessors=("A",)),
                       Lane("E", np.array([[0.0, 20.0], [1000.0, 20.0]]), 3.5, 15.0)))
    driver = _driver({"car": (12.0, 2.0, 1.2, 1.5, 2.0)}, graph, ("E",))
    driver.plan(_obs([480.0, 20.0, 0.0, 5.0], [("car", 490.0, 0.0, 0.0, 12.0, 4.5, 1.8)]))
    reactive, roll = driver.last_rollout
    x, _, _ = agent_poses(reactive, roll)
    assert x[0, 0, 40] == pytest.approx(490.0 + 12.0 * 4.0, abs=0.5)  # free road at its desired speed


def test_a_net_worlds_prediction_runs_on_one_torch_thread_and_restores_the_count(monkeypatch):
    """Runs are parallel by processes: BehaviorNet's one-scene prediction inside the planner takes one torch thread
    (torch's default, a thread per core in every process, made a run 14 times slower with two workers and a second
    job on 2 cores), and the process's own setting is back afterwards."""
    seen = []
    real = net_world.predict_samples

    def recording(model, samples):
        seen.append(torch.get_num_threads())
        return real(model, samples)

    monkeypatch.setattr(net_world, "predict_samples", recording)
    scenario = load(STYLES / "PIT" / "PIT-merge-00")
    e = scenario.ego
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        world = make_world(WorldOptions("log-net", model="shipped:log"), scenario)
        [(weight, params)] = world.worlds(_obs([float(e.x[0, 0]), float(e.y[0, 0]), float(e.yaw[0, 0]), 10.0]))
        assert seen == [1] and torch.get_num_threads() == 2
        assert weight == 1.0 and np.isfinite(params.default).all()
    finally:
        torch.set_num_threads(before)
