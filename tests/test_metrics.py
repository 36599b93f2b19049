"""nuPlan's closed-loop metrics on hand-built histories; every expected value is worked out by hand here."""

import math

import numpy as np
import pytest
from builders import DT, curved_road, straight_road

from cosim.core import RunConfig, RunResult, Scenario, Tracks
from cosim.core.history import SimulationHistory
from cosim.metrics import MetricOptions, compute_metrics, evaluate, scenario_score
from cosim.metrics.closed_loop import COMFORT_BOUNDS, comfort_score, comfort_signals

L, W = 5.0, 2.0  # ego box
STEPS = 100


def _tracks(ids, kinds, rows, length, width, valid=None):
    n = len(rows)
    arr = np.array(rows, dtype=float).reshape(n, STEPS, 4) if n else np.zeros((0, STEPS, 4))
    x, y, yaw, v = (arr[..., k] for k in range(4))
    valid = np.ones((n, STEPS), dtype=bool) if valid is None else np.asarray(valid)
    return Tracks(tuple(ids), tuple(kinds), np.full(n, length, dtype=float) if np.isscalar(length) else
                  np.asarray(length, dtype=float), np.full(n, width, dtype=float), x, y, yaw, v * np.cos(yaw),
                  v * np.sin(yaw), valid)


def straight(x0, speed, y=0.0, accel=0.0):
    """(STEPS, 4) states along +x from x0 with constant acceleration (speed never below 0)."""
    t = np.arange(STEPS) * DT
    v = np.maximum(speed + accel * t, 0.0)
    x = x0 + np.concatenate([[0.0], np.cumsum(v[1:] * DT)])
    return np.column_stack([x, np.full(STEPS, y), np.zeros(STEPS), v])


def score(ego, agents=(), expert=None, graph=None, options=None):
    """Metrics of a history whose ego did ``ego`` while the log (expert) did ``expert`` (default: the same)."""
    expert = ego if expert is None else expert
    ids = [a[0] for a in agents]
    kinds = [a[1] for a in agents]
    rows = [a[2] for a in agents]
    present = np.array([a[3] if len(a) > 3 else np.ones(STEPS, bool) for a in agents], dtype=bool).reshape(
        len(agents), STEPS)
    agent_tracks = _tracks(ids, kinds, rows, 4.0, 2.0, valid=present)
    scenario = Scenario("m", "test", "TEST", "hand", DT, graph or straight_road(2, 600.0, width=3.2, speed=15.0),
                        _tracks(["ego"], ["vehicle"], [expert], L, W), agent_tracks)
    states = np.array(rows, dtype=float).reshape(len(agents), STEPS, 4)
    states[~present] = np.nan
    history = SimulationHistory(DT, np.asarray(ego, dtype=float), tuple(ids), states, present,
                                np.zeros((STEPS - 1, 1, 4), np.float32), {})
    return compute_metrics(scenario, history, "idm", options or MetricOptions())


# --------------------------------------------------------------------------------------------------- collisions
def test_clean_drive_scores_one():
    m = score(straight(50.0, 10.0))
    assert m["score"] == 1.0 and all(m[k] == 1.0 for k in m if k != "details")


def test_stopped_ego_rear_ended_is_not_at_fault():
    ego = straight(100.0, 0.0)
    # agent 10 m behind (centre distance), closing at 5 m/s: contact once the gap of 10 - 4.5 m is closed
    m = score(ego, [("a", "vehicle", straight(90.0, 5.0))])
    (c,) = m["details"]["collisions"]
    assert c["type"] == "STOPPED_EGO" and not c["at_fault"]
    assert c["step"] == math.ceil(5.5 / 0.5)  # 0.5 m per step
    assert m["no_ego_at_fault_collisions"] == 1.0


def test_moving_ego_hit_from_behind_is_active_rear():
    m = score(straight(100.0, 2.0), [("a", "vehicle", straight(88.0, 8.0))])
    (c,) = m["details"]["collisions"]
    assert c["type"] == "ACTIVE_REAR" and not c["at_fault"] and m["no_ego_at_fault_collisions"] == 1.0


def test_front_collision_is_at_fault():
    m = score(straight(50.0, 10.0), [("a", "vehicle", straight(70.0, 2.0))])
    (c,) = m["details"]["collisions"]
    assert c["type"] == "ACTIVE_FRONT" and c["at_fault"]
    assert m["no_ego_at_fault_collisions"] == 0.0 and m["score"] == 0.0
    # gap 20 - 4.5 = 15.5 m closed at 8 m/s: first contact at 15.5 / 0.8 = 19.4 -> step 20; counted once
    assert c["step"] == 20


def _side_swipe(ego_y):
    """An agent alongside the ego drifts sideways into it (a lateral contact)."""
    agent = straight(50.0, 10.0, y=ego_y + 3.0)
    agent[:, 1] -= np.clip(np.arange(STEPS) - 10, 0, None) * 0.05  # 0.5 m/s towards the ego after 1 s
    return score(straight(50.0, 10.0, y=ego_y), [("a", "vehicle", agent)])


def test_lateral_collision_at_fault_only_while_straddling_lanes():
    inside = _side_swipe(0.0)  # ego centred in L0: all corners in one lane
    (c,) = inside["details"]["collisions"]
    assert c["type"] == "ACTIVE_LATERAL" and not c["at_fault"] and inside["no_ego_at_fault_collisions"] == 1.0
    straddling = _side_swipe(1.6)  # ego on the L0/L1 line
    (c,) = straddling["details"]["collisions"]
    assert c["type"] == "ACTIVE_LATERAL" and c["at_fault"] and straddling["no_ego_at_fault_collisions"] == 0.0


def test_static_objects_one_halves_two_zero():
    one = score(straight(50.0, 10.0), [("cone", "static", straight(80.0, 0.0))])
    assert [c["type"] for c in one["details"]["collisions"]] == ["STOPPED_TRACK"]
    assert one["no_ego_at_fault_collisions"] == 0.5
    two = score(straight(50.0, 10.0), [("c1", "static", straight(80.0, 0.0)), ("c2", "static", straight(100.0, 0.0))])
    assert len(two["details"]["collisions"]) == 2 and two["no_ego_at_fault_collisions"] == 0.0


def test_vulnerable_road_user_collision_zeroes():
    m = score(straight(50.0, 10.0), [("p", "pedestrian", straight(75.0, 1.0))])
    assert m["details"]["collisions"][0]["at_fault"] and m["no_ego_at_fault_collisions"] == 0.0


# --------------------------------------------------------------------------------------------------- map metrics
@pytest.mark.parametrize(("outside", "expected"), [(0.29, 1.0), (0.31, 0.0)])
def test_drivable_area_threshold(outside, expected):
    # the road's right edge is y = -1.6; the ego's right corners stick out by `outside`
    y = -1.6 - outside + W / 2
    assert score(straight(50.0, 5.0, y=y))["drivable_area_compliance"] == expected


@pytest.mark.parametrize(("backwards", "expected"), [(1.9, 1.0), (2.1, 0.5), (5.9, 0.5), (6.1, 0.0)])
def test_driving_direction_thresholds(backwards, expected):
    ego = straight(200.0, 0.0)
    ego[30:40, 0] = 200.0 - backwards * np.arange(1, 11) / 10  # backwards within 1 s, then stand still
    ego[40:, 0] = 200.0 - backwards
    m = score(ego, expert=straight(200.0, 0.0))
    assert m["details"]["worst_backwards_m"] == pytest.approx(backwards, abs=1e-6)
    assert m["driving_direction_compliance"] == expected


@pytest.mark.parametrize(("ego_m", "expert_m", "ratio"), [
    (50.0, 100.0, 0.5), (150.0, 100.0, 1.0), (0.5, 1.0, 1.0),  # floor: max(0.5, 2) / max(1, 2)
    (10.0, 100.0, 0.1), (25.0, 100.0, 0.25), (-3.0, 100.0, 0.0), (-1.5, 100.0, 2.0 / 100.0)])
def test_progress_ratio_and_making_progress(ego_m, expert_m, ratio):
    ego = straight(100.0, 0.0)
    ego[:, 0] += np.linspace(0.0, ego_m, STEPS)
    expert = straight(100.0, 0.0)
    expert[:, 0] += np.linspace(0.0, expert_m, STEPS)
    m = score(ego, expert=expert)
    assert m["ego_progress_along_expert_route"] == pytest.approx(ratio, abs=1e-6)
    assert m["ego_is_making_progress"] == (1.0 if ratio >= 0.2 else 0.0)


def test_progress_across_roadblocks_through_a_connector():
    """Expert drives A0 -> C0 -> R0 (curve); the ego stops at the end of the connector."""
    graph = curved_road()
    expert_path = np.vstack([np.column_stack([np.linspace(-60.0, 0.0, 61), np.full(61, -100.0)]),
                             np.column_stack([100 * np.cos(a := np.linspace(-np.pi / 2, -np.pi / 4, 40)[1:]),
                                              100 * np.sin(a)])])
    expert = np.column_stack([expert_path[:STEPS], np.zeros((STEPS, 2))])
    expert[:, 2] = np.arctan2(np.gradient(expert[:, 1]), np.gradient(expert[:, 0]))
    ego = expert.copy()
    ego[60:] = ego[59]  # stops at (-1, -100), 59 m after the start
    m = score(ego, expert=expert, graph=graph)
    expert_len = 55.0 + 5.0 + 100 * np.pi / 4  # rest of A0, the connector, a quarter of the way round R0's arc
    assert m["details"]["ego_progress_m"] == pytest.approx(59.0, abs=0.05)
    assert m["details"]["expert_progress_m"] == pytest.approx(expert_len, rel=0.01)
    assert m["ego_progress_along_expert_route"] == pytest.approx(59.0 / expert_len, rel=0.01)


@pytest.mark.parametrize(("gap", "ok"), [(9.3, 1.0), (8.7, 0.0)])
def test_time_to_collision_bound(gap, ok):
    """A stopped car `gap` metres ahead of the ego's bumper at 10 m/s, seen for one sample only."""
    present = np.zeros(STEPS, bool)
    present[0] = True
    obstacle = straight(50.0 + L / 2 + gap + 2.0, 0.0)
    m = score(straight(50.0, 10.0), [("car", "vehicle", obstacle, present)])
    # contact after gap / 10 s; the first 0.1-s look-ahead at or past it: 1.0 s (pass) or 0.9 s (fail)
    assert m["details"]["min_ttc_s"] == pytest.approx(1.0 if ok else 0.9)
    assert m["time_to_collision_within_bound"] == ok
    assert m["details"]["collisions"] == []


def test_speed_limit_integral():
    ego = straight(20.0, 15.0)
    ego[20:70, 3] = 17.0  # 2 m/s over the 15 m/s limit for 50 samples
    ego[:, 0] = 20.0 + np.concatenate([[0.0], np.cumsum(ego[1:, 3] * DT)])
    m = score(ego)
    expected = 1.0 - (2.0 * 50 * DT) / (2.23 * (STEPS - 1) * DT)
    assert m["speed_limit_compliance"] == pytest.approx(expected, abs=1e-6)


# --------------------------------------------------------------------------------------------------- comfort
@pytest.mark.parametrize("name", sorted(COMFORT_BOUNDS))
def test_every_comfort_bound_from_both_sides(name):
    lo, hi = COMFORT_BOUNDS[name]
    base = {k: np.zeros(50) for k in COMFORT_BOUNDS}
    for value, ok in ((hi - 0.01, True), (hi + 0.01, False), (lo + 0.01, True), (lo - 0.01, False), (hi, False)):
        signals = dict(base, **{name: np.full(50, value)})
        assert comfort_score(signals)[0] == (1.0 if ok else 0.0), (name, value)


@pytest.mark.parametrize(("accel", "ok"), [(2.3, True), (2.5, False), (-4.0, True), (-4.1, False)])
def test_constant_acceleration_against_lon_bounds(accel, ok):
    start = 20.0 if accel < 0 else 0.0
    ego = straight(50.0, start, accel=accel)
    ego = ego[: 40]  # before a braking ego would stop
    sig = comfort_signals(ego, L, DT, 0.0, MetricOptions())
    assert sig["lon_acceleration"][5:-5] == pytest.approx(accel, abs=1e-6)
    assert (comfort_score(sig)[0] == 1.0) == ok


def _circle(speed, yaw_rate, steps=STEPS):
    t = np.arange(steps) * DT
    yaw = yaw_rate * t
    r = speed / yaw_rate
    return np.column_stack([r * np.sin(yaw), r * (1 - np.cos(yaw)), yaw, np.full(steps, speed)])


@pytest.mark.parametrize(("rate", "ok"), [(0.9, True), (1.0, False)])
def test_yaw_rate_bound(rate, ok):
    sig = comfort_signals(_circle(3.0, rate), L, DT, 0.0, MetricOptions())
    assert sig["yaw_rate"] == pytest.approx(rate, abs=1e-6)
    assert ("yaw_rate" not in comfort_score(sig)[1]) == ok


@pytest.mark.parametrize(("alpha", "ok"), [(1.8, True), (2.0, False)])
def test_yaw_acceleration_bound(alpha, ok):
    t = np.arange(12) * DT
    yaw = 0.5 * alpha * t ** 2  # yaw rate ramps to alpha * 1.1 s, below 0.95 only for the first part
    ego = np.column_stack([t, np.zeros(12), yaw, np.full(12, 1.0)])
    sig = comfort_signals(ego, L, DT, 0.0, MetricOptions())
    assert sig["yaw_acceleration"] == pytest.approx(alpha, abs=1e-6)
    assert ("yaw_acceleration" not in comfort_score(sig)[1]) == ok


def test_lateral_acceleration_quirk_and_corrected():
    ego = _circle(10.0, 0.6)  # v * omega = 6 m/s^2 > 4.89
    quirk = comfort_signals(ego, L, DT, 0.0, MetricOptions(nuplan_quirks=True))
    fixed = comfort_signals(ego, L, DT, 0.0, MetricOptions(nuplan_quirks=False))
    assert np.all(quirk["lat_acceleration"] == 0.0)
    assert fixed["lat_acceleration"][5:-5] == pytest.approx(6.0, abs=1e-6)
    assert "lat_acceleration" in comfort_score(fixed)[1] and "lat_acceleration" not in comfort_score(quirk)[1]


def test_progress_floor_quirk_and_corrected():
    ego, expert = straight(100.0, 0.0), straight(100.0, 0.0)
    ego[:, 0] += np.linspace(0.0, 0.5, STEPS)
    expert[:, 0] += np.linspace(0.0, 1.5, STEPS)
    assert score(ego, expert=expert)["ego_progress_along_expert_route"] == pytest.approx(1.0)  # max(.5,2)/max(1.5,2)
    fixed = score(ego, expert=expert, options=MetricOptions(nuplan_quirks=False))
    assert fixed["ego_progress_along_expert_route"] == pytest.approx(0.5 / 1.5, abs=1e-6)


# --------------------------------------------------------------------------------------------------- aggregation
def test_scenario_score_arithmetic():
    values = {"no_ego_at_fault_collisions": 0.5, "drivable_area_compliance": 1.0, "driving_direction_compliance": 0.5,
              "ego_is_making_progress": 1.0, "ego_progress_along_expert_route": 0.8,
              "time_to_collision_within_bound": 0.0, "speed_limit_compliance": 0.9, "ego_is_comfortable": 1.0}
    assert scenario_score(values) == pytest.approx(0.25 * (5 * 0.8 + 0 + 4 * 0.9 + 2 * 1.0) / 16)


def test_evaluate_groups_and_final_mean():
    def result(kind, city, s):
        metrics = dict.fromkeys(("no_ego_at_fault_collisions", "drivable_area_compliance",
                                 "driving_direction_compliance", "ego_is_making_progress",
                                 "ego_progress_along_expert_route", "time_to_collision_within_bound",
                                 "speed_limit_compliance", "ego_is_comfortable"), 1.0)
        metrics["score"] = s
        return RunResult(f"{kind}-{city}", "test", city, kind, RunConfig(), {}, {}, {}, metrics, {})

    results = [result("A", "X", 1.0), result("A", "Y", 0.5), result("B", "X", 0.2)]
    by_type = evaluate(results, "type")
    assert by_type["groups"]["A"] == pytest.approx({**by_type["groups"]["A"], "n": 2, "score": 75.0})
    assert by_type["groups"]["B"]["score"] == pytest.approx(20.0)
    assert by_type["overall"]["n"] == 3 and by_type["overall"]["score"] == pytest.approx(100 * 1.7 / 3, abs=0.01)
    by_city = evaluate(results, "city")
    assert by_city["groups"]["X"]["score"] == pytest.approx(60.0) and by_city["groups"]["Y"]["n"] == 1


def test_centre_acceleration_uses_the_bicycle_models_forward_yaw_rate():
    """A state's yaw rate is the one that turns the ego over the next step (nuPlan's kinematic bicycle stores
    v tan(delta) / L), its yaw acceleration the change from the previous state's: at the onset of a turn the centre's
    longitudinal acceleration d (omega^2 + alpha) is already there one step before the heading changes."""
    from scipy.signal import savgol_filter

    from cosim.geometry import REAR_AXLE_FRACTION
    from cosim.metrics.closed_loop import comfort_signals

    dt, steps, onset, rate = 0.1, 60, 20, 0.3
    k = np.arange(steps)
    yaw = np.where(k > onset, rate * (k - onset) * dt, 0.0)  # the heading first changes at step onset + 1
    ego = np.column_stack([k * 0.8, np.zeros(steps), yaw, np.full(steps, 8.0)])
    omega = np.r_[np.diff(yaw) / dt, rate]  # forward differences; the last held
    alpha = np.r_[0.0, np.diff(omega) / dt]
    alpha[0] = alpha[1]
    raw = REAR_AXLE_FRACTION * 5.0 * (omega ** 2 + alpha)
    assert raw[onset] > 0 and raw[onset - 1] == 0  # the turn's onset belongs to step `onset`
    expected = np.round(savgol_filter(raw, 8, 2, mode="interp"), 8)
    got = comfort_signals(ego, 5.0, dt, 0.0, MetricOptions())["lon_acceleration"]
    np.testing.assert_allclose(got, expected, atol=1e-8)


def test_savgol_matrices_from_the_disk_cache_are_scipys_exactly(tmp_path, monkeypatch):
    """The Savitzky-Golay matrices are cached on disk (so that a process need not import scipy.signal): computed
    and stored on a miss, read back on a hit, equal bit for bit to scipy's filter of the identity either way; a
    corrupt entry is recomputed."""
    from scipy.signal import savgol_filter

    from cosim.geometry import comfort

    monkeypatch.setenv("COSIM_CACHE", str(tmp_path))
    expected = savgol_filter(np.eye(33), 15, 2, deriv=1, delta=0.1, mode="interp", axis=0)
    for _ in range(2):  # a miss, then a hit
        comfort.savgol_matrix.cache_clear()
        np.testing.assert_array_equal(comfort.savgol_matrix(33, 15, 2, 1, 0.1), expected)
    [entry] = list(tmp_path.rglob("*.npy"))
    entry.write_bytes(b"not a matrix")
    comfort.savgol_matrix.cache_clear()
    np.testing.assert_array_equal(comfort.savgol_matrix(33, 15, 2, 1, 0.1), expected)
    comfort.savgol_matrix.cache_clear()


def test_a_crossing_plain_lane_is_never_the_expert_route():
    """Lane A runs along +x, lane B along +y crosses it at x = 50 (both plain lanes, as CommonRoad 2018b maps
    leave intersections). The expert starts inside the crossing, 1.2 m left of A's centre, where B's centerline is
    the nearer one, and drives A to x = 80: by nuPlan's nearest-centerline rule alone its route starts on B, and
    switching from B to A credits it with the rest of B's length; with headings A is its lane throughout and its
    progress is the 30.5 m it drove."""
    from cosim.core.scenario import Lane, LaneGraph
    from cosim.geometry.map import MetricMap
    from cosim.metrics.closed_loop import progress_ratio
    from cosim.metrics.route import get_route, get_route_simplified

    graph = LaneGraph((Lane("A", np.array([[0.0, 0.0], [100.0, 0.0]]), 3.5, 15.0),
                       Lane("B", np.array([[50.0, -50.0], [50.0, 50.0]]), 3.5, 15.0)))
    m = MetricMap(graph)
    xy = np.column_stack([np.linspace(49.5, 80.0, 62), np.full(62, 1.2)])
    yaw = np.zeros(62)
    names = lambda route: [m.lanes[e[0]].id for e in get_route_simplified(route)]  # noqa: E731
    assert names(get_route(m, xy)) == ["B", "A"]  # nuPlan's rule alone
    _, _, without = progress_ratio(m, xy, xy, 2.0)
    assert without > 60.0  # the over-credit (B's remaining 48.8 m)
    assert names(get_route(m, xy, yaw)) == ["A"]
    _, _, credited = progress_ratio(m, xy, xy, 2.0, yaw)
    assert credited == pytest.approx(30.5, abs=0.01)


def test_containing_lanes_of_one_point_is_hits_restricted_to_those_lanes():
    """PDM's speed-limit lookup asks which of its centerline's lanes hold the ego; answered without the tree query
    it must equal the general hits(), on lane interiors, on shared lane borders and off the road."""
    from cosim.geometry.map import MetricMap

    m = MetricMap(curved_road())
    rng = np.random.default_rng(4)
    near_lanes = np.vstack([lane.centerline for lane in curved_road().lanes])
    points = np.vstack([near_lanes + rng.uniform(-3.0, 3.0, near_lanes.shape),
                        [[-50.0, -100.0 + 1.6], [-5.0, -100.0], [0.0, -98.4], [300.0, 300.0]]])
    every = list(range(len(m.lanes)))
    subsets = [every, every[:2], every[1::2], []]
    checked = 0
    for point in points:
        hit = m.hits(point[None])[0]
        for lanes in subsets:
            assert m.containing_lanes(point, lanes) == sorted(hit & set(lanes))
        checked += bool(hit)
    assert checked > 20  # many points lie on some lane
