"""Motion-signal filtering and nuPlan's comfort bounds, shared by the comfort metric and PDM-Closed's scorer.

Both filter ego signals with Savitzky-Golay windows and test them against the same six bounds
(specs/nuplan_closed_loop.md section 1).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.signal import savgol_filter

#: nuPlan's comfort bounds (m/s^2, m/s^3, rad/s, rad/s^2): a signal must stay strictly inside.
COMFORT_BOUNDS = {"lon_acceleration": (-4.05, 2.40), "lat_acceleration": (-4.89, 4.89), "jerk": (-8.37, 8.37),
                  "lon_jerk": (-4.13, 4.13), "yaw_rate": (-0.95, 0.95), "yaw_acceleration": (-1.93, 1.93)}


@lru_cache(maxsize=64)
def savgol_matrix(n: int, window: int, poly: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """(n, n) matrix M with M @ x == savgol_filter(x, window, poly, deriv, delta, mode="interp") for length-n x.

    The filter is linear in x, so one application to the identity gives it; cached because every scenario and every
    PDM call filters signals of the same few lengths.
    """
    return savgol_filter(np.eye(n), window, poly, deriv=deriv, delta=delta, mode="interp", axis=0)
