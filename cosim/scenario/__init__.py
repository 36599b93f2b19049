"""Canonical Scenario model and its versioned on-disk format."""

from cosim.scenario.format import FORMAT_VERSION, find_scenarios, load, save, validate
from cosim.scenario.model import (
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
    "FORMAT_VERSION", "TL_GREEN", "TL_RED", "TL_UNKNOWN", "TL_YELLOW", "History", "Lane", "LaneGraph", "Scenario",
    "Tracks", "TrafficLights", "find_scenarios", "load", "save", "validate",
]
