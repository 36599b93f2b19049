"""Lane graphs to SUMO networks and back.

``convert(lane_graph)`` writes SUMO plain XML (lateral neighbours grouped into multi-lane edges, every lane with its
source centerline as ``shape`` and ``<param key="origId">``, every connector chain as a ``<connection shape=...>``),
runs netconvert with the recipe of DESIGN.md and returns a :class:`SumoNetwork` with the two-way lane map. Results are
cached by a content hash of the plain XML, so a network is built once per machine.

``lane_graph_from_net(net)`` goes the other way for SUMO-born maps (the built-in layouts): normal lanes become lanes,
each connection's chain of internal lanes becomes one connector lane.
"""

from __future__ import annotations

import hashlib
import json
import re
import subprocess
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from cosim.core.scenario import Lane, LaneGraph
from cosim.errors import CosimError
from cosim.fileio import atomic_folder, cache_root

NETCONVERT_FLAGS = (
    "--offset.disable-normalization", "true", "--precision", "3", "--default.junctions.radius", "0",
    "--no-turnarounds", "true", "--junctions.limit-turn-speed", "-1", "--junctions.corner-detail", "5",
    "--no-warnings", "true",
)
_MAP_NAME = "lanemap.json"
_NET_NAME = "network.net.xml"


def netconvert_binary() -> str:
    import sumolib

    return sumolib.checkBinary("netconvert")


def run_netconvert(args: list[str], where: str | Path) -> None:
    """Run netconvert; a failure becomes a one-line CosimError with netconvert's first error line."""
    proc = subprocess.run([netconvert_binary(), *args], capture_output=True, text=True)
    if proc.returncode != 0:
        lines = [ln for ln in (proc.stderr + proc.stdout).splitlines() if ln.strip()]
        first = next((ln for ln in lines if "Error" in ln), lines[0] if lines else f"exit code {proc.returncode}")
        raise CosimError(f"netconvert failed: {first.strip()}", where)


# --------------------------------------------------------------------------------------------------- the map
@dataclass(frozen=True)
class SumoNetwork:
    """A converted network and its lane map.

    sumo_to_source: every SUMO lane (internal lanes included) -> the source lane id it came from.
    source_to_sumo: source lane id -> SUMO lanes (one for a normal lane; the internal lanes of a connector).
    lane_length: SUMO lane id -> SUMO's length of that lane (positions along a lane are in these units).
    tls_links: traffic-light id -> list of (link index, source connector id) it controls.
    """

    net_path: Path
    lefthand: bool
    sumo_to_source: dict[str, str]
    source_to_sumo: dict[str, tuple[str, ...]]
    lane_length: dict[str, float]
    tls_links: dict[str, tuple[tuple[int, str], ...]]

    @staticmethod
    def edge_of(sumo_lane: str) -> str:
        return sumo_lane.rsplit("_", 1)[0]

    @staticmethod
    def index_of(sumo_lane: str) -> int:
        return int(sumo_lane.rsplit("_", 1)[1])

    @cached_property
    def net(self):
        """The sumolib network (internal lanes included), read on first use."""
        import sumolib

        return sumolib.net.readNet(str(self.net_path), withInternal=True)

    def save_map(self, folder: Path) -> None:
        doc = {"lefthand": self.lefthand, "sumo_to_source": self.sumo_to_source,
               "source_to_sumo": {k: list(v) for k, v in self.source_to_sumo.items()},
               "lane_length": self.lane_length,
               "tls_links": {k: [list(x) for x in v] for k, v in self.tls_links.items()}}
        (folder / _MAP_NAME).write_text(json.dumps(doc))

    @staticmethod
    def load_map(folder: Path) -> SumoNetwork:
        doc = json.loads((folder / _MAP_NAME).read_text())
        return SumoNetwork(
            net_path=folder / _NET_NAME, lefthand=doc["lefthand"], sumo_to_source=doc["sumo_to_source"],
            source_to_sumo={k: tuple(v) for k, v in doc["source_to_sumo"].items()},
            lane_length=doc["lane_length"],
            tls_links={k: tuple((int(i), str(c)) for i, c in v) for k, v in doc["tls_links"].items()},
        )


# --------------------------------------------------------------------------------------------------- plain XML
def _xml_id(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.\-]", "_", text) or "_"


def _fmt_shape(points: np.ndarray) -> str:
    return " ".join(f"{x:.4f},{y:.4f}" for x, y in points)


def _resample(points: np.ndarray, n: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    u = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(u, s, points[:, 0]), np.interp(u, s, points[:, 1])])


def _cross_section(group: list[Lane], pick: int, nxt: int) -> tuple[np.ndarray, np.ndarray]:
    """(2, 2) corners of an edge's end, in counter-clockwise order around the node it touches, and the unit vector
    from the edge into the node.

    The corners lie on the line through the lanes' end points, half a lane width beyond the outermost ones. Going
    counter-clockwise around a node one passes an incoming edge from its left to its right side and an outgoing
    edge from its right to its left side.
    """
    outer, inner = group[0], group[-1]
    tangent = outer.centerline[pick] - outer.centerline[nxt]  # pointing into the node
    if len(group) > 1:
        across = inner.centerline[pick] - outer.centerline[pick]
    else:
        across = np.array([-tangent[1], tangent[0]])
    u = across / max(float(np.linalg.norm(across)), 1e-9)
    a, b = outer.centerline[pick] - u * outer.width / 2, inner.centerline[pick] + u * inner.width / 2
    incoming = pick == -1
    direction = tangent if incoming else -tangent  # driving direction at this end
    a_is_right = direction[0] * (a - b)[1] - direction[1] * (a - b)[0] < 0
    right, left = (a, b) if a_is_right else (b, a)
    into_node = tangent / max(float(np.linalg.norm(tangent)), 1e-9)
    return np.array([left, right] if incoming else [right, left]), into_node


def _node_shape(ends: list[tuple[np.ndarray, np.ndarray]]) -> str:
    """A junction polygon whose border runs along every edge end's cross-section.

    netconvert cuts or extends each lane to the junction border; with the border on the source lane ends it does
    neither (without a shape it moves lane ends of curved or uneven edges by a centimetre or more).
    """
    from shapely.geometry import Polygon

    sections = [corners for corners, _ in ends]
    if len(ends) == 1:  # a dead end: a thin strip beyond the cross-section
        (a, b), into_node = ends[0]
        sections = [np.array([a, b]), np.array([b + 0.1 * into_node, a + 0.1 * into_node])]
    mids = np.array([s.mean(axis=0) for s in sections])
    centre = mids.mean(axis=0)
    order = np.argsort(np.arctan2(mids[:, 1] - centre[1], mids[:, 0] - centre[0]))
    ring = np.concatenate([sections[i] for i in order])
    keep = np.r_[True, np.linalg.norm(np.diff(ring, axis=0), axis=1) > 1e-3]
    ring = ring[keep]
    polygon = Polygon(ring)
    if len(ring) < 3 or not polygon.is_valid or polygon.area < 1e-4:
        return ""
    return f' shape="{_fmt_shape(ring)}"'


def _edge_shape(group: list[Lane]) -> np.ndarray:
    """Mean centerline whose end segments are perpendicular to the line through the lanes' end points.

    netconvert cuts the lanes of an edge square to the edge shape's first and last segments; ending the edge square
    to the source lanes' own end points keeps them where the source has them (otherwise a curved edge's ends
    move by a centimetre or more).
    """
    n_pts = max(len(lane.centerline) for lane in group)
    mean = np.mean([_resample(lane.centerline, n_pts) for lane in group], axis=0)
    if len(group) < 2:
        return mean
    stub = min(0.05, 0.25 * float(np.linalg.norm(mean[-1] - mean[0])))

    def square(pick: int, neighbour: int) -> np.ndarray:
        across = group[-1].centerline[pick] - group[0].centerline[pick]
        normal = np.array([across[1], -across[0]]) / max(float(np.linalg.norm(across)), 1e-9)
        if np.dot(normal, mean[neighbour] - mean[pick]) < 0:  # point into the edge
            normal = -normal
        return mean[pick] + stub * normal

    return np.vstack([mean[0], square(0, 1), mean[1:-1], square(-1, -2), mean[-1]])


class _UnionFind:
    def __init__(self) -> None:
        self.parent: dict = {}

    def find(self, key):
        self.parent.setdefault(key, key)
        while self.parent[key] != key:
            self.parent[key] = self.parent[self.parent[key]]
            key = self.parent[key]
        return key

    def union(self, a, b) -> None:
        self.parent[self.find(a)] = self.find(b)


@dataclass(frozen=True)
class _Plan:
    """Plain-XML documents plus what is needed to build the lane map afterwards."""

    nodes_xml: str
    edges_xml: str
    connections_xml: str
    lane_of_source: dict[str, str]  # normal source lane -> planned SUMO lane id
    chains: dict[tuple[str, str], tuple[str, ...]]  # (from SUMO lane, to SUMO lane) -> source connector chain


def _edge_groups(graph: LaneGraph, lefthand: bool) -> list[list[Lane]]:
    """Lateral neighbour chains of normal lanes, ordered from SUMO index 0 (the outer lane) inwards."""
    lanes = {lane.id: lane for lane in graph.lanes if not lane.is_connector}
    uf = _UnionFind()
    for lane in lanes.values():
        uf.find(lane.id)
        for nb in (lane.left, lane.right):
            if nb in lanes:
                uf.union(lane.id, nb)
    members: dict[str, list[str]] = {}
    for lane_id in lanes:
        members.setdefault(uf.find(lane_id), []).append(lane_id)
    groups = []
    for ids in members.values():
        outer_side, inner_side = ("left", "right") if lefthand else ("right", "left")
        starts = [i for i in ids if getattr(lanes[i], outer_side) not in lanes]
        order, seen = [], set()
        current = starts[0] if starts else ids[0]
        while current in lanes and current not in seen:
            order.append(lanes[current])
            seen.add(current)
            current = getattr(lanes[current], inner_side)
        order += [lanes[i] for i in ids if i not in seen]  # inconsistent neighbour links: keep every lane
        groups.append(order)
    groups.sort(key=lambda g: g[0].id)
    return groups


def _downstream(graph: LaneGraph, lane: Lane, limit: int = 8) -> list[tuple[str, tuple[str, ...]]]:
    """Normal lanes reachable from ``lane`` directly or through chains of connectors, with the chains."""
    by_id = graph.by_id
    out: list[tuple[str, tuple[str, ...]]] = []
    stack = [(succ, ()) for succ in lane.successors]
    while stack:
        lane_id, chain = stack.pop()
        nxt = by_id[lane_id]
        if not nxt.is_connector:
            out.append((lane_id, chain))
        elif len(chain) < limit and lane_id not in chain:
            stack.extend((s, (*chain, lane_id)) for s in nxt.successors)
    best: dict[str, tuple[str, ...]] = {}
    for target, chain in out:  # one connection per lane pair: keep the shortest chain
        if target not in best or len(chain) < len(best[target]):
            best[target] = chain
    return sorted(best.items())


def plan_plain_xml(graph: LaneGraph, lefthand: bool = False, tls_connectors: frozenset[str] = frozenset()) -> _Plan:
    """Lay out nodes, edges and connections for netconvert."""
    groups = _edge_groups(graph, lefthand)
    used_ids: set[str] = set()
    edge_of_group, lane_of_source, group_of_lane = [], {}, {}
    for gi, group in enumerate(groups):
        base = edge_id = "e_" + _xml_id(group[0].id)
        k = 1
        while edge_id in used_ids:
            edge_id, k = f"{base}.{k}", k + 1
        used_ids.add(edge_id)
        edge_of_group.append(edge_id)
        for idx, lane in enumerate(group):
            lane_of_source[lane.id] = f"{edge_id}_{idx}"
            group_of_lane[lane.id] = gi

    uf = _UnionFind()
    links: list[tuple[Lane, str, tuple[str, ...]]] = []
    # which groups start (s) and end (e) at each node: a link that would join one edge's two ends into one node
    # (P -> S directly and P -> A -> S with A shorter than the junction, as in maps with inferred topology) is left
    # out, since SUMO edges need two distinct nodes; the longer way round stays connected
    ends = {("s", gi): ({gi}, set()) for gi in range(len(groups))}
    ends.update({("e", gi): (set(), {gi}) for gi in range(len(groups))})
    candidates = [(lane, gi, target, chain) for gi, group in enumerate(groups) for lane in group
                  for target, chain in _downstream(graph, lane)]
    for lane, gi, target, chain in sorted(candidates, key=lambda c: (len(c[3]), c[0].id, c[2])):
        a, b = uf.find(("e", gi)), uf.find(("s", group_of_lane[target]))
        if a != b:
            if ends[a][0] & ends[b][1] or ends[a][1] & ends[b][0]:
                continue
            uf.union(a, b)
            ends[b] = (ends[a][0] | ends[b][0], ends[a][1] | ends[b][1])
        links.append((lane, target, chain))

    endpoints: dict = {}
    corners: dict = {}
    for gi, group in enumerate(groups):
        for side, pick, nxt in (("s", 0, 1), ("e", -1, -2)):
            root = uf.find((side, gi))
            endpoints.setdefault(root, []).extend(lane.centerline[pick] for lane in group)
            corners.setdefault(root, []).append(_cross_section(group, pick, nxt))
    node_id = {root: f"n{i}" for i, root in enumerate(endpoints)}
    signalised_nodes = {uf.find(("e", group_of_lane[lane.id]))
                        for lane, _, chain in links if set(chain) & tls_connectors}

    nodes = _nodes_xml(endpoints, corners, node_id, signalised_nodes)
    edges = _edges_xml(groups, edge_of_group, node_id, uf)
    conns, chains = _connections_xml(graph, groups, links, lane_of_source, group_of_lane, edge_of_group)
    return _Plan(nodes, edges, conns, lane_of_source, chains)


def _nodes_xml(endpoints: dict, corners: dict, node_id: dict, signalised_nodes: set) -> str:
    """The plain-XML nodes: one per joined group of edge ends, at their mean, shaped by their cross-sections."""
    nodes = ['<nodes>']
    for root, pts in endpoints.items():
        x, y = np.mean(pts, axis=0)
        kind = "traffic_light" if root in signalised_nodes else "priority"
        shape = _node_shape(corners[root])
        nodes.append(f'  <node id="{node_id[root]}" x="{x:.4f}" y="{y:.4f}" type="{kind}"{shape}/>')
    nodes.append("</nodes>")
    return "\n".join(nodes)


def _edges_xml(groups: list[list[Lane]], edge_of_group: list[str], node_id: dict, uf: _UnionFind) -> str:
    """The plain-XML edges: one per group of lateral neighbours, every lane with its source centerline."""
    edges = ["<edges>"]
    for gi, group in enumerate(groups):
        mean_shape = _edge_shape(group)
        edges.append(
            f'  <edge id="{edge_of_group[gi]}" from="{node_id[uf.find(("s", gi))]}" '
            f'to="{node_id[uf.find(("e", gi))]}" numLanes="{len(group)}" spreadType="center" '
            f'shape="{_fmt_shape(mean_shape)}">')
        for idx, lane in enumerate(group):
            edges.append(
                f'    <lane index="{idx}" width="{lane.width:.4f}" speed="{lane.speed_limit:.4f}" '
                f'shape="{_fmt_shape(lane.centerline)}"><param key="origId" value={quoteattr(lane.id)}/></lane>')
        edges.append("  </edge>")
    edges.append("</edges>")
    return "\n".join(edges)


def _connections_xml(graph: LaneGraph, groups: list[list[Lane]], links, lane_of_source: dict[str, str],
                     group_of_lane: dict[str, int], edge_of_group: list[str]
                     ) -> tuple[str, dict[tuple[str, str], tuple[str, ...]]]:
    """The plain-XML connections (shaped by their connector chains) and the chain of every SUMO lane pair."""
    by_id = graph.by_id
    conns = ["<connections>"]
    chains: dict[tuple[str, str], tuple[str, ...]] = {}
    has_out = set()
    for lane, target, chain in links:
        src, dst = lane_of_source[lane.id], lane_of_source[target]
        chains[(src, dst)] = chain
        has_out.add(group_of_lane[lane.id])
        attrs = (f'from="{SumoNetwork.edge_of(src)}" to="{SumoNetwork.edge_of(dst)}" '
                 f'fromLane="{SumoNetwork.index_of(src)}" toLane="{SumoNetwork.index_of(dst)}"')
        if chain:
            shape = np.concatenate([by_id[c].centerline if i == 0 else by_id[c].centerline[1:]
                                    for i, c in enumerate(chain)])
            speed = min(by_id[c].speed_limit for c in chain)
            attrs += f' shape="{_fmt_shape(shape)}" speed="{speed:.4f}"'
        conns.append(f"  <connection {attrs}/>")
    for gi in range(len(groups)):
        if gi not in has_out:  # stop netconvert from guessing connections the source does not have
            conns.append(f'  <connection from="{edge_of_group[gi]}"/>')
    conns.append("</connections>")
    return "\n".join(conns), chains


# --------------------------------------------------------------------------------------------------- convert
def _map_from_net(plan: _Plan, graph: LaneGraph, net_path: Path, lefthand: bool, where) -> SumoNetwork:
    import sumolib

    net = sumolib.net.readNet(str(net_path), withInternal=True)
    sumo_to_source: dict[str, str] = {}
    source_to_sumo: dict[str, list[str]] = {}
    lane_length: dict[str, float] = {}
    for source_id, sumo_id in plan.lane_of_source.items():
        lane = net.getLane(sumo_id)
        if lane.getParam("origId") != source_id:
            raise CosimError(f"netconvert renumbered lane {sumo_id} (expected source lane {source_id})", where)
        sumo_to_source[sumo_id] = source_id
        source_to_sumo[source_id] = [sumo_id]
        lane_length[sumo_id] = lane.getLength()
    by_id = graph.by_id
    tls_links: dict[str, list[tuple[int, str]]] = {}
    for (src, dst), chain in plan.chains.items():
        if not chain:
            continue
        conn = next((c for c in net.getLane(src).getOutgoing() if c.getToLane().getID() == dst), None)
        if conn is None:
            raise CosimError(f"netconvert dropped the connection {src} -> {dst}", where)
        vias, via = [], conn.getViaLaneID()
        while via and via.startswith(":"):
            vias.append(via)
            nxt = net.getLane(via).getOutgoing()
            via = nxt[0].getViaLaneID() if nxt and nxt[0].getViaLaneID() else None
        # assign each internal lane to the source connector covering its midpoint along the chain
        bounds = np.cumsum([by_id[c].length for c in chain])
        via_len = np.array([net.getLane(v).getLength() for v in vias])
        mids = (np.cumsum(via_len) - via_len / 2) / max(via_len.sum(), 1e-9) * bounds[-1]
        for v, mid, length in zip(vias, mids, via_len, strict=True):
            source = chain[min(int(np.searchsorted(bounds, mid)), len(chain) - 1)]
            sumo_to_source[v] = source
            source_to_sumo.setdefault(source, []).append(v)
            lane_length[v] = float(length)
        if conn.getTLSID():
            tls_links.setdefault(conn.getTLSID(), []).append((conn.getTLLinkIndex(), chain[0]))
    return SumoNetwork(net_path, lefthand, sumo_to_source, {k: tuple(v) for k, v in source_to_sumo.items()},
                       lane_length, {k: tuple(sorted(v)) for k, v in tls_links.items()})


def convert(graph: LaneGraph, lefthand: bool = False, tls_connectors=(), cache: Path | None = None,
            where: str | Path = "lane graph") -> SumoNetwork:
    """Build (or fetch from the cache) the SUMO network of ``graph``; errors name ``where`` (the scenario)."""
    plan = plan_plain_xml(graph, lefthand, frozenset(tls_connectors))
    flags = [*NETCONVERT_FLAGS, "--lefthand", "true" if lefthand else "false"]
    digest = hashlib.sha256("\0".join([plan.nodes_xml, plan.edges_xml, plan.connections_xml, *flags,
                                       _sumo_version()]).encode()).hexdigest()[:24]
    folder = (cache or cache_root() / "networks") / digest
    if (folder / _MAP_NAME).is_file():
        return SumoNetwork.load_map(folder)
    with atomic_folder(folder, keep_existing=True) as tmp:  # another process may build the same network
        for name, text in (("plain.nod.xml", plan.nodes_xml), ("plain.edg.xml", plan.edges_xml),
                           ("plain.con.xml", plan.connections_xml)):
            (tmp / name).write_text(f'<?xml version="1.0" encoding="UTF-8"?>\n{text}\n')
        run_netconvert(["-n", str(tmp / "plain.nod.xml"), "-e", str(tmp / "plain.edg.xml"),
                        "-x", str(tmp / "plain.con.xml"), "-o", str(tmp / _NET_NAME), *flags], where)
        _map_from_net(plan, graph, tmp / _NET_NAME, lefthand, where).save_map(tmp)
    return SumoNetwork.load_map(folder)


def _sumo_version() -> str:
    from importlib.metadata import version

    return version("eclipse-sumo")


# --------------------------------------------------------------------------------------------------- net -> graph
def net_is_lefthand(net_path: str | Path) -> bool:
    """Whether a .net.xml was built for left-hand traffic (the ``lefthand`` attribute of its root element)."""
    with open(net_path, "rb") as fh:
        head = fh.read(4096).decode("utf-8", "replace")
    match = re.search(r"<net\b[^>]*>", head)
    return bool(match and re.search(r'lefthand="(true|1)"', match.group(0)))


def lane_graph_from_net(net_path: str | Path) -> LaneGraph:
    """The lane graph of a SUMO network: normal lanes, plus one connector lane per connection with internal lanes.

    Connector ids are the first internal lane of the connection (e.g. ``:c_15_0``); split internal lanes (left turns
    with an internal junction) are joined into one connector whose centerline runs through all of them.
    """
    import sumolib

    net = sumolib.net.readNet(str(net_path), withInternal=True)
    lefthand = net_is_lefthand(net_path)
    normal = [lane for edge in net.getEdges(withInternal=False) for lane in edge.getLanes()]
    succ: dict[str, list[str]] = {lane.getID(): [] for lane in normal}
    pred: dict[str, list[str]] = {lane.getID(): [] for lane in normal}
    connectors: dict[str, Lane] = {}
    for lane in normal:
        for conn in lane.getOutgoing():
            to_id, via = conn.getToLane().getID(), conn.getViaLaneID()
            if not via:
                succ[lane.getID()].append(to_id)
                pred[to_id].append(lane.getID())
                continue
            shape, speed, cid = [], [], via
            while via:
                internal = net.getLane(via)
                pts = internal.getShape()
                shape.extend(pts if not shape else pts[1:])
                speed.append(internal.getSpeed())
                nxt = internal.getOutgoing()
                via = nxt[0].getViaLaneID() if nxt and nxt[0].getViaLaneID() else None
            connectors[cid] = Lane(cid, np.asarray(shape, dtype=np.float64), net.getLane(cid).getWidth(),
                                   float(min(speed)), (lane.getID(),), (to_id,), is_connector=True)
            succ[lane.getID()].append(cid)
            pred[to_id].append(cid)
    lanes = []
    for lane in normal:
        siblings = lane.getEdge().getLanes()
        idx = lane.getIndex()
        inner = siblings[idx + 1].getID() if idx + 1 < len(siblings) else None
        outer = siblings[idx - 1].getID() if idx > 0 else None
        left, right = (outer, inner) if lefthand else (inner, outer)  # index 0 is the outer lane
        lanes.append(Lane(lane.getID(), np.asarray(lane.getShape(), dtype=np.float64), lane.getWidth(),
                          lane.getSpeed(), tuple(pred[lane.getID()]), tuple(succ[lane.getID()]), left, right))
    return LaneGraph(tuple(lanes) + tuple(connectors.values()))
