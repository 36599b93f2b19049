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

X, Y, YAW, V, A, DELTA, DELTA_RATE = range(7)

#: nuPlan's ego (Chrysler Pacifica), metres; scaled to the ego's length where the scenario's ego is another car.
PACIFICA_LENGTH, PACIFICA_WHEEL_BASE, PACIFICA_REAR_AXLE_TO_CENTER = 5.176, 3.089, 1.461


@dataclass(frozen=True)
class VehicleGeometry:
    """Where the rear axle sits: ``rear_axle_to_center`` metres behind the box centre; ``wheel_base`` metres."""

    length: float
    width: float
    wheel_base: float
    rear_axle_to_center: float

    @staticmethod
    def scaled(length: float, width: float) -> VehicleGeometry:
        k = length / PACIFICA_LENGTH
        return VehicleGeometry(length, width, PACIFICA_WHEEL_BASE * k, PACIFICA_REAR_AXLE_TO_CENTER * k)

    def rear_to_center(self, states: np.ndarray) -> np.ndarray:
        """(..., >=3) rear-axle x, y, heading -> the same with box-centre x, y."""
        out = np.array(states, dtype=np.float64, copy=True)
        out[..., 0] += self.rear_axle_to_center * np.cos(out[..., 2])
        out[..., 1] += self.rear_axle_to_center * np.sin(out[..., 2])
        return out

    def center_to_rear(self, states: np.ndarray) -> np.ndarray:
        out = np.array(states, dtype=np.float64, copy=True)
        out[..., 0] -= self.rear_axle_to_center * np.cos(out[..., 2])
        out[..., 1] -= self.rear_axle_to_center * np.sin(out[..., 2])
        return out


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


def _wrap(angle):
    return (angle + np.pi) % (2 * np.pi) - np.pi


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
    dyaw = _wrap(np.diff(poses[..., 2], axis=1))  # (B, M)
    heading = poses[:, :-1, 2]
    # velocity: displacement_k = dir(heading_k) * (v0 dt + dt^2 sum_{j<k} a_j); unknowns [v0, a_0 .. a_{M-2}]
    along = np.cos(heading) * dxy[..., 0] + np.sin(heading) * dxy[..., 1]
    sol = along @ velocity_map.T  # (B, M)
    velocity = sol[:, :1] + np.concatenate([np.zeros((b, 1)), np.cumsum(sol[:, 1:] * dt, axis=1)], axis=1)
    # curvature: dyaw_k = v_k dt (kappa0 + dt sum_{j<k} kdot_j)
    c_mat = np.concatenate([velocity[..., None] * dt, velocity[..., None] * dt ** 2 * lower[None]], axis=2)
    c_t = c_mat.transpose(0, 2, 1)
    sol = np.linalg.solve(c_t @ c_mat + q_mat, (c_t @ dyaw[..., None]))[..., 0]
    curvature = sol[:, :1] + np.concatenate([np.zeros((b, 1)), np.cumsum(sol[:, 1:] * dt, axis=1)], axis=1)
    return velocity, curvature


@lru_cache(maxsize=4)
def _horizon_weights(h: int, dt: float) -> np.ndarray:
    """(5, H) weights over horizon steps i turning a curvature row into the sums of the lateral model (see
    _commands): sum kappa_i, sum k_i kappa_i, and the pair sums over i < j of kappa_i, kappa_i (k_i + k_j) and
    kappa_i k_i k_j, with k_i = i dt."""
    k = np.arange(h) * dt
    later = np.array([k[i + 1:].sum() for i in range(h)])
    count = h - 1 - np.arange(h)
    return np.stack([np.ones(h), k, count, count * k + later, k * later])


def _commands(s: np.ndarray, ref: np.ndarray, v_ref: np.ndarray, curv: np.ndarray, geometry: VehicleGeometry,
              p: TrackerParams) -> tuple[np.ndarray, np.ndarray]:
    """nuPlan's LQR commands (acceleration, steering rate) for (B, 7) states against (B, 3) reference poses.

    The lateral error model x = [lateral error, heading error, steering] rolled over the horizon at speeds
    v_k = v0 + k dt a has unit upper-triangular step matrices, so the 10-step map is a polynomial in (v0, a) whose
    coefficients are sums over the horizon: curv (5, B) holds the curvature-dependent ones (_horizon_weights).
    """
    h, dt, wb = p.horizon, p.dt, geometry.wheel_base
    s_k, s_kk, p1, p2, p3, p4 = _pair_sums(h, dt)
    dx, dy = s[:, X] - ref[:, 0], s[:, Y] - ref[:, 1]
    lateral = -dx * np.sin(ref[:, 2]) + dy * np.cos(ref[:, 2])
    heading_err = _wrap(s[:, YAW] - ref[:, 2])
    v0, steer = s[:, V], s[:, DELTA]
    b_lon = h * dt
    accel = -(b_lon * p.q_longitudinal / (b_lon * p.q_longitudinal * b_lon + p.r_longitudinal)) * (v0 - v_ref)
    sum_c = dt * (h * v0 + accel * s_k)
    sum_c2 = dt ** 2 * (h * v0 ** 2 + 2 * v0 * accel * s_k + accel ** 2 * s_kk)
    a01, a12, a02 = sum_c, sum_c / wb, (sum_c ** 2 - sum_c2) / (2 * wb)
    b0 = dt ** 2 / wb * (v0 ** 2 * p1 + v0 * accel * (p2 + p3) + accel ** 2 * p4)
    b1, b2 = dt / wb * (v0 * s_k + accel * s_kk), h * dt
    g1 = -dt * (v0 * curv[0] + accel * curv[1])
    g0 = -dt ** 2 * (v0 ** 2 * curv[2] + v0 * accel * curv[3] + accel ** 2 * curv[4])
    e0 = lateral + a01 * heading_err + a02 * steer + g0
    e1 = _wrap(heading_err + a12 * steer + g1)
    e2 = _wrap(steer)
    q0, q1, q2 = p.q_lateral
    rate = -(b0 * q0 * e0 + b1 * q1 * e1 + b2 * q2 * e2) / (q0 * b0 ** 2 + q1 * b1 ** 2 + q2 * b2 ** 2 + p.r_lateral)
    stopping = (v_ref <= p.stopping_velocity) & (v0 <= p.stopping_velocity)
    accel = np.where(stopping, -p.stopping_gain * (v0 - v_ref), accel)
    rate = np.where(stopping, 0.0, rate)
    return accel, rate


@lru_cache(maxsize=4)
def _pair_sums(h: int, dt: float) -> tuple[float, ...]:
    """Sums over the horizon (k_i = i dt) of k_i and k_i^2, and over pairs i < j of k_i, k_i k_j, k_i^2, k_i^2 k_j."""
    k = np.arange(h) * dt
    i, j = np.triu_indices(h, 1)
    return (float(k.sum()), float((k ** 2).sum()), float(k[i].sum()), float((k[i] * k[j]).sum()),
            float((k[i] ** 2).sum()), float((k[i] ** 2 * k[j]).sum()))


def _reference(poses: np.ndarray, profiles, p: TrackerParams, steps: np.ndarray):
    """Reference pose, velocity and curvature sums for each of ``steps`` (PDM and nuPlan index them alike)."""
    velocity, curvature = profiles
    last = velocity.shape[1] - 1
    v_ref = velocity[:, np.minimum(steps + p.horizon, last)]  # (B, S)
    kappa = curvature[:, np.minimum(steps[:, None] + np.arange(p.horizon)[None], last)]  # (B, S, H)
    curv = np.einsum("bsh,wh->wbs", kappa, _horizon_weights(p.horizon, p.dt))  # (5, B, S)
    ref = poses[:, np.minimum(steps, poses.shape[1] - 1)]  # (B, S, 3)
    return ref, v_ref, curv


def track(state: np.ndarray, ref_poses: np.ndarray, geometry: VehicleGeometry, p: TrackerParams) -> np.ndarray:
    """(B, 2) acceleration and steering-rate commands for (B, 7) states tracking (B, K, 3) rear-axle reference
    poses whose first pose is at the current time."""
    ref, v_ref, curv = _reference(ref_poses, fit_profiles(ref_poses, p), p, np.array([0]))
    accel, rate = _commands(state, ref[:, 0], v_ref[:, 0], curv[:, :, 0], geometry, p)
    return np.column_stack([accel, rate])


def propagate(state: np.ndarray, command: np.ndarray, geometry: VehicleGeometry, p: TrackerParams) -> np.ndarray:
    """One forward-Euler step of nuPlan's kinematic bicycle model with first-order actuator lags."""
    dt = p.dt
    accel = state[:, A] + dt / (dt + p.accel_time_constant) * (command[:, 0] - state[:, A])
    ideal_delta = state[:, DELTA] + dt * command[:, 1]
    lagged_delta = state[:, DELTA] + dt / (dt + p.steering_time_constant) * (ideal_delta - state[:, DELTA])
    rate = (lagged_delta - state[:, DELTA]) / dt
    out = state.copy()
    out[:, X] += state[:, V] * np.cos(state[:, YAW]) * dt
    out[:, Y] += state[:, V] * np.sin(state[:, YAW]) * dt
    out[:, YAW] = _wrap(state[:, YAW] + state[:, V] * np.tan(state[:, DELTA]) / geometry.wheel_base * dt)
    out[:, V] = state[:, V] + accel * dt
    out[:, A] = accel
    out[:, DELTA] = np.clip(state[:, DELTA] + rate * dt, -p.max_steering, p.max_steering)
    out[:, DELTA_RATE] = rate
    return out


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
        command = track(self.state, ref, self.geometry, self.params)
        self.state = propagate(self.state, command, self.geometry, self.params)
        center = self.geometry.rear_to_center(self.state[0, :3])
        return np.array([center[0], center[1], center[2], self.state[0, V]])


def simulate_batch(state: np.ndarray, poses: np.ndarray, geometry: VehicleGeometry, p: TrackerParams) -> np.ndarray:
    """(B, K, 7) states of tracker + bicycle model following (B, K, 3) rear-axle pose sequences from (7,) ``state``.

    As PDM's simulator: the profiles are fitted once on the poses and the reference at step k is pose k, the
    velocity profile at k + horizon and the curvature profile over k .. k + horizon - 1; everything that does not
    depend on the simulated state is computed for all steps before the loop.
    """
    b, n_poses, _ = poses.shape
    ref, v_ref, curv = _reference(poses, fit_profiles(poses, p), p, np.arange(n_poses - 1))
    out = np.zeros((b, n_poses, 7))
    out[:, 0] = state
    for i in range(n_poses - 1):
        accel, rate = _commands(out[:, i], ref[:, i], v_ref[:, i], curv[:, :, i], geometry, p)
        out[:, i + 1] = propagate(out[:, i], np.column_stack([accel, rate]), geometry, p)
    return out
