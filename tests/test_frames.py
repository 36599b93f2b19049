"""Frame conversions against hand-computed cases: SUMO's navigation angle, front bumper, rear axle."""

import math

import numpy as np
import pytest

from cosim.geometry import VehicleGeometry, along_heading, box_centre, front_bumper, sumo_angle_to_yaw, wrap_angle
from cosim.geometry import yaw_to_sumo_angle as to_sumo


@pytest.mark.parametrize(("yaw", "angle"), [(0.0, 90.0), (math.pi / 2, 0.0), (math.pi, 270.0), (-math.pi / 2, 180.0),
                                            (math.radians(30), 60.0)])
def test_sumo_angle_is_degrees_clockwise_from_north(yaw, angle):
    assert to_sumo(yaw) == pytest.approx(angle)
    assert wrap_angle(sumo_angle_to_yaw(angle)) == pytest.approx(wrap_angle(yaw))


def test_scalar_and_array_paths_agree_exactly():
    rng = np.random.default_rng(3)
    yaw, x, y, length = rng.uniform(-4, 4, 50), rng.uniform(-1e3, 1e3, 50), rng.uniform(-1e3, 1e3, 50), 4.6
    xs, ys = front_bumper(x, y, yaw, length)
    for k in range(50):
        assert front_bumper(float(x[k]), float(y[k]), float(yaw[k]), length) == (xs[k], ys[k])
        assert to_sumo(float(yaw[k])) == to_sumo(yaw)[k]
    assert np.array_equal(sumo_angle_to_yaw(to_sumo(yaw)), [sumo_angle_to_yaw(float(a)) for a in to_sumo(yaw)])


def test_front_bumper_and_back():
    # a 4 m box centred at (10, 5) heading north: its front bumper is 2 m further north
    assert front_bumper(10.0, 5.0, math.pi / 2, 4.0) == pytest.approx((10.0, 7.0))
    assert box_centre(10.0, 7.0, math.pi / 2, 4.0) == pytest.approx((10.0, 5.0))
    assert along_heading(0.0, 0.0, math.pi, 3.0) == pytest.approx((-3.0, 0.0))


def test_rear_axle_of_the_pacifica():
    g = VehicleGeometry.scaled(5.176, 2.297)
    assert (g.wheel_base, g.rear_axle_to_center) == pytest.approx((3.089, 1.461))
    centre = np.array([1.0, 2.0, math.pi / 2])
    rear = g.center_to_rear(centre)
    assert rear == pytest.approx([1.0, 2.0 - 1.461, math.pi / 2])
    assert g.rear_to_center(rear) == pytest.approx(centre)
    assert VehicleGeometry.scaled(2 * 5.176, 2.0).rear_axle_to_center == pytest.approx(2 * 1.461)


def test_path_interpolation_is_numpys_linear_interpolation_bit_for_bit():
    """Path.interpolate (a numba loop) gives numpy.interp's numbers for x and y and the heading of the segment each
    arc length lies on, on random polylines, at random arcs, on every vertex, at both ends and beyond them."""
    from cosim.geometry.paths import Path

    rng = np.random.default_rng(5)
    for _ in range(50):
        n = int(rng.integers(2, 300))
        path = Path.from_points(np.cumsum(rng.normal(size=(n, 2)) * rng.uniform(0.01, 5.0), axis=0)
                                + rng.uniform(-1e4, 1e4, 2))
        s = np.concatenate([rng.uniform(-5.0, path.length + 5.0, 400), path.arc, [1e-5, path.length]])
        clipped = np.clip(s, 1e-5, path.length)
        segment = np.clip(np.searchsorted(path.arc, clipped, side="right") - 1, 0, len(path.arc) - 2)
        expected = np.stack([np.interp(clipped, path.arc, path.points[:, 0]),
                             np.interp(clipped, path.arc, path.points[:, 1]), path.heading[segment]], axis=-1)
        assert np.array_equal(path.interpolate(s), expected)
        assert path.interpolate(s[:400].reshape(2, -1, 1)).shape == (2, 200, 1, 3)
