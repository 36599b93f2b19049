"""The shipped synthetic-city set: its ground truth, its size, and that its seed rebuilds it."""

import json

import numpy as np
import pytest
from conftest import SHIPPED

from cosim.io.synthetic import CITY_PROFILES, LEFTHAND_CITIES, generate_log
from cosim.scenario import find_scenarios, load

#: The paper's Table I, typed in independently of the generator: v0, s0, T, a, b.
TABLE_I = {"default": (10, 1.0, 1.5, 1.0, 2.0), "PIT": (10, 2.0, 0.5, 1.5, 3.0), "BOS": (10, 1.0, 1.5, 2.0, 3.5),
           "SIN": (10, 2.5, 1.5, 2.0, 1.0), "LAS": (10, 1.0, 0.5, 1.5, 0.5)}
KEYS = ("v0", "s0", "T", "a", "b")


@pytest.fixture(scope="module")
def truth():
    return json.loads((SHIPPED / "ground_truth.json").read_text())


def test_city_profiles_are_table_one(truth):
    assert {c: tuple(p[k] for k in KEYS) for c, p in truth["cities"].items()} == TABLE_I
    assert {c: tuple(getattr(p, k) for k in KEYS) for c, p in CITY_PROFILES.items()} == TABLE_I


def test_set_covers_every_city_and_layout_within_budget(truth):
    folders = find_scenarios([SHIPPED])
    scenarios = [load(f) for f in folders]
    by_city = {}
    for s in scenarios:
        by_city.setdefault(s.city, set()).add(s.metadata["layout"])
        assert s.lefthand == (s.city in LEFTHAND_CITIES)
        assert 19.9 <= s.num_steps * s.dt <= 20.1 and s.dt == pytest.approx(0.1)
        assert s.agents.num > 0 and s.route
    assert set(by_city) == set(TABLE_I)
    for city, layouts in by_city.items():
        assert sum(s.city == city for s in scenarios) >= 10
        assert layouts == {"straight3", "onramp", "intersection", "arterial", "signal"}
    size = sum(p.stat().st_size for p in SHIPPED.rglob("*") if p.is_file())
    assert size < 20 * 2**20
    assert set(truth["logs"]) == {s.id for s in scenarios}


def test_ground_truth_is_consistent_and_agents_scatter_around_their_log(truth):
    for folder in find_scenarios([SHIPPED])[::7]:
        s = load(folder)
        meta = s.metadata["truth"]
        assert meta["log"] == truth["logs"][s.id]
        assert meta["city"] == truth["cities"][s.city]
        assert set(meta["agents"]) == set(s.agents.ids)
        for key in ("s0", "T", "a", "b"):  # log-normal scatter: every factor within 4 sigma of 1
            ratio = np.array([p[key] for p in meta["agents"].values()]) / meta["log"][key]
            assert np.all(np.abs(np.log(ratio)) < 4 * 0.10)
        # the desired speed is the city's, for the log and every agent
        assert {p["v0"] for p in [meta["log"], *meta["agents"].values()]} == {TABLE_I[s.city][0]}


def test_seed_rebuilds_the_shipped_logs():
    for name in ("SIN-intersection-01", "PIT-onramp-02"):
        shipped = load(next(SHIPPED.glob(f"*/{name}")))
        rebuilt = generate_log(shipped.city, shipped.metadata["layout"], shipped.metadata["seed"], shipped.id)
        assert rebuilt.agents.ids == shipped.agents.ids
        for field in ("x", "y", "yaw", "vx", "vy", "valid"):
            assert np.array_equal(getattr(rebuilt.agents, field), getattr(shipped.agents, field))
            assert np.array_equal(getattr(rebuilt.ego, field), getattr(shipped.ego, field))
        assert rebuilt.metadata == shipped.metadata


def test_recorded_motion_is_sumo_idm_with_the_true_parameters():
    """Where an agent follows a recorded leader on a straight lane, its logged acceleration is textbook IDM."""
    from test_idm import idm_accel

    from cosim.core import IDMParams

    s = load(next(SHIPPED.glob("*/PIT-straight3-00")))
    a = s.agents
    errors = []
    for i in range(a.num):
        p = IDMParams.from_dict(s.metadata["truth"]["agents"][a.ids[i]])
        for j in range(a.num):
            same_lane = np.abs(a.y[j] - a.y[i]) < 0.5
            ahead = (a.x[j] - a.x[i] > 0) & (a.x[j] - a.x[i] < 60)
            ok = a.valid[i] & a.valid[j] & same_lane & ahead
            ok[:-1] &= ok[1:]
            for k in np.flatnonzero(ok[:-1])[:40]:
                closer = any(a.valid[m, k] and abs(a.y[m, k] - a.y[i, k]) < 0.5 and 0 < a.x[m, k] - a.x[i, k] <
                             a.x[j, k] - a.x[i, k] for m in range(a.num))
                ego_between = abs(s.ego.y[0, k] - a.y[i, k]) < 0.5 and 0 < s.ego.x[0, k] - a.x[i, k] < \
                    a.x[j, k] - a.x[i, k]
                if closer or ego_between:
                    continue
                gap = a.x[j, k] - a.x[i, k] - (a.length[i] + a.length[j]) / 2
                v, dv = a.speed[i, k], a.speed[i, k] - a.speed[j, k]
                errors.append(abs((a.speed[i, k + 1] - v) / s.dt - idm_accel(p, v, dv, gap)))
    assert len(errors) > 50
    # position noise (0.05 m) enters the gap; speeds are exact: the median error stays tiny
    assert np.median(errors) < 0.02
