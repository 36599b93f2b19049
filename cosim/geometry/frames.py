"""Reference points and angle conventions, converted in one place.

cosim's frame: box centres, yaw in radians counter-clockwise from +x. SUMO's: the FRONT bumper, and a navigation
angle in degrees clockwise from north. nuPlan's planners and controller: the REAR AXLE, at a fixed fraction of the
ego's length behind its centre (nuPlan's Chrysler Pacifica, scaled where the scenario's ego is another car).

Scalar arguments (one vehicle per libsumo call, every step) take the ``math`` path, arrays numpy's; both give the
same numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: nuPlan's ego (Chrysler Pacifica), metres.
PACIFICA_LENGTH, PACIFICA_WIDTH, PACIFICA_WHEEL_BASE, PACIFICA_REAR_AXLE_TO_CENTER = 5.176, 2.297, 3.089, 1.461
#: Rear axle to box centre as a fraction of the vehicle's length (nuPlan's metrics scale it to the ego).
REAR_AXLE_FRACTION = PACIFICA_REAR_AXLE_TO_CENTER / PACIFICA_LENGTH


def _trig(angle):
    if isinstance(angle, float | int):
        return math.cos(angle), math.sin(angle)
    return np.cos(angle), np.sin(angle)


def wrap_angle(angle):
    """Angle(s) wrapped into [-pi, pi)."""
    return (angle + np.pi) % (2 * np.pi) - np.pi


def yaw_to_sumo_angle(yaw):
    """cosim yaw (rad, CCW from +x) to SUMO's navigation angle (deg, 0 = north, clockwise), in [0, 360)."""
    degrees = math.degrees(yaw) if isinstance(yaw, float | int) else np.degrees(yaw)
    return (90.0 - degrees) % 360.0


def sumo_angle_to_yaw(angle_deg):
    """SUMO's navigation angle (deg) to yaw (rad, CCW from +x), not wrapped (``wrap_angle`` for [-pi, pi))."""
    if isinstance(angle_deg, float | int):
        return math.radians(90.0 - angle_deg)
    return np.radians(90.0 - np.asarray(angle_deg))


def along_heading(x, y, yaw, distance):
    """(x, y) moved ``distance`` metres along the heading yaw (backwards where negative): between a vehicle's
    reference points (a log's rear axle and the box centre, say)."""
    cos, sin = _trig(yaw)
    return x + distance * cos, y + distance * sin


def front_bumper(x, y, yaw, length):
    """(x, y) of the front bumper of boxes centred at (x, y): SUMO's reference point."""
    return along_heading(x, y, yaw, 0.5 * length)


def box_centre(x_front, y_front, yaw, length):
    """(x, y) of the box centre of vehicles whose front bumper is at (x_front, y_front)."""
    return along_heading(x_front, y_front, yaw, -(0.5 * length))


@dataclass(frozen=True)
class VehicleGeometry:
    """Where the rear axle sits: ``rear_axle_to_center`` metres behind the box centre; ``wheel_base`` metres."""

    length: float
    width: float
    wheel_base: float
    rear_axle_to_center: float

    @staticmethod
    def scaled(length: float, width: float) -> VehicleGeometry:
        """The Pacifica's axle layout scaled to a vehicle of this length."""
        k = length / PACIFICA_LENGTH
        return VehicleGeometry(length, width, PACIFICA_WHEEL_BASE * k, PACIFICA_REAR_AXLE_TO_CENTER * k)

    def rear_to_center(self, states: np.ndarray) -> np.ndarray:
        """(..., >=3) rear-axle x, y, heading -> the same with box-centre x, y."""
        out = np.array(states, dtype=np.float64, copy=True)
        out[..., 0] += self.rear_axle_to_center * np.cos(out[..., 2])
        out[..., 1] += self.rear_axle_to_center * np.sin(out[..., 2])
        return out

    def center_to_rear(self, states: np.ndarray) -> np.ndarray:
        """(..., >=3) box-centre x, y, heading -> the same with rear-axle x, y."""
        out = np.array(states, dtype=np.float64, copy=True)
        out[..., 0] -= self.rear_axle_to_center * np.cos(out[..., 2])
        out[..., 1] -= self.rear_axle_to_center * np.sin(out[..., 2])
        return out
