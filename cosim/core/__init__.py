"""The data types every other package shares; they depend on nothing of cosim but its error type.

Scenario and its parts (the canonical recorded scene), SimulationHistory (what a run produced), IDMParams, and the
typed run record (RunConfig, RunResult). Arrays are numpy with documented shapes; every type is a frozen dataclass.
"""

from cosim.core.history import SimulationHistory
from cosim.core.params import LIMITS, NUPLAN_DEFAULT, PARAM_NAMES, SUMO_EMERGENCY_DECEL, IDMParams
from cosim.core.run import RunConfig, RunResult
from cosim.core.scenario import (
    AGENT_TYPES,
    TL_GREEN,
    TL_RED,
    TL_UNKNOWN,
    TL_YELLOW,
    History,
    Lane,
    LaneGraph,
    Scenario,
    Tracks,
    TrafficLights,
)

__all__ = [
    "AGENT_TYPES", "LIMITS", "NUPLAN_DEFAULT", "PARAM_NAMES", "SUMO_EMERGENCY_DECEL", "TL_GREEN", "TL_RED",
    "TL_UNKNOWN", "TL_YELLOW", "History", "IDMParams", "Lane", "LaneGraph", "RunConfig", "RunResult", "Scenario",
    "SimulationHistory", "Tracks", "TrafficLights",
]
