"""Planners and the contract they share."""

from cosim.errors import CosimError
from cosim.planning.base import Observation, Planner, PlannerInit, Trajectory
from cosim.planning.log_replay import LogReplayPlanner
from cosim.scenario.model import Scenario

PLANNERS = ("log-replay",)


def make_planner(name: str, scenario: Scenario) -> Planner:
    """The planner called ``name`` for one scenario."""
    if name == "log-replay":
        return LogReplayPlanner(scenario)
    raise CosimError(f"planner {name!r} is not supported yet (available: {', '.join(PLANNERS)})")


__all__ = ["PLANNERS", "LogReplayPlanner", "Observation", "Planner", "PlannerInit", "Trajectory", "make_planner"]
