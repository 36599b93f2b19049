"""nuPlan's two-stage ego controller: an LQR tracker and a kinematic bicycle model, batched over trajectories.

Follows specs/nuplan_closed_loop.md section 2.4 (nuPlan's ``LQRTracker`` and ``KinematicBicycleModel``). States are
rear-axle states; arrays carry a leading batch dimension B (one row per trajectory: PDM-Closed tracks its 15
proposals at once, the closed loop tracks one).

State columns: x, y, heading, velocity, acceleration, steering angle, steering rate.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit

from cosim.geometry.frames import VehicleGeometry, wrap_angle

X, Y, YAW, V, A, DELTA, DELTA_RATE = range(7)

@dataclass(frozen=True)
class TrackerParams:
    """nuPlan's lqr_tracker.yaml and the bicycle model's defaults."""

    q_longitudinal: float = 10.0
    r_longitudinal: float = 1.0
    q_lateral: tuple[float, float, float] = (1.0, 10.0, 0.0)
    r_lateral: float = 1.0
    dt: float = 0.1
    horizon: int = 10
    jerk_penalty: float = 1e-4
    curvature_rate_penalty: float = 1e-2
    stopping_gain: float = 0.5
    stopping_velocity: float = 0.2
    initial_curvature_penalty: float = 1e-10
    accel_time_constant: float = 0.2
    steering_time_constant: float = 0.05
    max_steering: float = np.pi / 3


@lru_cache(maxsize=16)
def _fit_constants(m: int, dt: float, jerk_penalty: float, curvature_rate_penalty: float, initial_penalty: float):
    """The pose-independent matrices of the two fits for M displacements (cached: every call uses the same M)."""
    lower = np.tri(m, m - 1, -1)  # row k has ones in the columns of a_j, j < k
    coeff = np.concatenate([np.full((m, 1), dt), dt ** 2 * lower], axis=1)  # (M, M)
    diff = -np.eye(m - 1)[:-1] + np.eye(m - 1, k=1)[:-1]  # (M-2, M-1) acceleration differences
    r_mat = np.concatenate([np.zeros((max(m - 2, 0), 1)), diff], axis=1)
    q_mat = curvature_rate_penalty * np.eye(m)
    q_mat[0, 0] = initial_penalty
    # velocity fit: A^T A = sum_k c_k c_k^T (cos^2 + sin^2) = C^T C and A^T y = C^T (cos dx + sin dy), so its
    # solution is a fixed linear map of the along-heading displacements
    velocity_map = np.linalg.solve(coeff.T @ coeff + jerk_penalty * (r_mat.T @ r_mat), coeff.T)
    return velocity_map, lower, q_mat


def fit_profiles(poses: np.ndarray, p: TrackerParams) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and curvature profiles (B, M) of (B, M+1, 3) pose sequences at p.dt, by nuPlan's two regularised
    least-squares fits (initial velocity + accelerations with a jerk penalty; initial curvature + curvature rates)."""
    b, n, _ = poses.shape
    m = n - 1
    dt = p.dt
    velocity_map, lower, q_mat = _fit_constants(m, dt, p.jerk_penalty, p.curvature_rate_penalty,
                                                p.initial_curvature_penalty)
    dxy = np.diff(poses[..., :2], axis=1)  # (B, M, 2)
    dyaw = wrap_angle(np.diff(poses[..., 2], axis=1))  # (B, M)
    heading = poses[:, :-1, 2]
    # velocity: displacement_k = dir(heading_k) * (v0 dt + dt^2 sum_{j<k} a_j); unknowns [v0, a_0 .. a_{M-2}]
    along = np.cos(heading) * dxy[..., 0] + np.sin(heading) * dxy[..., 1]
    sol = along @ velocity_map.T  # (B, M)
    velocity = sol[:, :1] + np.concatenate([np.zeros((b, 1)), np.cumsum(sol[:, 1:] * dt, axis=1)], axis=1)
    # curvature: dyaw_k = v_k dt (kappa0 + dt sum_{j<k} kdot_j)
    c_mat = np.empty((b, m, m))
    c_mat[..., 0] = velocity * dt
    np.multiply(velocity[..., None] * dt ** 2, lower[None], out=c_mat[..., 1:])
    c_t = c_mat.transpose(0, 2, 1)
    sol = np.linalg.solve(c_t @ c_mat + q_mat, (c_t @ dyaw[..., None]))[..., 0]
    curvature = sol[:, :1] + np.concatenate([np.zeros((b, 1)), np.cumsum(sol[:, 1:] * dt, axis=1)], axis=1)
    return velocity, curvature


@lru_cache(maxsize=4)
def _horizon_weights(h: int, dt: float) -> np.ndarray:
    """(5, H) weights over horizon steps i turning a curvature row into the sums of the lateral model (see
    _rollout): sum kappa_i, sum k_i kappa_i, and over pairs i < j: kappa_i, kappa_i (k_i + k_j), kappa_i k_i k_j,
    with k_i = i dt."""
    k = np.arange(h) * dt
    later = np.array([k[i + 1:].sum() for i in range(h)])
    count = h - 1 - np.arange(h)
    return np.stack([np.ones(h), k, count, count * k + later, k * later])


@lru_cache(maxsize=4)
def _pair_sums(h: int, dt: float) -> np.ndarray:
    """Sums over the horizon (k_i = i dt) of k_i and k_i^2, and over pairs i < j of k_i, k_i k_j, k_i^2, k_i^2 k_j."""
    k = np.arange(h) * dt
    i, j = np.triu_indices(h, 1)
    return np.array([k.sum(), (k ** 2).sum(), k[i].sum(), (k[i] * k[j]).sum(), (k[i] ** 2).sum(),
                     (k[i] ** 2 * k[j]).sum()])


def _reference(poses: np.ndarray, profiles, p: TrackerParams, steps: np.ndarray):
    """Reference pose (B, S, 3), velocity (B, S) and curvature sums (B, S, 5) for each of ``steps``."""
    velocity, curvature = profiles
    last = velocity.shape[1] - 1
    v_ref = velocity[:, np.minimum(steps + p.horizon, last)]
    kappa = curvature[:, np.minimum(steps[:, None] + np.arange(p.horizon)[None], last)]  # (B, S, H)
    curv = kappa @ _horizon_weights(p.horizon, p.dt).T
    ref = poses[:, np.minimum(steps, poses.shape[1] - 1)]
    return np.ascontiguousarray(ref), np.ascontiguousarray(v_ref), np.ascontiguousarray(curv)


@njit(cache=True)
def _wrap_scalar(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


@njit(cache=True)
def _rollout(state, ref, v_ref, curv, sums, constants):
    """(B, S + 1, 7): S steps of nuPlan's LQR tracker + kinematic bicycle from each (7,) row of ``state``.

    Step i tracks reference pose ref[b, i] with velocity v_ref[b, i] and curvature sums curv[b, i]. The lateral
    error model x = [lateral error, heading error, steering] rolled over the horizon at v_k = v0 + k dt a has unit
    upper-triangular step matrices, so its 10-step map is a polynomial in (v0, a) with the horizon sums ``sums``
    (_pair_sums) and, for the curvature terms, ``curv`` (_horizon_weights).
    """
    (h, dt, wb, q_lon, r_lon, q0, q1, q2, r_lat, stop_v, stop_gain, tau_a, tau_d, max_steer) = constants
    s_k, s_kk, p1, p2, p3, p4 = sums[0], sums[1], sums[2], sums[3], sums[4], sums[5]
    b_lon = h * dt
    gain_lon = b_lon * q_lon / (b_lon * q_lon * b_lon + r_lon)
    nb, ns = ref.shape[0], ref.shape[1]
    out = np.zeros((nb, ns + 1, 7))
    for b in range(nb):
        x, y, yaw, v, a, delta, rate = state[b]
        out[b, 0] = state[b]
        for i in range(ns):
            rx, ry, ryaw = ref[b, i, 0], ref[b, i, 1], ref[b, i, 2]
            lateral = -(x - rx) * np.sin(ryaw) + (y - ry) * np.cos(ryaw)
            heading_err = _wrap_scalar(yaw - ryaw)
            accel_cmd = -gain_lon * (v - v_ref[b, i])
            sum_c = dt * (h * v + accel_cmd * s_k)
            sum_c2 = dt * dt * (h * v * v + 2 * v * accel_cmd * s_k + accel_cmd * accel_cmd * s_kk)
            b0 = dt * dt / wb * (v * v * p1 + v * accel_cmd * (p2 + p3) + accel_cmd * accel_cmd * p4)
            b1 = dt / wb * (v * s_k + accel_cmd * s_kk)
            b2 = h * dt
            g1 = -dt * (v * curv[b, i, 0] + accel_cmd * curv[b, i, 1])
            g0 = -dt * dt * (v * v * curv[b, i, 2] + v * accel_cmd * curv[b, i, 3] + accel_cmd * accel_cmd *
                             curv[b, i, 4])
            e0 = lateral + sum_c * heading_err + (sum_c * sum_c - sum_c2) / (2 * wb) * delta + g0
            e1 = _wrap_scalar(heading_err + sum_c / wb * delta + g1)
            e2 = _wrap_scalar(delta)
            rate_cmd = -(b0 * q0 * e0 + b1 * q1 * e1 + b2 * q2 * e2) / (q0 * b0 * b0 + q1 * b1 * b1 + q2 * b2 * b2
                                                                         + r_lat)
            if v_ref[b, i] <= stop_v and v <= stop_v:
                accel_cmd = -stop_gain * (v - v_ref[b, i])
                rate_cmd = 0.0
            # kinematic bicycle with first-order lags; x, y and yaw move with the old speed and steering
            new_a = a + dt / (dt + tau_a) * (accel_cmd - a)
            lagged = delta + dt / (dt + tau_d) * (dt * rate_cmd)
            rate = (lagged - delta) / dt
            x, y = x + v * np.cos(yaw) * dt, y + v * np.sin(yaw) * dt
            yaw = _wrap_scalar(yaw + v * np.tan(delta) / wb * dt)
            v = v + new_a * dt
            a = new_a
            delta = min(max(delta + rate * dt, -max_steer), max_steer)
            out[b, i + 1, 0], out[b, i + 1, 1], out[b, i + 1, 2] = x, y, yaw
            out[b, i + 1, 3], out[b, i + 1, 4], out[b, i + 1, 5], out[b, i + 1, 6] = v, a, delta, rate
    return out


def _constants(geometry: VehicleGeometry, p: TrackerParams) -> np.ndarray:
    return np.array([p.horizon, p.dt, geometry.wheel_base, p.q_longitudinal, p.r_longitudinal, *p.q_lateral,
                     p.r_lateral, p.stopping_velocity, p.stopping_gain, p.accel_time_constant,
                     p.steering_time_constant, p.max_steering], dtype=np.float64)


def simulate_batch(state: np.ndarray, poses: np.ndarray, geometry: VehicleGeometry, p: TrackerParams) -> np.ndarray:
    """(B, K, 7) states of tracker + bicycle model following (B, K, 3) rear-axle pose sequences from ``state``
    ((7,) shared, or (B, 7)).

    As PDM's simulator: the profiles are fitted once on the poses and the reference at step k is pose k, the
    velocity profile at k + horizon and the curvature profile over k .. k + horizon - 1.
    """
    b, n_poses, _ = poses.shape
    ref, v_ref, curv = _reference(poses, fit_profiles(poses, p), p, np.arange(n_poses - 1))
    start = np.ascontiguousarray(np.broadcast_to(state, (b, 7)), dtype=np.float64)
    return _rollout(start, ref, v_ref, curv, _pair_sums(p.horizon, p.dt), _constants(geometry, p))


class EgoController:
    """Moves the ego along a planner's trajectory the way nuPlan's two-stage controller does, one step at a time."""

    def __init__(self, geometry: VehicleGeometry, center_state: np.ndarray, accel: float = 0.0,
                 params: TrackerParams | None = None) -> None:
        self.geometry = geometry
        self.params = params or TrackerParams()
        rear = geometry.center_to_rear(np.asarray(center_state, dtype=np.float64)[:3])
        self.state = np.array([[rear[0], rear[1], rear[2], center_state[3], accel, 0.0, 0.0]])

    def step(self, trajectory_centers: np.ndarray) -> np.ndarray:
        """Track a (K, 4) centre trajectory starting now; returns the new centre state (x, y, yaw, speed)."""
        ref = self.geometry.center_to_rear(np.asarray(trajectory_centers, dtype=np.float64)[None, :, :3])
        reference = _reference(ref, fit_profiles(ref, self.params), self.params, np.array([0]))
        self.state = _rollout(self.state, *reference, _pair_sums(self.params.horizon, self.params.dt),
                              _constants(self.geometry, self.params))[:, 1]
        center = self.geometry.rear_to_center(self.state[0, :3])
        return np.array([center[0], center[1], center[2], self.state[0, V]])
