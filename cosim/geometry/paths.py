"""Polylines with arc-length interpolation and projection: planners' reference paths, agents' logged paths."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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

    @property
    def length(self) -> float:
        return float(self.arc[-1])

    def interpolate(self, s: np.ndarray) -> np.ndarray:
        """(..., 3) x, y, heading at arc lengths s (clipped to the path, as PDM's path does)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 1e-5, self.length)
        x = np.interp(s, self.arc, self.points[:, 0])
        y = np.interp(s, self.arc, self.points[:, 1])
        idx = np.clip(np.searchsorted(self.arc, s, side="right") - 1, 0, len(self.arc) - 2)
        return np.stack([x, y, self.heading[idx]], axis=-1)

    def project(self, xy: np.ndarray, margin: float = 15.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc length, signed lateral offset (left positive) and path heading of the nearest points to (..., 2).

        Only segments within ``margin`` of the points' bounding box are searched: exact for every point closer
        than ``margin`` to the path (farther points get the nearest of those segments, at least ``margin`` away).
        """
        xy = np.asarray(xy, dtype=np.float64)
        flat = xy.reshape(-1, 2)
        a, seg = self.points[:-1], np.diff(self.points, axis=0)
        idx = np.arange(len(a))
        if len(flat):
            lo, hi = flat.min(axis=0) - margin, flat.max(axis=0) + margin
            near = np.flatnonzero(np.all((np.maximum(a, a + seg) >= lo) & (np.minimum(a, a + seg) <= hi), axis=1))
            if len(near):
                idx = near
        a, seg = a[idx], seg[idx]
        sq = np.maximum((seg ** 2).sum(axis=1), 1e-12)
        rel = flat[:, None] - a[None]
        t = np.clip((rel * seg[None]).sum(axis=2) / sq, 0.0, 1.0)
        d = np.linalg.norm(rel - t[..., None] * seg[None], axis=2)
        j = np.argmin(d, axis=1)
        rows = np.arange(len(flat))
        index = idx[j]
        s = self.arc[index] + t[rows, j] * np.sqrt(sq[j])
        cross = seg[j, 0] * rel[rows, j, 1] - seg[j, 1] * rel[rows, j, 0]
        lateral = np.sign(cross) * d[rows, j]
        shape = xy.shape[:-1]
        return s.reshape(shape), lateral.reshape(shape), self.heading[index].reshape(shape)

    def offset(self, distance: float) -> Path:
        """The path shifted sideways (left positive), vertex by vertex along heading + pi/2, headings kept."""
        shifted = self.points + distance * np.column_stack([-np.sin(self.heading), np.cos(self.heading)])
        return Path(shifted, self.heading, np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(shifted, axis=0), axis=1))])
