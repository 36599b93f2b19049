"""Logged paths to SUMO routes: departure states, per-step lane hints and the route and vType files.

Each track is matched to the lane graph (cosim.geometry.lanes); the matched lane sequence, with gaps bridged by
the shortest path through the lane graph, becomes the SUMO edge list.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from cosim.core.params import SUMO_EMERGENCY_DECEL, IDMParams
from cosim.core.scenario import LaneGraph, Scenario, Tracks
from cosim.errors import CosimError
from cosim.fileio import atomic_write_text
from cosim.geometry.lanes import LaneIndex, LaneMatch, lane_sequence, match_tracks
from cosim.sumo.network import SumoNetwork

ROUTE_EXTENSION_M = 150.0


# --------------------------------------------------------------------------------------------------- routes
@dataclass(frozen=True)
class VehiclePlan:
    """How one vehicle enters SUMO: route edges, departure step and state (SUMO's front-bumper lane position)."""

    id: str
    edges: tuple[str, ...]
    depart_step: int
    depart_lane: int
    depart_pos: float
    depart_speed: float
    length: float
    width: float
    kind: str  # "ego", "vehicle", "pedestrian", "bicycle", "static"
    lane_hints: tuple[str, ...] = ()  # per scenario step: SUMO lane of the logged front bumper ("" if unknown)


def _sumo_edges(network: SumoNetwork, graph: LaneGraph, lanes: list[str]) -> list[str]:
    """SUMO edges of a source lane sequence; a sequence starting on a connector starts at its predecessor."""
    by_id = graph.by_id
    entry = _entry_lane(graph, lanes[0])
    if entry is not None and entry != lanes[0]:
        lanes = [entry, *lanes]
    edges: list[str] = []
    net = network.net
    for lane_id in lanes:
        if by_id[lane_id].is_connector:
            continue
        edge = SumoNetwork.edge_of(network.source_to_sumo[lane_id][0])
        if edges and edges[-1] != edge and net.getEdge(edge) not in net.getEdge(edges[-1]).getOutgoing():
            break  # a link the network left out (see plan_plain_xml): the route ends before it
        if not edges or edges[-1] != edge:
            edges.append(edge)
    return edges


def _entry_lane(graph: LaneGraph, lane_id: str, limit: int = 8) -> str | None:
    """The normal lane a connector chain starts from (the lane itself if normal; None if there is none)."""
    for _ in range(limit):
        lane = graph.by_id[lane_id]
        if not lane.is_connector:
            return lane_id
        if not lane.predecessors:
            return None
        lane_id = lane.predecessors[0]
    return None


def extend_route(network: SumoNetwork, edges: list[str], min_extra_m: float = ROUTE_EXTENSION_M) -> list[str]:
    """Continue a route past the logged path, straight on where possible (as nuPlan's IDM agents do).

    A log ends wherever the recording stopped; a vehicle whose SUMO route ended there would drive to the end of that
    edge and vanish, blind to the signal or queue ahead that the logged driver was reacting to.
    """
    net = network.net
    out, extra = list(edges), 0.0
    while extra < min_extra_m and len(out) < len(edges) + 8:
        outgoing = net.getEdge(out[-1]).getOutgoing()
        if not outgoing:
            break
        rank = {"s": 0, "r": 1, "l": 1, "R": 2, "L": 2}
        nxt = min(outgoing, key=lambda e: (min(rank.get(c.getDirection(), 3) for c in outgoing[e]), e.getID()))
        out.append(nxt.getID())
        extra += nxt.getLength()
    return out


def _sumo_lane_at(network: SumoNetwork, graph: LaneGraph, lane_id: str, arc: float) -> str:
    """The SUMO lane holding arc position ``arc`` of source lane ``lane_id`` (connectors may span several).

    "" for a connector SUMO has no lane for (an alternative to a shorter connector chain between the same lanes).
    """
    lanes = network.source_to_sumo.get(lane_id, ())
    if not lanes:
        return ""
    if len(lanes) == 1:
        return lanes[0]
    bounds = np.cumsum([network.lane_length[v] for v in lanes])
    frac = arc / max(graph.by_id[lane_id].length, 1e-9) * bounds[-1]
    return lanes[min(int(np.searchsorted(bounds, frac)), len(lanes) - 1)]


def plan_vehicle(network: SumoNetwork, graph: LaneGraph, index: LaneIndex, tracks: Tracks, row: int,
                 match: LaneMatch | None, kind: str, lanes_hint: list[str] | None = None) -> VehiclePlan | None:
    """Route and departure of track ``row`` from its front-bumper lane match; None if it has no usable match.

    Departure positions and per-step lane hints refer to the lane SUMO will put the vehicle's front bumper on.
    """
    if match is None:
        return None
    lanes = lanes_hint or lane_sequence(graph, index, match)
    if not lanes:
        return None
    edges = _sumo_edges(network, graph, lanes)
    if not edges:
        return None
    edges = extend_route(network, edges)
    hints = [""] * tracks.valid.shape[1]
    for step, lane, arc in zip(match.steps, match.lane, match.arc, strict=True):
        hints[step] = _sumo_lane_at(network, graph, index.lane_ids[lane], arc)
    first = int(match.steps[0])
    lane_id = index.lane_ids[match.lane[0]]
    if not graph.by_id[lane_id].is_connector:
        sumo_lane = network.source_to_sumo[lane_id][0]
        pos = match.arc[0] * network.lane_length[sumo_lane] / max(graph.by_id[lane_id].length, 1e-9)
    else:  # departs inside a junction: inserted at the end of the lane before it (or its route's first lane),
        entry = _entry_lane(graph, lane_id)  # then placed where it was logged by moveToXY
        sumo_lane = network.source_to_sumo[entry][0] if entry is not None else f"{edges[0]}_0"
        pos = network.lane_length[sumo_lane]
    pos = float(min(max(pos, 0.0), network.lane_length[sumo_lane]))
    speed = float(np.hypot(tracks.vx[row, first], tracks.vy[row, first]))
    return VehiclePlan(tracks.ids[row], tuple(edges), first, SumoNetwork.index_of(sumo_lane), pos, speed,
                       float(tracks.length[row]), float(tracks.width[row]), kind, tuple(hints))


@dataclass(frozen=True)
class RoutePlan:
    """Every vehicle SUMO will carry for one scenario; ``unmatched`` agents could not be put on the network."""

    ego: VehiclePlan
    agents: dict[str, VehiclePlan]
    unmatched: tuple[str, ...]


def plan_routes(scenario: Scenario, network: SumoNetwork) -> RoutePlan:
    """Routes and departures of the ego and every agent; agents that cannot be matched are listed as unmatched."""
    graph = scenario.lane_graph
    index = LaneIndex.build(graph)
    route_hint = list(scenario.route) if scenario.route else None
    (ego_match,) = match_tracks(index, scenario.ego)
    ego = plan_vehicle(network, graph, index, scenario.ego, 0, ego_match, "ego", route_hint)
    if ego is None:
        raise CosimError("the ego's path does not match the lane graph", scenario.id)
    agents, unmatched = {}, []
    matches = match_tracks(index, scenario.agents)
    for row, (agent_id, kind) in enumerate(zip(scenario.agents.ids, scenario.agents.types, strict=True)):
        plan = plan_vehicle(network, graph, index, scenario.agents, row, matches[row], kind)
        if plan is None:
            unmatched.append(agent_id)
        else:
            agents[agent_id] = plan
    return RoutePlan(ego, agents, tuple(unmatched))


#: Desired-speed cap of an IDM vehicle whose v0 follows the lane limit (SUMO: v0 = min(maxSpeed, factor * limit)).
NO_SPEED_CAP = 70.0


def idm_vtype_xml(type_id: str, p: IDMParams, length: float, width: float, lc_strategic: float | None = None) -> str:
    """A vType element for one IDM vehicle.

    Per-vehicle IDM parameters must be set in XML: SUMO 1.28's IDM caches 2*sqrt(a*b) from its vType when built, so
    run-time setAccel/setDecel leave the interaction term at the type's old values (measured: -0.21 instead of
    -0.08 m/s^2 in a following case). Lane changes are strategic only (no speed-gain or keep-right changes);
    ``lc_strategic`` sets SUMO's eagerness for them (default 1; small values change lanes late, near a lane's end).
    """
    max_speed = NO_SPEED_CAP if p.v0 is None else p.v0
    return (f'<vType id={quoteattr(type_id)} carFollowModel="IDM" delta="4" speedDev="0" speedFactor="1" '
            f'accel="{p.a!r}" decel="{p.b!r}" tau="{p.T!r}" minGap="{p.s0!r}" maxSpeed="{max_speed!r}" '
            f'emergencyDecel="{SUMO_EMERGENCY_DECEL:g}" length="{length!r}" width="{width!r}" lcSpeedGain="0" '
            'lcKeepRight="0"' + ("" if lc_strategic is None else f' lcStrategic="{lc_strategic!r}"') + "/>")


def vtype_id(veh: VehiclePlan) -> str:
    return "ego" if veh.kind == "ego" else f"t_{veh.id}"


def vtypes_xml(plan: RoutePlan, params: dict[str, IDMParams]) -> list[str]:
    """One vType per vehicle: IDM where ``params`` has the vehicle, an externally moved box otherwise."""
    out = []
    for veh in (plan.ego, *plan.agents.values()):
        p = params.get(veh.id)
        if p is not None:
            out.append(idm_vtype_xml(vtype_id(veh), p, veh.length, veh.width))
        else:
            color = "1,1,0" if veh.kind == "ego" else "0.6,0.6,0.6"
            out.append(f'<vType id={quoteattr(vtype_id(veh))} speedDev="0" maxSpeed="{NO_SPEED_CAP}" '
                       f'emergencyDecel="{SUMO_EMERGENCY_DECEL:g}" color="{color}" length="{veh.length!r}" '
                       f'width="{veh.width!r}"/>')
    return out


def write_types_file(path: Path, plan: RoutePlan, params: dict[str, IDMParams]) -> None:
    """The vTypes of a run as a SUMO additional file (what the session loads)."""
    atomic_write_text(path, "\n".join(['<?xml version="1.0" encoding="UTF-8"?>', "<additional>",
                                        *("  " + v for v in vtypes_xml(plan, params)), "</additional>\n"]))


def write_route_file(path: Path, plan: RoutePlan, params: dict[str, IDMParams], dt: float) -> None:
    """A self-contained .rou.xml (vTypes, routes, vehicles) that sumo-gui opens beside the network."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<routes>", *("  " + v for v in vtypes_xml(plan, params))]
    for veh in sorted([plan.ego, *plan.agents.values()], key=lambda v: (v.depart_step, v.id)):
        lines.append(
            f'  <vehicle id={quoteattr(veh.id)} type={quoteattr(vtype_id(veh))} depart="{veh.depart_step * dt:.2f}" '
            f'departLane="{veh.depart_lane}" departPos="{veh.depart_pos:.3f}" '
            f'departSpeed="{veh.depart_speed:.3f}"><route edges="{" ".join(veh.edges)}"/></vehicle>')
    lines.append("</routes>\n")
    atomic_write_text(path, "\n".join(lines))
