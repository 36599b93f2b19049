"""The closed-loop environment's contracts: observations carry each agent's past (the simulated steps and, before
step 0, the scenario's logged history), a registered parameter source reaches SUMO, planners get the scenario's
names, and stepping past the end is refused."""

from dataclasses import replace

import numpy as np
import pytest
from builders import DT, scenario, straight_road, track_from_speeds, tracks

from cosim.agents import sources
from cosim.agents.sources import ExplicitSource, parse_source, register_source
from cosim.core import History, IDMParams, RunConfig
from cosim.env import ClosedLoopEnv
from cosim.env.env import AGENT_HISTORY_STEPS
from cosim.errors import CosimError
from cosim.experiment.runner import simulate
from cosim.planning import make_planner

STEPS = 60
PAST = 20


def _scene():
    """Ego at 8 m/s; agent A ahead at 10 m/s from the start with 2 s of logged history; agent B (other lane)
    appears at step 5."""
    ego = track_from_speeds(50.0, 0.0, np.full(STEPS, 8.0))
    a = track_from_speeds(90.0, 0.0, np.full(STEPS, 10.0))
    b = track_from_speeds(20.0, 3.2, np.full(STEPS, 9.0))
    valid = np.ones((2, STEPS), dtype=bool)
    valid[1, :5] = False
    s = scenario(straight_road(2, 900.0), ego, ["A", "B"], [a, b], route=("L0",))
    s = replace(s, agents=replace(s.agents, valid=valid))
    t = (np.arange(-PAST, 0)) * DT
    ego_past = tracks(["ego"], [(50.0 + 8.0 * t, np.zeros(PAST), np.zeros(PAST), np.full(PAST, 8.0),
                                 np.zeros(PAST))])
    past_valid = np.zeros((2, PAST), dtype=bool)
    past_valid[0] = True  # A was recorded before the scenario starts, B was not
    agents_past = tracks(["A", "B"], [(90.0 + 10.0 * t, np.zeros(PAST), np.zeros(PAST), np.full(PAST, 10.0),
                                       np.zeros(PAST)),
                                      (np.zeros(PAST), np.full(PAST, 3.2), np.zeros(PAST), np.zeros(PAST),
                                       np.zeros(PAST))], valid=past_valid)
    return replace(s, history=History(ego_past, agents_past))


def _log_state(s, row, step):
    a = s.agents
    return np.array([a.x[row, step], a.y[row, step], a.yaw[row, step], a.speed[row, step]])


def test_observations_carry_the_simulated_and_the_logged_past():
    s = _scene()
    ego = s.ego
    with ClosedLoopEnv() as env:
        obs = env.reset(s, RunConfig(agents="log"))
        seen = {0: obs}
        while not env.done:
            k = env.step_index + 1
            seen[k] = env.step(np.array([ego.x[0, k], ego.y[0, k], ego.yaw[0, k], ego.speed[0, k]]))
        env.close()
    assert env.step_index == STEPS - 1 and len(seen) == STEPS
    h = AGENT_HISTORY_STEPS
    # step 3: A's window is 16 logged past steps then steps 0..3 of the log (replayed exactly)
    obs = seen[3]
    assert obs.agent_ids == ("A",) and obs.agent_history.shape == (1, h, 4) and obs.agent_history_valid.all()
    expected = np.r_[90.0 + 10.0 * np.arange(-16, 0) * DT, s.agents.x[0, :4]]
    assert np.allclose(obs.agent_history[0, :, 0], expected, atol=1e-3)
    assert np.allclose(obs.agent_history[0, -1], obs.agent_states[0])
    # step 8: B has been there since step 5 only
    obs = seen[8]
    b = obs.agent_ids.index("B")
    assert obs.agent_history_valid[b].tolist() == [False] * (h - 4) + [True] * 4
    assert np.isnan(obs.agent_history[b, :h - 4]).all()
    assert np.allclose(obs.agent_history[b, h - 4:], [_log_state(s, 1, k) for k in range(5, 9)], atol=1e-3)
    # step 40: the last 20 simulated steps, nothing of the logged past
    obs = seen[40]
    a = obs.agent_ids.index("A")
    assert np.allclose(obs.agent_history[a], [_log_state(s, 0, k) for k in range(21, 41)], atol=1e-3)
    assert len(obs.ego_history) == 21 and np.allclose(obs.ego_history[-1, 0], ego.x[0, 40], atol=1e-3)


def test_stepping_past_the_end_is_refused():
    s = _scene()
    with ClosedLoopEnv() as env:
        env.reset(s, RunConfig(agents="log"))
        for k in range(1, STEPS):
            env.step(np.array([s.ego.x[0, k], s.ego.y[0, k], 0.0, 8.0]))
        with pytest.raises(CosimError, match="after the scenario ended"):
            env.step(np.array([0.0, 0.0, 0.0, 0.0]))


def make_fixed_source(argument: str) -> ExplicitSource:
    """A registered source for the test below: v0 from the argument, the rest fixed."""
    return ExplicitSource(IDMParams(v0=float(argument), s0=3.0, T=1.0, a=1.5, b=2.5))


def test_a_registered_source_drives_sumo_like_the_same_explicit_values(monkeypatch):
    monkeypatch.setitem(sources.SOURCES, "fixed", "cosim.agents.sources:ExplicitSource")  # restored afterwards
    register_source("fixed", "test_env:make_fixed_source")
    assert parse_source("fixed:6.5") == ExplicitSource(IDMParams(6.5, 3.0, 1.0, 1.5, 2.5))
    with pytest.raises(CosimError, match="fixed:"):
        parse_source("nonsense")
    s = _scene()
    _, via_registry = simulate(s, RunConfig(agents="idm", params="fixed:6.5"))
    _, explicit = simulate(s, RunConfig(agents="idm", params="v0=6.5,s0=3,T=1,a=1.5,b=2.5"))
    _, default = simulate(s, RunConfig(agents="idm", params="default"))
    assert np.array_equal(via_registry.agent_states, explicit.agent_states, equal_nan=True)
    a = s.agents.index["A"]  # A cruised at 10 m/s in the log; with v0 6.5 it slows down, with defaults it does not
    assert via_registry.agent_states[a, -1, 3] == pytest.approx(6.5, abs=0.2)
    assert default.agent_states[a, -1, 3] > 9.0


def test_planners_get_the_scenarios_names():
    s = _scene()
    planner = make_planner("pdm-closed", s)
    assert (planner.init.city, planner.init.scenario_id) == (s.city, s.id)


def test_route_planners_refuse_a_scenario_without_a_route():
    s = replace(_scene(), route=())
    for name in ("pdm-closed", "idm", "idm-pdm"):
        with pytest.raises(CosimError, match=f"planner '{name}' needs the scenario's expert route"):
            make_planner(name, s)
    make_planner("log-replay", s)  # the expert needs none


def test_a_vehicle_past_its_log_is_cleared_for_a_logged_agent_inserted_on_it():
    """A's log ends at step 20 (x = 110 m); SUMO's IDM carries it on (faster: it reaches x = 133 m at step 39).
    B's log starts at step 40 at x = 133 m, where A is. A is removed before B is inserted, once, and noted; no
    collision follows (before this rule B hit A at step 40). C, in the other lane beside B, is left alone."""
    steps = 60
    ego = track_from_speeds(20.0, 0.0, np.full(steps, 8.0))
    a = track_from_speeds(90.0, 0.0, np.full(steps, 10.0))
    b = track_from_speeds(93.0, 0.0, np.full(steps, 10.0))  # x = 133 m at step 40
    c = track_from_speeds(90.0, 3.2, np.full(steps, 10.0))
    valid = np.ones((3, steps), dtype=bool)
    valid[0, 21:] = False
    valid[1, :40] = False
    s = scenario(straight_road(2, 900.0), ego, ["A", "B", "C"], [a, b, c], route=("L0",))
    s = replace(s, agents=replace(s.agents, valid=valid))
    result, history = simulate(s, RunConfig("log-replay", "idm", "default"))
    removed = history.events["continuations_removed"]
    assert removed == [{"step": 40, "removed": "A", "for": "B"}]
    assert result.validity["continuations_removed"] == 1 and result.validity["collisions"] == []
    row = s.agents.index
    assert not history.agent_present[row["A"], 40:].any() and history.agent_present[row["A"], 21:40].all()
    assert history.agent_present[row["C"]].all()


def test_agents_a_test_device_drove_replay_their_log_among_idm_agents():
    """The driver-style world's wave maker stops some cars (metadata.scripted_agents): with SUMO's IDM driving the
    others, those replay their log, so the closed loop keeps the log's stop-and-go waves."""
    from conftest import ROOT

    from cosim.scenario import load

    s = load(ROOT / "scenarios" / "synthetic-styles" / "PIT" / "PIT-stopgo-00")
    scripted = set(s.metadata["scripted_agents"])
    _, history = simulate(s, RunConfig(agents="idm", params="truth"))
    ids = list(history.agent_ids)
    worst = {}
    for agent in ids:
        r, h = s.agents.index[agent], ids.index(agent)
        both = s.agents.valid[r] & history.agent_present[h]
        if both.any():
            worst[agent] = float(np.hypot(history.agent_states[h, both, 0] - s.agents.x[r, both],
                                          history.agent_states[h, both, 1] - s.agents.y[r, both]).max())
    assert scripted <= set(worst)
    assert max(worst[a] for a in scripted) < 0.05  # placed where the log has them, step by step
    assert max(v for a, v in worst.items() if a not in scripted) > 1.0  # the others are SUMO's drivers
