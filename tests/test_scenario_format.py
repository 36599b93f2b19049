"""The on-disk format: exact round trip and every validation error path."""

import json
from dataclasses import replace

import numpy as np
import pytest
from builders import curved_road, scenario, straight_road, track_from_speeds, tracks
from conftest import SHIPPED

from cosim.core import Lane, LaneGraph, Tracks, TrafficLights
from cosim.errors import CosimError
from cosim.scenario import FORMAT_VERSION, load, save


def _sample():
    graph = curved_road()
    steps = 30
    ego = track_from_speeds(-90.0, -100.0, np.full(steps, 5.0))
    other = track_from_speeds(-80.0, -100.0, np.linspace(6.0, 3.0, steps))
    valid = np.ones((1, steps), dtype=bool)
    valid[0, :4] = False
    s = scenario(graph, ego, ["a1"], [other], route=("A0", "C0", "R0"), goal=np.array([1.0, 2.0, 0.5]),
                 traffic_lights=TrafficLights(("C0",), np.zeros((steps, 1), dtype=np.int8)),
                 metadata={"truth": {"agents": {"a1": {"v0": 10.0}}}, "note": "x"})
    return replace(s, agents=replace(s.agents, valid=valid))


def test_round_trip_is_exact(tmp_path):
    original = _sample()
    save(original, tmp_path / "s")
    loaded = load(tmp_path / "s")
    for name in ("id", "dataset", "city", "scenario_type", "dt", "route", "lefthand", "metadata"):
        assert getattr(loaded, name) == getattr(original, name)
    assert np.array_equal(loaded.goal, original.goal)
    for a, b in zip(loaded.lane_graph.lanes, original.lane_graph.lanes, strict=True):
        assert (a.id, a.width, a.speed_limit, a.predecessors, a.successors, a.left, a.right, a.is_connector) == \
               (b.id, b.width, b.speed_limit, b.predecessors, b.successors, b.left, b.right, b.is_connector)
        assert np.array_equal(a.centerline, b.centerline) and a.centerline.dtype == b.centerline.dtype
    for field in ("length", "width", "x", "y", "yaw", "vx", "vy", "valid"):
        for which in ("ego", "agents"):
            got, want = getattr(getattr(loaded, which), field), getattr(getattr(original, which), field)
            assert got.dtype == want.dtype and np.array_equal(got, want)
    assert np.array_equal(loaded.traffic_lights.states, original.traffic_lights.states)
    # saving the loaded scenario again gives the same JSON document
    save(loaded, tmp_path / "t")
    assert (tmp_path / "s" / "scenario.json").read_text() == (tmp_path / "t" / "scenario.json").read_text()


def test_shipped_scenarios_load():
    loaded = load(next(SHIPPED.glob("*/*")))
    assert loaded.num_steps == 200 and loaded.dt == pytest.approx(0.1)


def _saved(tmp_path, s=None):
    folder = tmp_path / "bad"
    save(s or _sample(), folder)
    return folder


def _edit_json(folder, edit):
    doc = json.loads((folder / "scenario.json").read_text())
    edit(doc)
    (folder / "scenario.json").write_text(json.dumps(doc))


def _edit_arrays(folder, **changes):
    with np.load(folder / "arrays.npz") as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays.update(changes)
    np.savez(folder / "arrays.npz", **arrays)


def _expect(folder, *fragments):
    with pytest.raises(CosimError) as info:
        load(folder)
    message = str(info.value)
    assert "\n" not in message and str(folder) in message
    for fragment in fragments:
        assert fragment in message, message


def test_missing_folder_and_files(tmp_path):
    _expect(tmp_path / "nowhere", "no scenario.json")
    folder = _saved(tmp_path)
    (folder / "arrays.npz").unlink()
    _expect(folder, "missing arrays.npz")


def test_corrupt_files(tmp_path):
    folder = _saved(tmp_path)
    (folder / "scenario.json").write_text("{not json")
    _expect(folder, "corrupt scenario file")
    folder = _saved(tmp_path)
    (folder / "arrays.npz").write_bytes(b"PK\x03\x04 garbage")
    _expect(folder, "corrupt array file")


def test_wrong_format_and_version(tmp_path):
    folder = _saved(tmp_path)
    _edit_json(folder, lambda d: d.update(format="other"))
    _expect(folder, "not a cosim-scenario file")
    folder = _saved(tmp_path)
    _edit_json(folder, lambda d: d.update(version=FORMAT_VERSION + 1))
    _expect(folder, "unsupported format version")


def test_missing_key_is_malformed(tmp_path):
    folder = _saved(tmp_path)
    _edit_json(folder, lambda d: d.pop("lanes"))
    _expect(folder, "malformed scenario", "lanes")


@pytest.mark.parametrize("where", ["successors", "predecessors", "left", "route", "traffic_light_lanes"])
def test_dangling_lane_ids(tmp_path, where):
    folder = _saved(tmp_path)

    def edit(doc):
        if where == "route":
            doc["route"] = ["A0", "GHOST"]
        elif where == "traffic_light_lanes":
            doc["traffic_light_lanes"] = ["GHOST"]
        elif where == "left":
            doc["lanes"][0]["left"] = "GHOST"
        else:
            doc["lanes"][0][where] = ["GHOST"]

    _edit_json(folder, edit)
    _expect(folder, "unknown lane 'GHOST'")


def test_nan_position_at_valid_step(tmp_path):
    folder = _saved(tmp_path)
    with np.load(folder / "arrays.npz") as npz:
        x = npz["agent_x"].copy()
    x[0, 10] = np.nan
    _edit_arrays(folder, agent_x=x)
    _expect(folder, "non-finite x")


def test_nan_at_invalid_step_is_allowed(tmp_path):
    folder = _saved(tmp_path)
    with np.load(folder / "arrays.npz") as npz:
        x = npz["agent_x"].copy()
    x[0, 1] = np.nan  # the agent is not valid at step 1
    _edit_arrays(folder, agent_x=x)
    assert np.isnan(load(folder).agents.x[0, 1])


def test_empty_scenarios(tmp_path):
    s = _sample()
    with pytest.raises(CosimError, match="no lanes"):
        save(replace(s, lane_graph=LaneGraph(())), tmp_path / "e1")
    empty = tracks(["ego"], [tuple(np.zeros(0) for _ in range(5))])
    with pytest.raises(CosimError, match="no time steps"):
        save(replace(s, ego=empty, agents=replace(s.agents, x=np.zeros((1, 0)))), tmp_path / "e2")
    assert not (tmp_path / "e1").exists() and not (tmp_path / "e2").exists()


@pytest.mark.parametrize("dt", [0.0, -0.1, float("nan")])
def test_bad_dt(tmp_path, dt):
    folder = _saved(tmp_path)
    _edit_json(folder, lambda d: d.update(dt=dt))
    _expect(folder, "dt must be a positive number")


def test_shape_mismatch(tmp_path):
    folder = _saved(tmp_path)
    _edit_arrays(folder, agent_y=np.zeros((1, 5)))
    _expect(folder, "agents: y must have shape (1, 30)")


def test_other_invalid_content(tmp_path):
    s = _sample()
    bad_lane = replace(s.lane_graph.lanes[0], width=-1.0)
    cases = [
        (replace(s, lane_graph=LaneGraph((bad_lane, *s.lane_graph.lanes[1:]))), "width must be at least 0.5 m"),
        (replace(s, lane_graph=LaneGraph((replace(bad_lane, width=0.01), *s.lane_graph.lanes[1:]))), "at least 0.5"),
        (replace(s, lane_graph=LaneGraph((Lane("A0", np.zeros((2, 2)), 3.0, 10.0),))), "shorter than 0.01 m"),
        (replace(s, ego=Tracks.empty(30), agents=Tracks.empty(30)), "neither an ego nor agents"),
        (replace(s, lane_graph=LaneGraph((*s.lane_graph.lanes, s.lane_graph.lanes[0]))), "duplicate lane ids"),
        (replace(s, agents=replace(s.agents, types=("spaceship",))), "unknown agent type"),
        (replace(s, ego=replace(s.ego, valid=np.zeros_like(s.ego.valid))), "ego must be valid"),
        (replace(s, agents=replace(s.agents, ids=("ego",))), "reserved"),
        (replace(s, traffic_lights=TrafficLights(("C0",), np.full((30, 1), 7, dtype=np.int8))), "traffic-light"),
        (replace(s, metadata={"x": float("nan")}), "metadata is not plain JSON"),
        (replace(s, lane_graph=LaneGraph((Lane("A0", np.zeros((1, 2)), 3.0, 10.0),))), "centerline must have"),
        (replace(s, lane_graph=LaneGraph((replace(s.lane_graph.lanes[0], polygon=np.zeros((2, 2))),
                                          *s.lane_graph.lanes[1:]))), "polygon must be"),
    ]
    for bad, fragment in cases:
        with pytest.raises(CosimError, match=fragment):
            save(bad, tmp_path / "x")
        assert not (tmp_path / "x").exists()


def test_failed_save_keeps_previous_scenario(tmp_path):
    folder = _saved(tmp_path)
    before = (folder / "scenario.json").read_text()
    with pytest.raises(CosimError):
        save(replace(_sample(), dt=-1.0), folder)
    assert (folder / "scenario.json").read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["bad"]


def test_straight_road_helper_is_valid(tmp_path):
    s = scenario(straight_road(), track_from_speeds(10.0, 0.0, np.full(5, 3.0)))
    assert load(save(s, tmp_path / "ok")).num_steps == 5


def test_lane_polygons_round_trip_and_files_without_them_are_unchanged(tmp_path):
    """A source's lane outlines are saved and loaded exactly (a lane without one stays None); a scenario without any
    writes no polygon arrays, so its files (and every content hash of them) are what they were."""
    import zipfile

    original = _sample()
    save(original, tmp_path / "plain")
    with zipfile.ZipFile(tmp_path / "plain" / "arrays.npz") as z:
        assert not any("polygon" in name for name in z.namelist())
    outline = np.array([[-100.0, -101.6], [-5.0, -101.6], [-5.0, -98.4], [-100.0, -98.4]])
    lanes = (replace(original.lane_graph.lanes[0], polygon=outline), *original.lane_graph.lanes[1:])
    with_outline = replace(original, lane_graph=LaneGraph(lanes))
    save(with_outline, tmp_path / "outlined")
    loaded = load(tmp_path / "outlined").lane_graph.lanes
    assert np.array_equal(loaded[0].polygon, outline) and all(lane.polygon is None for lane in loaded[1:])
