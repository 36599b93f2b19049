"""CommonRoad scenarios (XML, formats 2018b and 2020a, plain or gzipped) to canonical Scenarios.

Lanelets become lanes: the centerline is the mean of the two bounds (resampled to a common arc-length parameter),
the width the median distance between them, the outline the two bounds themselves (so lanes tile the road as the
lanelets do), neighbours the same-direction adjacencies. Obstacles become tracks
(2018b ``<obstacle>``, 2020a ``<dynamicObstacle>``/``<staticObstacle>``). These files carry no recorded ego (only a
planning problem), so one recorded vehicle is taken as the ego (``longest`` present, or a given id) and removed from
the agents; the scenario keeps the steps where the ego is present. ``none`` keeps every vehicle as an agent and
makes an ego-less scenario over the whole file (for fitting and statistics; it cannot run closed-loop).

Speed limits: 2018b's ``<speedLimit>`` per lanelet; 2020a's max-speed traffic signs (``R2-1`` in the USA, ``274``
elsewhere, values in m/s) on the lanelets that reference them, carried on to successors without a sign of their
own. A lanelet with neither gets its country's default (:data:`DEFAULT_LIMITS`, by the benchmark id's country
code: urban, or highway in scenarios tagged highway or interstate). 2020a intersections make their successor
lanelets (right, straight, left) connectors; traffic lights (their cycle of colours in time steps, offset, and
``active`` flag) give every connector after a lanelet that references one a state per step. Uncertain states
(intervals, or a position given as a shape) are taken at their centre; ``metadata["uncertain_states"]`` counts them.
"""

from __future__ import annotations

import gzip
from pathlib import Path
from xml.etree.ElementTree import ParseError

import numpy as np
from defusedxml import ElementTree
from defusedxml.common import DefusedXmlException

from cosim.core.scenario import (
    TL_GREEN,
    TL_RED,
    TL_UNKNOWN,
    TL_YELLOW,
    Lane,
    LaneGraph,
    Scenario,
    Tracks,
    TrafficLights,
)
from cosim.errors import CosimError
from cosim.io.common import centerline_from_bounds, consistent_lanes

DEFAULT_SPEED_LIMIT = 13.41  # 30 mph
HIGHWAY_SPEED_LIMIT = 29.06  # 65 mph
#: (urban, highway) default limits in m/s by the benchmark id's country code: the USA's 30 / 65 mph; 50 km/h in town
#: everywhere else; on motorways 130 km/h (Germany's advisory speed, France, Italy, and the fictional Zamunda of
#: CommonRoad's own maps, which follows German rules), 120 km/h (Spain, China); other countries 50 / 120 km/h.
DEFAULT_LIMITS = {"USA": (DEFAULT_SPEED_LIMIT, HIGHWAY_SPEED_LIMIT), "DEU": (13.89, 36.11), "FRA": (13.89, 36.11),
                  "ITA": (13.89, 36.11), "ZAM": (13.89, 36.11), "ESP": (13.89, 33.33), "CHN": (13.89, 33.33)}
OTHER_LIMITS = (13.89, 33.33)
#: Max-speed traffic sign ids (CommonRoad's own tables: the USA's MUTCD R2-1, every other country 274).
MAX_SPEED_SIGNS = {"USA": "R2-1"}
_COLOURS = {"red": TL_RED, "redYellow": TL_RED, "yellow": TL_YELLOW, "green": TL_GREEN, "inactive": TL_UNKNOWN}
_VEHICLES = {"car", "truck", "bus", "motorcycle", "priorityVehicle", "taxi", "parkedVehicle"}
_KINDS = {"bicycle": "bicycle", "pedestrian": "pedestrian"}


def is_commonroad(path: Path) -> bool:
    """Whether a file looks like CommonRoad XML (checks the root element)."""
    try:
        opener = gzip.open if path.name.endswith(".gz") else open
        with opener(path, "rb") as fh:
            head = fh.read(2048)
    except OSError:
        return False
    return b"<commonRoad" in head


def _read(path: Path):
    try:
        if path.name.endswith(".gz"):
            with gzip.open(path, "rb") as fh:
                data = fh.read()
        else:
            data = path.read_bytes()
        return ElementTree.fromstring(data)
    except FileNotFoundError:
        raise CosimError("no such file", path) from None
    except (OSError, EOFError) as err:
        raise CosimError(f"unreadable file: {err}", path) from None
    except (ParseError, DefusedXmlException) as err:
        raise CosimError(f"corrupt CommonRoad XML: {err}", path) from None


def _points(elem) -> np.ndarray:
    return np.array([[float(p.findtext("x")), float(p.findtext("y"))] for p in elem.findall("point")])


def _sign_limits(root, country: str) -> dict[str, float]:
    """Max-speed traffic signs by id (2020a): m/s."""
    sign_id = MAX_SPEED_SIGNS.get(country, "274")
    out = {}
    for sign in root.findall("trafficSign"):
        for element in sign.findall("trafficSignElement"):
            value = element.findtext("additionalValue")
            if (element.findtext("trafficSignID") or "").strip() == sign_id and value:
                out[sign.get("id")] = min(float(value), out.get(sign.get("id"), np.inf))
    return out


def _lanes(root, path: Path, default_limit: float, country: str) -> tuple[Lane, ...]:
    signs = _sign_limits(root, country)
    connectors = {ref.get("ref") for incoming in root.iter("incoming") for side in
                  ("successorsRight", "successorsStraight", "successorsLeft") for ref in incoming.findall(side)}
    raw = {}
    for lanelet in root.findall("lanelet"):
        lid = lanelet.get("id")
        left, right = lanelet.find("leftBound"), lanelet.find("rightBound")
        if lid is None or left is None or right is None:
            raise CosimError("a lanelet lacks its id or a bound", path)
        lb, rb = _points(left), _points(right)
        if len(lb) < 2 or len(rb) < 2:
            raise CosimError(f"lanelet {lid} has a bound with fewer than two points", path)
        centerline, width = centerline_from_bounds(lb, rb)
        limit_text = lanelet.findtext("speedLimit")
        signed = [signs[r.get("ref")] for r in lanelet.findall("trafficSignRef") if r.get("ref") in signs]
        adjacent = {}
        for side in ("adjacentLeft", "adjacentRight"):
            node = lanelet.find(side)
            if node is not None and node.get("drivingDir", "same") == "same":
                adjacent[side] = node.get("ref")
        raw[lid] = {
            "centerline": centerline, "width": width, "polygon": np.vstack([lb, rb[::-1]]),
            "limit": float(limit_text) if limit_text else min(signed) if signed else None,
            "pred": [p.get("ref") for p in lanelet.findall("predecessor")],
            "succ": [s.get("ref") for s in lanelet.findall("successor")], **adjacent,
        }
    if not raw:
        raise CosimError("no lanelets", path)
    known = set(raw)
    changed = True
    while changed:  # a sign holds on along the road until the next one
        changed = False
        for d in raw.values():
            if d["limit"] is None:
                inherited = [raw[p]["limit"] for p in d["pred"] if p in known and raw[p]["limit"] is not None]
                if inherited:
                    d["limit"], changed = min(inherited), True
    return consistent_lanes([
        Lane(lid, d["centerline"], d["width"], d["limit"] if d["limit"] is not None else default_limit,
             tuple(p for p in d["pred"] if p in known), tuple(s for s in d["succ"] if s in known),
             d.get("adjacentLeft") if d.get("adjacentLeft") in known else None,
             d.get("adjacentRight") if d.get("adjacentRight") in known else None, is_connector=lid in connectors,
             polygon=d["polygon"])
        for lid, d in raw.items()])


def _traffic_lights(root, graph: LaneGraph, first: int, span: int, path: Path) -> TrafficLights | None:
    """Per step of the scenario, the colour of every traffic light's cycle, on the connectors after the lanelets
    that reference it."""
    cycles = {}
    for light in root.findall("trafficLight"):
        elements = light.find("cycle")
        if elements is None:
            continue
        try:
            colours = [(int(float(e.findtext("duration"))), _COLOURS.get(e.findtext("color", ""), TL_UNKNOWN))
                       for e in elements.findall("cycleElement")]
            offset = int(float(elements.findtext("timeOffset") or 0))
        except (TypeError, ValueError) as err:
            raise CosimError(f"malformed traffic light {light.get('id')}: {err}", path) from None
        if not colours or any(d <= 0 for d, _ in colours):
            raise CosimError(f"traffic light {light.get('id')}: a cycle needs positive durations", path)
        active = (light.findtext("active") or "true").strip().lower() != "false"
        pattern = np.concatenate([np.full(d, c, dtype=np.int8) for d, c in colours])
        steps = (np.arange(first, first + span) + offset) % len(pattern)
        cycles[light.get("id")] = pattern[steps] if active else np.full(span, TL_UNKNOWN, dtype=np.int8)
    by_id = graph.by_id
    states: dict[str, np.ndarray] = {}
    for lanelet in root.findall("lanelet"):
        refs = [r.get("ref") for r in lanelet.findall("trafficLightRef") if r.get("ref") in cycles]
        lane = by_id.get(lanelet.get("id"))
        if not refs or lane is None:
            continue
        targets = [lane.id] if lane.is_connector else [s for s in lane.successors if by_id[s].is_connector]
        for target in targets:
            states[target] = cycles[refs[0]]
    if not states:
        return None
    lanes = tuple(sorted(states))
    return TrafficLights(lanes, np.stack([states[lane] for lane in lanes], axis=1))


def _value(elem, name: str, uncertain: list) -> float:
    """A state variable: exact, or the centre of its interval (counted in ``uncertain``)."""
    node = elem.find(name)
    exact = node.findtext("exact")
    if exact is not None:
        return float(exact)
    uncertain.append(name)
    return (float(node.findtext("intervalStart")) + float(node.findtext("intervalEnd"))) / 2


def _position(elem, uncertain: list) -> tuple[float, float]:
    """A position: its point, or the centre of the shape (rectangle, circle, polygon) it is given as."""
    node = elem.find("position")
    point = node.find("point")
    if point is not None:
        return float(point.findtext("x")), float(point.findtext("y"))
    uncertain.append("position")
    for shape in ("rectangle", "circle"):
        found = node.find(shape)
        if found is not None:
            centre = found.find("center")
            return float(centre.findtext("x")), float(centre.findtext("y"))
    polygon = node.find("polygon")
    if polygon is not None:
        x, y = _points(polygon).mean(axis=0)
        return float(x), float(y)
    raise ValueError("a position that is neither a point nor a rectangle, circle or polygon")


def _state(elem, uncertain: list) -> tuple[int, float, float, float, float]:
    time = round(_value(elem, "time", uncertain))
    x, y = _position(elem, uncertain)
    velocity = _value(elem, "velocity", uncertain) if elem.find("velocity") is not None else 0.0
    return time, x, y, _value(elem, "orientation", uncertain), velocity


def _obstacles(root, path: Path, uncertain: list) -> list[tuple[str, str, float, float, list]]:
    out = []
    elements = [(o, o.findtext("role", "dynamic")) for o in root.findall("obstacle")]
    elements += [(o, "dynamic") for o in root.findall("dynamicObstacle")]
    elements += [(o, "static") for o in root.findall("staticObstacle")]
    for elem, role in elements:
        try:
            rect = elem.find("shape").find("rectangle")
            length, width = float(rect.findtext("length")), float(rect.findtext("width"))
            states = [_state(elem.find("initialState"), uncertain)]
            trajectory = elem.find("trajectory")
            if trajectory is not None:
                states += [_state(s, uncertain) for s in trajectory.findall("state")]
        except (AttributeError, TypeError, ValueError) as err:
            raise CosimError(f"malformed obstacle {elem.get('id')}: {err}", path) from None
        kind = elem.findtext("type", "unknown")
        kind = "static" if role == "static" else "vehicle" if kind in _VEHICLES else _KINDS.get(kind, "static")
        out.append((str(elem.get("id")), kind, length, width, states))
    return out


def convert_commonroad(path: str | Path, ego: str = "longest") -> Scenario:
    """One CommonRoad file as a Scenario. ego: ``longest`` (the vehicle present longest), an obstacle id or ``none``."""
    path = Path(path)
    root = _read(path)
    if root.tag != "commonRoad":
        raise CosimError(f"not a CommonRoad file (root element {root.tag!r})", path)
    dt = float(root.get("timeStepSize", "0.1"))
    tags = (root.get("tags") or "") + " ".join(child.tag for child in root.iter() if child.tag in ("highway",
                                                                                               "interstate"))
    benchmark = root.get("benchmarkID") or path.name.split(".")[0]
    country = benchmark.split("_")[0].upper()
    urban, highway = DEFAULT_LIMITS.get(country, OTHER_LIMITS)
    limit = highway if ("highway" in tags or "interstate" in tags) else urban
    lanes = _lanes(root, path, limit, country)
    uncertain: list[str] = []
    obstacles = _obstacles(root, path, uncertain)
    if not obstacles:
        raise CosimError("no obstacles to take an ego or agents from", path)
    steps = max(s[0] for o in obstacles for s in o[4]) + 1
    vehicles = [o for o in obstacles if o[1] == "vehicle"]
    chosen = None
    if ego == "longest":
        if not vehicles:
            raise CosimError("no recorded vehicle to take as the ego", path)
        chosen = max(vehicles, key=lambda o: (len(o[4]), -int(o[0]) if o[0].isdigit() else 0))
    elif ego != "none":
        chosen = next((o for o in obstacles if o[0] == ego), None)
        if chosen is None:
            raise CosimError(f"no obstacle with id {ego!r}", path)
    if chosen is None:
        first, last = 0, steps - 1
    else:
        times = sorted(s[0] for s in chosen[4])
        first, last = times[0], times[-1]
        if times != list(range(first, last + 1)):
            raise CosimError(f"the ego {chosen[0]} has gaps in its states", path)
    span = last - first + 1

    def arrays(obstacle_states):
        arr = np.zeros((5, span))
        valid = np.zeros(span, dtype=bool)
        for t, x, y, yaw, v in obstacle_states:
            if first <= t <= last:
                arr[:, t - first] = (x, y, yaw, v * np.cos(yaw), v * np.sin(yaw))
                valid[t - first] = True
        return arr, valid

    if chosen is None:
        ego_track = Tracks.empty(span)
    else:
        ego_arr, _ = arrays(chosen[4])
        ego_track = Tracks(("ego",), ("vehicle",), np.array([chosen[2]]), np.array([chosen[3]]),
                           *(ego_arr[i][None] for i in range(5)), np.ones((1, span), dtype=bool))
    others = [o for o in obstacles if o is not chosen]
    rows, valids, kept = [], [], []
    for o in others:
        arr, valid = arrays(o[4] if o[1] != "static" else [(t, *o[4][0][1:]) for t in range(first, last + 1)])
        if valid.any():
            rows.append(arr)
            valids.append(valid)
            kept.append(o)
    if kept:
        stack = np.stack(rows)  # (N, 5, T)
        agents = Tracks(tuple(o[0] for o in kept), tuple(o[1] for o in kept), np.array([o[2] for o in kept]),
                        np.array([o[3] for o in kept]), *(stack[:, i] for i in range(5)), np.stack(valids))
    else:
        agents = Tracks.empty(span)
    location = benchmark.split("-")[0]
    graph = LaneGraph(lanes)
    return Scenario(id=benchmark, dataset="commonroad", city=location, scenario_type="commonroad",
                    dt=dt, lane_graph=graph, ego=ego_track, agents=agents, lefthand=False,
                    traffic_lights=_traffic_lights(root, graph, first, span, path),
                    metadata={"source_file": path.name, "commonroad_version": root.get("commonRoadVersion"),
                              "ego_source_id": None if chosen is None else chosen[0], "first_step": first,
                              "steps_in_file": steps, "uncertain_states": len(uncertain)})
