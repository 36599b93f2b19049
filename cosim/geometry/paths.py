"""Polylines with arc-length interpolation and projection: planners' reference paths, agents' logged paths."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numba import njit

from cosim.geometry.boxes import point_bounds


@dataclass(frozen=True)
class Path:
    """A polyline. points (P, 2), heading (P,) unwrapped segment headings, arc (P,) cumulative arc length."""

    points: np.ndarray
    heading: np.ndarray
    arc: np.ndarray

    @staticmethod
    def from_points(points: np.ndarray) -> Path:
        pts = np.asarray(points, dtype=np.float64)
        keep = np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6]
        pts = pts[keep]
        seg = np.diff(pts, axis=0)
        heading = np.unwrap(np.r_[np.arctan2(seg[:, 1], seg[:, 0]), np.arctan2(seg[-1, 1], seg[-1, 0])])
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(seg, axis=1))]
        return Path(pts, heading, arc)

    @cached_property
    def _segments(self) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
        """Segment starts (P-1, 2), vectors (P-1, 2) and bounding-box columns (max x, max y, min x, min y), made
        once per path: planners project onto the same paths many times a step."""
        a, seg = self.points[:-1], np.diff(self.points, axis=0)
        top, bottom = np.maximum(a, a + seg), np.minimum(a, a + seg)
        return a, seg, tuple(np.ascontiguousarray(c) for c in (top[:, 0], top[:, 1], bottom[:, 0], bottom[:, 1]))

    @property
    def length(self) -> float:
        return float(self.arc[-1])

    def interpolate(self, s: np.ndarray) -> np.ndarray:
        """(..., 3) x, y, heading at arc lengths s (clipped to the path, as PDM's path does): x and y linear in
        arc length (numpy.interp's arithmetic), the heading of the segment s lies on."""
        s = np.asarray(s, dtype=np.float64)
        flat = _interpolate(np.ascontiguousarray(s.reshape(-1)), self.arc, self.points, self.heading)
        return flat.reshape(*s.shape, 3)

    def project(self, xy: np.ndarray, margin: float = 15.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc length, signed lateral offset (left positive) and path heading of the nearest points to (..., 2).

        Only segments within ``margin`` of the points' bounding box are searched: exact for every point closer
        than ``margin`` to the path (farther points get the nearest of those segments, at least ``margin`` away).
        """
        xy = np.asarray(xy, dtype=np.float64)
        flat = np.ascontiguousarray(xy.reshape(-1, 2))
        a, seg, (top_x, top_y, bottom_x, bottom_y) = self._segments
        idx = np.arange(len(a))
        if len(flat):
            lo, hi = point_bounds(flat)
            near = np.flatnonzero((top_x >= lo[0] - margin) & (top_y >= lo[1] - margin)
                                  & (bottom_x <= hi[0] + margin) & (bottom_y <= hi[1] + margin))
            if len(near):
                idx = near
        s, lateral, index = _nearest(flat, np.ascontiguousarray(a[idx]), np.ascontiguousarray(seg[idx]), idx,
                                     self.arc)
        shape = xy.shape[:-1]
        return s.reshape(shape), lateral.reshape(shape), self.heading[index].reshape(shape)

    def offset(self, distance: float) -> Path:
        """The path shifted sideways (left positive), vertex by vertex along heading + pi/2, headings kept."""
        shifted = self.points + distance * np.column_stack([-np.sin(self.heading), np.cos(self.heading)])
        return Path(shifted, self.heading, np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(shifted, axis=0), axis=1))])


@njit(cache=True)
def _interpolate(s, arc, points, heading):
    """(Q, 3) x, y, heading at the Q arc lengths s, each clipped to [1e-5, arc[-1]]: the segment j with
    arc[j] <= s < arc[j + 1] by bisection, x = slope (s - arc[j]) + x[j] with slope = (x[j + 1] - x[j]) /
    (arc[j + 1] - arc[j]), and the vertex's own value where s is on it (numpy.interp's arithmetic, so the same
    numbers), the heading heading[min(j, P - 2)]."""
    count = len(s)
    last = len(arc) - 1
    out = np.empty((count, 3))
    for q in range(count):
        x = min(max(s[q], 1e-5), arc[last])
        lo, hi = 0, last
        while hi - lo > 1:  # arc[lo] <= x < arc[hi], or x at the last vertex
            mid = (lo + hi) // 2
            if arc[mid] <= x:
                lo = mid
            else:
                hi = mid
        j = last if x >= arc[last] else lo
        if j == last or arc[j] == x:
            out[q, 0], out[q, 1] = points[j, 0], points[j, 1]
        else:
            width = arc[j + 1] - arc[j]
            out[q, 0] = (points[j + 1, 0] - points[j, 0]) / width * (x - arc[j]) + points[j, 0]
            out[q, 1] = (points[j + 1, 1] - points[j, 1]) / width * (x - arc[j]) + points[j, 1]
        out[q, 2] = heading[min(j, last - 1)]
    return out


@njit(cache=True)
def _nearest(points, starts, segs, idx, arc):
    """Per point, the nearest of the given segments (the first of equals): arc length, signed lateral offset and
    the segment's index. The arithmetic of the numpy formulation it replaces, point by point (no points x
    segments matrices)."""
    count = len(points)
    s_out = np.empty(count)
    lat_out = np.empty(count)
    index_out = np.empty(count, dtype=np.int64)
    for q in range(count):
        px, py = points[q, 0], points[q, 1]
        best, best_j, best_t = np.inf, 0, 0.0
        for j in range(len(starts)):
            sx, sy = segs[j, 0], segs[j, 1]
            sq = max(sx ** 2 + sy ** 2, 1e-12)
            rx, ry = px - starts[j, 0], py - starts[j, 1]
            t = min(max((rx * sx + ry * sy) / sq, 0.0), 1.0)
            ddx, ddy = rx - t * sx, ry - t * sy
            d = np.sqrt(ddx * ddx + ddy * ddy)
            if d < best:
                best, best_j, best_t = d, j, t
        sx, sy = segs[best_j, 0], segs[best_j, 1]
        sq = max(sx ** 2 + sy ** 2, 1e-12)
        rx, ry = px - starts[best_j, 0], py - starts[best_j, 1]
        cross = sx * ry - sy * rx
        s_out[q] = arc[idx[best_j]] + best_t * np.sqrt(sq)
        lat_out[q] = best if cross > 0 else (-best if cross < 0 else 0.0)
        index_out[q] = idx[best_j]
    return s_out, lat_out, index_out
