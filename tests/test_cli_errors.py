"""Bad input through the command line: one line on stderr, a non-zero exit, nothing left behind."""

import json
import subprocess
import sys

import numpy as np
import pytest
from builders import scenario, straight_road, track_from_speeds

from cosim.core import Lane, LaneGraph
from cosim.scenario import save


def _cosim(*args):
    return subprocess.run([sys.executable, "-m", "cosim.cli", *map(str, args)], capture_output=True, text=True)


def _good(tmp_path, name="good"):
    s = scenario(straight_road(2), track_from_speeds(50.0, 0.0, np.full(20, 5.0)), ["a"],
                 [track_from_speeds(20.0, 0.0, np.full(20, 5.0))], scenario_id=name)
    return save(s, tmp_path / "in" / name)


def _edit_json(folder, edit):
    doc = json.loads((folder / "scenario.json").read_text())
    edit(doc)
    (folder / "scenario.json").write_text(json.dumps(doc))


def _edit_array(folder, key, edit):
    with np.load(folder / "arrays.npz") as npz:
        arrays = {k: npz[k] for k in npz.files}
    edit(arrays[key])
    np.savez(folder / "arrays.npz", **arrays)


def _empty(tmp_path):
    """A file that claims a lane graph with no lanes (save() refuses to write one, so it is written by hand)."""
    folder = _good(tmp_path)
    _edit_json(folder, lambda d: d.update(lanes=[], route=[]))
    with np.load(folder / "arrays.npz") as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays.update(lane_points=np.zeros((0, 2)), lane_offsets=np.zeros(1, dtype=np.int64), lane_width=np.zeros(0),
                  lane_speed_limit=np.zeros(0))
    np.savez(folder / "arrays.npz", **arrays)
    return tmp_path / "in"


def _no_steps(tmp_path):
    folder = _good(tmp_path)
    with np.load(folder / "arrays.npz") as npz:
        arrays = {k: (npz[k][..., :0] if k.split("_", 1)[1] in ("x", "y", "yaw", "vx", "vy", "valid") else npz[k])
                  for k in npz.files}
    np.savez(folder / "arrays.npz", **arrays)
    return tmp_path / "in"


def _ego_off_the_map(tmp_path):
    road = Lane("L", np.array([[0.0, 0.0], [200.0, 0.0]]), 3.2, 10.0)
    s = scenario(LaneGraph((road,)), track_from_speeds(50.0, 100.0, np.full(10, 5.0)), scenario_id="off")
    return save(s, tmp_path / "in" / "off")


CASES = {
    "missing file": (lambda tmp: tmp / "does-not-exist", [], "no such file"),
    "corrupt json": (lambda tmp: _good(tmp).joinpath("scenario.json").write_text("{{") and tmp / "in", [],
                     "corrupt scenario file"),
    "corrupt arrays": (lambda tmp: _good(tmp).joinpath("arrays.npz").write_bytes(b"\x00" * 64) and tmp / "in", [],
                       "corrupt array file"),
    "dangling lane id": (lambda tmp: _edit_json(_good(tmp), lambda d: d["lanes"][0].update(successors=["X9"]))
                         or tmp / "in", [], "unknown lane 'X9'"),
    "nan positions": (lambda tmp: _edit_array(_good(tmp), "agent_y", lambda a: a.__setitem__((0, 3), np.nan))
                      or tmp / "in", [], "non-finite y"),
    "empty lane graph": (_empty, [], "empty scenario: the lane graph has no lanes"),
    "no time steps": (_no_steps, [], "empty scenario: no time steps"),
    "negative headway": (lambda tmp: _good(tmp).parent, ["--agents", "idm", "--params", "T=-1"],
                         "IDM parameter T=-1.0 is outside"),
    "unknown params source": (lambda tmp: _good(tmp).parent, ["--agents", "idm", "--params", "city"],
                              "unknown parameter source"),
    "truth without truth": (lambda tmp: _good(tmp).parent, ["--agents", "idm", "--params", "truth"],
                            "needs ground-truth"),
    "unknown planner": (lambda tmp: _good(tmp).parent, ["--planner", "adaptive-city"], "unknown planner"),
    "ego off the map": (lambda tmp: _ego_off_the_map(tmp).parent, [], "the ego's path does not match"),
    "params from no model": (lambda tmp: _good(tmp).parent, ["--agents", "idm", "--params", "model:/no/such/model"],
                             "not a model directory"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input(tmp_path, case):
    make, extra, fragment = CASES[case]
    target = make(tmp_path)
    out = tmp_path / "out"
    proc = _cosim("run", target, *extra, "--out", out, "--quiet")
    assert proc.returncode != 0
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("cosim: error:") and fragment in lines[0], lines[0]
    assert not out.exists() or not any(out.iterdir())


def test_help_on_every_command():
    for args in ([], ["run"], ["demo"], ["train"], ["predict"]):
        proc = _cosim(*args, "--help")
        assert proc.returncode == 0 and "usage: cosim" in proc.stdout
