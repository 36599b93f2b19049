"""The ScenarioNet importer: the restricted unpickler, topology inferred from geometry, and the real nuScenes files."""

import os
import pickle

import numpy as np
import pytest
from builders import SHARED_DATA, needs_data

from cosim.errors import CosimError
from cosim.experiment.runner import RunConfig, simulate
from cosim.io.scenarionet import DEFAULT_SPEED_LIMIT, convert_scenarionet

NUSC = SHARED_DATA / "nuscenes_mini_scenarionet"


def _track(kind, xs, ys, heading, length=4.5, width=1.9):
    n = len(xs)
    return {"type": kind, "metadata": {}, "state": {
        "position": np.column_stack([xs, ys, np.zeros(n)]), "heading": np.full(n, heading),
        "velocity": np.column_stack([np.full(n, 10.0), np.zeros(n)]), "valid": np.ones(n, dtype=bool),
        "length": np.full((n, 1), length), "width": np.full((n, 1), width), "height": np.ones((n, 1))}}


def _hand_scene(location="boston-seaport"):
    """Lane A (y = 0, x 0..100) then B (x 100..200); C runs 3.5 m left of A over the same stretch."""
    line = lambda x0, x1, y: np.column_stack([np.linspace(x0, x1, 11), np.full(11, y), np.zeros(11)])  # noqa: E731
    box = lambda x0, x1, y: np.array([[x0, y - 1.75], [x1, y - 1.75], [x1, y + 1.75], [x0, y + 1.75]])  # noqa: E731
    features = {"A": {"type": "LANE_SURFACE_STREET", "polyline": line(0, 100, 0), "polygon": box(0, 100, 0)},
                "B": {"type": "LANE_SURFACE_STREET", "polyline": line(100, 200, 0), "polygon": box(100, 200, 0)},
                "C": {"type": "LANE_SURFACE_STREET", "polyline": line(0, 100, 3.5), "polygon": box(0, 100, 3.5)},
                "W": {"type": "ROAD_LINE_SOLID_SINGLE_WHITE", "polyline": line(0, 100, -1.75)[:, :2]}}
    t = np.arange(30) * 1.0
    tracks = {"ego": _track("VEHICLE", 10 + t, np.zeros(30), 0.0, length=1.73, width=4.08),  # nuScenes' swap
              "car": _track("VEHICLE", 30 + t, np.full(30, 3.5), 0.0),
              "ped": _track("PEDESTRIAN", np.full(30, 50.0), np.full(30, -5.0), 1.5, 0.5, 0.5)}
    return {"id": "hand", "version": "test", "length": 30, "dynamic_map_states": {}, "map_features": features,
            "tracks": tracks, "metadata": {"sdc_id": "ego", "map": location, "sample_rate": 0.1,
                                           "dataset": "nuscenes"}}


def test_topology_neighbours_and_widths_are_inferred_from_geometry(tmp_path):
    path = tmp_path / "hand.pkl"
    path.write_bytes(pickle.dumps(_hand_scene()))
    s = convert_scenarionet(path)
    lanes = s.lane_graph.by_id
    assert set(lanes) == {"A", "B", "C"}
    assert lanes["A"].successors == ("B",) and lanes["B"].predecessors == ("A",) and not lanes["C"].successors
    assert lanes["A"].left == "C" and lanes["C"].right == "A" and lanes["B"].left is None
    assert lanes["A"].width == pytest.approx(3.5) and lanes["A"].speed_limit == DEFAULT_SPEED_LIMIT
    assert s.ego.length[0] == pytest.approx(4.08) and s.ego.width[0] == pytest.approx(1.73)
    assert s.agents.types == ("vehicle", "pedestrian") and not s.lefthand
    path.write_bytes(pickle.dumps(_hand_scene("singapore-onenorth")))
    assert convert_scenarionet(path).lefthand


def _waymo_export():
    """A Waymo export as ScenarioNet writes it: lane 1 (x 0..100, 30 mph, per-point widths 1.6 + 1.6 m, lane 3 on
    its left) -> lane 2 (x 100..120, no limit, signalised: stop, stop, go, go, ...) -> lane 4 (x 120..220, 25 mph);
    a bike lane; no map name; a defaultdict in the metadata (as real exports have)."""
    from collections import defaultdict

    line = lambda x0, x1, y: np.column_stack([np.linspace(x0, x1, 11), np.full(11, y), np.zeros(11)])  # noqa: E731
    neighbour = lambda fid: [{"feature_id": fid, "self_start_index": "0", "self_end_index": "10",  # noqa: E731
                              "neighbor_start_index": "0", "neighbor_end_index": "10", "boundaries": []}]

    def lane(x0, x1, y, mph, entry=(), exit_=(), left=(), right=(), kind="LANE_SURFACE_STREET"):
        return {"type": kind, "polyline": line(x0, x1, y), "speed_limit_mph": mph,
                "speed_limit_kmh": mph * 1.609344, "interpolating": False, "entry_lanes": list(entry),
                "exit_lanes": list(exit_), "left_boundaries": [], "right_boundaries": [],
                "left_neighbor": left, "right_neighbor": right, "width": np.full((11, 2), 1.6, dtype=np.float32)}

    features = {"1": lane(0, 100, 0, 30, exit_=(2,), left=neighbour(3)), "2": lane(100, 120, 0, 0, (1,), (4,)),
                "3": lane(0, 100, 3.2, 30, right=neighbour(1)), "4": lane(120, 220, 0, 25, entry=(2,)),
                "5": lane(0, 100, -3.0, 15, kind="LANE_BIKE_LANE")}
    del features["3"]["width"]  # no boundaries recorded: the default width
    n = 30
    states = ["LANE_STATE_STOP"] * 2 + ["LANE_STATE_GO"] * (n - 3) + ["LANE_STATE_ARROW_CAUTION"]
    tracks = {"sdc": _track("VEHICLE", 60 + np.arange(n) * 1.0, np.zeros(n), 0.0),
              "7": _track("VEHICLE", 40 + np.arange(n) * 1.0, np.full(n, 3.2), 0.0)}
    return {"id": "womd-export", "version": "test", "length": n, "map_features": features, "tracks": tracks,
            "dynamic_map_states": {"2": {"type": "TRAFFIC_LIGHT", "state": {"object_state": states}, "lane": 2,
                                         "stop_point": np.zeros(3, dtype=np.float32)}},
            "metadata": {"sdc_id": "sdc", "sample_rate": 0.1, "dataset": "waymo",
                         "tracks_to_predict": defaultdict(dict, {"7": {"track_index": 1}})}}


def test_waymo_export_keeps_its_recorded_topology_limits_widths_and_signals(tmp_path):
    from cosim.core.scenario import TL_GREEN, TL_RED, TL_YELLOW
    from cosim.io.scenarionet import DEFAULT_WIDTH_M

    path = tmp_path / "womd.pkl"
    path.write_bytes(pickle.dumps(_waymo_export()))
    s = convert_scenarionet(path)
    lanes = s.lane_graph.by_id
    assert set(lanes) == {"1", "2", "3", "4"}  # the bike lane left out
    assert lanes["1"].successors == ("2",) and lanes["4"].predecessors == ("2",)
    assert lanes["1"].left == "3" and lanes["3"].right == "1"
    assert lanes["2"].is_connector and (lanes["2"].left, lanes["2"].right) == (None, None)
    assert lanes["1"].width == pytest.approx(3.2) and lanes["3"].width == DEFAULT_WIDTH_M
    # the outline from the per-point widths: the rectangle x 0..100, y -1.6..1.6; none without widths
    outline = lanes["1"].polygon
    assert outline.shape == (22, 2) and lanes["3"].polygon is None
    np.testing.assert_allclose(np.sort(np.unique(outline[:, 1].round(6))), [-1.6, 1.6], atol=1e-6)
    assert outline[:, 0].min() == pytest.approx(0.0) and outline[:, 0].max() == pytest.approx(100.0)
    assert lanes["1"].speed_limit == pytest.approx(30 * 0.44704) and lanes["4"].speed_limit == pytest.approx(11.176)
    assert lanes["2"].speed_limit == pytest.approx(30 * 0.44704)  # none recorded: the greater of its neighbours'
    assert s.traffic_lights.lane_ids == ("2",)
    codes = s.traffic_lights.states[:, 0].tolist()
    assert codes[:3] == [TL_RED, TL_RED, TL_GREEN] and codes[-1] == TL_YELLOW
    assert s.city == "unknown" and "successors" not in s.metadata["inferred"]


def test_city_from_nuplan_and_nuscenes_map_names(tmp_path):
    path = tmp_path / "hand.pkl"
    for location, city, lefthand in (("us-nv-las-vegas-strip", "us-nv-las-vegas-strip", False),
                                     ("sg-one-north", "sg-one-north", True), ("boston-seaport", "boston", False)):
        path.write_bytes(pickle.dumps(_hand_scene(location)))
        s = convert_scenarionet(path)
        assert (s.city, s.lefthand) == (city, lefthand)


def test_restricted_unpickler_refuses_code_and_foreign_classes(tmp_path):
    marker = tmp_path / "pwned"

    class Exploit:
        def __reduce__(self):
            return os.system, (f"touch {marker}",)

    hostile = tmp_path / "hostile.pkl"
    hostile.write_bytes(pickle.dumps({"tracks": Exploit(), "map_features": {}, "metadata": {}}))
    with pytest.raises(CosimError, match=r"refused to load (posix|os)\.system") as info:
        convert_scenarionet(hostile)
    assert not marker.exists() and "\n" not in str(info.value)
    from collections import OrderedDict

    other = tmp_path / "other.pkl"
    other.write_bytes(pickle.dumps(OrderedDict(tracks={})))
    with pytest.raises(CosimError, match=r"refused to load collections\.OrderedDict"):
        convert_scenarionet(other)


def test_corrupt_and_malformed_pickles(tmp_path):
    good = pickle.dumps(_hand_scene())
    cut = tmp_path / "cut.pkl"
    cut.write_bytes(good[: len(good) // 2])
    with pytest.raises(CosimError, match="corrupt pickle"):
        convert_scenarionet(cut)
    scene = _hand_scene()
    scene["tracks"]["car"]["state"]["position"][4, 0] = np.nan
    nan = tmp_path / "nan.pkl"
    nan.write_bytes(pickle.dumps(scene))
    with pytest.raises(CosimError, match="track car: non-finite"):
        convert_scenarionet(nan)
    plain = tmp_path / "list.pkl"
    plain.write_bytes(pickle.dumps([1, 2]))
    with pytest.raises(CosimError, match="not a ScenarioNet scenario"):
        convert_scenarionet(plain)


@needs_data("nuscenes_mini_scenarionet")
@pytest.mark.parametrize("scene, lefthand", [("0061", True), ("0553", False)])
def test_real_scenes_convert_and_replay(scene, lefthand):
    s = convert_scenarionet(NUSC / f"sd_nuscenes_v1.0-mini_scene-{scene}.pkl")
    assert s.lefthand == lefthand and s.city == ("singapore" if lefthand else "boston")
    assert s.metadata["location"].startswith(s.city + "-")
    lanes = s.lane_graph.lanes
    by_id = s.lane_graph.by_id
    for lane in lanes:  # every inferred link satisfies the documented rule
        for succ in lane.successors:
            assert np.linalg.norm(lane.centerline[-1] - by_id[succ].centerline[0]) <= 1.0
    assert sum(bool(lane.successors) for lane in lanes) > 0.5 * len(lanes)
    result, _ = simulate(s, RunConfig("log-replay", "log", "default"))
    assert result.validity["teleports"] == 0 and result.validity["max_placement_error_m"] <= 0.5
