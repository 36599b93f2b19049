"""Importers of recorded logs (nuPlan, Argoverse 2, CommonRoad, ScenarioNet, Waymo Open Motion) and the synthetic
log generator."""

#: The formats ``cosim convert --format`` takes (besides ``auto``); see cosim.io.sources.
FORMATS = ("nuplan", "av2", "commonroad", "scenarionet", "waymo")
