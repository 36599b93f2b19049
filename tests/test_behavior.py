"""Vectorised IDM rollouts against SUMO, and fits of IDM parameters (paper Eq. 1) to SUMO-made logs."""

import json
import subprocess
import sys

import numpy as np
import pytest
from builders import DT, scenario, straight_road, track_from_speeds
from conftest import SHIPPED
from test_idm import LENGTH, Road, _run

from cosim.agents.sources import parse_source
from cosim.behavior.fit import ego_min_gap, fit, following_datas, vehicle_min_gaps
from cosim.behavior.identify import motion_city_accuracy, motion_label_accuracy
from cosim.behavior.idm import FollowingData, following_data, rollout_errors, rollout_speeds
from cosim.core import TL_RED, IDMParams, Lane, LaneGraph, TrafficLights
from cosim.io.synthetic import CITY_PROFILES, SyntheticConfig, generate_log
from cosim.scenario import find_scenarios, load
from cosim.viz.fit_report import write_fit_report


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


def test_kmeans_recovers_well_separated_groups():
    from cosim.behavior.cluster import kmeans

    rng = np.random.default_rng(3)
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    x = np.vstack([c + rng.normal(0.0, 0.3, (20, 2)) for c in centres])
    labels, centroids, _ = kmeans(x, 3, restarts=5, seed=1)
    for g in range(3):  # each true group is one cluster, and its centroid is the group's mean
        assert len(set(labels[20 * g:20 * (g + 1)])) == 1
        c = centroids[labels[20 * g]]
        assert np.allclose(c, x[20 * g:20 * (g + 1)].mean(axis=0))
    again = kmeans(x, 3, restarts=5, seed=1)
    assert np.array_equal(labels, again[0])


def test_cluster_document_and_its_errors():
    from cosim.behavior.cluster import cluster_fit_file
    from cosim.errors import CosimError

    slow = {"v0": 8.0, "s0": 3.0, "T": 2.0, "a": 0.8, "b": 1.5}
    fast = {"v0": 14.0, "s0": 1.0, "T": 0.6, "a": 2.0, "b": 3.0}
    doc = {"level": "log", "params": {f"s{i}": dict(slow if i < 4 else fast, v0=(slow if i < 4 else fast)["v0"]
                                                    + 0.1 * i) for i in range(8)}}
    out = cluster_fit_file(doc, 2, seed=0)
    slow_label = out["labels"]["s0"]
    assert all(out["labels"][f"s{i}"] == slow_label for i in range(4))
    assert all(out["labels"][f"s{i}"] != slow_label for i in range(4, 8))
    assert out["centroids"][slow_label]["v0"] == pytest.approx(8.15) and out["centroids"][slow_label]["T"] == 2.0
    with pytest.raises(CosimError, match="per-log"):
        cluster_fit_file({**doc, "level": "city"}, 2)
    with pytest.raises(CosimError, match="8 fitted logs cannot make 9 clusters"):
        cluster_fit_file(doc, 9)


def test_fit_cli_writes_a_file_that_runs_and_clusters(tmp_path):
    import json
    import subprocess
    import sys

    from conftest import SHIPPED

    logs = [str(p) for p in sorted(SHIPPED.glob("PIT/PIT-straight3-0*"))[:2]]
    out = tmp_path / "log.json"
    run = subprocess.run([sys.executable, "-m", "cosim.cli", "fit", *logs, "--level", "log", "--out", str(out),
                          "--quiet"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    doc = json.loads(out.read_text())
    assert doc["level"] == "log" and len(doc["params"]) == 2 and len(doc["grid"]["s0"]) == 7
    for entry in doc["params"].values():
        assert set(entry) == {"v0", "s0", "T", "a", "b", "fitted", "error", "n_agents", "follow_s", "reliable",
                              "at_bound"} and entry["n_agents"] > 0 and entry["fitted"]
    sim = subprocess.run([sys.executable, "-m", "cosim.cli", "run", *logs, "--agents", "idm", "--params",
                          f"file:{out}", "--out", str(tmp_path / "runs"), "--quiet"], capture_output=True, text=True)
    assert sim.returncode == 0, sim.stderr
    routes = (tmp_path / "runs" / "PIT-straight3-00" / "routes.rou.xml").read_text()
    assert f'tau="{doc["params"]["PIT-straight3-00"]["T"]}"' in routes
    clusters = subprocess.run([sys.executable, "-m", "cosim.cli", "cluster", str(out), "--k", "2", "--out",
                               str(tmp_path / "c.json")], capture_output=True, text=True)
    assert clusters.returncode == 0, clusters.stderr
    assert sorted(json.loads((tmp_path / "c.json").read_text())["labels"].values()) == [0, 1]
    # by least cost: with one log per cluster, each centroid is a log's own fit, which explains that log best
    least = subprocess.run([sys.executable, "-m", "cosim.cli", "cluster", str(out), "--k", "2", "--assign",
                            "least-cost", "--scenarios", *logs, "--quiet", "--out", str(tmp_path / "lc.json")],
                           capture_output=True, text=True)
    assert least.returncode == 0, least.stderr
    lc = json.loads((tmp_path / "lc.json").read_text())
    assert lc["assignment"] == "least-cost" and lc["window_s"] == doc["window_s"]
    for key, label in lc["labels"].items():
        fitted = np.array([doc["params"][key][k] for k in ("v0", "s0", "T", "a", "b")])
        own = np.abs(np.array([list(c.values()) for c in lc["centroids"]]) - fitted).sum(axis=1).argmin()
        assert label == own
    lacking = subprocess.run([sys.executable, "-m", "cosim.cli", "cluster", str(out), "--k", "2", "--assign",
                              "least-cost", "--out", str(tmp_path / "x.json")], capture_output=True, text=True)
    assert lacking.returncode == 2 and "needs --scenarios" in lacking.stderr and not (tmp_path / "x.json").exists()
    bad = subprocess.run([sys.executable, "-m", "cosim.cli", "run", *logs, "--agents", "idm", "--params",
                          f"file:{tmp_path / 'missing.json'}", "--out", str(tmp_path / "x")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "no such parameter file" in bad.stderr


def test_least_cost_assignment_puts_each_sumo_log_in_the_cluster_of_the_profile_that_drove_it():
    """Noise-free SUMO logs, one per city profile, and the four profiles as cluster centroids: by least Eq. 1 cost
    each log goes to the centroid SUMO drove it with, whatever the clusters file said before, and however far its
    fit has wandered (here: fits set to the next profile's parameters, which the nearest centroid follows)."""
    from cosim.behavior.cluster import assign_least_cost
    from cosim.errors import CosimError
    from cosim.learning.evaluate import true_log_clusters

    cfg = SyntheticConfig(agent_noise_sigma=0.0, log_style_sigma=0.0, noise_sigma_m=0.0, radius_m=300.0)
    cities = ("PIT", "LAS", "BOS", "default")
    logs = [generate_log(c, "straight3", 5, f"{c}-assign", cfg) for c in cities]
    datas = {s.id: d for s, d in zip(logs, following_datas(logs, progress=False), strict=True)}
    order = ("BOS", "default", "LAS", "PIT")  # centroid ids 0..3
    profile = {c: {"v0": p.v0, "s0": p.s0, "T": p.T, "a": p.a, "b": p.b} for c, p in CITY_PROFILES.items()}
    clusters = {"centroids": [profile[c] for c in order], "labels": {s.id: 0 for s in logs}, "mean": [0.0] * 5,
                "std": [1.0] * 5, "assignment": "nearest"}
    assigned = assign_least_cost(clusters, datas, 5.0)
    assert assigned["assignment"] == "least-cost" and assigned["window_s"] == 5.0
    assert assigned["labels"] == {s.id: order.index(s.city) for s in logs}
    with pytest.raises(CosimError, match="not among the scenarios"):
        assign_least_cost(clusters, {k: v for k, v in datas.items() if not k.startswith("PIT")}, 5.0)
    shifted = dict(zip(cities, cities[1:] + cities[:1], strict=True))
    fits = {"params": {s.id: {**profile[shifted[s.city]], "fitted": True} for s in logs}}
    space = {"clusters": [{"id": i, "params": profile[c]} for i, c in enumerate(order)], "mean": [0.0] * 5,
             "std": [1.0] * 5}
    assert true_log_clusters(space, fits) == {s.id: order.index(shifted[s.city]) for s in logs}
    space.update(assignment="least-cost", window_s=5.0)
    assert true_log_clusters(space, fits, datas) == {s.id: order.index(s.city) for s in logs}


def test_min_gaps_count_vehicle_leaders_only():
    steps = 4
    data = FollowingData(
        ids=("a", "b", "c"), s_log=np.zeros((3, steps)), v_log=np.ones((3, steps)), valid=np.ones((3, steps), bool),
        leader=np.array([[1, 1, 1, 1], [-1, -1, -1, -1], [-1, -1, -2, -2]]),
        gap_log=np.array([[5.0, 4.0, 3.0, 6.0], [0.0, 0.0, 0.0, 0.0], [0.5, 0.4, 7.0, 8.0]]),
        ego_v=np.ones(steps), limit=np.full((3, steps), 10.0), start=np.zeros(3, dtype=np.int64), dt=0.1)
    # a follows b (min 3 m); b follows nobody; c follows nobody (gaps unset there), then the ego (7 m)
    assert sorted(vehicle_min_gaps(data).tolist()) == [3.0, 7.0]


def test_ego_min_gap_is_the_egos_gap_to_the_vehicle_ahead_on_its_path():
    steps = 50
    ego = track_from_speeds(0.0, 0.0, np.full(steps, 10.0))  # x = k m
    lead = track_from_speeds(30.0, 0.0, np.full(steps, 8.0))  # x = 30 + 0.8 k m
    beside = track_from_speeds(5.0, 3.2, np.full(steps, 10.0))  # nearer, but on the next lane
    behind = track_from_speeds(-20.0, 0.0, np.full(steps, 10.0))
    s = scenario(straight_road(2, 900.0), ego, ["L", "B", "R"], [lead, beside, behind])
    # gap(k) = 30 + 0.8 k - k - (4.5 + 4.5) / 2, smallest at the last step k = 49
    assert ego_min_gap(s) == pytest.approx(30.0 - 0.2 * 49 - 4.5)
    alone = scenario(straight_road(2, 900.0), ego, ["B"], [beside])
    assert ego_min_gap(alone) is None


def test_fit_report_writes_tables_and_pictures(tmp_path):
    folders = [f for f in find_scenarios([SHIPPED / "BOS", SHIPPED / "LAS"]) if "straight3" in f.name]
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "fit", *map(str, folders), "--level", "log", "--out",
                           str(tmp_path / "p.json"), "--report", str(tmp_path / "rep"), "--report-k", "2", "--quiet"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    text = (tmp_path / "rep" / "report.md").read_text()
    # the t-SNE's clusters are the ones cosim cluster makes of the same fit with the same k
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "cluster", str(tmp_path / "p.json"), "--k", "2",
                           "--out", str(tmp_path / "c.json")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    clusters = json.loads((tmp_path / "c.json").read_text())
    assert json.loads((tmp_path / "rep" / "clusters.json").read_text())["labels"] == clusters["labels"]
    assert "k-means++ cluster with k = 2" in text
    assert {"min_gap.png", "min_gap_all_vehicles.png", "tsne.png", "report.md"} <= {
        p.name for p in (tmp_path / "rep").iterdir()}
    doc = json.loads((tmp_path / "p.json").read_text())
    for city in ("BOS", "LAS"):
        # the per-city row: the median (25-75 %) of that city's per-log fits, computed here from the fit file
        logs = [doc["params"][f.name] for f in folders if f.parent.name == city]
        cells = [f"{np.median([p[k] for p in logs]):.2f} ({np.percentile([p[k] for p in logs], 25):.2f}-"
                 f"{np.percentile([p[k] for p in logs], 75):.2f})" for k in ("v0", "s0", "T", "a", "b")]
        assert f"| {city} | 3 | " + " | ".join(cells) + " |" in text
    assert "Kolmogorov-Smirnov" in text and "Kruskal-Wallis" in text
    # 6 logs and the default k = 16: no cluster panel (cosim cluster refuses it too), and the report says why
    scenarios = [load(f) for f in folders]
    write_fit_report(doc, scenarios, following_datas(scenarios), tmp_path / "rep16")
    text = (tmp_path / "rep16" / "report.md").read_text()
    assert "not clustered: 6 fitted logs cannot make 16 clusters (choose --report-k 6 or less)" in text
    assert not (tmp_path / "rep16" / "clusters.json").exists()


def test_agent_file_gives_unfitted_agents_their_logs_median_driver(tmp_path):
    doc = {"level": "agent", "params": {
        "s1/a": {"v0": 10.0, "s0": 1.0, "T": 1.0, "a": 1.0, "b": 2.0, "error": 0.1, "n_agents": 1},
        "s1/b": {"v0": 14.0, "s0": 3.0, "T": 2.0, "a": 2.0, "b": 3.0, "error": 0.1, "n_agents": 1},
        "s2/c": {"v0": 6.0, "s0": 0.5, "T": 0.5, "a": 0.5, "b": 0.5, "error": 0.1, "n_agents": 1}}}
    path = tmp_path / "agents.json"
    path.write_text(json.dumps(doc))
    source = parse_source(f"file:{path}")
    s1 = scenario(straight_road(), track_from_speeds(0.0, 0.0, np.full(10, 5.0)), scenario_id="s1")
    params = source.params_for(s1, ["a", "z"])
    assert params["a"] == IDMParams(10.0, 1.0, 1.0, 1.0, 2.0)
    assert params["z"] == IDMParams(12.0, 2.0, 1.5, 1.5, 2.5)  # the median of s1's fitted a and b
    s3 = scenario(straight_road(), track_from_speeds(0.0, 0.0, np.full(10, 5.0)), scenario_id="s3")
    assert source.params_for(s3, ["q"])["q"] == IDMParams(10.0, 1.0, 1.0, 1.0, 2.0)  # the whole file's median


def test_rollouts_at_the_true_parameters_reproduce_sumo_at_a_signal():
    # a noise-free, single-profile SUMO log of the signalised intersection is the ground truth: agents that stop
    # for a red light heed it besides their leader, as SUMO's drivers do
    log = generate_log("PIT", "intersection", 301, "sig", SyntheticConfig(noise_sigma_m=0.0, log_style_sigma=0.0,
                                                                          agent_noise_sigma=0.0))
    data = following_data(log)
    mask = data.identifiable()
    truth = np.array([[log.metadata["truth"]["city"][k] for k in ("v0", "s0", "T", "a", "b")]])
    rmse = np.sqrt(rollout_errors(truth, data, mask, leaders_from_log=True)[0, mask] / data.valid[mask].sum(axis=1))
    stop_gap = data.stops()
    stopped = mask & np.isfinite(stop_gap).any(axis=1) & (np.where(data.valid, data.v_log, 9.0).min(axis=1) < 0.1)
    assert stopped.any() and np.median(rmse) < 0.08
    assert np.median(rmse[stopped[mask]]) < 0.15  # the vehicles that came to a halt at the signal


def test_rollouts_brake_ahead_of_a_lower_limit_as_sumo_does():
    # turning vehicles of the shipped intersection logs meet connectors limited to ~7 m/s: SUMO's drivers brake
    # before them (its freeSpeed), so with each agent's true parameters the rollouts follow the log closely
    rmse = []
    for folder in sorted(SHIPPED.glob("*/*-intersection-*")):
        log = load(folder)
        data = following_data(log)
        slower, _ = data.limit_drops()
        moving = np.where(data.valid, data.v_log, 0.0).max(axis=1) > 8.0
        for i in np.flatnonzero(moving & (np.where(np.isfinite(slower), slower, 99.0).min(axis=1) < 8.0)):
            truth = log.metadata["truth"]["agents"][data.ids[i]]
            only = np.zeros(len(data.ids), dtype=bool)
            only[i] = True
            error = rollout_errors(np.array([[truth[k] for k in ("v0", "s0", "T", "a", "b")]]), data, only,
                                   leaders_from_log=True)[0, i]
            rmse.append(np.sqrt(error / data.valid[i].sum()))
    assert len(rmse) >= 10 and np.median(rmse) < 0.5


def test_signal_on_a_point_like_connector():
    # SUMO's straight-through internal lanes can have no length; a signal on one still makes a stop line
    a = Lane("A", np.array([[0.0, 0.0], [200.0, 0.0]]), 3.2, 13.9, successors=("C",))
    c = Lane("C", np.array([[200.0, 0.0], [200.0, 0.0]]), 3.2, 13.9, ("A",), ("B",), is_connector=True)
    b = Lane("B", np.array([[200.0, 0.0], [400.0, 0.0]]), 3.2, 13.9, predecessors=("C",))
    steps = 30
    s = scenario(LaneGraph((a, c, b)), track_from_speeds(20.0, 3.2, np.full(steps, 5.0)), ["v"],
                 [track_from_speeds(100.0, 0.0, np.full(steps, 8.0))],
                 traffic_lights=TrafficLights(("C",), np.full((steps, 1), TL_RED, dtype=np.int8)))
    stop_gap = following_data(s).stops()
    front = 100.0 + 4.5 / 2  # the agent's front bumper at step 0 (builders' 4.5 m boxes)
    assert stop_gap[0, 0] == pytest.approx(200.0 - front, abs=0.05)


def test_recovery_tolerance_is_the_issue_s():
    from cosim.behavior.fit import recovered

    truth = {"v0": 10.0, "s0": 2.0, "T": 0.5, "a": 1.5, "b": 0.5}
    inside = {"v0": 10.99, "s0": 1.51, "T": 0.74, "a": 1.06, "b": 0.64}  # 9.9 %, 0.49 m, 0.24 s, 29 %, 28 %
    outside = {"v0": 11.1, "s0": 2.6, "T": 0.2, "a": 2.0, "b": 0.7}  # 11 %, 0.6 m, 0.3 s, 33 %, 40 %
    assert all(recovered(inside, truth).values())
    assert not any(recovered(outside, truth).values())


def test_city_fit_of_signalised_logs_recovers_all_five_parameters():
    """Three noise-free single-profile logs of PIT's signalised road (queues that form and discharge identify a and
    b): the city-level fit recovers v0, s0, T, a and b within the recovery tolerance."""
    from cosim.behavior.fit import recovered

    cfg = SyntheticConfig(agent_noise_sigma=0.0, log_style_sigma=0.0, noise_sigma_m=0.0)
    logs = [generate_log("PIT", "signal", seed, f"PIT-sig-{seed}", cfg) for seed in (11, 12, 13)]
    doc = fit(logs, "city", progress=False)
    got = doc["params"]["PIT"]
    assert got["fitted"] and got["n_agents"] >= 10
    assert all(recovered(got, CITY_PROFILES["PIT"].to_dict()).values()), got


def test_agent_level_fit_finds_each_drivers_headway():
    """A noise-free log of BOS's signalised road, every driver with the city's parameters: the agent-level fit
    (each agent its own theta, its leader replaying the log, drawn to the log's theta by the prior) gives every
    fitted agent its own entry and finds the headway of the typical one within 0.25 s."""
    cfg = SyntheticConfig(agent_noise_sigma=0.0, log_style_sigma=0.0, noise_sigma_m=0.0)
    log = generate_log("BOS", "signal", 21, "BOS-sig", cfg)
    truth = log.metadata["truth"]["agents"]
    doc = fit([log], "agent", progress=False)
    entries = {k.split("/", 1)[1]: v for k, v in doc["params"].items()}
    assert len(entries) >= 5 and all(e["n_agents"] == 1 for e in entries.values())
    errors = [abs(e["T"] - truth[a]["T"]) for a, e in entries.items()]
    assert np.median(errors) <= 0.25


def test_window_s_restarts_the_rollouts(tmp_path):
    """--window-s 0 rolls each log out once, the default restarts every 5 s: both are recorded, and the long
    rollouts drift further (a larger RMSE at their fit) on the same log."""
    import subprocess
    import sys

    from conftest import SHIPPED

    log = str(SHIPPED / "PIT" / "PIT-signal-00")
    docs = {}
    for window in ("0", "5"):
        out = tmp_path / f"w{window}.json"
        proc = subprocess.run([sys.executable, "-m", "cosim.cli", "fit", log, "--level", "log", "--window-s", window,
                               "--out", str(out), "--quiet"], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        docs[window] = json.loads(out.read_text())
    assert docs["0"]["window_s"] == 0.0 and docs["5"]["window_s"] == 5.0
    assert docs["0"]["params"]["PIT-signal-00"]["error"] > docs["5"]["params"]["PIT-signal-00"]["error"]


def test_fit_in_parallel_equals_the_serial_fit():
    folders = [f for f in find_scenarios([SHIPPED / "PIT", SHIPPED / "SIN"]) if "straight3" in f.name][:4]
    scenarios = [load(f) for f in folders]
    datas = following_datas(scenarios, progress=False)
    for level in ("log", "city"):
        serial = fit(scenarios, level, progress=False, datas=datas)
        assert fit(scenarios, level, progress=False, datas=datas, workers=2) == serial
        assert len(serial["params"]) == (4 if level == "log" else 2)


def test_fits_leave_out_lane_changes_cut_ins_and_lane_drops():
    """An agent that changes lanes at step 100 (y from lane L0 to L1 over 2 s) is masked 3 s either side of the
    moment its matched lane changes; its follower in L1, whom it cuts in front of, 3 s before and 1 s after that;
    a car on L1, which ends beside the continuing L0 (a lane drop), on every step there; nothing else."""
    from cosim.behavior.idm import CUT_IN_MASK_S, LANE_CHANGE_MASK_S

    steps = 200
    t = np.arange(steps) * DT
    speeds = np.full(steps, 10.0)
    ego = track_from_speeds(0.0, 0.0, speeds)
    changer_x = 60.0 + 10.0 * t
    changer_y = np.clip((t - 9.0) / 2.0, 0.0, 1.0) * 3.2  # from L0 (y 0) to L1 (y 3.2) between t = 9 s and 11 s
    changer = (changer_x, changer_y, np.zeros(steps), speeds, np.zeros(steps))
    follower = track_from_speeds(45.0, 3.2, speeds)  # in L1, 15 m behind the changer's x: the changer cuts in
    ahead = track_from_speeds(150.0, 0.0, speeds)  # a leader for the ego and the changer before it leaves L0
    road = straight_road(2, 900.0)
    s = scenario(road, ego, ["changer", "follower", "ahead"], [changer, follower, ahead])
    data = following_data(s)
    masked = ~data.counted & data.valid
    dt = s.dt
    # the changer: one contiguous window around its lane change (the match flips lanes mid-manoeuvre, y = 1.6)
    k_change = int(np.argmax(changer_y > 1.6))
    rows = {agent_id: i for i, agent_id in enumerate(data.ids)}
    window = np.flatnonzero(masked[rows["changer"]])
    assert abs(window[0] - (k_change - LANE_CHANGE_MASK_S[0] / dt)) <= 12
    assert abs(window[-1] - (k_change + LANE_CHANGE_MASK_S[1] / dt)) <= 12
    assert np.all(np.diff(window) == 1)
    # the follower: the changer becomes its leader (from none) once near its lane
    k_cut = int(np.argmax(data.leader[rows["follower"]] == rows["changer"]))
    assert k_cut > 0
    window = np.flatnonzero(masked[rows["follower"]])
    assert window[0] == k_cut - round(CUT_IN_MASK_S[0] / dt) and window[-1] == k_cut + round(CUT_IN_MASK_S[1] / dt)
    assert not masked[rows["ahead"]].any()
    # a lane drop: L1 ends (no successor) beside L0, which goes on
    l0, l1 = road.lanes
    drop = LaneGraph((Lane(l0.id, l0.centerline, l0.width, l0.speed_limit, successors=("N0",), left="L1"),
                      Lane(l1.id, l1.centerline[:2], l1.width, l1.speed_limit, right="L0"),
                      Lane("N0", np.array([[900.0, 0.0], [1000.0, 0.0]]), 3.2, 20.0, predecessors=("L0",))))
    queued = track_from_speeds(100.0, 3.2, np.full(steps, 2.0))
    data = following_data(scenario(drop, ego, ["queued"], [queued]))
    assert (~data.counted & data.valid)[0].all()


def test_motion_city_accuracy_names_the_profile_that_made_each_sumo_log():
    """Noise-free SUMO logs, one per city profile: the profile of least rollout error over a whole log is the one
    SUMO drove it with (the rollout equals SUMO's IDM); with the profiles' names swapped, every log is misnamed; the
    same for labels other than the city (motion_label_accuracy)."""
    cfg = SyntheticConfig(agent_noise_sigma=0.0, log_style_sigma=0.0, noise_sigma_m=0.0, radius_m=300.0)
    cities = ("PIT", "LAS", "BOS", "default")
    logs = [generate_log(c, "straight3", 5, f"{c}-motion", cfg) for c in cities]
    profiles = {c: np.array([p.v0, p.s0, p.T, p.a, p.b]) for c, p in CITY_PROFILES.items()}
    got = motion_city_accuracy(logs, profiles)
    assert got["logs"] == 4 and got["windows"] >= 4 * 15
    assert got["log_accuracy"] == 1.0 and got["log_accuracy_from_windows"] == 1.0
    assert got["right_hand_log_accuracy"] == 1.0
    swapped = {"PIT": profiles["LAS"], "LAS": profiles["PIT"], "BOS": profiles["default"],
               "default": profiles["BOS"], "SIN": profiles["SIN"]}
    assert motion_city_accuracy(logs, swapped)["log_accuracy"] == 0.0
    # any label with one profile each: the logs named by the profile that drove them, or by the next one's name
    by_label = {f"driver-{c}": profiles[c] for c in cities}
    named = motion_label_accuracy(logs, by_label, lambda s: f"driver-{s.city}")
    assert named["log_accuracy"] == named["log_accuracy_from_windows"] == 1.0 and named["logs"] == 4
    shifted = dict(zip(cities, cities[1:] + cities[:1], strict=True))
    assert motion_label_accuracy(logs, by_label, lambda s: f"driver-{shifted[s.city]}")["log_accuracy"] == 0.0
