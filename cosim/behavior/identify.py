"""How well a log's motion identifies which of several known IDM profiles drove it: a reference for classifiers
of behaviour (BehaviorNet's city head) that says what the motion alone can tell apart, and what it cannot."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cosim.behavior.fit import log_cost
from cosim.behavior.idm import following_data


def motion_city_accuracy(scenarios: list, profiles: dict[str, np.ndarray], window_s: float = 2.0,
                         every_s: float = 1.0) -> dict:
    """How often the city whose IDM profile best explains a log's motion is the log's city: a classifier that knows
    every city's true profile (profiles: city -> (5,) v0, s0, T, a, b) and SUMO's car following, and picks the
    profile of least Eq. 1 rollout error of the log's identifiable agents. Per log (the whole log), per window
    (``window_s`` of motion every ``every_s``, the history BehaviorNet sees at each anchor; each window's agents start
    at their logged state) and per log from its windows (their errors summed); also among the right-hand cities only
    for right-hand logs (left-hand driving tells a city apart by itself). Where cities differ only in what steady
    following barely shows (a, b), even this classifier confuses them: a reference for a city head, not a bound in the
    strict sense (a log's own style and its agents' noise scatter around the profile)."""
    names = list(profiles)
    right = [i for i, c in enumerate(names) if not any(s.lefthand for s in scenarios if s.city == c)]
    out, counted = _least_error_accuracy(scenarios, profiles, lambda s: s.city, window_s, every_s)
    hits = [right[int(np.argmin(whole[right]))] == names.index(sc.city) for sc, whole in counted
            if not sc.lefthand and names.index(sc.city) in right]
    return {**out, "right_hand_log_accuracy": _mean(hits), "right_hand_logs": len(hits)}


def motion_label_accuracy(scenarios: list, profiles: dict[str, np.ndarray], label_of, window_s: float = 2.0,
                          every_s: float = 1.0) -> dict:
    """:func:`motion_city_accuracy` for any label a log's behaviour has one profile for: ``label_of(scenario)``
    (e.g. the driver-style world's true style, with each prototype's parameters as its profile). Per log, per
    ``window_s`` window and per log from its windows: how often the label of least Eq. 1 rollout error is the
    log's. Whether 2 s of history can tell the labels apart, for a classifier that knows their profiles."""
    return _least_error_accuracy(scenarios, profiles, label_of, window_s, every_s)[0]


def _least_error_accuracy(scenarios: list, profiles: dict[str, np.ndarray], label_of, window_s: float,
                          every_s: float) -> tuple[dict, list]:
    """The shared part of the two: the accuracies, and each counted log with its whole-log errors (P,)."""
    names = list(profiles)
    rows = np.array([profiles[c] for c in names], dtype=np.float64)
    whole_hit, window_hit, from_windows_hit, counted_logs, unidentified = [], [], [], [], 0
    for scenario in scenarios:
        data = following_data(scenario)
        moving = data.identifiable()
        label = label_of(scenario)
        if not moving.any() or label not in profiles:
            unidentified += 1
            continue
        truth = names.index(label)
        whole = log_cost(rows, data, mask=moving)
        width, every = round(window_s / data.dt), round(every_s / data.dt)
        windows = []
        counted = data.counted_steps()
        for w0 in range(0, data.s_log.shape[1] - width + 1, every):
            mask = np.zeros_like(counted)
            mask[:, w0:w0 + width] = counted[:, w0:w0 + width]
            if not mask[moving].any():
                continue
            part = replace(data, counted=mask, start=np.maximum(data.start, w0))
            windows.append(log_cost(rows, part, mask=moving))
        whole_hit.append(int(np.argmin(whole)) == truth)
        window_hit.extend(int(np.argmin(w)) == truth for w in windows)
        if windows:
            from_windows_hit.append(int(np.argmin(np.sum(windows, axis=0))) == truth)
        counted_logs.append((scenario, whole))
    return ({"log_accuracy": _mean(whole_hit), "window_accuracy": _mean(window_hit),
             "log_accuracy_from_windows": _mean(from_windows_hit), "logs": len(whole_hit), "windows": len(window_hit),
             "logs_without_identifiable_agents": unidentified}, counted_logs)


def _mean(hits: list[bool]) -> float | None:
    return round(float(np.mean(hits)), 4) if hits else None
