"""Intelligent Driver Model parameters: the one record every parameter source, fit and vType shares."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from cosim.errors import CosimError

#: Column order wherever parameters are stored as arrays (fits, grids, rollouts).
PARAM_NAMES = ("v0", "s0", "T", "a", "b")
#: Plausible ranges; values outside are rejected as absurd rather than silently simulated.
LIMITS = {"v0": (0.5, 70.0), "s0": (0.0, 20.0), "T": (0.0, 10.0), "a": (0.05, 10.0), "b": (0.05, 15.0)}
#: SUMO's hardest braking (its vType ``emergencyDecel``, m/s^2) for every vehicle cosim puts into SUMO; IDM's b is
#: comfortable braking, not a limit. The vectorised IDM caps braking at the same value.
SUMO_EMERGENCY_DECEL = 9.0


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
                                for k in PARAM_NAMES})
        except (KeyError, TypeError, ValueError) as err:
            raise CosimError(f"bad IDM parameter record {doc!r}: {err}") from None


#: nuPlan's reactive-agent defaults (v0 = the lane limit, s0 1.0 m, T 1.5 s, a 1.0, b 2.0 m/s^2).
NUPLAN_DEFAULT = IDMParams()
