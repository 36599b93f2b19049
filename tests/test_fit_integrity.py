"""Fits never pass off nothing as a result: no identifiable agent -> no parameters, the run falls back to nuPlan's
defaults and says so; refinement stays inside the grid; every entry says whether it is reliable, by the written
rule."""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from builders import scenario, straight_road, track_from_speeds
from conftest import SHIPPED

from cosim.behavior.fit import DEFAULT_GRID, MIN_RELIABLE_AGENTS, fit, fit_logs
from cosim.behavior.idm import following_data
from cosim.core import PARAM_NAMES, RunConfig
from cosim.experiment.runner import simulate
from cosim.scenario import load, save


def _free_scene():
    """Two agents cruising alone on their own lanes, far from everyone: nobody follows anybody."""
    steps = 100
    ego = track_from_speeds(0.0, 0.0, np.full(steps, 8.0))
    a = track_from_speeds(300.0, 0.0, np.full(steps, 9.0))
    b = track_from_speeds(150.0, 3.2, np.full(steps, 10.0))
    return scenario(straight_road(2, 900.0), ego, ["A", "B"], [a, b], scenario_id="free", city="NOWHERE")


def _cut(s, ids):
    a = s.agents
    rows = sorted(a.index[i] for i in ids)
    return replace(s, agents=replace(a, ids=tuple(a.ids[r] for r in rows), types=tuple(a.types[r] for r in rows),
                                     **{f: getattr(a, f)[rows] for f in ("length", "width", "x", "y", "yaw", "vx",
                                                                          "vy", "valid")}))


def _two_followers():
    """A shipped log cut down to a chain of three agents (one leading one leading one): two of them follow."""
    s = load(SHIPPED / "PIT" / "PIT-straight3-00")
    data = following_data(s)
    for r in np.flatnonzero(data.identifiable()):
        leaders = data.leader[r][data.valid[r] & (data.leader[r] >= 0)]
        if not len(leaders):
            continue
        lead = int(np.bincount(leaders).argmax())
        second = data.leader[lead][data.valid[lead] & (data.leader[lead] >= 0)]
        if not len(second):
            continue
        cut = _cut(s, [data.ids[r], data.ids[lead], data.ids[int(np.bincount(second).argmax())]])
        if following_data(cut).identifiable().sum() == 2:
            return cut
    raise AssertionError("no chain of three agents in the shipped log")


def test_a_scene_without_followers_has_no_fit_and_runs_on_defaults_with_a_warning(tmp_path):
    s = _free_scene()
    data = following_data(s)
    assert not data.identifiable().any()
    f, left_out = fit_logs([data])
    assert f.params is None and f.n_agents == 0 and left_out == 2 and not f.reliable("log")
    doc = fit([s], "log", progress=False)
    entry = doc["params"]["free"]
    assert entry == {"fitted": False, "error": None, "n_agents": 0, "follow_s": 0.0, "reliable": False}
    assert not any(k in entry for k in PARAM_NAMES) and doc["unfitted"] == 1
    path = tmp_path / "fit.json"
    path.write_text(json.dumps(doc))
    fitted, history = simulate(s, RunConfig(agents="idm", params=f"file:{path}"))
    default, reference = simulate(s, RunConfig(agents="idm", params="default"))
    assert np.array_equal(history.agent_states, reference.agent_states, equal_nan=True)
    assert len(fitted.warnings) == 1 and "has no fit" in fitted.warnings[0] and str(path) in fitted.warnings[0]
    assert default.warnings == () and "warnings" not in default.to_dict()


def test_cosim_fit_says_how_many_entries_are_unreliable(tmp_path):
    folder = save(_free_scene(), tmp_path / "free")
    out = tmp_path / "fit.json"
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "fit", str(folder), "--level", "log", "--out",
                           str(out), "--quiet"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "1 entries without a fit" in proc.stdout and "1 unreliable" in proc.stdout


def test_two_agents_give_a_fit_inside_the_grid_marked_unreliable():
    s = _two_followers()
    data = following_data(s)
    assert data.identifiable().sum() == 2
    f, _ = fit_logs([data], window_s=5.0)
    assert f.params is not None and f.n_agents == 2 < MIN_RELIABLE_AGENTS["log"] and not f.reliable("log")
    for name, value in zip(PARAM_NAMES, f.params, strict=True):
        assert min(DEFAULT_GRID[name]) <= value <= max(DEFAULT_GRID[name])


def test_refinement_never_leaves_the_grid():
    # the true T of PIT is 0.5 s: on a grid of T in [1.2, 1.5] the best fit sits on the lower edge, not below it
    s = load(SHIPPED / "PIT" / "PIT-signal-00")
    grid = {**DEFAULT_GRID, "T": (1.2, 1.5)}
    f, _ = fit_logs([following_data(s)], grid, window_s=5.0)
    assert f.params[PARAM_NAMES.index("T")] == pytest.approx(1.2)
    assert "T" in f.at_bound and not f.reliable("log")
    doc_entry = f.to_dict("log")
    assert doc_entry["at_bound"] == list(f.at_bound) and doc_entry["reliable"] is False
