"""Oriented boxes as arrays: corners and an exact, vectorised intersection test (separating axes)."""

from __future__ import annotations

import numpy as np

#: Corner order of nuPlan's OrientedBox.all_corners: front-left, rear-left, rear-right, front-right.
_CORNER_SIGNS = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])


def box_corners(x, y, yaw, length, width) -> np.ndarray:
    """(..., 4, 2) corners FL, RL, RR, FR of boxes centred at (x, y); all inputs broadcast together."""
    if np.ndim(length) == 0 and np.ndim(width) == 0:  # one box size (the ego's): its four offsets once
        x, y, yaw = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (x, y, yaw)))
        dx = _CORNER_SIGNS[:, 0] * np.float64(length) / 2
        dy = _CORNER_SIGNS[:, 1] * np.float64(width) / 2
    else:
        x, y, yaw, length, width = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in
                                                         (x, y, yaw, length, width)))
        dx = _CORNER_SIGNS[:, 0] * length[..., None] / 2
        dy = _CORNER_SIGNS[:, 1] * width[..., None] / 2
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    return np.stack([x[..., None] + c * dx - s * dy, y[..., None] + s * dx + c * dy], axis=-1)


def point_bounds(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo (2,), hi (2,)): the bounding box of (K, 2) points, K >= 1. Column by column: numpy reduces an (K, 2)
    array along axis 0 about ten times slower than each contiguous-strided column (the same numbers)."""
    if len(xy) == 1:  # planners project single points onto their paths several times a step
        return xy[0].copy(), xy[0].copy()
    x, y = xy[:, 0], xy[:, 1]
    return np.array([x.min(), y.min()]), np.array([x.max(), y.max()])


def _max4(p: np.ndarray) -> np.ndarray:
    """p.max(axis=-1) for a last axis of 4, as three element-wise maxima (several times faster for small arrays)."""
    return np.maximum(np.maximum(p[..., 0], p[..., 1]), np.maximum(p[..., 2], p[..., 3]))


def _min4(p: np.ndarray) -> np.ndarray:
    """p.min(axis=-1) for a last axis of 4 (see _max4)."""
    return np.minimum(np.minimum(p[..., 0], p[..., 1]), np.minimum(p[..., 2], p[..., 3]))


def boxes_intersect(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether boxes a and b overlap (touching counts), for (..., 4, 2) corner arrays that broadcast together.

    Separating-axis test over the 4 edge normals of the two rectangles; exact for convex quadrilaterals,
    including degenerate ones (a zero-width box is a segment).
    """
    a, b = np.broadcast_arrays(a, b)
    separated = np.zeros(a.shape[:-2], dtype=bool)
    for box in (a, b):
        for i in (0, 1):
            edge = box[..., i + 1, :] - box[..., i, :]
            axis = np.stack([-edge[..., 1], edge[..., 0]], axis=-1)
            pa = np.einsum("...kj,...j->...k", a, axis)
            pb = np.einsum("...kj,...j->...k", b, axis)
            separated |= (_max4(pa) < _min4(pb)) | (_max4(pb) < _min4(pa))
    return ~separated


def segment_as_box(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(..., 4, 2) degenerate box covering the segment p-q (for segment-vs-box tests with boxes_intersect)."""
    return np.stack([p, p, q, q], axis=-2)


def obb_intersect(xa, ya, yaw_a, la, wa, xb, yb, yaw_b, lb, wb) -> np.ndarray:
    """Whether oriented boxes a and b (centre, heading, length, width; all broadcast) overlap, touching included.

    The separating-axis test in its centre/half-extent form: cheaper than going through corners.
    """
    ca, sa, cb, sb = np.cos(yaw_a), np.sin(yaw_a), np.cos(yaw_b), np.sin(yaw_b)
    tx, ty = np.subtract(xb, xa), np.subtract(yb, ya)
    ha_l, ha_w, hb_l, hb_w = np.multiply(la, 0.5), np.multiply(wa, 0.5), np.multiply(lb, 0.5), np.multiply(wb, 0.5)
    # dot products between the axes: a's length axis (ca, sa), a's width axis (-sa, ca), likewise for b
    d_ll = np.abs(ca * cb + sa * sb)  # |a_len . b_len| = |a_wid . b_wid|
    d_lw = np.abs(-ca * sb + sa * cb)  # |a_len . b_wid| = |a_wid . b_len|
    sep = np.abs(tx * ca + ty * sa) > ha_l + hb_l * d_ll + hb_w * d_lw
    sep |= np.abs(-tx * sa + ty * ca) > ha_w + hb_l * d_lw + hb_w * d_ll
    sep |= np.abs(tx * cb + ty * sb) > hb_l + ha_l * d_ll + ha_w * d_lw
    sep |= np.abs(-tx * sb + ty * cb) > hb_w + ha_l * d_lw + ha_w * d_ll
    return ~sep
