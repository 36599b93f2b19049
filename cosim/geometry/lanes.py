"""Map matching of tracks to a lane graph, and lane sequences through it.

Map matching is a Viterbi search over the lanes near a track: the emission cost of a lane at a step is the distance
to its centerline plus a heading penalty, the transition cost is zero for staying, small for moving to a successor or
a lateral neighbour, and large otherwise. Used by SUMO's route planning and by the behaviour fits.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numba import njit

from cosim.core.scenario import LaneGraph, Tracks
from cosim.geometry.frames import front_bumper

HEADING_WEIGHT_M_PER_RAD = 3.0
MAX_MATCH_DISTANCE_M = 4.0
_STAY, _NEXT, _SIDE = 0.0, 0.5, 1.5
MAX_TRANSITION = 25.0
#: Every track keeps at least its so many best lanes as candidates (besides every lane it comes near).
MAX_CANDIDATES = 24


@dataclass(frozen=True)
class LaneIndex:
    """All lane segments of a lane graph as flat arrays (S segments, stored lane by lane) for vectorised projection.

    transitions: per lane index, the Viterbi cost of moving to each lane reachable in one step (sparse, so that maps
    with thousands of lanes stay small); staying costs 0 and every other move MAX_TRANSITION.
    """

    lane_ids: tuple[str, ...]
    seg_lane: np.ndarray  # (S,) int index into lane_ids
    seg_start: np.ndarray  # (S, 2)
    seg_vec: np.ndarray  # (S, 2)
    seg_s0: np.ndarray  # (S,) arc length of the segment start within its lane
    seg_heading: np.ndarray  # (S,)
    seg_lo: np.ndarray  # (S, 2) bounding-box corners of each segment
    seg_hi: np.ndarray  # (S, 2)
    transitions: tuple[dict[int, float], ...]

    @staticmethod
    def build(graph: LaneGraph) -> LaneIndex:
        lanes = graph.lanes
        ids = tuple(lane.id for lane in lanes)
        pos = {lane_id: i for i, lane_id in enumerate(ids)}
        starts, vecs, s0s, owner = [], [], [], []
        transitions = []
        for i, lane in enumerate(lanes):
            pts = lane.centerline
            vec = np.diff(pts, axis=0)
            seg_len = np.linalg.norm(vec, axis=1)
            starts.append(pts[:-1])
            vecs.append(vec)
            s0s.append(np.concatenate([[0.0], np.cumsum(seg_len)[:-1]]))
            owner.append(np.full(len(vec), i))
            moves: dict[int, float] = {}
            for succ in lane.successors:
                for succ2 in graph.by_id[succ].successors:  # a short connector may be crossed within one step
                    moves[pos[succ2]] = 2 * _NEXT
                moves[pos[succ]] = _NEXT
            for side in (lane.left, lane.right):
                if side is not None:
                    moves[pos[side]] = _SIDE
            moves[i] = _STAY
            transitions.append(moves)
        start, vec = np.concatenate(starts), np.concatenate(vecs)
        return LaneIndex(ids, np.concatenate(owner), start, vec, np.concatenate(s0s),
                         np.arctan2(vec[:, 1], vec[:, 0]), np.minimum(start, start + vec),
                         np.maximum(start, start + vec), tuple(transitions))

    def project(self, xy: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Lanes near the points and, per point and such lane, the match cost, distance and arc position.

        Returns lanes (L,) lane indices, cost, dist, arc (K, L). Only segments whose bounding box lies within
        MAX_MATCH_DISTANCE_M of the points' bounding box are considered.
        """
        margin = MAX_MATCH_DISTANCE_M + 1.0
        near = np.all((self.seg_hi >= xy.min(axis=0) - margin) & (self.seg_lo <= xy.max(axis=0) + margin), axis=1)
        seg = np.flatnonzero(near)
        if len(seg) == 0:
            empty = np.zeros((len(xy), 0))
            return np.zeros(0, dtype=np.int64), empty, empty, empty
        owner = self.seg_lane[seg]
        # segments are stored lane by lane, so each lane's near segments are one contiguous run
        first = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
        cost, dist, arc = _lane_costs(np.ascontiguousarray(xy, dtype=np.float64),
                                      np.ascontiguousarray(yaw, dtype=np.float64), self.seg_start[seg],
                                      self.seg_vec[seg], self.seg_s0[seg], self.seg_heading[seg],
                                      np.r_[first, len(seg)].astype(np.int64), HEADING_WEIGHT_M_PER_RAD)
        return owner[first], cost, dist, arc


@njit(cache=True)
def _lane_costs(xy, yaw, start, vec, s0, heading, bounds, heading_weight):
    """Per point (K) and lane (L, its segments bounds[l] .. bounds[l + 1] - 1): the least distance + heading cost
    over the lane's segments, and the least distance and arc among its segments at that cost (K, L) each, point by
    point (no points x segments arrays): the point's projection parameter on a segment clipped to [0, 1], the
    distance to that foot, the heading difference wrapped into [-pi, pi)."""
    k_count, l_count = len(xy), len(bounds) - 1
    cost = np.empty((k_count, l_count))
    dist = np.empty((k_count, l_count))
    arc = np.empty((k_count, l_count))
    two_pi = 2 * np.pi
    for q in range(k_count):
        px, py, pyaw = xy[q, 0], xy[q, 1], yaw[q]
        for lane in range(l_count):
            best, best_dist, best_arc = np.inf, np.inf, np.inf
            for s in range(bounds[lane], bounds[lane + 1]):
                vx, vy = vec[s, 0], vec[s, 1]
                rx, ry = px - start[s, 0], py - start[s, 1]
                sq = max(vx * vx + vy * vy, 1e-12)
                t = min(max((rx * vx + ry * vy) / sq, 0.0), 1.0)
                dx, dy = rx - t * vx, ry - t * vy
                d = math.sqrt(dx * dx + dy * dy)
                c = d + heading_weight * abs((pyaw - heading[s] + np.pi) % two_pi - np.pi)
                at = s0[s] + t * math.sqrt(sq)
                if c < best:
                    best, best_dist, best_arc = c, d, at
                elif c == best:
                    best_dist, best_arc = min(best_dist, d), min(best_arc, at)
            cost[q, lane], dist[q, lane], arc[q, lane] = best, best_dist, best_arc
    return cost, dist, arc


@dataclass(frozen=True)
class LaneMatch:
    """Matched lane per valid step of one track (K steps): lane index, arc position, distance to the centerline."""

    steps: np.ndarray  # (K,) step indices
    lane: np.ndarray  # (K,) index into LaneIndex.lane_ids
    arc: np.ndarray  # (K,)
    dist: np.ndarray  # (K,)


def match_tracks(index: LaneIndex, tracks: Tracks, fronts: bool = True) -> list[LaneMatch | None]:
    """Viterbi lane matching of every track; None for a track whose points are mostly far from every lane.

    fronts: match the front-bumper points (SUMO's reference point) rather than the box centres. Each track's
    candidates are every lane it comes within MAX_MATCH_DISTANCE_M + 1 m of at some step, and at least its
    MAX_CANDIDATES best lanes, so a track of any length keeps every lane it drives on. The recursion runs over steps
    with tracks batched (in chunks of at most VITERBI_BUDGET cells, tracks of similar candidate counts together).
    """
    n = tracks.num
    per_track = []
    for row in range(n):
        steps = np.flatnonzero(tracks.valid[row])
        if len(steps) == 0:
            per_track.append(None)
            continue
        yaw = tracks.yaw[row, steps]
        x, y = tracks.x[row, steps], tracks.y[row, steps]
        xy = np.column_stack(front_bumper(x, y, yaw, tracks.length[row]) if fronts else (x, y))
        lanes, cost, dist, arc = index.project(xy, yaw)
        if len(lanes) == 0 or np.mean(dist.min(axis=1) > MAX_MATCH_DISTANCE_M) > 0.5:
            per_track.append(None)
            continue
        order = np.argsort(cost.min(axis=0), kind="stable")
        near = dist.min(axis=0) <= MAX_MATCH_DISTANCE_M + 1.0
        keep = order[near[order] | (np.arange(len(order)) < MAX_CANDIDATES)]
        per_track.append((steps, lanes[keep], cost[:, keep], dist[:, keep], arc[:, keep]))
    live = sorted((i for i, item in enumerate(per_track) if item is not None), key=lambda i: len(per_track[i][1]))
    results: list[LaneMatch | None] = [None] * n
    chunk: list[int] = []
    for i in [*live, None]:
        if chunk and (i is None or _cells([*chunk, i], per_track) > VITERBI_BUDGET):
            for j, path in zip(chunk, _viterbi([per_track[j] for j in chunk], index), strict=True):
                steps, lanes, _, dist, arc = per_track[j]
                rows = np.arange(len(steps))
                results[j] = LaneMatch(steps, lanes[path], arc[rows, path], dist[rows, path])
            chunk = []
        if i is not None:
            chunk.append(i)
    return results


#: Cells (tracks x steps x candidates, and tracks x candidates^2) of one batched Viterbi recursion.
VITERBI_BUDGET = 4_000_000


def _cells(rows: list[int], per_track) -> int:
    k = max(len(per_track[i][0]) for i in rows)
    m = max(len(per_track[i][1]) for i in rows)
    return len(rows) * m * max(k, m)


def _viterbi(items, index: LaneIndex) -> list[np.ndarray]:
    """The best candidate column per step of each track (steps, lanes, cost, ...), all tracks batched."""
    k_max = max(len(item[0]) for item in items)
    m = max(len(item[1]) for item in items)
    emission = np.zeros((len(items), k_max, m))
    trans = np.full((len(items), m, m), MAX_TRANSITION)
    length = np.array([len(item[0]) for item in items])
    for j, (steps, lanes, cost, _, _) in enumerate(items):
        emission[j, :len(steps), :len(lanes)] = cost
        emission[j, :, len(lanes):] = np.inf  # padding lanes are never chosen
        local = {lane: c for c, lane in enumerate(lanes.tolist())}
        for a, lane in enumerate(lanes.tolist()):
            for target, value in index.transitions[lane].items():
                if target in local:
                    trans[j, a, local[target]] = value
    stay = np.full((m, m), np.inf)
    np.fill_diagonal(stay, 0.0)
    acc = emission[:, 0].copy()
    back = np.zeros((k_max, len(items), m), dtype=np.int32)
    for k in range(1, k_max):
        total = acc[:, :, None] + np.where((k < length)[:, None, None], trans, stay)  # tracks past their end stay
        back[k] = np.argmin(total, axis=1)
        acc = np.take_along_axis(total, back[k][:, None, :].astype(np.int64), axis=1)[:, 0] + emission[:, k]
    path = np.zeros((len(items), k_max), dtype=np.int64)
    path[:, -1] = np.argmin(acc, axis=1)
    for k in range(k_max - 1, 0, -1):
        path[:, k - 1] = np.take_along_axis(back[k], path[:, k][:, None], axis=1)[:, 0]
    return [path[j, :length[j]] for j in range(len(items))]


def _shortest_lane_path(graph: LaneGraph, start: str, goal: str, limit: int = 12) -> list[str] | None:
    """BFS over successors and lateral neighbours; the path excludes ``start`` and includes ``goal``."""
    prev: dict[str, str | None] = {start: None}
    queue = deque([start])
    while queue:
        cur = queue.popleft()
        if cur == goal:
            path = []
            while cur != start:
                path.append(cur)
                cur = prev[cur]
            return path[::-1]
        lane = graph.by_id[cur]
        for nxt in (*lane.successors, lane.left, lane.right):
            if nxt is not None and nxt not in prev:
                prev[nxt] = cur
                queue.append(nxt)
        if len(prev) > limit * 50:
            break
    return None


def lane_sequence(graph: LaneGraph, index: LaneIndex, match: LaneMatch, through_gaps: bool = False) -> list[str]:
    """Distinct matched lanes in driving order, gaps bridged through the lane graph.

    The sequence ends where a gap cannot be bridged (a map hole, a U-turn the map does not have): the vehicle
    still follows its log there, since replayed vehicles are placed freely, but its SUMO route stops. With
    ``through_gaps`` it goes on with the next matched lane instead (an expert route covers the whole drive).
    """
    raw = [index.lane_ids[i] for i in match.lane]
    seq = [raw[0]]
    for lane_id in raw[1:]:
        if lane_id == seq[-1]:
            continue
        bridge = _shortest_lane_path(graph, seq[-1], lane_id)
        if bridge is None:
            if not through_gaps:
                break
            bridge = [lane_id]
        seq.extend(bridge)
    return seq
