"""Planners and the contract they share."""

from cosim.errors import CosimError
from cosim.planning.base import Observation, Planner, PlannerInit, Trajectory
from cosim.planning.control import EgoController, VehicleGeometry
from cosim.planning.log_replay import LogReplayPlanner
from cosim.scenario.model import Scenario

PLANNERS = ("log-replay", "idm", "pdm-closed")


def check_planner(name: str) -> None:
    """A one-line error unless ``name`` is a planner cosim has."""
    if name not in PLANNERS:
        raise CosimError(f"planner {name!r} is not supported yet (available: {', '.join(PLANNERS)})")


def make_planner(name: str, scenario: Scenario) -> Planner:
    """The planner called ``name`` for one scenario. Only log replay (the expert) reads the scenario's log; the
    others get the map, route, goal and step (a PlannerInit) and then observations."""
    check_planner(name)
    if name == "log-replay":
        return LogReplayPlanner(scenario)
    init = PlannerInit(scenario.lane_graph, scenario.route, scenario.goal, scenario.dt)
    geometry = VehicleGeometry.scaled(float(scenario.ego.length[0]), float(scenario.ego.width[0]))
    if name == "idm":
        from cosim.planning.idm_planner import IDMPlanner

        return IDMPlanner(init, geometry)
    from cosim.planning.pdm import PDMClosedPlanner

    return PDMClosedPlanner(init, geometry)


__all__ = [
    "PLANNERS",
    "EgoController",
    "LogReplayPlanner",
    "Observation",
    "Planner",
    "PlannerInit",
    "Trajectory",
    "VehicleGeometry",
    "check_planner",
    "make_planner",
]
