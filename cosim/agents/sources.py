"""Parameter sources: which IDM parameters each SUMO-driven background agent gets.

Every source implements :class:`ParamSource`: ``params_for(scenario, agent_ids, time)`` returns one
:class:`~cosim.core.IDMParams` per agent id. Sources are named on the command line (``--params``) and resolved by
:func:`parse_source` through one registry, :data:`SOURCES`:

* ``default``: nuPlan's reactive-agent values (v0 = lane limit, s0 1.0 m, T 1.5 s, a 1.0 m/s^2, b 2.0 m/s^2);
* ``truth``: the ground truth a synthetic log keeps in ``metadata["truth"]["agents"]``;
* explicit values, ``v0=8,s0=2,T=1.2,a=1.5,b=2.5``: any subset, the rest from ``default``;
* ``file:PARAMS.json``: a ``cosim fit`` result at city, log or agent level (keys: the city, the scenario id, or
  ``scenario_id/agent_id``); in an agent-level file, agents without an entry (left out as unidentifiable:
  stationary, or never following anyone) get the median parameters of their log's fitted agents (of the whole
  file where the log has none): the log's typical driver, rather than nuPlan's defaults. A city or log entry that
  has no fit (no identifiable agent, ``"fitted": false``) falls back to ``default``, and the run's record says so
  (``warnings``), as it does for an entry the fit marked unreliable.

* ``model:MODEL_DIR`` or ``model:shipped:HEAD``: BehaviorNet's prediction (``cosim/learning/source.py``).

A new kind of source is a class with ``params_for`` and a factory
taking the text after ``NAME:``; :func:`register_source` adds it under its name, as ``"module:attribute"`` so that
worker processes (which import cosim afresh) resolve it too. ``time`` is the scenario time (s) the parameters are
asked for; the closed loop asks once, at 0, when SUMO's vTypes are written.
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from cosim.core.params import LIMITS, NUPLAN_DEFAULT, PARAM_NAMES, IDMParams
from cosim.core.scenario import Scenario
from cosim.errors import CosimError


class ParamSource(Protocol):
    """Maps (scenario, agent ids, time) to IDM parameters per agent id; ``notes`` says what a run's record should
    warn about (a fallback taken, an unreliable fit), empty where there is nothing to say; ``input_files`` names the
    files the parameters come from (a sweep keys its jobs on their content)."""

    def params_for(self, scenario: Scenario, agent_ids: Sequence[str], time: float = 0.0
                   ) -> dict[str, IDMParams]: ...

    def notes(self, scenario: Scenario) -> tuple[str, ...]: ...

    def input_files(self) -> tuple[Path, ...]: ...


class _Plain:
    """A source that reads no file and has nothing to warn about."""

    def notes(self, scenario: Scenario) -> tuple[str, ...]:
        return ()

    def input_files(self) -> tuple[Path, ...]:
        return ()


@dataclass(frozen=True)
class DefaultSource(_Plain):
    """nuPlan's defaults for everyone."""

    def params_for(self, scenario: Scenario, agent_ids: Sequence[str], time: float = 0.0) -> dict[str, IDMParams]:
        return dict.fromkeys(agent_ids, NUPLAN_DEFAULT)


@dataclass(frozen=True)
class ExplicitSource(_Plain):
    """The same given parameters for everyone (sweeps, hand-set experiments)."""

    params: IDMParams

    def params_for(self, scenario: Scenario, agent_ids: Sequence[str], time: float = 0.0) -> dict[str, IDMParams]:
        return dict.fromkeys(agent_ids, self.params)

    @staticmethod
    def parse(text: str) -> ExplicitSource:
        """``k=v,...`` with k in v0, s0, T, a, b; the others from nuPlan's defaults."""
        values: dict[str, float] = {}
        for item in text.split(","):
            key, _, raw = item.partition("=")
            key = key.strip()
            if key not in LIMITS:
                raise CosimError(f"unknown IDM parameter {key!r} in {text!r} (expected v0, s0, T, a, b)")
            try:
                values[key] = float(raw)
            except ValueError:
                raise CosimError(f"IDM parameter {key} is not a number: {raw!r}") from None
        return ExplicitSource(replace(NUPLAN_DEFAULT, **values))


@dataclass(frozen=True)
class TruthSource(_Plain):
    """The parameters a synthetic log was generated with (its ``metadata["truth"]["agents"]``)."""

    def params_for(self, scenario: Scenario, agent_ids: Sequence[str], time: float = 0.0) -> dict[str, IDMParams]:
        truth = scenario.metadata.get("truth", {}).get("agents")
        if truth is None:
            raise CosimError("--params truth needs ground-truth parameters (synthetic logs only)", scenario.id)
        missing = [a for a in agent_ids if a not in truth]
        if missing:
            raise CosimError(f"no ground-truth parameters for agent {missing[0]!r}", scenario.id)
        return {agent_id: IDMParams.from_dict(truth[agent_id]) for agent_id in agent_ids}


@dataclass(frozen=True)
class FitFileSource:
    """A ``cosim fit`` result: one entry per city, per log, or per agent (``scenario_id/agent_id``).

    entries: (key, parameters or None where the fit has none, whether the fit marked it reliable).
    """

    level: str
    entries: tuple[tuple[str, IDMParams | None, bool], ...]
    path: str = ""

    def params_for(self, scenario: Scenario, agent_ids: Sequence[str], time: float = 0.0) -> dict[str, IDMParams]:
        table = {key: params for key, params, _ in self.entries if params is not None}
        if self.level == "agent":
            fallback = _median([p for k, p in table.items() if k.startswith(f"{scenario.id}/")]) or \
                _median(list(table.values())) or NUPLAN_DEFAULT
            return {a: table.get(f"{scenario.id}/{a}", fallback) for a in agent_ids}
        key = self._key(scenario)
        return dict.fromkeys(agent_ids, table.get(key, NUPLAN_DEFAULT))

    def _key(self, scenario: Scenario) -> str:
        key = scenario.city if self.level == "city" else scenario.id
        if key not in {k for k, _, _ in self.entries}:
            raise CosimError(f"the fit file has no {self.level} entry {key!r}", scenario.id)
        return key

    def notes(self, scenario: Scenario) -> tuple[str, ...]:
        if self.level == "agent":
            return ()
        key = self._key(scenario)
        params, reliable = next((p, r) for k, p, r in self.entries if k == key)
        if params is None:
            return (f"{self.path}: the {self.level} entry {key!r} has no fit (no identifiable agent): nuPlan's "
                    "default parameters used",)
        return () if reliable else (f"{self.path}: the {self.level} entry {key!r} is marked unreliable",)

    def input_files(self) -> tuple[Path, ...]:
        return (Path(self.path),)

    @staticmethod
    def read(path_text: str) -> FitFileSource:
        path = Path(path_text)
        try:
            doc = json.loads(path.read_text())
            level, params = doc["level"], doc["params"]
        except FileNotFoundError:
            raise CosimError("no such parameter file", path) from None
        except (OSError, json.JSONDecodeError, KeyError, TypeError) as err:
            raise CosimError(f"not a cosim fit file: {err}", path) from None
        if level not in ("agent", "log", "city"):
            raise CosimError(f"unknown fit level {level!r}", path)
        try:
            entries = tuple(sorted((str(k), IDMParams.from_dict(v) if v.get("fitted", True) else None,
                                    bool(v.get("reliable", True))) for k, v in params.items()))
        except (AttributeError, CosimError) as err:
            raise CosimError(f"not a cosim fit file: {err}", path) from None
        return FitFileSource(level, entries, str(path))


def _median(params: list[IDMParams]) -> IDMParams | None:
    """Parameter-wise median (the typical driver) of fitted agents; None if there are none."""
    if not params:
        return None
    values = {name: float(np.median([getattr(p, name) for p in params])) for name in PARAM_NAMES[1:]}
    v0s = [p.v0 for p in params if p.v0 is not None]
    return IDMParams(v0=float(np.median(v0s)) if v0s else None, **values)


def _default(_: str) -> ParamSource:
    return DefaultSource()


def _truth(_: str) -> ParamSource:
    return TruthSource()


#: Source name -> factory of the text after ``NAME:`` (empty for bare names), as "module:attribute".
SOURCES: dict[str, str] = {
    "default": "cosim.agents.sources:_default",
    "truth": "cosim.agents.sources:_truth",
    "file": "cosim.agents.sources:FitFileSource.read",
    "model": "cosim.learning.source:ModelSource.read",  # BehaviorNet (a plug-in: agents never imports learning)
}
#: Names written bare (no ``:ARGUMENT``).
BARE = ("default", "truth")


def register_source(name: str, factory: str) -> None:
    """Make ``--params NAME:ARGUMENT`` resolve through ``factory`` ("module:attribute", taking ARGUMENT)."""
    if not name.isidentifier() or ":" not in factory:
        raise CosimError(f"bad source registration {name!r} -> {factory!r} (expected a name and 'module:attribute')")
    SOURCES[name] = factory


def _resolve(spec: str) -> Callable[[str], ParamSource]:
    module, _, attribute = spec.partition(":")
    target = importlib.import_module(module)
    for part in attribute.split("."):
        target = getattr(target, part)
    return target


def parse_source(text: str) -> ParamSource:
    """The source a ``--params`` text names: a bare name, ``NAME:ARGUMENT``, or explicit ``k=v,...`` values."""
    text = text.strip()
    if text in BARE:
        return _resolve(SOURCES[text])("")
    name, colon, argument = text.partition(":")
    if colon and name in SOURCES and name not in BARE:
        return _resolve(SOURCES[name])(argument)
    if "=" not in text:
        known = ", ".join([*BARE, *(f"{n}:..." for n in SOURCES if n not in BARE)])
        raise CosimError(f"unknown parameter source {text!r} (expected {known} or v0=..,s0=..,T=..,a=..,b=..)")
    return ExplicitSource.parse(text)


OVERRIDE_MODES = ("absolute", "scale")


def apply_overrides(params: dict[str, IDMParams], overrides, mode: str = "absolute") -> dict[str, IDMParams]:
    """Per-agent parameters with sweep overrides: ``absolute`` sets the values, ``scale`` multiplies the source's."""
    if not overrides:
        return params
    if mode not in OVERRIDE_MODES:
        raise CosimError(f"unknown override mode {mode!r} (expected absolute or scale)")
    out = {}
    for agent_id, p in params.items():
        values = {}
        for name, value in overrides:
            if name not in LIMITS:
                raise CosimError(f"unknown IDM parameter {name!r} to override (expected v0, s0, T, a, b)")
            if mode == "scale":
                if getattr(p, name) is None:
                    raise CosimError("scaling v0 needs a source with explicit v0 (the default follows the lane "
                                     "limit)")
                value = getattr(p, name) * value
            values[name] = float(value)
        out[agent_id] = replace(p, **values)
    return out
