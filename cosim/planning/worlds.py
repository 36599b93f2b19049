"""Where AdaptiveDriver's world model gets each agent's IDM parameters: the ``--world`` sources.

A source gives, at each planning step, one or more weighted worlds; a world is a parameter row for every agent
(``WorldParams``: a row per agent id where the source knows the agent, else a default row). Rows are (5,) v0, s0, T,
a, b with v0 NaN meaning "the lane's limit" (nuPlan's default) and an all-NaN row meaning "no parameters: keep this
agent at constant velocity".

* ``constant-velocity``: no reactive world at all: AdaptiveDriver is then PDM-Closed, bit for bit;
* ``default``: nuPlan's reactive-agent parameters for everyone;
* ``city-oracle``: the scenario's city entry of a ``cosim fit --level city`` file (``--fits``);
* ``log-oracle``: the scenario's own entry of a ``--level log`` fit file, or, with ``--clusters``, the centroid of
  the cluster ``cosim cluster`` put the log in (nuPlan's defaults for a log the fit found nothing to fit in);
* ``truth``: every agent's true behaviour (synthetic logs): its true parameters (``metadata["truth"]["agents"]``), or
  none for the cars a test device drove (``Scenario.scripted_agents``, the wave maker's: they replay their log in
  the closed loop, never yield to the ego, so the world keeps them at constant velocity; driving them with their
  IDM instead, never yielding, lost 1.85 points on 60 stop-and-go logs: the wave maker stops them where IDM has them
  pull away): the upper bound;
* ``city-net``, ``log-net``, ``agent-net``, ``ensemble``: BehaviorNet (``--model``), predicted from the observation
  at the first step and every second after; ``ensemble`` weighs the log head's top-k clusters
  (``cosim/learning/world.py``, registered by name so that planning never imports learning).

Oracles and ``truth`` read the scenario's own fits or truth by definition (that is what makes them oracles): they
are built from the scenario before the run; the nets see only observations.
"""

from __future__ import annotations

import importlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from cosim.core.params import NUPLAN_DEFAULT, PARAM_NAMES, IDMParams
from cosim.errors import CosimError

if TYPE_CHECKING:
    from cosim.core.scenario import Scenario
    from cosim.planning.base import Observation

WORLDS = ("constant-velocity", "default", "city-oracle", "log-oracle", "truth", "city-net", "log-net", "agent-net",
          "ensemble")
#: The net sources, as "module:factory" (factory(scenario, options) -> WorldSource).
NET_WORLDS = {name: "cosim.learning.world:make_world" for name in ("city-net", "log-net", "agent-net", "ensemble")}
ENSEMBLE_MODES = ("weighted", "worst")
UNROLL_MODES = ("coupled", "fixed")


@dataclass(frozen=True)
class WorldOptions:
    """The planner options that choose a world: the source name, its files (fits: a cosim fit file; clusters: a
    cosim cluster file; model: a BehaviorNet MODEL_DIR or shipped:HEAD), how an ensemble chooses, its top k, and
    whether the ego's unrolling is coupled to the world's reaction or PDM's fixed one."""

    world: str = "constant-velocity"
    fits: str = ""
    clusters: str = ""
    model: str = ""
    ensemble: str = "weighted"
    top_k: int = 3
    unroll: str = "coupled"


@dataclass(frozen=True)
class WorldParams:
    """One world's parameters: default (5,) for agents without their own row, per_agent id -> (5,)."""

    default: np.ndarray
    per_agent: dict[str, np.ndarray] = field(default_factory=dict)

    def rows(self, ids: tuple[str, ...]) -> np.ndarray:
        """(N, 5) rows of ``ids``."""
        if not ids:
            return np.zeros((0, 5))
        return np.stack([self.per_agent.get(a, self.default) for a in ids])


class WorldSource(Protocol):
    def worlds(self, obs: Observation) -> list[tuple[float, WorldParams]]:
        """The weighted worlds at this observation (empty: constant velocity)."""
        ...


def row(params: IDMParams) -> np.ndarray:
    """(5,) v0 (NaN: the lane's limit), s0, T, a, b."""
    return np.array([np.nan if params.v0 is None else params.v0, params.s0, params.T, params.a, params.b])


NO_PARAMS = np.full(5, np.nan)


@dataclass(frozen=True)
class FixedWorld:
    """The same world at every step (the defaults, an oracle, the truth)."""

    params: WorldParams

    def worlds(self, obs: Observation) -> list[tuple[float, WorldParams]]:
        return [(1.0, self.params)]


@dataclass(frozen=True)
class ConstantVelocity:
    def worlds(self, obs: Observation) -> list[tuple[float, WorldParams]]:
        return []


def check_world(options: WorldOptions) -> None:
    """A one-line error unless the options name a world cosim has, with the files it needs."""
    if options.world not in WORLDS:
        raise CosimError(f"unknown world {options.world!r} (available: {', '.join(WORLDS)})")
    if options.ensemble not in ENSEMBLE_MODES:
        raise CosimError(f"unknown ensemble mode {options.ensemble!r} (expected weighted or worst)")
    if options.unroll not in UNROLL_MODES:
        raise CosimError(f"unknown unrolling {options.unroll!r} (expected coupled or fixed)")
    if options.top_k < 1:
        raise CosimError(f"--top-k must be at least 1, got {options.top_k}")
    if options.world in ("city-oracle", "log-oracle") and not options.fits:
        raise CosimError(f"--world {options.world} needs --fits FITS.json (from cosim fit --level "
                         f"{options.world.split('-')[0]})")
    if options.world in NET_WORLDS and not options.model:
        raise CosimError(f"--world {options.world} needs --model MODEL_DIR or shipped:HEAD")
    for path in (options.fits, options.clusters):
        if path and not Path(path).is_file():
            raise CosimError("no such file", path)
    if options.world in NET_WORLDS:  # the model loads and has the head the world needs (before any run starts)
        module, _, _ = NET_WORLDS[options.world].partition(":")
        importlib.import_module(module).check_model(options)


def make_world(options: WorldOptions, scenario: Scenario) -> WorldSource:
    """The world source of ``options`` for one scenario (oracles and truth read the scenario here)."""
    check_world(options)
    name = options.world
    if name == "constant-velocity":
        return ConstantVelocity()
    if name == "default":
        return FixedWorld(WorldParams(row(NUPLAN_DEFAULT)))
    if name == "truth":
        truth = scenario.metadata.get("truth", {}).get("agents")
        if truth is None:  # an empty truth is a log without background traffic: nothing to roll out
            raise CosimError("--world truth needs ground-truth parameters (synthetic logs only)", scenario.id)
        scripted = scenario.scripted_agents  # not drivers: they do not react (NO_PARAMS: constant velocity)
        return FixedWorld(WorldParams(NO_PARAMS, {a: row(IDMParams.from_dict(p)) for a, p in truth.items()
                                                  if a not in scripted}))
    if name == "city-oracle":
        return FixedWorld(WorldParams(row(_fit_entry(options.fits, "city", scenario.city, scenario.id))))
    if name == "log-oracle":
        if options.clusters:
            fit = _fit_entry(options.fits, "log", scenario.id, scenario.id) if options.fits else None
            if fit is NUPLAN_DEFAULT:  # the log has no fit, so no cluster either
                return FixedWorld(WorldParams(row(NUPLAN_DEFAULT)))
            return FixedWorld(WorldParams(row(_cluster_centroid(options.clusters, scenario.id))))
        return FixedWorld(WorldParams(row(_fit_entry(options.fits, "log", scenario.id, scenario.id))))
    module, _, attribute = NET_WORLDS[name].partition(":")
    return getattr(importlib.import_module(module), attribute)(options, scenario)


def _read(path: str, what: str) -> dict:
    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise CosimError("no such file", path) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CosimError(f"not a cosim {what} file: {err}", path) from None
    if not isinstance(doc, dict):
        raise CosimError(f"not a cosim {what} file: not a JSON object", path)
    return doc


def _fit_entry(path: str, level: str, key: str, scenario_id: str) -> IDMParams:
    """The ``key`` entry of a fit file of ``level``; nuPlan's defaults where the fit found nothing to fit."""
    doc = _read(path, "fit")
    if doc.get("level") != level or not isinstance(doc.get("params"), dict):
        raise CosimError(f"not a --level {level} fit file (its level: {doc.get('level')!r})", path)
    entry = doc["params"].get(key)
    if entry is None:
        raise CosimError(f"the fit file has no {level} entry {key!r} (scenario {scenario_id})", path)
    if not entry.get("fitted", True):
        return NUPLAN_DEFAULT
    return IDMParams.from_dict(entry)


def _cluster_centroid(path: str, scenario_id: str) -> IDMParams:
    doc = _read(path, "cluster")
    try:
        label = int(doc["labels"][scenario_id])
        centroid = doc["centroids"][label]
        return IDMParams(**{k: float(centroid[k]) for k in PARAM_NAMES})
    except KeyError as err:
        raise CosimError(f"the cluster file has no {err.args[0]!r} (scenario {scenario_id})", path) from None
    except (TypeError, ValueError, IndexError) as err:
        raise CosimError(f"not a cosim cluster file: {err}", path) from None
