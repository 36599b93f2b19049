"""Geometry and map queries shared by behavior, planning, metrics and sumo.

frames: reference points (box centre, SUMO's front bumper, the rear axle) and SUMO's angle convention; paths:
polylines with arc-length projection; boxes: oriented-box corners and intersection tests; lanes: map matching of
tracks to a lane graph; map: nuPlan's map layers (lane polygons, roadblocks, intersections, drivable area) with
vectorised containment; comfort: nuPlan's comfort bounds and Savitzky-Golay filtering.
"""

from cosim.geometry.boxes import box_corners, boxes_intersect, obb_intersect, segment_as_box
from cosim.geometry.frames import (
    REAR_AXLE_FRACTION,
    VehicleGeometry,
    along_heading,
    box_centre,
    front_bumper,
    sumo_angle_to_yaw,
    wrap_angle,
    yaw_to_sumo_angle,
)
from cosim.geometry.paths import Path

__all__ = [
    "REAR_AXLE_FRACTION", "Path", "VehicleGeometry", "along_heading", "box_centre", "box_corners", "boxes_intersect",
    "front_bumper", "obb_intersect", "segment_as_box", "sumo_angle_to_yaw", "wrap_angle", "yaw_to_sumo_angle",
]
