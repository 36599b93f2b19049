"""cosim: SUMO-backed co-simulation testbed for closed-loop motion planning with adaptive world models."""

__version__ = "0.1.0"
