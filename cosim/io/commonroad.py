"""CommonRoad scenarios (XML, formats 2018b and 2020a, plain or gzipped) to canonical Scenarios.

Lanelets become lanes: the centerline is the mean of the two bounds (resampled to a common arc-length parameter),
the width the median distance between them, neighbours the same-direction adjacencies. Obstacles become tracks
(2018b ``<obstacle>``, 2020a ``<dynamicObstacle>``/``<staticObstacle>``). These files carry no recorded ego (only a
planning problem), so one recorded vehicle is taken as the ego (``longest`` present, or a given id) and removed from
the agents; the scenario keeps the steps where the ego is present. ``none`` keeps every vehicle as an agent and
makes an ego-less scenario over the whole file (for fitting and statistics; it cannot run closed-loop). Lanelets
without a speed limit get DEFAULT_SPEED_LIMIT, or HIGHWAY_SPEED_LIMIT in scenarios tagged highway or interstate.
"""

from __future__ import annotations

import gzip
from pathlib import Path
from xml.etree.ElementTree import ParseError

import numpy as np
from defusedxml import ElementTree
from defusedxml.common import DefusedXmlException

from cosim.core.scenario import Lane, LaneGraph, Scenario, Tracks
from cosim.errors import CosimError
from cosim.io.common import centerline_from_bounds

DEFAULT_SPEED_LIMIT = 13.41  # 30 mph
HIGHWAY_SPEED_LIMIT = 29.06  # 65 mph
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


def _lanes(root, path: Path, default_limit: float) -> tuple[Lane, ...]:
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
        adjacent = {}
        for side in ("adjacentLeft", "adjacentRight"):
            node = lanelet.find(side)
            if node is not None and node.get("drivingDir", "same") == "same":
                adjacent[side] = node.get("ref")
        raw[lid] = {
            "centerline": centerline, "width": width,
            "limit": float(limit_text) if limit_text else default_limit,
            "pred": [p.get("ref") for p in lanelet.findall("predecessor")],
            "succ": [s.get("ref") for s in lanelet.findall("successor")], **adjacent,
        }
    if not raw:
        raise CosimError("no lanelets", path)
    known = set(raw)
    return tuple(
        Lane(lid, d["centerline"], d["width"], d["limit"], tuple(p for p in d["pred"] if p in known),
             tuple(s for s in d["succ"] if s in known), d.get("adjacentLeft") if d.get("adjacentLeft") in known
             else None, d.get("adjacentRight") if d.get("adjacentRight") in known else None)
        for lid, d in raw.items())


def _state(elem) -> tuple[int, float, float, float, float]:
    time = round(float(elem.find("time").findtext("exact")))
    point = elem.find("position").find("point")
    velocity = elem.find("velocity")
    return (time, float(point.findtext("x")), float(point.findtext("y")),
            float(elem.find("orientation").findtext("exact")),
            float(velocity.findtext("exact")) if velocity is not None else 0.0)


def _obstacles(root, path: Path) -> list[tuple[str, str, float, float, list]]:
    out = []
    elements = [(o, o.findtext("role", "dynamic")) for o in root.findall("obstacle")]
    elements += [(o, "dynamic") for o in root.findall("dynamicObstacle")]
    elements += [(o, "static") for o in root.findall("staticObstacle")]
    for elem, role in elements:
        try:
            rect = elem.find("shape").find("rectangle")
            length, width = float(rect.findtext("length")), float(rect.findtext("width"))
            states = [_state(elem.find("initialState"))]
            trajectory = elem.find("trajectory")
            if trajectory is not None:
                states += [_state(s) for s in trajectory.findall("state")]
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
    limit = HIGHWAY_SPEED_LIMIT if ("highway" in tags or "interstate" in tags) else DEFAULT_SPEED_LIMIT
    lanes = _lanes(root, path, limit)
    obstacles = _obstacles(root, path)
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
    benchmark = root.get("benchmarkID") or path.name.split(".")[0]
    location = benchmark.split("-")[0]
    return Scenario(id=benchmark, dataset="commonroad", city=location, scenario_type="commonroad",
                    dt=dt, lane_graph=LaneGraph(lanes), ego=ego_track, agents=agents, lefthand=False,
                    metadata={"source_file": path.name, "commonroad_version": root.get("commonRoadVersion"),
                              "ego_source_id": None if chosen is None else chosen[0], "first_step": first,
                              "steps_in_file": steps})
