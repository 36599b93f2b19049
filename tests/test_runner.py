"""The closed-loop runner end to end: reactive followers, realism, determinism, the SUMO bundle."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
import sumolib
from builders import DT, scenario, straight_road, track_from_speeds
from conftest import SHIPPED
from defusedxml import ElementTree

from cosim.core.history import SimulationHistory
from cosim.experiment.runner import RunConfig, run_many, run_scenario, simulate
from cosim.scenario import find_scenarios, load, save


def _braking_ego_scenario():
    """Ego cruises at 10 m/s for 5 s, brakes at -3 m/s^2 to a stop and waits; a follower starts at its IDM
    equilibrium gap behind it."""
    steps = 200
    t = np.arange(steps) * DT
    speed = np.clip(10.0 - 3.0 * np.clip(t - 5.0, 0.0, None), 0.0, None)
    ego = track_from_speeds(100.0, 0.0, speed)
    params = {"v0": 12.0, "s0": 2.0, "T": 1.0, "a": 1.5, "b": 2.5}
    gap = (params["s0"] + 10.0 * params["T"]) / np.sqrt(1 - (10.0 / params["v0"]) ** 4)
    follower = track_from_speeds(100.0 - 4.5 - gap, 0.0, np.full(steps, 10.0))
    valid = np.zeros((1, steps), dtype=bool)
    valid[0, :20] = True  # the log loses the follower after 2 s: the simulation must not need its future
    s = scenario(straight_road(1, 800.0), ego, ["F"], [follower],
                 metadata={"truth": {"agents": {"F": params}}})
    from dataclasses import replace

    return replace(s, agents=replace(s.agents, valid=valid)), params


def test_follower_brakes_when_the_replayed_ego_brakes():
    s, params = _braking_ego_scenario()
    result, history = simulate(s, RunConfig(agents="idm", params="truth"))
    f = history.agent_states[0]
    assert history.agent_present[0].all()
    speed = f[:, 3]
    onset = 50  # the ego starts braking at t = 5.0 s
    assert np.all(np.abs(np.diff(speed[5:onset])) < 0.05)  # steady following before
    decel = -np.diff(speed) / DT
    reaction = np.flatnonzero(decel[onset:] > 0.5)[0] * DT
    assert reaction <= 0.5  # SUMO followers react within a few steps (one-step latency of moved vehicles)
    assert speed[-1] < 0.05
    gap = history.ego[:, 0] - f[:, 0] - 4.5
    assert gap.min() > 0.8 * params["s0"]
    assert result.validity["collisions"] == []
    assert result.validity["teleports"] == 0
    # the ego was placed exactly on its log
    assert np.abs(history.ego[:, 0] - s.ego.x[0]).max() < 1e-3


def test_log_mode_replays_agents_exactly():
    s, _ = _braking_ego_scenario()
    result, history = simulate(s, RunConfig(agents="log"))
    valid = s.agents.valid[0]
    assert np.array_equal(history.agent_present[0], valid)  # appears and leaves as its valid mask says
    assert np.abs(history.agent_states[0, valid, 0] - s.agents.x[0, valid]).max() < 1e-3
    assert result.realism["ade_m"] < 1e-3


@pytest.fixture(scope="module")
def shipped_subset(tmp_path_factory):
    """Two logs per city: one intersection (signals, turns, left-hand SIN), one other layout."""
    folders = [p for p in find_scenarios([SHIPPED]) if p.name.endswith(("intersection-00", "onramp-01"))]
    assert len(folders) == 10
    return folders


def test_same_seed_same_histories_serial_and_parallel(tmp_path, shipped_subset):
    config = RunConfig(agents="idm", params="truth", seed=7)
    run_many(shipped_subset, config, tmp_path / "serial", workers=1, progress=False)
    run_many(shipped_subset, config, tmp_path / "parallel", workers=2, progress=False)
    for folder in shipped_subset:
        sid = folder.name
        a = SimulationHistory.load(tmp_path / "serial" / sid / "history.npz")
        b = SimulationHistory.load(tmp_path / "parallel" / sid / "history.npz")
        assert np.array_equal(a.ego, b.ego, equal_nan=True)
        assert np.array_equal(a.agent_states, b.agent_states, equal_nan=True)
        assert np.array_equal(a.agent_present, b.agent_present)
        assert a.events == b.events
        ra = json.loads((tmp_path / "serial" / sid / "result.json").read_text())
        rb = json.loads((tmp_path / "parallel" / sid / "result.json").read_text())
        assert ra["realism"] == rb["realism"] and ra["validity"] == rb["validity"]


def test_truth_parameters_are_more_realistic_than_defaults_in_every_city(tmp_path):
    folders = find_scenarios([SHIPPED])
    _, truth = run_many(folders, RunConfig(agents="idm", params="truth"), tmp_path / "t", workers=2,
                        progress=False)
    _, default = run_many(folders, RunConfig(agents="idm", params="default"), tmp_path / "d", workers=2,
                          progress=False)
    assert set(truth["cities"]) == {"default", "PIT", "BOS", "SIN", "LAS"}
    for city, block in truth["cities"].items():
        assert block["n"] >= 10
        assert block["ade_m"] < default["cities"][city]["ade_m"], city
        assert block["teleports"] == 0


def test_outputs_and_bundle_open_in_sumo(tmp_path, shipped_subset):
    folder = shipped_subset[0]
    result = run_scenario(folder, RunConfig(agents="idm", params="truth"), tmp_path, fcd=True)
    out = tmp_path / folder.name
    assert sorted(p.name for p in out.iterdir()) == ["fcd.xml", "history.npz", "network.net.xml", "replay.sumocfg",
                                                      "result.json", "routes.rou.xml"]
    steps = ElementTree.parse(out / "fcd.xml").getroot().findall("timestep")
    assert len(steps) == load(folder).num_steps and {v.get("id") for v in steps[0]} >= {"ego"}
    for key in ("teleports", "collisions", "insertion_failures", "max_placement_error_m", "emergency_brakes",
                "unmatched_agents"):
        assert key in result.validity
    assert set(result.timing) >= {"wall_s", "steps", "sim_ms_per_step"}
    assert set(result.realism) >= {"ade_m", "fde_m"}
    # the same loader sumo-gui uses: the converted network and routes run in plain sumo
    proc = subprocess.run([sumolib.checkBinary("sumo"), "-n", str(out / "network.net.xml"), "-r",
                           str(out / "routes.rou.xml"), "--end", "20", "--no-step-log", "true"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    replay = subprocess.run([sumolib.checkBinary("sumo"), "-c", str(out / "replay.sumocfg"), "--no-step-log", "true"],
                            capture_output=True, text=True)
    assert replay.returncode == 0, replay.stderr  # the config SUMO's fcdReplay.py opens in sumo-gui
    vehicles = ElementTree.parse(out / "routes.rou.xml").getroot().findall("vehicle")
    assert len(vehicles) == 1 + result.realism["n_agents"] and vehicles[0].get("depart") == "0.00"


def test_cli_run_writes_summary(tmp_path, shipped_subset):
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(shipped_subset[1]), "--agents", "idm",
                           "--params", "v0=8,s0=2,T=1.2,a=1.5,b=2.5", "--out", str(tmp_path / "r"), "--quiet"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["overall"]["n"] == 1
    assert summary["config"]["params"] == "v0=8,s0=2,T=1.2,a=1.5,b=2.5"
    routes = (tmp_path / "r" / shipped_subset[1].name / "routes.rou.xml").read_text()
    assert 'tau="1.2"' in routes and 'minGap="2.0"' in routes and 'maxSpeed="8.0"' in routes


def test_save_roundtrip_of_generated_scenario_runs(tmp_path):
    s, _ = _braking_ego_scenario()
    folder = save(s, tmp_path / "hand")
    result = run_scenario(folder, RunConfig(agents="idm", params="default"), tmp_path / "out")
    assert result.realism["n_agents"] == 1


def test_cli_evaluate_tables(tmp_path, shipped_subset):
    out = tmp_path / "r"
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", *map(str, shipped_subset[:4]), "--out", str(out),
                           "--quiet"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "NR-CLS" in proc.stdout
    results = [json.loads(p.read_text()) for p in sorted(out.glob("*/result.json"))]
    scores = [r["metrics"]["score"] for r in results]
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "evaluate", str(out), "--by", "city", "--format",
                           "json"], capture_output=True, text=True)
    doc = json.loads(proc.stdout)
    assert doc["overall"]["n"] == 4 and doc["overall"]["score"] == pytest.approx(100 * np.mean(scores), abs=0.01)
    assert sum(g["n"] for g in doc["groups"].values()) == 4
    csv_out = subprocess.run([sys.executable, "-m", "cosim.cli", "evaluate", str(out), "--format", "csv"],
                             capture_output=True, text=True).stdout.splitlines()
    assert csv_out[0].startswith("group,n,NR-CLS,no_ego_at_fault_collisions") and csv_out[-1].startswith("overall,4,")
    md = subprocess.run([sys.executable, "-m", "cosim.cli", "evaluate", str(out), "--by", "type"],
                        capture_output=True, text=True).stdout
    assert md.startswith("| type | n | NR-CLS |") and "| overall | 4 |" in md
    assert doc["score_kind"] == "NR-CLS"
    bad = subprocess.run([sys.executable, "-m", "cosim.cli", "evaluate", str(tmp_path / "nothing")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1


def test_corrected_metrics_switch_is_recorded(tmp_path, shipped_subset):
    result = run_scenario(shipped_subset[0], RunConfig(corrected_metrics=True), tmp_path)
    assert result.metric_details["variant"] == "corrected"
    assert result.metric_details["collision_sources_agree"]
    assert set(result.metrics) == {"no_ego_at_fault_collisions", "drivable_area_compliance",
                                      "driving_direction_compliance", "ego_is_making_progress",
                                      "ego_progress_along_expert_route", "time_to_collision_within_bound",
                                      "speed_limit_compliance", "ego_is_comfortable", "score"}


def test_evaluate_names_its_score_and_warns_about_incomplete_folders(tmp_path, shipped_subset):
    out = tmp_path / "r"
    cli = [sys.executable, "-m", "cosim.cli"]
    subprocess.run([*cli, "run", *map(str, shipped_subset[:2]), "--out", str(out), "--quiet"], check=True,
                   capture_output=True)
    proc = subprocess.run([*cli, "evaluate", str(out)], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.startswith("| group | n | NR-CLS |") and proc.stderr == ""
    (out / "summary.json").unlink()
    (out / ".PIT-x.abc123").mkdir()  # what an interrupted run leaves behind
    subprocess.run([*cli, "run", str(shipped_subset[2]), "--agents", "idm", "--out", str(tmp_path / "i"), "--quiet"],
                   check=True, capture_output=True)
    shutil.copytree(tmp_path / "i" / shipped_subset[2].name, out / shipped_subset[2].name)
    proc = subprocess.run([*cli, "evaluate", str(out), "--format", "csv"], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.startswith("group,n,CLS,")
    warnings = proc.stderr.splitlines()
    assert any("no summary.json" in w for w in warnings) and any("1 runs did not finish" in w for w in warnings)
    assert any("mixes 2 runs with log agents (NR-CLS) and 1 with IDM agents (R-CLS)" in w for w in warnings)
    assert all(w.startswith("cosim: warning: ") for w in warnings)
