"""Planners and the contract they share (cosim.planning.base: an Observation in, a Trajectory out, every step).

The names of the planners (PLANNERS) and their factory load nothing heavy: a planner's numerical code (numba
kernels, the metric map) is imported when one is made.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from cosim.errors import CosimError

if TYPE_CHECKING:
    from cosim.core.scenario import Scenario
    from cosim.planning.base import Planner
    from cosim.planning.worlds import WorldOptions

#: log-replay: the expert; idm: nuPlan's IDM planner; idm-pdm: IDM on PDM-Closed's centerline behind its
#: constant-velocity forecasts (0.1-s steps); pdm-closed: tuplan_garage's PDM-Closed; adaptive-driver: PDM-Closed
#: scoring against a reactive IDM world (``--world``, cosim.planning.worlds).
PLANNERS = ("log-replay", "idm", "idm-pdm", "pdm-closed", "adaptive-driver")


def check_planner(name: str) -> None:
    """A one-line error unless ``name`` is a planner cosim has."""
    if name not in PLANNERS:
        raise CosimError(f"unknown planner {name!r} (available: {', '.join(PLANNERS)})")


def check_lane_change(planner: str, lane_change: str) -> None:
    """A one-line error unless ``lane_change`` is "" (the planner's default), "on" or "off" for a planner that has
    lane-change proposals."""
    if lane_change not in ("", "on", "off"):
        raise CosimError(f"--lane-change must be on or off, got {lane_change!r}")
    if lane_change and planner not in ("pdm-closed", "adaptive-driver"):
        raise CosimError(f"--lane-change applies to pdm-closed and adaptive-driver, not {planner}")


def make_planner(name: str, scenario: Scenario, world: WorldOptions | None = None, lane_change: str = "") -> Planner:
    """The planner called ``name`` for one scenario. Only log replay (the expert) reads the scenario's log; the
    others get the map, route, goal, step and the scenario's names (a PlannerInit) and then observations;
    adaptive-driver's oracle and truth worlds (``world``) are built from the scenario's fits or truth.
    lane_change: "on" / "off" lane-change proposals for pdm-closed and adaptive-driver ("": on for adaptive-driver
    only)."""
    check_planner(name)
    check_lane_change(name, lane_change)
    if name == "log-replay":
        from cosim.planning.log_replay import LogReplayPlanner

        return LogReplayPlanner(scenario)
    from cosim.geometry.frames import VehicleGeometry
    from cosim.planning.base import PlannerInit

    if not scenario.route:  # PDM's scorer would count every lane as on route; the IDM planners follow the route
        raise CosimError(f"planner {name!r} needs the scenario's expert route, which {scenario.id} has not "
                         "(cosim convert writes one: convert the log again)")
    init = PlannerInit(scenario.lane_graph, scenario.route, scenario.goal, scenario.dt, scenario.city, scenario.id)
    geometry = VehicleGeometry.scaled(float(scenario.ego.length[0]), float(scenario.ego.width[0]))
    if name == "idm":
        from cosim.planning.nuplan_idm import NuPlanIDMPlanner

        return NuPlanIDMPlanner(init, geometry)
    if name == "idm-pdm":
        from cosim.planning.idm_planner import IDMPlanner

        return IDMPlanner(init, geometry)
    from cosim.planning.pdm import PDMClosedPlanner, PDMParams

    if name == "adaptive-driver":
        from cosim.planning.adaptive import AdaptiveDriver
        from cosim.planning.worlds import WorldOptions, make_world

        options = world or WorldOptions()
        return AdaptiveDriver(init, geometry, make_world(options, scenario), options,
                              PDMParams(lane_change=lane_change != "off"))
    return PDMClosedPlanner(init, geometry, PDMParams(lane_change=lane_change == "on"))


__all__ = ["PLANNERS", "check_lane_change", "check_planner", "make_planner"]
