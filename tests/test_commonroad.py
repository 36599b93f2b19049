"""The CommonRoad importer on the real NGSIM files in ../shared/data, and its bad-input cases."""

import gzip
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.behavior.fit import fit
from cosim.errors import CosimError
from cosim.experiment.runner import RunConfig, simulate
from cosim.io.commonroad import convert_commonroad
from cosim.scenario import load, save

DATA = Path(os.environ.get("COSIM_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
NGSIM = DATA / "commonroad_ngsim"
needs_data = pytest.mark.skipif(not NGSIM.is_dir(), reason=f"real data not found at {NGSIM} (set COSIM_SHARED_DATA)")


@needs_data
@pytest.mark.parametrize("name", ["commonroad-io/USA_US101-4_1_T-1.xml", "commonroad-io/USA_Lanker-1_1_T-1.xml",
                                  "commonroad-search-2018b/USA_US101-10_1_T-1.xml.gz"])
def test_real_files_convert_and_replay_exactly(name):
    s = convert_commonroad(NGSIM / name)
    assert s.dataset == "commonroad" and s.city in ("USA_US101", "USA_Lanker")
    assert s.ego.valid.all() and s.agents.num > 5 and s.dt == pytest.approx(0.1)
    # lanelet centerlines lie between their bounds: every lane has a plausible width
    widths = np.array([lane.width for lane in s.lane_graph.lanes])
    assert ((widths > 2.0) & (widths < 8.0)).all()  # Lankershim has a 6.7-m turning lanelet
    result, history = simulate(s, RunConfig(agents="log"))
    assert result.validity["teleports"] == 0
    assert result.validity["max_placement_error_m"] < 0.5
    assert np.abs(history.ego[:, 0] - s.ego.x[0]).max() < 1e-3


@needs_data
def test_ego_choice():
    path = NGSIM / "commonroad-io/USA_US101-4_1_T-1.xml"
    longest = convert_commonroad(path)
    other = convert_commonroad(path, ego="373")
    assert other.metadata["ego_source_id"] == "373" and "373" not in other.agents.ids
    assert longest.num_steps >= other.num_steps
    with pytest.raises(CosimError, match="no obstacle with id"):
        convert_commonroad(path, ego="nope")


@needs_data
def test_egoless_scenario_round_trip_fit_and_refused_run(tmp_path):
    path = NGSIM / "commonroad-io/USA_US101-4_1_T-1.xml"
    with_ego = convert_commonroad(path)
    none = convert_commonroad(path, ego="none")
    assert not none.has_ego and none.ego.num == 0
    # every obstacle is an agent now, the chosen ego included, over all the file's steps
    assert set(none.agents.ids) == {*with_ego.agents.ids, with_ego.metadata["ego_source_id"]}
    assert none.num_steps == none.metadata["steps_in_file"] >= with_ego.num_steps
    loaded = load(save(none, tmp_path / "none"))
    assert not loaded.has_ego and loaded.agents.ids == none.agents.ids
    np.testing.assert_array_equal(loaded.agents.x, none.agents.x)
    doc = fit([loaded], "log", progress=False)
    assert doc["params"][loaded.id]["n_agents"] > 0
    with pytest.raises(CosimError, match="has no ego"):
        simulate(loaded, RunConfig("log-replay", "log", "default"))


def test_corrupt_and_hostile_xml(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<commonRoad><lanelet id='1'><leftBound>")
    with pytest.raises(CosimError, match="corrupt CommonRoad XML"):
        convert_commonroad(bad)
    bomb = tmp_path / "bomb.xml.gz"
    with gzip.open(bomb, "wt") as fh:
        fh.write('<?xml version="1.0"?><!DOCTYPE r [<!ENTITY a "aaaa"><!ENTITY b "&a;&a;&a;">]><commonRoad>&b;'
                 "</commonRoad>")
    with pytest.raises(CosimError, match="corrupt CommonRoad XML"):  # entities are refused, never expanded
        convert_commonroad(bomb)
    empty = tmp_path / "empty.xml"
    empty.write_text('<commonRoad timeStepSize="0.1"></commonRoad>')
    with pytest.raises(CosimError, match="no lanelets"):
        convert_commonroad(empty)


@needs_data
def test_cli_converts_the_whole_folder(tmp_path):
    out = tmp_path / "ngsim"
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "convert", str(NGSIM), "--out", str(out), "--quiet"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    n_files = len([p for p in NGSIM.rglob("*") if p.name.endswith((".xml", ".xml.gz"))])
    folders = [p for p in out.iterdir() if (p / "scenario.json").is_file()]
    assert len(folders) >= n_files - 5  # a few files repeat a scenario id; they are kept once and reported
    assert "duplicate ids kept once" in proc.stdout
    other = subprocess.run([sys.executable, "-m", "cosim.cli", "convert", str(NGSIM), "--format", "nuplan", "--out",
                            str(tmp_path / "x")], capture_output=True, text=True)
    assert other.returncode == 2 and "no convertible files found" in other.stderr and not (tmp_path / "x").exists()


@needs_data
def test_every_converted_scene_has_an_expert_route_along_the_ego(tmp_path):
    """cosim convert writes the expert route: route lanes exist, in driving order, and the logged ego starts on the
    first and ends on the last (within the lane's half width plus a metre)."""
    from cosim.scenario import find_scenarios

    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "convert", str(NGSIM / "commonroad-io"), "--format",
                           "commonroad", "--out", str(tmp_path / "scen"), "--quiet"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    folders = find_scenarios([tmp_path / "scen"])
    assert folders
    for folder in folders:
        s = load(folder)
        lanes = s.lane_graph.by_id
        assert s.route and all(lane in lanes for lane in s.route), s.id
        assert len(set(s.route)) == len(s.route)
        for step, lane_id in ((0, s.route[0]), (-1, s.route[-1])):
            lane = lanes[lane_id]
            d = np.hypot(lane.centerline[:, 0] - s.ego.x[0, step], lane.centerline[:, 1] - s.ego.y[0, step])
            seg = np.diff(lane.centerline, axis=0)
            assert d.min() < lane.width / 2 + 1.0 + np.linalg.norm(seg, axis=1).max() / 2, (s.id, step)
        np.testing.assert_allclose(s.goal[:2], [s.ego.x[0, -1], s.ego.y[0, -1]])


def _lanelet(lid, x0, x1, y, pred=(), succ=(), refs="", extra=""):
    bound = lambda yy: "".join(f"<point><x>{x}</x><y>{yy}</y></point>" for x in (x0, (x0 + x1) / 2, x1))  # noqa: E731
    return (f'<lanelet id="{lid}"><leftBound>{bound(y + 1.75)}</leftBound><rightBound>{bound(y - 1.75)}'
            "</rightBound>" + "".join(f'<predecessor ref="{p}"/>' for p in pred)
            + "".join(f'<successor ref="{q}"/>' for q in succ) + refs + extra + "</lanelet>")


def _state(t, x, exact=True):
    position = (f"<point><x>{x}</x><y>0</y></point>" if exact else
                f"<rectangle><length>2</length><width>1</width><orientation>0</orientation>"
                f"<center><x>{x}</x><y>0</y></center></rectangle>")
    time = (f"<exact>{t}</exact>" if exact else
            f"<intervalStart>{t - 1}</intervalStart><intervalEnd>{t + 1}</intervalEnd>")
    return (f"<position>{position}</position><orientation><exact>0</exact></orientation><time>{time}</time>"
            f"<velocity><exact>10</exact></velocity>")


def _hand_2020a(country="DEU", tags="<urban/>"):
    """2020a: lanelet 1 (x 0..100, a 274 sign of 8.33 m/s, a traffic light) -> 2 (x 100..120, the intersection's
    straight successor) -> 3 (x 120..220, no sign: inherits through 2); lanelet 9 elsewhere, no sign. The light
    cycles red 3, green 4, yellow 2 steps with offset 1. The ego drives x = 10 + t over 20 steps; one car's initial
    state is an interval and a rectangle."""
    lanelets = (_lanelet(1, 0, 100, 0, succ=(2,), refs='<trafficSignRef ref="50"/><trafficLightRef ref="60"/>')
                + _lanelet(2, 100, 120, 0, pred=(1,), succ=(3,)) + _lanelet(3, 120, 220, 0, pred=(2,))
                + _lanelet(9, 0, 100, 40))
    sign_id = "R2-1" if country == "USA" else "274"
    sign = (f'<trafficSign id="50"><trafficSignElement><trafficSignID>{sign_id}</trafficSignID>'
            "<additionalValue>8.33</additionalValue></trafficSignElement><virtual>false</virtual></trafficSign>")
    light = ('<trafficLight id="60"><cycle>' + "".join(
        f"<cycleElement><duration>{d}</duration><color>{c}</color></cycleElement>"
        for d, c in ((3, "red"), (4, "green"), (2, "yellow"))) + "<timeOffset>1</timeOffset></cycle>"
        "<direction>all</direction><active>true</active></trafficLight>")
    intersection = ('<intersection id="70"><incoming id="71"><incomingLanelet ref="1"/>'
                    '<successorsStraight ref="2"/></incoming></intersection>')
    ego = ('<dynamicObstacle id="100"><type>car</type><shape><rectangle><length>4.5</length><width>1.8</width>'
           f"</rectangle></shape><initialState>{_state(0, 10)}</initialState><trajectory>"
           + "".join(f"<state>{_state(t, 10 + t)}</state>" for t in range(1, 20)) + "</trajectory></dynamicObstacle>")
    car = ('<dynamicObstacle id="101"><type>car</type><shape><rectangle><length>4.5</length><width>1.8</width>'
           f"</rectangle></shape><initialState>{_state(5, 30, exact=False)}</initialState></dynamicObstacle>")
    return (f'<?xml version="1.0"?><commonRoad benchmarkID="{country}_Hand-1_1_T-1" commonRoadVersion="2020a" '
            f'timeStepSize="0.1"><scenarioTags>{tags}</scenarioTags>{lanelets}{sign}{light}{intersection}'
            f"{ego}{car}</commonRoad>")


@pytest.mark.parametrize("country", ["DEU", "USA"])
def test_2020a_signs_intersections_lights_and_uncertain_states(tmp_path, country):
    from cosim.core.scenario import TL_GREEN, TL_RED, TL_YELLOW

    path = tmp_path / "hand.xml"
    path.write_text(_hand_2020a(country))
    s = convert_commonroad(path)
    lanes = s.lane_graph.by_id
    assert lanes["1"].speed_limit == pytest.approx(8.33) and lanes["3"].speed_limit == pytest.approx(8.33)
    assert lanes["9"].speed_limit == pytest.approx(13.41 if country == "USA" else 13.89)  # 30 mph; 50 km/h
    assert lanes["2"].is_connector and not lanes["1"].is_connector
    assert s.traffic_lights.lane_ids == ("2",)
    # the ego's steps 0..19; the cycle (red 3, green 4, yellow 2) shifted by the offset of 1 step
    cycle = [TL_RED] * 3 + [TL_GREEN] * 4 + [TL_YELLOW] * 2
    assert s.traffic_lights.states[:, 0].tolist() == [cycle[(t + 1) % 9] for t in range(20)]
    car = s.agents.index["101"]
    assert s.agents.valid[car].tolist() == [t == 5 for t in range(20)]  # the interval [4, 6] at its centre
    assert s.agents.x[car, 5] == pytest.approx(30.0)  # the rectangle's centre
    assert s.metadata["uncertain_states"] == 2
    if country == "DEU":  # the connector's signal reaches SUMO, and the log replays there
        from cosim.env.env import prepare_network

        links = {c for tls in prepare_network(s).tls_links.values() for _, c in tls}
        assert links == {"2"}
        result, _ = simulate(s, RunConfig(agents="log"))
        assert result.validity["teleports"] == 0


def test_country_default_limits_on_highways(tmp_path):
    path = tmp_path / "hand.xml"
    for country, expected in (("ESP", 33.33), ("DEU", 36.11), ("USA", 29.06), ("XYZ", 33.33)):
        path.write_text(_hand_2020a(country, tags="<highway/>"))
        assert convert_commonroad(path).lane_graph.by_id["9"].speed_limit == pytest.approx(expected)


def test_lanelet_outlines_tile_the_road_at_a_kink(tmp_path):
    """Lanelet 1 runs along +x to x = 50, lanelet 2 turns 30 degrees left from there; their bounds share the joint.
    The point (50.5, -1.3) lies inside lanelet 2's bounds but in the wedge that centerline buffers with flat ends
    leave on the outer side of the kink: drivable with the lanelets' own outlines, not with buffers."""
    from dataclasses import replace

    from cosim.core.scenario import LaneGraph
    from cosim.geometry.map import MetricMap

    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))

    def bound(points):
        return "".join(f"<point><x>{x:.4f}</x><y>{y:.4f}</y></point>" for x, y in points)

    def lanelet(lid, left, right, extra=""):
        return f'<lanelet id="{lid}"><leftBound>{bound(left)}</leftBound><rightBound>{bound(right)}</rightBound>' \
               f"{extra}</lanelet>"

    turn = lambda y0: [(50 + d * c, y0 + d * s) for d in (0, 25, 50)]  # noqa: E731  (from the shared joint)
    xml = ('<?xml version="1.0"?><commonRoad benchmarkID="DEU_Kink-1_1_T-1" commonRoadVersion="2020a" '
           'timeStepSize="0.1">'
           + lanelet(1, [(0, 1.75), (25, 1.75), (50, 1.75)], [(0, -1.75), (25, -1.75), (50, -1.75)],
                     '<successor ref="2"/>')
           + lanelet(2, turn(1.75), turn(-1.75), '<predecessor ref="1"/>')
           + '<dynamicObstacle id="100"><type>car</type><shape><rectangle><length>4.5</length><width>1.8</width>'
           "</rectangle></shape><initialState>" + _state(0, 10) + "</initialState><trajectory>"
           + "".join(f"<state>{_state(t, 10 + t)}</state>" for t in range(1, 10)) + "</trajectory></dynamicObstacle>"
           "</commonRoad>")
    path = tmp_path / "kink.xml"
    path.write_text(xml)
    graph = convert_commonroad(path).lane_graph
    point = np.array([[50.5, -1.3]])
    assert MetricMap(graph).in_drivable_area(point)[0]
    buffered = LaneGraph(tuple(replace(lane, polygon=None) for lane in graph.lanes))
    assert not MetricMap(buffered).in_drivable_area(point)[0]
