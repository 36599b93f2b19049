"""Background agents: where their IDM parameters come from (sources) and who moves them in SUMO (controllers)."""
