"""Motion-signal filtering and nuPlan's comfort bounds, shared by the comfort metric and PDM-Closed's scorer.

Both filter ego signals with Savitzky-Golay windows and test them against the same six bounds
(specs/nuplan_closed_loop.md section 1).
"""

from __future__ import annotations

import io
from functools import lru_cache
from importlib.metadata import version

import numpy as np

from cosim.fileio import atomic_write_bytes, cache_root

#: nuPlan's comfort bounds (m/s^2, m/s^3, rad/s, rad/s^2): a signal must stay strictly inside.
COMFORT_BOUNDS = {"lon_acceleration": (-4.05, 2.40), "lat_acceleration": (-4.89, 4.89), "jerk": (-8.37, 8.37),
                  "lon_jerk": (-4.13, 4.13), "yaw_rate": (-0.95, 0.95), "yaw_acceleration": (-1.93, 1.93)}


@lru_cache(maxsize=64)
def savgol_matrix(n: int, window: int, poly: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """(n, n) matrix M with M @ x == scipy.signal.savgol_filter(x, window, poly, deriv, delta, mode="interp") for
    length-n x.

    The filter is linear in x, so one application to the identity gives it; cached in memory because every scenario
    and every PDM call filters signals of the same few lengths, and on disk (``cache_root()/savgol``, keyed by the
    arguments and scipy's version) because importing scipy.signal alone took 1.0-1.5 s of every cosim process that
    scores a run.
    """
    path = cache_root() / "savgol" / f"scipy-{version('scipy')}" / f"{n}-{window}-{poly}-{deriv}-{delta!r}.npy"
    try:
        matrix = np.load(path, allow_pickle=False)
        if matrix.shape == (n, n) and matrix.dtype == np.float64:
            return matrix
    except (OSError, ValueError):
        pass
    from scipy.signal import savgol_filter

    matrix = savgol_filter(np.eye(n), window, poly, deriv=deriv, delta=delta, mode="interp", axis=0)
    buffer = io.BytesIO()
    np.save(buffer, matrix, allow_pickle=False)
    try:  # written whole or not at all (concurrent processes may write the same entry)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, buffer.getvalue())
    except OSError:
        pass  # a read-only cache only costs the import next time
    return matrix
