"""Lane graph -> SUMO network: geometry, the two-way lane map, left-hand traffic, caching, failures."""

import itertools

import numpy as np
import pytest
import sumolib
from builders import curved_road, straight_road

from cosim.core import Lane, LaneGraph
from cosim.errors import CosimError
from cosim.sumo.layouts import LAYOUTS, build_layout
from cosim.sumo.network import SumoNetwork, convert, lane_graph_from_net, net_is_lefthand, run_netconvert


def _hausdorff(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Hausdorff distance between two polylines: points every 0.2 m along each, measured to the other
    polyline itself (not to its points, so that a collinear extra vertex costs nothing)."""
    import shapely

    def dense(p):
        out = [p[0]]
        for s, e in itertools.pairwise(p):
            n = max(int(np.ceil(np.linalg.norm(e - s) / 0.2)), 1)
            out.extend(s + (e - s) * k / n for k in range(1, n + 1))
        return shapely.points(np.array(out))

    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(max(shapely.distance(dense(a), shapely.LineString(b)).max(),
                     shapely.distance(dense(b), shapely.LineString(a)).max()))


def _sumo_net(network):
    return sumolib.net.readNet(str(network.net_path), withInternal=True)


def test_curved_lanes_within_1cm_of_source():
    graph = curved_road()
    network = convert(graph)
    net = _sumo_net(network)
    for lane in graph.lanes:
        if lane.is_connector:
            continue
        (sumo_id,) = network.source_to_sumo[lane.id]
        sumo_lane = net.getLane(sumo_id)
        assert sumo_lane.getParam("origId") == lane.id
        assert _hausdorff(sumo_lane.getShape(), lane.centerline) < 0.01
        assert sumo_lane.getWidth() == pytest.approx(lane.width)
        assert sumo_lane.getSpeed() == pytest.approx(lane.speed_limit)
    # the two curved lanes are lateral neighbours: one SUMO edge, outer lane (R0) = index 0 in right-hand traffic
    assert network.source_to_sumo["R0"][0].endswith("_0") and network.source_to_sumo["R1"][0].endswith("_1")
    assert network.edge_of(network.source_to_sumo["R0"][0]) == network.edge_of(network.source_to_sumo["R1"][0])


def test_connector_maps_to_internal_lanes_and_back():
    graph = curved_road()
    network = convert(graph)
    net = _sumo_net(network)
    internal = network.source_to_sumo["C0"]
    assert internal and all(v.startswith(":") for v in internal)
    for v in internal:
        assert network.sumo_to_source[v] == "C0"
        assert _hausdorff(net.getLane(v).getShape(), graph.by_id["C0"].centerline) < 0.01
    # every SUMO lane maps to a source lane and back
    all_lanes = [lane.getID() for edge in net.getEdges(withInternal=True) for lane in edge.getLanes()]
    assert sorted(all_lanes) == sorted(network.sumo_to_source)
    for sumo_id, source in network.sumo_to_source.items():
        assert sumo_id in network.source_to_sumo[source]
    # the connector is the only way from A0 to R0 and carries its own speed limit
    (conn,) = net.getLane(network.source_to_sumo["A0"][0]).getOutgoing()
    assert conn.getToLane().getID() == network.source_to_sumo["R0"][0]
    assert net.getLane(internal[0]).getSpeed() == pytest.approx(8.0)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_builtin_layouts_round_trip(layout):
    """A layout's lane graph, converted back, gives lanes within 1 cm and the same connectivity."""
    graph = lane_graph_from_net(build_layout(layout))
    network = convert(graph)
    net = _sumo_net(network)
    for lane in graph.lanes:  # a connector may be split into several internal lanes: compare them joined up
        shape = np.concatenate([net.getLane(v).getShape() for v in network.source_to_sumo[lane.id]])
        assert _hausdorff(shape, lane.centerline) < 0.01, lane.id
    source_links = {(lane.id, succ2) for lane in graph.lanes if not lane.is_connector
                    for succ in lane.successors for succ2 in graph.by_id[succ].successors or (succ,)}
    sumo_links = {(network.sumo_to_source[lane.getID()], network.sumo_to_source[c.getToLane().getID()])
                  for edge in net.getEdges(withInternal=False) for lane in edge.getLanes() for c in lane.getOutgoing()}
    assert sumo_links == source_links


def test_lefthand_network():
    graph = lane_graph_from_net(build_layout("straight3", lefthand=True))
    assert net_is_lefthand(build_layout("straight3", lefthand=True))
    network = convert(graph, lefthand=True)
    assert net_is_lefthand(network.net_path) and network.lefthand
    net = _sumo_net(network)
    # left-hand traffic: lane index 0 is the leftmost lane seen in the driving direction
    edge = net.getEdge(network.edge_of(network.source_to_sumo[graph.lanes[0].id][0]))
    heading = np.subtract(edge.getLanes()[0].getShape()[-1], edge.getLanes()[0].getShape()[0])
    left_normal = np.array([-heading[1], heading[0]])
    offsets = [np.dot(np.mean(lane.getShape(), axis=0), left_normal) for lane in edge.getLanes()]
    assert offsets == sorted(offsets, reverse=True)
    for lane in graph.lanes:
        if not lane.is_connector:
            assert _hausdorff(net.getLane(network.source_to_sumo[lane.id][0]).getShape(), lane.centerline) < 0.01


def test_a_left_hand_layout_mirrors_a_connections_own_shape_too(tmp_path):
    """A fork whose connector into the branch has a hand-given shape (inside a junction drawn for it): built for
    left-hand traffic, every lane, that connector included, is the right-hand one mirrored in the x axis."""
    bend = [[96.0, -1.6], [110.0, -2.0], [120.0, -3.2], [130.0, -5.0]]
    (tmp_path / "fork.nod.xml").write_text(
        '<nodes><node id="a" x="0" y="0"/><node id="j" x="100" y="0" shape="96,0.5 130,0.5 130,-9 96,-9"/>'
        '<node id="b" x="300" y="0"/><node id="c" x="300" y="-60"/></nodes>')
    (tmp_path / "fork.edg.xml").write_text(
        '<edges><edge id="in" from="a" to="j" numLanes="1"/><edge id="on" from="j" to="b" numLanes="1"/>'
        '<edge id="off" from="j" to="c" numLanes="1" shape="130,-4.4 300,-58.4"/></edges>')
    (tmp_path / "fork.con.xml").write_text(
        '<connections><connection from="in" to="on" fromLane="0" toLane="0"/><connection from="in" to="off" '
        f'fromLane="0" toLane="0" shape="{" ".join(f"{x},{y}" for x, y in bend)}"/></connections>')
    right = sumolib.net.readNet(str(build_layout("fork", False, tmp_path)), withInternal=True)
    left = sumolib.net.readNet(str(build_layout("fork", True, tmp_path)), withInternal=True)
    into_branch = next(c.getViaLaneID() for c in right.getLane("in_0").getOutgoing()
                       if c.getToLane().getID() == "off_0")
    np.testing.assert_allclose(right.getLane(into_branch).getShape(), bend, atol=1e-3)
    for edge in right.getEdges(withInternal=True):
        for lane in edge.getLanes():
            mirrored = np.array(left.getLane(lane.getID()).getShape()) * [1.0, -1.0]
            np.testing.assert_allclose(mirrored, lane.getShape(), atol=1e-3)


def test_conversion_is_cached(fresh_cache):
    graph = straight_road(3)
    first = convert(graph)
    mtime = first.net_path.stat().st_mtime_ns
    again = convert(graph)
    assert again.net_path == first.net_path and again.net_path.stat().st_mtime_ns == mtime
    other = convert(straight_road(2))
    assert other.net_path != first.net_path


def test_netconvert_failure_is_one_line_error(tmp_path):
    with pytest.raises(CosimError) as info:
        run_netconvert(["-n", str(tmp_path / "missing.nod.xml"), "-o", str(tmp_path / "x.net.xml")], "here")
    assert "netconvert failed" in str(info.value) and "\n" not in str(info.value)
    assert str(info.value).startswith("here:")


def test_link_that_would_join_an_edge_to_itself_is_left_out(fresh_cache):
    # a lane that is its own successor would start and end at one node, which SUMO edges cannot: the loop link is
    # dropped and the lane converts without it
    loop = Lane("L", np.array([[0.0, 0.0], [50.0, 0.0]]), 3.2, 10.0, successors=("L",), predecessors=("L",))
    network = convert(LaneGraph((loop,)))
    edge = network.net.getEdge(SumoNetwork.edge_of(network.source_to_sumo["L"][0]))
    assert edge.getFromNode() is not edge.getToNode() and not edge.getOutgoing()
