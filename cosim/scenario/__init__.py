"""The versioned on-disk scenario format: load, save, validate, find. The types themselves live in cosim.core."""

from cosim.scenario.format import FORMAT_VERSION, find_scenarios, load, save, validate

__all__ = ["FORMAT_VERSION", "find_scenarios", "load", "save", "validate"]
