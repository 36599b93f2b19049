"""Which lanes the ego (and each of its corners) is on at every sample, as nuPlan's route extractor decides it.

Route entries are tuples of lane indices of a :class:`~cosim.geometry.map.MetricMap` (empty: off the lane graph).
"""

from __future__ import annotations

import numpy as np
import shapely

from cosim.geometry.map import MetricMap

Entry = tuple[int, ...]


def _with_candidates(m: MetricMap, hits: frozenset[int], candidates: Entry) -> Entry:
    """Candidates containing the point; with a single candidate, else its outgoing lanes containing it."""
    found = tuple(c for c in candidates if c in hits)
    if not found and len(candidates) == 1:
        found = tuple(o for o in m.lanes[candidates[0]].outgoing if o in hits)
    return found


def get_route(m: MetricMap, xy: np.ndarray, yaw: np.ndarray | None = None) -> list[Entry]:
    """Per point of a (K, 2) path: the lane, or the connectors, holding it (nuPlan's ``get_route``); yaw (K,): the
    headings along the path, which decide between overlapping lanes (MetricMap.containing)."""
    hits = m.hits(xy)
    fresh = m.containing(xy, hits, yaw)
    in_intersection = m.in_intersection(xy)
    route: list[Entry] = []
    current: Entry = ()
    for k in range(len(xy)):
        if current:
            current = _with_candidates(m, hits[k], current)
        if not current:
            current = fresh[k]
            prev = route[-1] if route else ()
            if k > 1 and prev and m.lanes[prev[0]].is_connector and (
                    (current and m.lanes[current[0]].is_connector) or (not current and in_intersection[k])):
                point = shapely.points(xy[k])
                near = tuple(c for c in prev if m.lanes[c].polygon.distance(point) < 5.0)
                if near:
                    current = near
        route.append(current)
    return _remove_extra_connectors(m, route)


def _remove_extra_connectors(m: MetricMap, route: list[Entry]) -> list[Entry]:
    """Walk backwards and cut multi-connector entries down to what the following entry is consistent with."""
    rev = route[::-1]
    for i in range(1, len(rev)):
        cur = rev[i]
        if len(cur) <= 1:
            continue
        nxt = rev[i - 1]
        if len(cur) > len(nxt) and all(o in cur for o in nxt):
            rev[i] = nxt
        if len(cur) <= 1:
            continue
        if nxt and not m.lanes[nxt[0]].is_connector:
            incoming = set(m.lanes[nxt[0]].incoming)
            keep = tuple(o for o in cur if o in incoming)
            if keep:
                rev[i] = keep
    return rev[::-1]


def get_route_simplified(route: list[Entry]) -> list[Entry]:
    """Route entries with consecutive repeats (sharing any lane with the previous kept entry) dropped."""
    start = next((k for k, entry in enumerate(route) if entry), None)
    if start is None:
        return []
    out = [route[start]]
    for entry in route[start + 1:]:
        if entry and not set(entry) & set(out[-1]):
            out.append(entry)
    return out


def corners_route(m: MetricMap, corners: np.ndarray, yaw: np.ndarray | None = None
                  ) -> list[tuple[Entry, Entry, Entry, Entry]]:
    """Per sample, the route entry of each corner FL, RL, RR, FR of (K, 4, 2) corner positions; yaw (K,): the
    box's heading per sample."""
    flat = corners.reshape(-1, 2)
    hits = m.hits(flat)
    fresh = m.containing(flat, hits, None if yaw is None else np.repeat(yaw, 4))
    out = []
    candidates: list[int] = []
    for k in range(len(corners)):
        entries = []
        next_candidates: list[int] = []
        for c in range(4):
            entry: Entry = ()
            if candidates:
                entry = _with_candidates(m, hits[4 * k + c], tuple(candidates))
            if not entry:
                entry = fresh[4 * k + c]
                if k == 1:  # nuPlan's quirk: the candidate set grows within the second sample only
                    candidates += [o for o in entry if o not in candidates]
            next_candidates += [o for o in entry if o not in next_candidates]
            entries.append(entry)
        out.append(tuple(entries))
        candidates = next_candidates
    return out


def common_or_connected(m: MetricMap, corners: tuple[Entry, Entry, Entry, Entry]) -> set[int] | None:
    """Lanes shared by (or connecting) all four corners; empty set when all are off the graph; None otherwise."""
    outside = [len(e) == 0 for e in corners]
    if all(outside):
        return set()
    if any(outside):
        return None
    ids = [set(e) for e in corners]
    common = set.intersection(*ids)
    if common:
        return common
    fl, rl, rr, fr = ids
    out_rr = rr | {o for lane in rr for o in m.lanes[lane].outgoing}
    out_rl = rl | {o for lane in rl for o in m.lanes[lane].outgoing}
    rear = (rl & out_rr) | (rr & out_rl)
    if not rear:
        return None
    in_fl = fl | {i for lane in fl for i in m.lanes[lane].incoming}
    in_fr = fr | {i for lane in fr for i in m.lanes[lane].incoming}
    connected = (in_fl & out_rr) & (in_fr & out_rl)
    return connected or None


def in_common_or_connected(m: MetricMap, corner_routes) -> np.ndarray:
    """(K,) True where all ego corners share or connect lanes (nuPlan's timestamps_in_common_or_connected...)."""
    out = np.zeros(len(corner_routes), dtype=bool)
    previous, value = None, None
    for k, entry in enumerate(corner_routes):
        if entry != previous:
            value = common_or_connected(m, entry)
        out[k] = bool(value)
        previous = entry
    return out
