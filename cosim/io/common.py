"""Geometry and bookkeeping shared by the importers: lanes from boundaries, map cropping, inferred topology.

Real maps differ in what they record. Where a source lacks something the lane graph needs (centerlines, lane
connectivity, neighbours, speed limits), the helpers here derive it from geometry, the same way for every source,
and the importer's docstring says which parts were inferred.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from cosim.core.scenario import Lane, Scenario, Tracks

#: Lanes whose centerline comes within this distance of any recorded position are kept when cropping a map.
CROP_MARGIN_M = 60.0
#: Inferred successors: the end of one centerline and the start of the next at most this far apart ...
JOIN_DISTANCE_M = 1.0
#: ... with directions there differing by at most this much (radians).
JOIN_HEADING_RAD = np.radians(35.0)


def resample(points: np.ndarray, n: int) -> np.ndarray:
    """(n, 2) points equally spaced in arc length along a polyline (P, 2)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    u = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(u, s, points[:, 0]), np.interp(u, s, points[:, 1])])


def dedupe(points: np.ndarray, min_step: float = 1e-3) -> np.ndarray:
    """A polyline without repeated (closer than ``min_step``) consecutive vertices."""
    keep = np.r_[True, np.linalg.norm(np.diff(points, axis=0), axis=1) > min_step]
    return points[keep]


def centerline_from_bounds(left: np.ndarray, right: np.ndarray, minimum: int = 24) -> tuple[np.ndarray, float]:
    """Centerline (mean of the two bounds resampled to a common arc-length parameter) and median width."""
    n = max(minimum, len(left), len(right))
    lb, rb = resample(left, n), resample(right, n)
    return (lb + rb) / 2, float(np.median(np.linalg.norm(lb - rb, axis=1)))


def heading_at(points: np.ndarray, end: bool) -> float:
    d = points[-1] - points[-2] if end else points[1] - points[0]
    return float(np.arctan2(d[1], d[0]))


def angle_diff(a: float | np.ndarray, b: float | np.ndarray):
    return np.abs((np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi)


def unit_tangents(centerline: np.ndarray) -> np.ndarray:
    """(P, 2) the unit direction of a (P, 2) polyline at each of its points (central differences)."""
    tangent = np.gradient(centerline, axis=0)
    return tangent / np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)


def beside(centerline: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """(P, 2) the points at a signed ``distance`` (P,) beside each of the (P, 2) centerline points, along the
    normal (positive to the left)."""
    tangent = unit_tangents(centerline)
    return centerline + distance[:, None] * np.column_stack([-tangent[:, 1], tangent[:, 0]])


def outline_from_sides(centerline: np.ndarray, left: np.ndarray, right: np.ndarray) -> np.ndarray | None:
    """(2P, 2) a lane's outline from the (P, 2) points of its left and right boundary beside each of its (P, 2)
    centerline points: left side forwards, right side backwards. None where a point is missing (NaN) or the outline
    is not a simple polygon holding the centerline (all but 0.1 m + 2 % of it: boundary points that are not square
    to the lane's ends may leave its end points a little outside); the map then buffers the centerline, as for
    lanes without boundaries."""
    import shapely

    if len(centerline) < 2 or not (np.isfinite(left).all() and np.isfinite(right).all()):
        return None
    outline = np.vstack([left, right[::-1]])
    polygon, line = shapely.Polygon(outline), shapely.LineString(centerline)
    if not polygon.is_valid or polygon.area <= 0 or line.difference(polygon).length > 0.1 + 0.02 * line.length:
        return None
    return outline


def consistent_lanes(lanes: list[Lane]) -> tuple[Lane, ...]:
    """The lanes with references to lanes outside the list dropped, and connectors only where SUMO can build them.

    A connector left without a predecessor or a successor no longer joins two roads (the map was cropped there, or
    the source marks a dead end as an intersection lane), and one running beside a normal lane is part of that road
    (maps disagree on where an intersection begins): both become normal lanes, since SUMO builds connectors only
    as connections between edges, and neighbours only within one edge.
    """
    known = {lane.id for lane in lanes}
    out = {lane.id: replace(
        lane, predecessors=tuple(p for p in lane.predecessors if p in known),
        successors=tuple(s for s in lane.successors if s in known),
        left=lane.left if lane.left in known else None, right=lane.right if lane.right in known else None)
        for lane in lanes}
    changed = True
    while changed:
        changed = False
        for lane in list(out.values()):
            if not lane.is_connector:
                continue
            beside_normal = any(n is not None and not out[n].is_connector for n in (lane.left, lane.right))
            if not (lane.predecessors and lane.successors) or beside_normal:
                out[lane.id] = replace(lane, is_connector=False)
                changed = True
    return tuple(out.values())


def crop_lanes(lanes: list[Lane], tracks: list[Tracks], margin: float = CROP_MARGIN_M) -> tuple[Lane, ...]:
    """Lanes passing within ``margin`` of the bounding box of every recorded position (city maps are huge)."""
    xs = np.concatenate([t.x[t.valid] for t in tracks])
    ys = np.concatenate([t.y[t.valid] for t in tracks])
    lo = np.array([xs.min(), ys.min()]) - margin
    hi = np.array([xs.max(), ys.max()]) + margin
    kept = [lane for lane in lanes if ((lane.centerline >= lo) & (lane.centerline <= hi)).all(axis=1).any()]
    return consistent_lanes(kept)


#: A lane with a branching end that is shorter than this is taken as an intersection connector.
CONNECTOR_MAX_LENGTH_M = 40.0


def branch_connectors(centerlines: dict[str, np.ndarray], predecessors: dict[str, list[str]],
                      successors: dict[str, list[str]], neighbours: dict[str, tuple[str | None, str | None]]
                      ) -> set[str]:
    """Lanes taken as intersection connectors where the map does not mark them: shorter than
    CONNECTOR_MAX_LENGTH_M, with predecessors and successors, no lateral neighbour, and entered from or leading
    into a branching point (a lane with several successors or predecessors)."""
    branching = {i for i in centerlines if len(successors[i]) > 1 or len(predecessors[i]) > 1}
    out = set()
    for lane_id, line in centerlines.items():
        short = np.linalg.norm(np.diff(line, axis=0), axis=1).sum() < CONNECTOR_MAX_LENGTH_M
        fed = any(p in branching for p in predecessors[lane_id]) or len(predecessors[lane_id]) > 1
        feeds = any(s in branching for s in successors[lane_id]) or len(successors[lane_id]) > 1
        if short and (fed or feeds) and predecessors[lane_id] and successors[lane_id] \
                and neighbours[lane_id] == (None, None):
            out.add(lane_id)
    return out


def crossing_lanes(centerlines: dict[str, np.ndarray], end_margin_m: float = 2.0) -> set[str]:
    """The lanes whose centerline crosses another's more than ``end_margin_m`` from the ends of both (lanes that
    merge or fork meet at their ends; lanes that cross are inside an intersection)."""
    import shapely

    ids = list(centerlines)
    lines = np.array([shapely.LineString(centerlines[i]) for i in ids])
    left, right = shapely.STRtree(lines).query(lines, predicate="crosses")
    out = set()
    for a, b in zip(left.tolist(), right.tolist(), strict=True):
        if a >= b:
            continue
        points = shapely.get_coordinates(shapely.intersection(lines[a], lines[b]))
        for point in shapely.points(points):
            if all(end_margin_m < shapely.line_locate_point(line, point) < shapely.length(line) - end_margin_m
                   for line in (lines[a], lines[b])):
                out.update((ids[a], ids[b]))
                break
    return out


@dataclass(frozen=True)
class RecordedLane:
    """A lane as a source with recorded topology gives it (Waymo Open Motion, ScenarioNet's Waymo exports).

    centerline: (P, 2). speed_limit: m/s, or None where the source has none. entry / exit: predecessor and successor
    ids. left / right: (neighbour id, number of centerline points shared) candidates. width: m, or None.
    outline: (K, 2) from the source's boundaries, or None.
    """

    id: str
    centerline: np.ndarray
    speed_limit: float | None
    entry: tuple[str, ...]
    exit: tuple[str, ...]
    left: tuple[tuple[str, int], ...]
    right: tuple[tuple[str, int], ...]
    width: float | None
    interpolating: bool
    outline: np.ndarray | None = None


def lanes_from_records(records: list[RecordedLane], controlled: set[str], default_limit: float,
                       default_width: float, width_range: tuple[float, float] = (2.5, 5.0)) -> tuple[Lane, ...]:
    """Lanes from recorded topology. Connectors are the lanes inside intersections: the source's interpolating
    lanes, the ``controlled`` ones (signals sit on connectors), lanes crossing another away from their ends and short
    lanes at branching points (:func:`branch_connectors`); a connector has no neighbours (SUMO builds it as a
    connection), and a normal lane's neighbour is the normal lane sharing the longest stretch of it. A lane without
    a limit takes the greatest limit of the lanes it joins, else ``default_limit``."""
    lines = {r.id: dedupe(r.centerline) for r in records}
    lines = {i: line for i, line in lines.items() if len(line) >= 2}
    by_id = {r.id: r for r in records if r.id in lines}
    successors = {i: [s for s in r.exit if s in lines] for i, r in by_id.items()}
    predecessors = {i: [p for p in r.entry if p in lines] for i, r in by_id.items()}
    connectors = {i for i, r in by_id.items() if r.interpolating or i in controlled} | crossing_lanes(lines)

    def best(candidates) -> str | None:
        kept = [(shared, n) for n, shared in candidates if n in lines and n not in connectors]
        return max(kept)[1] if kept else None

    neighbours = {i: (None, None) if i in connectors else (best(r.left), best(r.right)) for i, r in by_id.items()}
    connectors |= branch_connectors(lines, predecessors, successors, neighbours)
    neighbours = {i: (None, None) if i in connectors else tuple(None if m in connectors else m for m in n)
                  for i, n in neighbours.items()}
    out = []
    for i, r in by_id.items():
        limit = r.speed_limit
        if limit is None:
            joined = [by_id[j].speed_limit for j in (*predecessors[i], *successors[i])
                      if by_id[j].speed_limit is not None]
            limit = max(joined) if joined else default_limit
        width = default_width if r.width is None else float(np.clip(r.width, *width_range))
        out.append(Lane(i, lines[i], width, float(limit), tuple(predecessors[i]), tuple(successors[i]),
                        *neighbours[i], is_connector=i in connectors, polygon=r.outline))
    return consistent_lanes(out)


def predecessors_of(successors: dict[str, list[str]]) -> dict[str, list[str]]:
    """The predecessor lists implied by successor lists (every lane id a key, order of first mention)."""
    out: dict[str, list[str]] = {lane_id: [] for lane_id in successors}
    for lane_id, succ in successors.items():
        for s in succ:
            if lane_id not in out[s]:
                out[s].append(lane_id)
    return out


def infer_successors(centerlines: dict[str, np.ndarray]) -> dict[str, list[str]]:
    """Successors from geometry: B follows A where A's end meets B's start in position and direction."""
    ids = list(centerlines)
    starts = np.array([centerlines[i][0] for i in ids])
    start_heading = np.array([heading_at(centerlines[i], end=False) for i in ids])
    out: dict[str, list[str]] = {}
    for lane_id in ids:
        end = centerlines[lane_id][-1]
        near = np.linalg.norm(starts - end, axis=1) <= JOIN_DISTANCE_M
        ok = near & (angle_diff(start_heading, heading_at(centerlines[lane_id], end=True)) <= JOIN_HEADING_RAD)
        out[lane_id] = [ids[k] for k in np.flatnonzero(ok) if ids[k] != lane_id]
    return out


def infer_neighbours(centerlines: dict[str, np.ndarray], widths: dict[str, float]) -> dict[str, tuple[str | None,
                                                                                                   str | None]]:
    """(left, right) same-direction neighbours from parallel offsets.

    B is A's left (right) neighbour where, over at least 70 % of A's length, B runs beside A on the left (right) at
    a lateral distance within 25 % of the two lanes' mean width, in a direction within 15 degrees; of several, the
    closest; and only mutual pairs count. Lanes that overlap lengthwise only in part (splits, merges) are not
    neighbours: SUMO keeps neighbours in one edge, which needs common ends.
    """
    ids = list(centerlines)
    seg_start = np.concatenate([centerlines[i][:-1] for i in ids])
    seg_vec = np.concatenate([np.diff(centerlines[i], axis=0) for i in ids])
    counts = np.array([len(centerlines[i]) - 1 for i in ids])
    owner = np.repeat(np.arange(len(ids)), counts)
    first_seg = np.r_[0, np.cumsum(counts)[:-1]]
    last_seg = first_seg + counts - 1
    seg_len2 = np.maximum((seg_vec ** 2).sum(axis=1), 1e-12)
    seg_dir = seg_vec / np.sqrt(seg_len2)[:, None]
    boxes = np.array([[*centerlines[i].min(axis=0), *centerlines[i].max(axis=0)] for i in ids])
    width = np.array([widths[i] for i in ids])
    cos_limit = np.cos(np.radians(15.0))
    result: dict[str, tuple[str | None, str | None]] = {}
    for a_idx, a in enumerate(ids):
        pts = resample(centerlines[a], 11)
        tangent = np.gradient(pts, axis=0)
        tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
        reach = 2.0 * width[a_idx] + 1.0
        box = boxes[a_idx]
        near = ((boxes[:, 0] <= box[2] + reach) & (boxes[:, 2] >= box[0] - reach)
                & (boxes[:, 1] <= box[3] + reach) & (boxes[:, 3] >= box[1] - reach))
        near[a_idx] = False
        lanes = np.flatnonzero(near)
        if not len(lanes):
            result[a] = (None, None)
            continue
        seg = np.flatnonzero(near[owner])  # segments of the candidate lanes, lane by lane
        rel = pts[:, None, :] - seg_start[seg][None]
        u = np.clip((rel * seg_vec[seg][None]).sum(axis=2) / seg_len2[seg][None], 0.0, 1.0)
        offset = seg_start[seg][None] + u[..., None] * seg_vec[seg][None] - pts[:, None, :]
        dist = np.linalg.norm(offset, axis=2)  # (11, S)
        blocks = np.flatnonzero(np.r_[True, owner[seg][1:] != owner[seg][:-1]])
        best = np.minimum.reduceat(dist, blocks, axis=1)  # (11, L): nearest distance to each candidate lane
        column = np.cumsum(np.r_[True, owner[seg][1:] != owner[seg][:-1]]) - 1
        at_min = dist <= best[:, column]
        k = np.where(at_min, np.arange(len(seg))[None], len(seg))  # first nearest segment per lane
        k = np.minimum.reduceat(k, blocks, axis=1)
        rows = np.arange(len(pts))[:, None]
        near_off, near_seg, near_u = offset[rows, k], seg[k], u[rows, k]
        lateral = tangent[:, None, 0] * near_off[..., 1] - tangent[:, None, 1] * near_off[..., 0]
        heading_ok = (seg_dir[near_seg] * tangent[:, None, :]).sum(axis=2) >= cos_limit
        inside = ~(((near_seg == first_seg[lanes][None]) & (near_u <= 0.0))
                   | ((near_seg == last_seg[lanes][None]) & (near_u >= 1.0)))
        expected = 0.5 * (width[a_idx] + width[lanes])[None]
        picks = []
        for side in (1.0, -1.0):
            hit = inside & heading_ok & (np.abs(side * lateral - expected) <= 0.25 * expected)
            ok = hit.mean(axis=0) >= 0.7
            if not ok.any():
                picks.append(None)
                continue
            spread = np.where(hit, np.abs(lateral), np.nan)
            med = np.nanmedian(np.where(ok[None], spread, 0.0), axis=0)
            med[~ok] = np.inf
            picks.append(ids[lanes[int(np.argmin(med))]])
        result[a] = (picks[0], picks[1])
    # keep only mutual pairs: A's left is B exactly where B's right is A
    return {a: (left if left and result[left][1] == a else None, right if right and result[right][0] == a else None)
            for a, (left, right) in result.items()}


def quaternion_yaw(qw, qx, qy, qz):
    """Heading (rotation about z, counter-clockwise from +x) of unit quaternions."""
    return np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def velocity_from_positions(x: np.ndarray, y: np.ndarray, valid: np.ndarray, dt: float) -> tuple[np.ndarray,
                                                                                               np.ndarray]:
    """(N, T) velocities by central differences within each track's valid steps (one-sided at the ends)."""
    vx, vy = np.zeros_like(x), np.zeros_like(y)
    for i in range(x.shape[0]):
        steps = np.flatnonzero(valid[i])
        if len(steps) < 2:
            continue
        t = steps * dt
        vx[i, steps] = np.gradient(x[i, steps], t)
        vy[i, steps] = np.gradient(y[i, steps], t)
    return vx, vy


#: Inferred maps: a recorded path becomes lane where it runs farther than this from every lane so far ...
PATH_LANE_TOLERANCE_M = 1.5
#: ... over at least this length; lanes are chains of pieces of at most PATH_PIECE_M.
PATH_MIN_RUN_M = 15.0
PATH_PIECE_M = 50.0


def lanes_from_paths(paths: list[np.ndarray], width: float, speed_limit: float, prefix: str = "p") -> list[Lane]:
    """An approximate lane graph from recorded paths (each (P, 2) in driving order), for logs without a map.

    Longest path first, every stretch of at least PATH_MIN_RUN_M that no earlier lane covers (within
    PATH_LANE_TOLERANCE_M, in a direction within 30 degrees) becomes a chain of lanes, smoothed over 5 m. Limits:
    no neighbours, no intersections (paths that cross are separate lanes, never connectors), links only along one
    path and where one lane's end meets another's start; one lane per recorded path, so lanes that no vehicle
    drove are missing, and the width and speed limit are the given constants.
    """
    lanes: list[Lane] = []
    pts_all, dir_all = np.zeros((0, 2)), np.zeros((0, 2))
    for path in sorted(paths, key=lambda p: -float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())):
        path = dedupe(path, 0.2)
        if len(path) < 2:
            continue
        length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
        pts = resample(path, max(int(length), 2))  # ~1 m spacing
        kernel = np.ones(5) / 5
        if len(pts) > 10:
            pts = np.column_stack([np.convolve(np.pad(pts[:, k], 2, mode="edge"), kernel, "valid") for k in (0, 1)])
        tangent = np.gradient(pts, axis=0)
        tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
        covered = np.zeros(len(pts), dtype=bool)
        if len(pts_all):
            for start in range(0, len(pts), 256):  # nearest inferred-lane point, in blocks to bound memory
                block = slice(start, start + 256)
                d = np.linalg.norm(pts[block, None] - pts_all[None], axis=2)
                near = d <= PATH_LANE_TOLERANCE_M
                aligned = (tangent[block, None] * dir_all[None]).sum(axis=2) >= np.cos(np.radians(30.0))
                covered[block] = (near & aligned).any(axis=1)
        edges = np.flatnonzero(np.diff(np.r_[0, (~covered).astype(int), 0]))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            run = pts[a:b]
            if len(run) < 2 or float(np.linalg.norm(np.diff(run, axis=0), axis=1).sum()) < PATH_MIN_RUN_M:
                continue
            pieces = max(1, int(np.ceil((len(run) - 1) / PATH_PIECE_M)))
            cuts = np.linspace(0, len(run) - 1, pieces + 1).round().astype(int)
            chain = [f"{prefix}{len(lanes) + k}" for k in range(pieces)]
            for k in range(pieces):
                lanes.append(Lane(chain[k], run[cuts[k]:cuts[k + 1] + 1], width, speed_limit,
                                  (chain[k - 1],) if k else (), (chain[k + 1],) if k + 1 < pieces else ()))
            pts_all = np.vstack([pts_all, run])
            dir_all = np.vstack([dir_all, tangent[a:b]])
    joins = infer_successors({lane.id: lane.centerline for lane in lanes})
    # chains also meet where one run ends at another's start
    successors = {lane.id: [*lane.successors, *(s for s in joins[lane.id] if s not in lane.successors)]
                  for lane in lanes}
    preds = predecessors_of(successors)
    return [replace(lane, successors=tuple(successors[lane.id]), predecessors=tuple(preds[lane.id]))
            for lane in lanes]


def with_expert_route(scenario: Scenario) -> Scenario:
    """The scenario with the ego's expert route and goal where its source gave none: the lanes the logged ego drove
    (lane matching of its track, in driving order, gaps bridged through the lane graph where it can) and its last
    logged pose. Route-dependent planners (PDM-Closed, the IDM planners) plan on this route, as nuPlan's do on the
    scenario's route roadblocks; without one they would score every lane as on route."""
    from cosim.geometry.lanes import LaneIndex, lane_sequence, match_tracks

    if scenario.route or not scenario.has_ego or not scenario.lane_graph.lanes:
        return scenario
    index = LaneIndex.build(scenario.lane_graph)
    match = match_tracks(index, scenario.ego)[0]
    if match is None:
        return scenario
    route = tuple(lane_sequence(scenario.lane_graph, index, match, through_gaps=True))
    goal = scenario.goal
    if goal is None:
        e, last = scenario.ego, int(np.flatnonzero(scenario.ego.valid[0])[-1])
        goal = np.array([e.x[0, last], e.y[0, last], e.yaw[0, last]])
    return replace(scenario, route=route, goal=goal)
