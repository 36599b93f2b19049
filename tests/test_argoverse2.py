"""The Argoverse 2 importer on the real files in ../shared/data: frames, map topology, runs, and bad input."""

import json

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pyarrow.parquet as parquet
import pytest
from builders import SHARED_DATA, needs_data
from scipy.spatial.transform import Rotation

from cosim.errors import CosimError
from cosim.experiment.runner import RunConfig, simulate
from cosim.io.argoverse2 import EGO_REAR_AXLE_TO_CENTER_M, convert_forecasting, convert_sensor_log

AV2 = SHARED_DATA / "argoverse2"
FORECAST = AV2 / "forecasting" / "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
SENSOR = AV2 / "sensor_logs" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
pytestmark = needs_data("argoverse2")


def test_forecasting_tracks_and_map_match_the_files():
    s = convert_forecasting(FORECAST)
    rows = parquet.read_table(next(FORECAST.glob("*.parquet"))).to_pydict()
    assert s.city == "austin" and s.num_steps == 110 and s.dt == 0.1
    av = [i for i, t in enumerate(rows["track_id"]) if t == "AV"]
    k = av[37]
    step = rows["timestep"][k]
    assert s.ego.x[0, step] == rows["position_x"][k] and s.ego.yaw[0, step] == rows["heading"][k]
    assert set(s.agents.ids) == set(rows["track_id"]) - {"AV"}
    kinds = dict(zip(rows["track_id"], rows["object_type"], strict=True))
    for agent_id, kind in zip(s.agents.ids, s.agents.types, strict=True):
        expected = {"vehicle": "vehicle", "pedestrian": "pedestrian", "cyclist": "bicycle"}.get(kinds[agent_id],
                                                                                              "static")
        assert kind == expected
    doc = json.loads(next(FORECAST.glob("log_map_archive_*.json")).read_text())
    vehicle = {k: v for k, v in doc["lane_segments"].items() if v["lane_type"] in ("VEHICLE", "BUS")}
    assert {lane.id for lane in s.lane_graph.lanes} == set(vehicle)
    for lane in s.lane_graph.lanes:  # successors are the file's, restricted to vehicle lanes
        assert set(lane.successors) == {str(x) for x in vehicle[lane.id]["successors"] if str(x) in vehicle}


def test_sensor_log_boxes_are_moved_to_the_city_frame():
    s = convert_sensor_log(SENSOR)
    ann = feather.read_table(SENSOR / "annotations.feather").to_pydict()
    pose = feather.read_table(SENSOR / "city_SE3_egovehicle.feather").to_pydict()
    sweeps = sorted(set(ann["timestamp_ns"]))
    assert s.num_steps == len(sweeps) == 156 and s.city == "pittsburgh"
    k = next(i for i, c in enumerate(ann["category"]) if c == "REGULAR_VEHICLE")
    t = ann["timestamp_ns"][k]
    j = int(np.argmin(np.abs(np.array(pose["timestamp_ns"]) - t)))  # the nearest ego pose, composed by scipy
    ego_rot = Rotation.from_quat([pose[q][j] for q in ("qx", "qy", "qz", "qw")])
    ego_t = np.array([pose[c][j] for c in ("tx_m", "ty_m", "tz_m")])
    world = ego_rot.apply([ann[c][k] for c in ("tx_m", "ty_m", "tz_m")]) + ego_t
    yaw = (ego_rot * Rotation.from_quat([ann[q][k] for q in ("qx", "qy", "qz", "qw")])).as_euler("zyx")[0]
    row, step = s.agents.index[ann["track_uuid"][k]], sweeps.index(t)
    assert np.hypot(s.agents.x[row, step] - world[0], s.agents.y[row, step] - world[1]) < 0.05
    assert abs((s.agents.yaw[row, step] - yaw + np.pi) % (2 * np.pi) - np.pi) < 1e-3
    ego_yaw = ego_rot.as_euler("zyx")[0]
    centre = ego_t[:2] + EGO_REAR_AXLE_TO_CENTER_M * np.array([np.cos(ego_yaw), np.sin(ego_yaw)])
    assert np.hypot(*(np.array([s.ego.x[0, step], s.ego.y[0, step]]) - centre)) < 0.05
    # the sensor-log maps have no centerlines: they are the boundaries' mean, which lies between them
    lane = s.lane_graph.lanes[0]
    assert lane.width > 2.0 and lane.centerline.shape[0] >= 24


@pytest.mark.parametrize("convert, folder", [(convert_forecasting, FORECAST), (convert_sensor_log, SENSOR)])
def test_real_logs_replay_in_sumo_without_teleports(convert, folder):
    s = convert(folder)
    result, _ = simulate(s, RunConfig("log-replay", "log", "default"))
    assert result.validity["teleports"] == 0 and result.validity["max_placement_error_m"] <= 0.5
    assert result.realism["n_agents"] > 5


def test_bad_files_give_one_line_errors(tmp_path):
    folder = tmp_path / "broken"
    folder.mkdir()
    data = next(FORECAST.glob("*.parquet")).read_bytes()
    (folder / "scenario_x.parquet").write_bytes(data[: len(data) // 2])
    (folder / "log_map_archive_x.json").write_text(next(FORECAST.glob("*.json")).read_text())
    with pytest.raises(CosimError, match="unreadable parquet file") as info:
        convert_forecasting(folder)
    assert "scenario_x.parquet" in str(info.value) and "\n" not in str(info.value)
    parquet.write_table(pa.table({"track_id": ["AV"], "timestep": [0]}), folder / "scenario_x.parquet")
    with pytest.raises(CosimError, match="missing columns"):
        convert_forecasting(folder)
    (folder / "scenario_x.parquet").write_bytes(data)
    (folder / "log_map_archive_x.json").write_text('{"lane_segments": ')
    with pytest.raises(CosimError, match="corrupt map JSON"):
        convert_forecasting(folder)
