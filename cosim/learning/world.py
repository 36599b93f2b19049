"""BehaviorNet as AdaptiveDriver's world source: ``--world city-net|log-net|agent-net|ensemble --model M``.

The network sees what the planner sees: the ego's and every present agent's last 2 s from the observation (the
scenario's logged History before step 0 where it has one), the lane graph and the lights now. It predicts at the
first planning step and again whenever a second has passed since its last prediction; in between the world keeps
the last prediction (the paper refreshes BehaviorNet at 1 Hz too).

* ``city-net`` (a city head): everyone drives the predicted city's parameters;
* ``log-net`` (a log head): everyone drives the most probable cluster's centroid;
* ``agent-net`` (an agent head): each agent its own prediction, agents the prediction has not seen the median;
* ``ensemble`` (a log head): the top-k clusters (``--top-k``, 3 by default), each a world weighted by its
  probability renormalised over the k.
"""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np
import torch

from cosim.core.scenario import Scenario
from cosim.errors import CosimError
from cosim.learning.graph import scene_nodes
from cosim.learning.predict import predict_samples
from cosim.learning.samples import Sample, SampleSettings, build_sample
from cosim.learning.source import loaded_model
from cosim.planning.base import Observation
from cosim.planning.worlds import WorldOptions, WorldParams

REFRESH_S = 1.0
#: The head each world needs.
HEADS = {"city-net": "city", "log-net": "log", "agent-net": "agent", "ensemble": "log"}


def _row(record: dict | None) -> np.ndarray:
    if record is None:
        return np.full(5, np.nan)
    return np.array([record[k] for k in ("v0", "s0", "T", "a", "b")], dtype=float)


class NetWorld:
    """A BehaviorNet prediction refreshed every second (see the module docstring)."""

    def __init__(self, options: WorldOptions, scenario: Scenario) -> None:
        self.model = check_model(options)
        self.name = options.world
        self.top_k = options.top_k
        self.nodes = scene_nodes(scenario.lane_graph, self.model.settings.node_spacing_m)
        self.scenario_id, self.city = scenario.id, scenario.city
        self.ego_size = np.array([[float(scenario.ego.length[0]), float(scenario.ego.width[0])]])
        self._last_time: float | None = None
        self._worlds: list[tuple[float, WorldParams]] = []

    def worlds(self, obs: Observation) -> list[tuple[float, WorldParams]]:
        if self._last_time is None or obs.time - self._last_time >= REFRESH_S - 1e-9:
            self._worlds = self._predict(obs)
            self._last_time = obs.time
        return self._worlds

    def _predict(self, obs: Observation) -> list[tuple[float, WorldParams]]:
        sample = observation_sample(obs, self.nodes, self.model.settings, self.ego_size, self.scenario_id, self.city)
        with _one_thread():
            record = predict_samples(self.model, [sample])[0]
        if self.name == "agent-net":
            own = {a: _row(p) for a, p in record["agents"].items()}
            return [(1.0, WorldParams(_row(record["params"]), own))]
        if self.name != "ensemble":
            return [(1.0, WorldParams(_row(record["params"])))]
        probs = np.array([record["probs"][name] for name in self.model.space.names])
        top = np.argsort(-probs, kind="stable")[: self.top_k]
        weights = probs[top] / probs[top].sum()
        return [(float(w), WorldParams(self.model.space.params[k].astype(float))) for w, k in zip(weights, top,
                                                                                                  strict=True)]


def observation_sample(obs: Observation, nodes, settings: SampleSettings, ego_size: np.ndarray, scenario_id: str,
                       city: str) -> Sample:
    """The sample of what a planner sees now (ego_size (1, 2): its length and width): on a log at an anchor, the
    log's own sample there (tested)."""
    h = settings.history_steps
    ego = np.full((h, 4), np.nan)
    past = obs.ego_history[-h:]
    ego[h - len(past):] = past
    x = np.concatenate([ego[None, :, 0], obs.agent_history[:, -h:, 0]])
    y = np.concatenate([ego[None, :, 1], obs.agent_history[:, -h:, 1]])
    yaw = np.concatenate([ego[None, :, 2], obs.agent_history[:, -h:, 2]]) if settings.leaders else None
    valid = np.concatenate([np.isfinite(ego[None, :, 0]), obs.agent_history_valid[:, -h:]])
    size = np.concatenate([ego_size, obs.agent_sizes])
    return build_sample(nodes, settings, ("ego", *obs.agent_ids), ("ego", *obs.agent_kinds), size, np.nan_to_num(x),
                        np.nan_to_num(y), valid, float(obs.ego_history[-1, 2]), obs.traffic_lights, scenario_id, city,
                        obs.time, None if yaw is None else np.nan_to_num(yaw))


@contextmanager
def _one_thread():
    """One intra-op torch thread for the planner's one-scene predictions. Runs are parallel by processes, one per
    core, and torch's default (a thread per core in every process) oversubscribes the cores: with two workers and a
    second job on 2 cores a 20-s log-net run took 52 s instead of 3.7 s, its prediction calls 1.4 s instead of
    20 ms (p95). One scene is too small for threads to help; the thread count is restored afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def check_model(options: WorldOptions):
    """The model of ``options`` (loaded once per process), or a one-line error where it is not the head the world
    needs."""
    model = loaded_model(options.model)
    need = HEADS[options.world]
    if model.head != need:
        raise CosimError(f"--world {options.world} needs a model of the {need} head; {options.model} has the "
                         f"{model.head} head")
    return model


def make_world(options: WorldOptions, scenario: Scenario) -> NetWorld:
    return NetWorld(options, scenario)
