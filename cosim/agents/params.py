"""IDM parameters and the sources that assign them to background agents.

A source maps (scenario, agent ids) to one :class:`IDMParams` per agent. Source names on the command line:

* ``default``: nuPlan's reactive-agent values (v0 = lane limit, s0 1.0 m, T 1.5 s, a 1.0 m/s^2, b 2.0 m/s^2);
* ``truth``: the ground truth a synthetic log keeps in ``metadata["truth"]["agents"]``;
* explicit values, ``v0=8,s0=2,T=1.2,a=1.5,b=2.5``: any subset, the rest from ``default``;
* ``file:PARAMS.json``: a ``cosim fit`` result at city, log or agent level (keys: the city, the scenario id, or
  ``scenario_id/agent_id``); in an agent-level file, agents without an entry (left out as unidentifiable:
  stationary, or never following anyone) get the median parameters of their log's fitted agents (of the whole
  file where the log has none): the log's typical driver, rather than nuPlan's defaults.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

from cosim.errors import CosimError
from cosim.scenario.model import Scenario

#: Plausible ranges; values outside are rejected as absurd rather than silently simulated.
LIMITS = {"v0": (0.5, 70.0), "s0": (0.0, 20.0), "T": (0.0, 10.0), "a": (0.05, 10.0), "b": (0.05, 15.0)}


@dataclass(frozen=True)
class IDMParams:
    """Intelligent Driver Model parameters. v0 None means "the lane's speed limit" (nuPlan's default)."""

    v0: float | None = None
    s0: float = 1.0
    T: float = 1.5
    a: float = 1.0
    b: float = 2.0

    def __post_init__(self) -> None:
        for name, (lo, hi) in LIMITS.items():
            value = getattr(self, name)
            if value is None and name == "v0":
                continue
            if not isinstance(value, int | float) or not math.isfinite(value) or not lo <= value <= hi:
                raise CosimError(f"IDM parameter {name}={value!r} is outside the plausible range [{lo}, {hi}]")

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(doc: dict) -> IDMParams:
        try:
            return IDMParams(**{k: (None if doc[k] is None else float(doc[k])) if k == "v0" else float(doc[k])
                                for k in ("v0", "s0", "T", "a", "b")})
        except (KeyError, TypeError, ValueError) as err:
            raise CosimError(f"bad IDM parameter record {doc!r}: {err}") from None


DEFAULT = IDMParams()


@dataclass(frozen=True)
class ParamSource:
    """A named way of choosing per-agent IDM parameters; build one with :func:`parse_source`."""

    name: str
    explicit: IDMParams | None = None
    fitted: tuple[str, tuple[tuple[str, IDMParams], ...]] | None = None  # (level, (key, params)...) of a fit file

    def params_for(self, scenario: Scenario, agent_ids) -> dict[str, IDMParams]:
        if self.name == "default":
            return {agent_id: DEFAULT for agent_id in agent_ids}
        if self.name == "explicit":
            return {agent_id: self.explicit for agent_id in agent_ids}
        if self.name == "file":
            level, entries = self.fitted
            table = dict(entries)
            if level == "agent":
                fallback = _median([p for k, p in entries if k.startswith(f"{scenario.id}/")]) or \
                    _median([p for _, p in entries]) or DEFAULT
                return {a: table.get(f"{scenario.id}/{a}", fallback) for a in agent_ids}
            key = scenario.city if level == "city" else scenario.id
            if key not in table:
                raise CosimError(f"the fit file has no {level} entry {key!r}", scenario.id)
            return {agent_id: table[key] for agent_id in agent_ids}
        truth = scenario.metadata.get("truth", {}).get("agents")
        if truth is None:
            raise CosimError("--params truth needs ground-truth parameters (synthetic logs only)", scenario.id)
        missing = [a for a in agent_ids if a not in truth]
        if missing:
            raise CosimError(f"no ground-truth parameters for agent {missing[0]!r}", scenario.id)
        return {agent_id: IDMParams.from_dict(truth[agent_id]) for agent_id in agent_ids}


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


def _median(params: list[IDMParams]) -> IDMParams | None:
    """Parameter-wise median (the typical driver) of fitted agents; None if there are none."""
    if not params:
        return None
    import numpy as np

    values = {name: float(np.median([getattr(p, name) for p in params])) for name in ("s0", "T", "a", "b")}
    v0s = [p.v0 for p in params if p.v0 is not None]
    return IDMParams(v0=float(np.median(v0s)) if v0s else None, **values)


def parse_source(text: str) -> ParamSource:
    """``default`` | ``truth`` | ``k=v,...`` with k in v0, s0, T, a, b."""
    text = text.strip()
    if text in ("default", "truth"):
        return ParamSource(text)
    if text.startswith("file:"):
        return _from_file(text[len("file:"):])
    if "=" not in text:
        raise CosimError(f"unknown parameter source {text!r} (expected default, truth or v0=..,s0=..,T=..,a=..,b=..)")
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
    return ParamSource("explicit", replace(DEFAULT, **values))


def _from_file(path_text: str) -> ParamSource:
    import json
    from pathlib import Path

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
    entries = tuple(sorted((str(k), IDMParams.from_dict(v)) for k, v in params.items()))
    return ParamSource("file", fitted=(level, entries))
