"""The driver-style world: mixtures, determinism, each layout's defining event (checked on the recorded geometry,
independently of the generator's own event detection), and the shipped set's ground truth."""

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT

from cosim.behavior.fit import DEFAULT_GRID
from cosim.io.styles import (
    CITY_MIXTURES,
    STYLE_LAYOUTS,
    STYLES,
    draw_style,
    generate_style_log,
    nearest_style,
    split_jobs,
    style_weights,
)
from cosim.scenario import find_scenarios, load

STYLES_SET = ROOT / "scenarios" / "synthetic-styles"
KEYS = ("v0", "s0", "T", "a", "b")


@pytest.fixture(scope="module")
def truth():
    return json.loads((STYLES_SET / "ground_truth.json").read_text())


def _nearest_lane(scenario, x, y):
    best = min(scenario.lane_graph.lanes, key=lambda lane: np.hypot(lane.centerline[:, 0] - x,
                                                                     lane.centerline[:, 1] - y).min())
    return best.id


def _speed(track_x, track_y, dt):
    """Speed from positions (m/s), smoothed over 0.5 s against the 5-cm measurement noise."""
    k = 5
    return np.hypot(track_x[k:] - track_x[:-k], track_y[k:] - track_y[:-k]) / (k * dt)


def test_mixture_weights_hold_over_many_draws():
    rng = np.random.default_rng(0)
    n = 20_000
    for city, layout in (("PIT", "street"), ("SIN", "queue"), ("ROM", "merge")):
        counts = Counter(draw_style(city, layout, rng) for _ in range(n))
        weights = style_weights(city, layout)
        for style, w in weights.items():
            sigma = np.sqrt(w * (1 - w) / n)
            assert abs(counts[style] / n - w) < 4 * sigma + 1e-9, (city, layout, style)
    # an expressway layout calms the city: tailgaters and aggressive drivers are 0.6 times as likely, relative to
    # the other styles, as the city's own mixture says
    street, merge = style_weights("ROM", "street"), style_weights("ROM", "merge")
    ratio = (merge["aggressive"] / merge["nominal"]) / (street["aggressive"] / street["nominal"])
    assert ratio == pytest.approx(0.6)
    assert street == pytest.approx({s: CITY_MIXTURES["ROM"].get(s, 0.0) for s in STYLES})


def test_styles_lie_inside_the_fitting_grid_and_are_their_own_nearest_prototype():
    for name, style in STYLES.items():
        p = style.params().to_dict()
        for key in KEYS:
            lo, hi = min(DEFAULT_GRID[key]), max(DEFAULT_GRID[key])
            assert lo < p[key] < hi, (name, key)
        assert nearest_style(p) == name
    assert len(STYLES) in range(6, 9) and len(CITY_MIXTURES) >= 6
    assert {"PIT", "BOS", "SIN", "LAS"} <= set(CITY_MIXTURES)
    assert all(abs(sum(m.values()) - 1) < 1e-9 and set(m) <= set(STYLES) for m in CITY_MIXTURES.values())


def test_the_seed_rebuilds_a_log_and_another_seed_does_not():
    a = generate_style_log("BOS", "merge", 777, "t-a")
    b = generate_style_log("BOS", "merge", 777, "t-a")
    c = generate_style_log("BOS", "merge", 778 + 10, "t-a")
    assert a.metadata == b.metadata
    for name in ("x", "y", "yaw", "vx", "vy", "valid"):
        np.testing.assert_array_equal(getattr(a.agents, name), getattr(b.agents, name))
        np.testing.assert_array_equal(getattr(a.ego, name), getattr(b.ego, name))
    assert a.ego.x.shape != c.ego.x.shape or not np.array_equal(a.ego.x, c.ego.x)


def test_splits_share_no_log():
    train, val = split_jobs(500, 1), split_jobs(300, 2)
    seeds = lambda jobs: {s + r for _, _, s, _ in jobs for r in range(10)}  # noqa: E731 (with their retries)
    assert not seeds(train) & seeds(val)
    assert not {j[3] for j in train} & {j[3] for j in val}
    assert Counter((c, lay) for c, lay, _, _ in split_jobs(len(CITY_MIXTURES) * len(STYLE_LAYOUTS) * 2, 3)) == {
        (c, lay): 2 for c in CITY_MIXTURES for lay in STYLE_LAYOUTS}


@pytest.mark.parametrize("city", ["PIT", "SIN"])  # SIN: the mirrored, left-hand world
def test_each_interactive_layout_shows_its_defining_event(city):
    sign = -1 if city == "SIN" else 1
    for layout in ("exit-medium", "merge", "cutin", "stopgo", "queue"):
        s = generate_style_log(city, layout, 4242, f"t-{layout}")
        ex, ey, dt = s.ego.x[0], s.ego.y[0], s.dt
        start, end = _nearest_lane(s, ex[0], ey[0]), _nearest_lane(s, ex[-1], ey[-1])
        if layout == "exit-medium":  # from the inner lane (x1_2) off at the exit: two lane changes
            assert start == "x1_2" and end == "xoff_0", (city, start, end)
            assert sign * ey[-1] < -12  # its box clear of the main line, whose outer lane's edge is at y = -9.6
        elif layout == "merge":  # from the ramp onto the main line
            lanes = {_nearest_lane(s, x, y) for x, y in zip(ex[::5], ey[::5], strict=True)}
            assert start == "qr_0" and lanes & {"q2_1", "q2_2", "q3_0", "q3_1"}, lanes
        elif layout == "cutin":  # an agent from the ending lane ends up in the ego's lane, ahead of it
            cut = False
            for i in range(len(s.agents.ids)):
                steps = np.flatnonzero(s.agents.valid[i])[::2]
                lanes = [_nearest_lane(s, s.agents.x[i, k], s.agents.y[i, k]) for k in steps]
                for a, b, k1 in zip(lanes, lanes[1:], steps[1:], strict=False):
                    ahead = s.agents.x[i, k1] - ex[k1]  # every road runs along +x (mirroring flips y)
                    if a == "d1_1" and b in ("d1_0", "d2_0") and 0 < ahead < 40:
                        cut = True
            assert cut, city
        elif layout == "stopgo":  # the ego comes to a stop in the waves after driving faster than 3 m/s
            v = _speed(ex, ey, dt)
            assert (v > 3.0).any() and v[np.argmax(v > 3.0):].min() < 1.0
        else:  # a queue: the ego stands behind another vehicle
            v = _speed(ex, ey, dt)
            still = np.flatnonzero(v < 0.3)
            assert len(still) >= 10
            k = still[0] + 5
            gaps = [np.hypot(s.agents.x[i, k] - ex[k], s.agents.y[i, k] - ey[k])
                    for i in range(len(s.agents.ids)) if s.agents.valid[i, k] and s.agents.x[i, k] > ex[k]]
            assert gaps and min(gaps) < 15.0


def test_shipped_set_ground_truth_is_complete(truth):
    folders = {Path(f).name: f for f in find_scenarios([STYLES_SET])}
    assert set(folders) == set(truth["logs"])
    assert {(log["city"], log["layout"]) for log in truth["logs"].values()} == {
        (c, lay) for c in CITY_MIXTURES for lay in STYLE_LAYOUTS}
    assert truth["styles"] == {n: {"v0_factor": s.v0_factor, "s0": s.s0, "T": s.T, "a": s.a, "b": s.b}
                               for n, s in STYLES.items()}
    assert truth["cities"] == {c: {"mixture": m} for c, m in CITY_MIXTURES.items()}
    assert sum(p.stat().st_size for p in STYLES_SET.rglob("*") if p.is_file()) < 10e6
    for scenario_id, log in truth["logs"].items():
        style = truth["styles"][log["style"]]
        assert log["params"] == pytest.approx({"v0": style["v0_factor"] * truth["speed_limit"],
                                               **{k: style[k] for k in ("s0", "T", "a", "b")}}, abs=1e-3)
        assert log["interactive"] is STYLE_LAYOUTS[log["layout"]].interactive
        scenario = load(folders[scenario_id])
        agents = truth["agents"][scenario_id]
        assert set(agents) == set(scenario.agents.ids)
        for p in agents.values():  # per-agent noise around the log's style: v0 shared, the rest within 40 %
            assert p["v0"] == pytest.approx(log["params"]["v0"])
            assert all(0.6 < p[k] / log["params"][k] < 1.67 for k in ("s0", "T", "a", "b"))


def test_the_wave_makers_vehicles_are_listed_and_only_lead_in_fits():
    """A stop-and-go log lists the agents its wave maker braked (SUMO's slowDown calls); a fit replays them as
    leaders and never fits them, since scripted stops are not car following; the city world has no such agents."""
    from cosim.behavior.idm import following_data
    from cosim.io.synthetic import generate_log

    s = generate_style_log("PIT", "stopgo", 4242, "t-stopgo")
    listed = set(s.metadata["scripted_agents"])
    assert listed and listed <= set(s.agents.ids)
    data = following_data(s)
    rows = [data.ids.index(agent) for agent in listed]
    assert not data.identifiable()[rows].any()
    assert np.isin(data.leader, rows).any()  # they still lead others
    assert data.identifiable().sum() >= 5
    assert (np.where(data.valid[rows], data.v_log[rows], np.inf).min(axis=1) < 1.0).any()  # a braked car stops
    assert "scripted_agents" not in generate_log("PIT", "straight3", 5, "t-city").metadata


def test_the_fit_report_names_the_least_cost_prototype_of_each_style_log(tmp_path):
    """`cosim fit --report` on the shipped signalised style logs (six cities' intersections and signals): for each
    log, the prototype it calls least-cost is the one of least Eq. 1 cost (5-s windows, the fit's) computed here
    from the rollouts themselves, and there, where the truth's rollout error is near zero, it is the log's true
    style."""
    import subprocess
    import sys

    from cosim.behavior.idm import following_data, rollout_errors
    from cosim.core.params import PARAM_NAMES

    folders = sorted(f for f in find_scenarios([ROOT / "scenarios" / "synthetic-styles"])
                     if f.name.split("-")[1] in ("intersection", "signal"))
    assert len(folders) == 12
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "fit", *map(str, folders), "--level", "log", "--out",
                           str(tmp_path / "p.json"), "--report", str(tmp_path / "rep"), "--report-k", "2", "--quiet",
                           "--workers", "2"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    recovery = json.loads((tmp_path / "rep" / "style_recovery.json").read_text())["logs"]
    names = list(STYLES)
    rows = np.array([[getattr(STYLES[n].params(), k) for k in PARAM_NAMES] for n in names])
    for folder in folders:
        scenario = load(folder)
        data = following_data(scenario)
        mask = data.identifiable()
        cost = rollout_errors(rows, data, mask, window=round(5.0 / data.dt))[:, mask].sum(axis=1)
        entry = recovery[scenario.id]
        assert entry["least_cost"] == names[int(np.argmin(cost))]
        assert entry["least_cost"] == entry["true"] == scenario.metadata["truth"]["style"]
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "| interactive and signalised layouts | 12 |" in text and "| 12 (100 %) |" in text
