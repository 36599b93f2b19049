"""The lane graph as LaneGCN's nodes and edges: centerlines resampled into ~2-m segments, each a node.

A node is one segment of a lane's centerline: its midpoint (``ctr``), its direction vector (``vec``) and static meta
(connector, turn direction, speed limit). Edges follow LaneGCN: successor and predecessor at dilations 1, 2, 4, ...,
32 (exactly 2^k hops along the driving direction) and left / right to the nearest node of the neighbouring lane.
The whole map is converted once per scenario (``scene_nodes``); a sample then crops the nodes within its radius
(``crop``), which is a few array operations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cosim.core.scenario import LaneGraph

NODE_SPACING_M = 2.0
DILATIONS = (1, 2, 4, 8, 16, 32)
#: Edge relations in a fixed order; a model's LaneConv has one weight matrix per relation.
RELATIONS = (*(f"pre{d}" for d in DILATIONS), *(f"suc{d}" for d in DILATIONS), "left", "right")
#: A connector turns when its heading changes by more than this (rad) from entry to exit.
TURN_THRESHOLD_RAD = np.pi / 6
#: Static node meta columns (traffic-light columns are added per sample, see samples.NODE_META).
STATIC_META = ("connector", "turn_left", "turn_right", "speed_limit")
SPEED_LIMIT_SCALE = 20.0  # m/s; speed limits enter the network divided by it


@dataclass(frozen=True)
class LaneNodes:
    """Nodes and edges of one map, in the map's frame.

    ctr, vec: (N, 2) float64 segment midpoints and direction vectors (metres).
    meta: (N, len(STATIC_META)) float32. lane: (N,) int64 index of the node's lane in ``lane_ids``.
    edges: (E, 3) int64 rows (destination, source, relation index into RELATIONS): messages flow source -> dest.
    """

    lane_ids: tuple[str, ...]
    ctr: np.ndarray
    vec: np.ndarray
    meta: np.ndarray
    lane: np.ndarray
    edges: np.ndarray

    @property
    def num(self) -> int:
        return len(self.ctr)


def _resample(line: np.ndarray, spacing: float) -> np.ndarray:
    """(K + 1, 2) points at equal arc length along a polyline, K = max(1, round(length / spacing))."""
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    k = max(1, round(s[-1] / spacing))
    at = np.linspace(0.0, s[-1], k + 1)
    keep = np.concatenate([[True], seg > 1e-9])  # repeated points would make np.interp's abscissae non-increasing
    return np.stack([np.interp(at, s[keep], line[keep, 0]), np.interp(at, s[keep], line[keep, 1])], axis=1)


def _turn(vecs: np.ndarray) -> tuple[float, float]:
    """(left, right) flags of a connector from the heading change between its first and last segment."""
    h0, h1 = np.arctan2(vecs[0, 1], vecs[0, 0]), np.arctan2(vecs[-1, 1], vecs[-1, 0])
    change = (h1 - h0 + np.pi) % (2 * np.pi) - np.pi
    return float(change > TURN_THRESHOLD_RAD), float(change < -TURN_THRESHOLD_RAD)


def _dilated(src: np.ndarray, dst: np.ndarray, n: int) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Exactly-2^k-hop successor pairs for every dilation, by repeated squaring of the sparse adjacency."""
    from scipy.sparse import csr_matrix

    adjacency = csr_matrix((np.ones(len(src), dtype=np.int8), (src, dst)), shape=(n, n), dtype=np.int8)
    out = {}
    power = adjacency
    for d in DILATIONS:
        if d > 1:
            power = power @ power
            power.data[:] = 1  # reachability, not path counts
        coo = power.tocoo()
        out[d] = (coo.row.astype(np.int64), coo.col.astype(np.int64))
    return out


def scene_nodes(lane_graph: LaneGraph, spacing: float = NODE_SPACING_M) -> LaneNodes:
    """Every lane of the map as nodes and edges (see the module docstring)."""
    lanes = lane_graph.lanes
    index = {lane.id: i for i, lane in enumerate(lanes)}
    ctrs, vecs, metas, lane_of, first, last = [], [], [], [], [], []
    offset = 0
    for i, lane in enumerate(lanes):
        points = _resample(np.asarray(lane.centerline, dtype=np.float64), spacing)
        vec = np.diff(points, axis=0)
        left, right = _turn(vec) if lane.is_connector else (0.0, 0.0)
        ctrs.append((points[1:] + points[:-1]) / 2)
        vecs.append(vec)
        metas.append(np.tile([float(lane.is_connector), left, right, lane.speed_limit / SPEED_LIMIT_SCALE],
                             (len(vec), 1)))
        lane_of.append(np.full(len(vec), i))
        first.append(offset)
        last.append(offset + len(vec) - 1)
        offset += len(vec)
    n = offset
    if n == 0:
        return LaneNodes((), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, len(STATIC_META)), np.float32),
                         np.zeros(0, np.int64), np.zeros((0, 3), np.int64))
    ctr, vec, lane_arr = np.concatenate(ctrs), np.concatenate(vecs), np.concatenate(lane_of)
    within = np.flatnonzero(lane_arr[1:] == lane_arr[:-1])  # node j -> j + 1 inside a lane
    suc_src, suc_dst = [within], [within + 1]
    for i, lane in enumerate(lanes):
        for successor in lane.successors:
            if successor in index:
                suc_src.append(np.array([last[i]]))
                suc_dst.append(np.array([first[index[successor]]]))
    src, dst = np.concatenate(suc_src), np.concatenate(suc_dst)
    rows = []
    rel = {name: r for r, name in enumerate(RELATIONS)}
    for d, (s, t) in _dilated(src, dst, n).items():
        rows.append(np.stack([t, s, np.full(len(s), rel[f"pre{d}"])], axis=1))  # the successor tells its predecessor
        rows.append(np.stack([s, t, np.full(len(s), rel[f"suc{d}"])], axis=1))
    for side in ("left", "right"):
        for i, lane in enumerate(lanes):
            neighbour = getattr(lane, side)
            if neighbour not in index:
                continue
            j = index[neighbour]
            mine = np.arange(first[i], last[i] + 1)
            theirs = np.arange(first[j], last[j] + 1)
            d2 = ((ctr[mine, None] - ctr[None, theirs]) ** 2).sum(axis=2)
            rows.append(np.stack([mine, theirs[d2.argmin(axis=1)], np.full(len(mine), rel[side])], axis=1))
    edges = np.concatenate(rows).astype(np.int64) if rows else np.zeros((0, 3), np.int64)
    return LaneNodes(tuple(lane.id for lane in lanes), ctr, vec, np.concatenate(metas).astype(np.float32),
                     lane_arr.astype(np.int64), edges)


def crop(nodes: LaneNodes, center: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(kept node indices (n,), edges (e, 3) renumbered to them) of the nodes within ``radius`` of ``center``."""
    d2 = ((nodes.ctr - np.asarray(center)[None]) ** 2).sum(axis=1)
    keep = np.flatnonzero(d2 <= radius * radius)
    new = np.full(nodes.num, -1, dtype=np.int64)
    new[keep] = np.arange(len(keep))
    dst, src = new[nodes.edges[:, 0]], new[nodes.edges[:, 1]]
    inside = (dst >= 0) & (src >= 0)
    return keep, np.stack([dst[inside], src[inside], nodes.edges[inside, 2]], axis=1)
