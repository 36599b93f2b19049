"""Vectorised IDM rollouts against SUMO, and fits of IDM parameters (paper Eq. 1) to SUMO-made logs."""

import numpy as np
import pytest
from builders import DT, scenario, straight_road, track_from_speeds
from test_idm import LENGTH, Road, _run

from cosim.agents.params import IDMParams
from cosim.behavior.fit import fit
from cosim.behavior.idm import following_data, rollout_speeds
from cosim.io.synthetic import CITY_PROFILES, SyntheticConfig, generate_log


def test_vectorised_idm_matches_sumo_step_by_step(tmp_path):
    """A SUMO follower behind a leader that brakes and speeds up; the rollout on the same leader trajectory."""
    p = IDMParams(v0=14.0, s0=2.0, T=1.1, a=1.7, b=2.4)
    road = Road(tmp_path, [("lead", 0, 300.0, 10.0), ("F", 0, 270.0, 11.0)], {"F": p})
    profile = np.r_[np.full(40, 10.0), np.linspace(10.0, 4.0, 40), np.full(40, 4.0), np.linspace(4.0, 12.0, 60)]

    def drive(k, sim):  # the leader's speed profile, replacing Road's constant one
        lead_x[0] += profile[k] * DT
        sim.place("lead", lead_x[0], 0.0, 0.0, LENGTH, profile[k])

    lead_x = [300.0 - LENGTH / 2]
    ids, xs, vs = _run(road, len(profile), 0.0, drive)
    steps = len(profile)
    lead, f = ids.index("lead"), ids.index("F")
    rows = [track_from_speeds(0.0, 0.0, np.zeros(steps)) for _ in range(2)]
    rows[0] = (xs[:, lead], np.zeros(steps), np.zeros(steps), vs[:, lead], np.zeros(steps))
    rows[1] = (xs[:, f], np.zeros(steps), np.zeros(steps), vs[:, f], np.zeros(steps))
    s = scenario(straight_road(1, 3000.0, speed=30.0), track_from_speeds(10.0, 0.0, np.zeros(steps)), ["lead", "F"],
                 rows)
    data = following_data(s)
    assert (data.leader[1, 1:] == 0).all()
    speeds = rollout_speeds(np.array([p.v0, p.s0, p.T, p.a, p.b]), data, np.array([False, True]),
                            leaders_from_log=True)
    assert np.abs(speeds[1] - vs[:, f]).max() <= 1e-3
    assert vs[:, f].min() < 6.0  # the follower did brake: the comparison covers the interaction


@pytest.mark.parametrize("city", ["PIT", "SIN"])
def test_log_fit_recovers_shared_parameters_of_a_sumo_log(city):
    """Every vehicle with the city's exact parameters (no scatter, no noise): the log-level fit finds them where
    steady following identifies them: v0 within 5 %, the time headway within 0.15 s, s0 within 1 m."""
    cfg = SyntheticConfig(agent_noise_sigma=0.0, log_style_sigma=0.0, noise_sigma_m=0.0, radius_m=300.0)
    log = generate_log(city, "straight3", 5, f"{city}-fit", cfg)
    doc = fit([log], "log", progress=False)
    got, want = doc["params"][log.id], CITY_PROFILES[city]
    assert got["v0"] == pytest.approx(want.v0, rel=0.05)
    assert got["T"] == pytest.approx(want.T, abs=0.15)
    assert got["s0"] == pytest.approx(want.s0, abs=1.0)
    assert got["error"] < 0.2 and got["n_agents"] >= 10


def test_identifiability_filter():
    steps = 50
    ego = track_from_speeds(400.0, 0.0, np.full(steps, 10.0))
    follower = track_from_speeds(370.0, 0.0, np.full(steps, 10.0))  # follows the ego
    parked = track_from_speeds(700.0, 3.2, np.zeros(steps))  # never moves (and is far ahead of "alone")
    alone = track_from_speeds(0.0, 3.2, np.full(steps, 8.0))  # nobody ahead within 100 m on its lane
    s = scenario(straight_road(2, 800.0), ego, ["f", "p", "alone"], [follower, parked, alone])
    data = following_data(s)
    assert list(data.identifiable()) == [True, False, False]
    assert (data.leader[0] == -2).all()  # its leader is the ego
    assert data.gap_log[0, 0] == pytest.approx(30.0 - 4.5)
