"""The nuPlan importer: the real log databases (map side on a GeoPackage fixture in nuPlan's schema)."""

import itertools
import sqlite3
import subprocess
import sys

import numpy as np
import pytest
from builders import SHARED_DATA, needs_data
from nuplan_fixture import corridor_map

from cosim.core import TL_RED
from cosim.errors import CosimError
from cosim.experiment.runner import RunConfig, simulate
from cosim.io.nuplan import DEFAULT_SPEED_LIMIT, REAR_AXLE_TO_CENTER_M, convert_nuplan, read_log, read_map
from cosim.scenario import load, save

DB = SHARED_DATA / "nuplan_db"
SINGAPORE = DB / "2021.09.29.01.04.10_veh-49_00808_00872.db"
UNTAGGED = DB / "2021.09.16.14.14.03_veh-45_00441_00502.db"
needs_db = needs_data("nuplan_db")


def _ego_centres(db) -> tuple[list[str], np.ndarray]:
    """Frame tokens and ego box centres of a log, straight from SQL (rear axle + 1.461 m along the yaw)."""
    con = sqlite3.connect(db)
    rows = con.execute("SELECT hex(lp.token), ep.x, ep.y, ep.qw, ep.qz FROM lidar_pc lp JOIN ego_pose ep "
                       "ON ep.token = lp.ego_pose_token ORDER BY lp.timestamp").fetchall()
    con.close()
    raw = np.array([r[1:] for r in rows])
    yaw = 2 * np.arctan2(raw[:, 3], raw[:, 2])  # the poses are level: yaw from qw, qz alone
    return [r[0].lower() for r in rows], np.column_stack([raw[:, 0] + REAR_AXLE_TO_CENTER_M * np.cos(yaw),
                                                          raw[:, 1] + REAR_AXLE_TO_CENTER_M * np.sin(yaw)])


def _map_for(db, tmp_path, epsg):
    tokens, centres = _ego_centres(db)
    keep = np.r_[True, np.linalg.norm(np.diff(centres, axis=0), axis=1) > 0.5]
    log = read_log(db)
    root = tmp_path / "maps"
    geometry = corridor_map(root / log.map_version / "9.0" / "map.gpkg", epsg, centres[keep])
    return root, geometry, tokens, centres


@needs_db
def test_scenarios_follow_nuplan_windows_ego_boxes_and_lights(tmp_path):
    root, _, tokens, centres = _map_for(SINGAPORE, tmp_path, 32648)
    scenarios = convert_nuplan(SINGAPORE, root)
    assert scenarios and all(s.num_steps == 151 and s.history.num_steps == 20 and s.dt == 0.1 for s in scenarios)
    assert all(s.lefthand and s.city == "sg-one-north" for s in scenarios)
    con = sqlite3.connect(SINGAPORE)
    tag_types = {}
    for token, kind in con.execute("SELECT hex(lidar_pc_token), type FROM scenario_tag"):
        tag_types.setdefault(token.lower(), set()).add(kind)
    for s in scenarios:
        assert s.scenario_type == max(tag_types[s.id])  # nuPlan's MAX(type) of the tagged frame
        start = tokens.index(s.id) - 60  # 3 s of 20-Hz frames before the tag
        expected = centres[start:start + 301:2]
        np.testing.assert_allclose(np.column_stack([s.ego.x[0], s.ego.y[0]]), expected, atol=1e-6)
        np.testing.assert_allclose(s.history.ego.x[0], centres[start - 40:start:2, 0], atol=1e-6)
    times = sorted((tokens.index(s.id), s.scenario_type) for s in scenarios)
    for (a, kind_a), (b, kind_b) in itertools.pairwise(times):
        assert kind_a != kind_b or b - a >= 300  # at most one scenario of a type per 15 s
    s = scenarios[0]
    frame = tokens.index(s.id) - 60 + 2 * 50
    box = con.execute("SELECT hex(track_token), x, y FROM lidar_box WHERE hex(lidar_pc_token) = ? LIMIT 1",
                      (tokens[frame].upper(),)).fetchone()
    row = s.agents.index[box[0].lower()]
    assert (s.agents.x[row, 50], s.agents.y[row, 50]) == (box[1], box[2])
    lit = [s for s in scenarios if s.traffic_lights is not None]
    assert lit and lit[0].traffic_lights.lane_ids == ("49584",)
    red = {t.lower() for (t,) in con.execute("SELECT hex(lidar_pc_token) FROM traffic_light_status WHERE "
                                              "lane_connector_id = 49584 AND status = 'red'")}
    start = tokens.index(lit[0].id) - 60
    expect_red = [tokens[start + 2 * k] in red for k in range(151)]
    assert list(lit[0].traffic_lights.states[:, 0] == TL_RED) == expect_red and any(expect_red)
    con.close()
    loaded = load(save(s, tmp_path / "scen" / s.id))
    np.testing.assert_array_equal(loaded.history.agents.x, s.history.agents.x)


@needs_db
def test_untagged_log_is_cut_on_a_stride_and_replays_in_sumo(tmp_path):
    root, _, tokens, _ = _map_for(UNTAGGED, tmp_path, 32617)
    scenarios = convert_nuplan(UNTAGGED, root, stride_s=20.0)
    starts = [tokens.index(s.id) for s in scenarios]
    assert all(s.scenario_type == "untagged" for s in scenarios)
    assert np.all(np.diff(starts) == 400) and len(scenarios) >= 2
    result, _ = simulate(scenarios[0], RunConfig("log-replay", "log", "default"))
    assert result.validity["teleports"] == 0 and result.validity["max_placement_error_m"] <= 0.5


@needs_db
def test_geopackage_layers_are_reprojected_and_linked(tmp_path):
    root, geometry, _, _ = _map_for(SINGAPORE, tmp_path, 32648)
    graph = read_map(next(root.rglob("map.gpkg")))
    lanes = graph.by_id
    assert set(lanes) == {"1001", "1002", "1003", "49584"}
    np.testing.assert_allclose(lanes["1002"].centerline, np.asarray(geometry["first"].coords), atol=0.01)
    assert lanes["1002"].left == "1001" and lanes["1001"].right == "1002"
    assert lanes["1002"].successors == ("49584",) and lanes["49584"].successors == ("1003",)
    assert lanes["49584"].is_connector and lanes["49584"].speed_limit == 8.0
    assert lanes["1003"].speed_limit == DEFAULT_SPEED_LIMIT and lanes["1002"].speed_limit == 11.0  # NaN -> default
    assert lanes["1002"].width == pytest.approx(3.5, abs=0.05)
    assert len(graph.crosswalks) == 1 and len(graph.drivable_areas) == 3


def test_bad_databases_and_maps_give_one_line_errors(tmp_path):
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"SQLite format 3\x00" + b"\xff" * 5000)
    with pytest.raises(CosimError, match="not a nuPlan log database") as info:
        read_log(junk)
    assert "junk.db" in str(info.value) and "\n" not in str(info.value)
    empty = tmp_path / "empty.db"
    sqlite3.connect(empty).execute("CREATE TABLE log (token BLOB)").connection.close()
    with pytest.raises(CosimError, match="missing tables lidar_pc, ego_pose"):
        read_log(empty)
    gpkg = tmp_path / "map.gpkg"
    sqlite3.connect(gpkg).execute("CREATE TABLE x (a)").connection.close()
    with pytest.raises(CosimError, match="not a nuPlan GeoPackage map"):
        read_map(gpkg)


@needs_db
def test_a_log_without_its_map_names_the_remedy(tmp_path):
    with pytest.raises(CosimError, match="pass --map-root"):
        convert_nuplan(SINGAPORE, None)
    with pytest.raises(CosimError, match=r"no map\.gpkg for sg-one-north"):
        convert_nuplan(SINGAPORE, tmp_path)


@needs_db
def test_inferred_map_follows_the_recorded_paths_and_replays(tmp_path):
    scenarios = convert_nuplan(SINGAPORE, None, infer_map=True)
    assert scenarios and all(s.traffic_lights is None and s.metadata["map"].startswith("inferred") for s in scenarios)
    s = scenarios[0]
    points = np.concatenate([lane.centerline for lane in s.lane_graph.lanes])
    ego = np.column_stack([s.ego.x[0], s.ego.y[0]])
    distance = np.linalg.norm(ego[:, None] - points[None], axis=2).min(axis=1)
    assert np.median(distance) < 1.0  # the ego's own path is one of the lanes (smoothed, ~1 m point spacing)
    chained = [lane for lane in s.lane_graph.lanes if lane.successors]
    assert chained  # long paths are chains of linked pieces
    result, _ = simulate(s, RunConfig("log-replay", "log", "default"))
    assert result.validity["teleports"] == 0
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "convert", str(SINGAPORE), "--infer-map", "--map-root",
                           str(tmp_path), "--out", str(tmp_path / "x")], capture_output=True, text=True)
    assert proc.returncode == 2 and "exclude each other" in proc.stderr


@needs_db
def test_steps_take_frames_by_time_and_a_dropped_frame_voids_only_its_window(tmp_path):
    """A copy of the untagged log with one lidar frame deleted: the scenario whose window holds the gap is left out
    with a warning (stepping by frame index would have taken a 0.15-s step there), the others are unchanged."""
    import shutil
    import warnings

    from cosim.errors import CosimWarning

    root, _, tokens, _ = _map_for(UNTAGGED, tmp_path, 32617)
    before = convert_nuplan(UNTAGGED, root, stride_s=20.0)
    gap = tokens.index(before[1].id) + 12  # inside the second scenario: the frame of its step 6 after the tag
    copy = tmp_path / UNTAGGED.name
    shutil.copyfile(UNTAGGED, copy)
    con = sqlite3.connect(copy)
    con.execute("DELETE FROM lidar_pc WHERE hex(token) = ?", (tokens[gap].upper(),))
    con.commit()
    con.close()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        after = convert_nuplan(copy, root, stride_s=20.0)
    messages = [str(w.message) for w in caught if issubclass(w.category, CosimWarning)]
    assert len(messages) == 1 and "a frame is missing" in messages[0] and str(copy) in messages[0]
    kept = {s.id for s in after}
    assert before[1].id not in kept and kept == {s.id for s in before} - {before[1].id}
    for s in after:
        old = next(b for b in before if b.id == s.id)
        np.testing.assert_array_equal(s.ego.x, old.ego.x)
