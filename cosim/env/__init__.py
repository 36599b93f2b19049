"""The closed-loop environment over a SUMO session: reset(scenario, config) / step(ego_state), agent controllers
(cosim.agents.controllers) and event recorders."""

from cosim.env.env import AGENT_MODES, ClosedLoopEnv, EnvOutcome, check_agent_mode, prepare_network

__all__ = ["AGENT_MODES", "ClosedLoopEnv", "EnvOutcome", "check_agent_mode", "prepare_network"]
