"""How closely simulated agents follow their log: average and final displacement errors."""

from __future__ import annotations

import numpy as np

from cosim.core.scenario import Tracks


def realism(agents: Tracks, states: np.ndarray, present: np.ndarray, rows: np.ndarray) -> dict:
    """ADE and FDE (m) of simulated agents against their log, over steps where both exist; means over agents.

    states: (R, T, >=2) simulated box centres of the agents in ``rows`` of ``agents``; present: (R, T) bool.
    """
    log_xy = np.stack([agents.x[rows], agents.y[rows]], axis=-1)
    both = present & agents.valid[rows]
    err = np.linalg.norm(states[..., :2] - log_xy, axis=-1)
    has = both.any(axis=1)
    if not has.any():
        return {"ade_m": None, "fde_m": None, "n_agents": 0}
    ade = np.where(both, err, 0.0).sum(axis=1)[has] / both.sum(axis=1)[has]
    last = both.shape[1] - 1 - np.argmax(both[:, ::-1], axis=1)
    fde = err[np.arange(len(rows)), last][has]
    return {"ade_m": round(float(ade.mean()), 4), "fde_m": round(float(fde.mean()), 4), "n_agents": int(has.sum())}
