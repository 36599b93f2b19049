"""BehaviorNet's input: one scene at one anchor time, in the ego's frame (x ahead, y to the left).

A sample holds every actor present at the anchor within ``radius`` of the ego (the ego first), each with its last
``history_steps`` positions as displacements (dx, dy, mask; with ``leaders`` also its leader's inverse gap and
closing speed per step) plus box size and type, and the lane nodes within the radius (graph.py) with their edges
and meta, the traffic lights of that step included. Anchors fall every
``anchor_every_s`` seconds once 2 s of past lie before them: from the first step where the scenario has a logged
``History``, else from t = 2 s (the log's first 2 s are history only).

``build_sample`` works on plain arrays so a planner can build a sample from its observation; ``scenario_samples``
slices a scenario into anchors; ``load_samples`` caches them per scenario folder, keyed by the folder's content and
the settings.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from numba import njit

from cosim.core.scenario import TL_GREEN, TL_RED, TL_YELLOW, Scenario
from cosim.errors import CosimError
from cosim.learning.graph import STATIC_META, LaneNodes, crop, scene_nodes

#: Actor types in the one-hot of a sample (the ego is its own type).
ACTOR_TYPES = ("ego", "vehicle", "pedestrian", "bicycle", "static")
#: Node meta columns: the static ones, then the signal state of the node's lane at the anchor (all 0: none/unknown).
NODE_META = (*STATIC_META, "tl_red", "tl_yellow", "tl_green")
_TL_COLUMN = {TL_RED: 0, TL_YELLOW: 1, TL_GREEN: 2}
SAMPLE_FORMAT = 1  # bump when the content of a sample changes: old caches are then ignored


@dataclass(frozen=True)
class SampleSettings:
    radius_m: float = 100.0
    history_steps: int = 20
    anchor_every_s: float = 1.0
    node_spacing_m: float = 2.0
    leaders: bool = False  # three more history channels per step: each actor's leader (see leader_channels)

    def key(self) -> dict:
        """The settings as the cache and the data hash read them: a field at its default that earlier samples did
        not have is left out, so their keys (and the shipped checkpoints' data hashes) stay what they were."""
        return {k: v for k, v in asdict(self).items() if not (k == "leaders" and not v)}


@dataclass(frozen=True)
class Sample:
    """One scene at one anchor (A actors, the ego at index 0; N lane nodes; E edges), ego frame, float32.

    actor_hist: (A, H, 3) displacement of the box centre since the previous step (dx, dy) and its mask (1 where
    both steps are valid), oldest first, the anchor last; (A, H, 6) with ``leaders``: then the leader channels of
    :func:`leader_channels`. actor_ctr: (A, 2) position at the anchor.
    actor_attr: (A, 2 + len(ACTOR_TYPES)) length, width (m) and the type one-hot.
    lane_ctr, lane_vec: (N, 2) node midpoints and segment vectors; lane_meta: (N, len(NODE_META)).
    lane_edges: (E, 3) int32 destination, source, relation (graph.RELATIONS).
    """

    scenario_id: str
    city: str
    time: float
    actor_ids: tuple[str, ...]
    actor_hist: np.ndarray
    actor_ctr: np.ndarray
    actor_attr: np.ndarray
    lane_ctr: np.ndarray
    lane_vec: np.ndarray
    lane_meta: np.ndarray
    lane_edges: np.ndarray

    def detached(self) -> Sample:
        """This sample with arrays of its own: a cached folder's samples are views into one array per field, so a
        sample kept alone would keep every anchor of its folder in memory."""
        return replace(self, **{name: getattr(self, name).copy() for name in _ARRAY_FIELDS})


_ARRAY_FIELDS = ("actor_hist", "actor_ctr", "actor_attr", "lane_ctr", "lane_vec", "lane_meta", "lane_edges")


def build_sample(nodes: LaneNodes, settings: SampleSettings, ids: tuple[str, ...], types: tuple[str, ...],
                 size: np.ndarray, x: np.ndarray, y: np.ndarray, valid: np.ndarray, ego_yaw: float,
                 tl_states: dict[str, int] | None = None, scenario_id: str = "", city: str = "",
                 time: float = 0.0, yaw: np.ndarray | None = None) -> Sample:
    """A sample from the last H positions of every actor, the ego first.

    ids, types (A,), the ego's type "ego"; size (A, 2) length, width; x, y, valid (A, H) box centres, oldest first,
    the anchor last (the ego must be valid there); ego_yaw: the ego's heading at the anchor (rad); tl_states: lane
    id -> TL_* code at the anchor; yaw (A, H): every actor's heading (rad), which the leader channels need. Actors
    absent at the anchor or beyond the radius are left out.
    """
    if not valid[0, -1]:
        raise CosimError("the ego is not valid at the anchor of a sample", scenario_id or None)
    origin = np.array([x[0, -1], y[0, -1]])
    c, s = np.cos(ego_yaw), np.sin(ego_yaw)
    rotation = np.array([[c, -s], [s, c]])  # row vectors times this: world -> ego frame

    def to_ego(points: np.ndarray) -> np.ndarray:
        return (points - origin) @ rotation

    now = np.stack([x[:, -1], y[:, -1]], axis=1)
    near = valid[:, -1] & (((now - origin) ** 2).sum(axis=1) <= settings.radius_m ** 2)
    near[0] = True
    keep = np.flatnonzero(near)
    pos = np.stack([x[keep], y[keep]], axis=2) @ rotation  # (A, H, 2); a rotation, so displacements need no origin
    ok = valid[keep]
    hist = np.zeros((len(keep), x.shape[1], 3), dtype=np.float32)
    step_ok = ok[:, 1:] & ok[:, :-1]
    hist[:, 1:, :2] = np.where(step_ok[..., None], np.diff(pos, axis=1), 0.0)
    hist[:, 1:, 2] = step_ok
    if settings.leaders:
        if yaw is None:
            raise CosimError("samples with leader channels need the actors' headings", scenario_id or None)
        hist = np.concatenate([hist, leader_channels(x[keep], y[keep], yaw[keep], ok, size[keep, 0])], axis=2)
    type_index = {t: i for i, t in enumerate(ACTOR_TYPES)}
    attr = np.zeros((len(keep), 2 + len(ACTOR_TYPES)), dtype=np.float32)
    attr[:, :2] = size[keep]
    attr[np.arange(len(keep)), 2 + np.array([type_index.get(types[i], 1) for i in keep], dtype=np.int64)] = 1.0
    node_index, edges = crop(nodes, origin, settings.radius_m)
    meta = np.zeros((len(node_index), len(NODE_META)), dtype=np.float32)
    meta[:, :len(STATIC_META)] = nodes.meta[node_index]
    if tl_states:
        lane_tl = np.full(len(nodes.lane_ids), -1)
        position = {lane_id: i for i, lane_id in enumerate(nodes.lane_ids)}
        for lane_id, state in tl_states.items():
            if state in _TL_COLUMN and lane_id in position:
                lane_tl[position[lane_id]] = _TL_COLUMN[state]
        node_tl = lane_tl[nodes.lane[node_index]] if len(nodes.lane_ids) else np.zeros(0, np.int64)
        lit = np.flatnonzero(node_tl >= 0)
        meta[lit, len(STATIC_META) + node_tl[lit]] = 1.0
    return Sample(scenario_id, city, float(time), tuple(ids[i] for i in keep), hist,
                  to_ego(now[keep]).astype(np.float32), attr, to_ego(nodes.ctr[node_index]).astype(np.float32),
                  (nodes.vec[node_index] @ rotation).astype(np.float32), meta, edges.astype(np.int32))


#: A leader is the nearest actor ahead whose centre lies within this of the follower's heading line.
LEADER_HALF_WIDTH_M = 1.8
LEADER_RANGE_M = 80.0


def leader_channels(x: np.ndarray, y: np.ndarray, yaw: np.ndarray, valid: np.ndarray,
                    length: np.ndarray) -> np.ndarray:
    """(A, H, 3) float32 per actor and step: 1 / gap to its leader (bumper to bumper, floored at 1 m), the closing
    displacement since the previous step (its own minus the leader's, along its heading, m per step) and 1 where it
    has a leader; zeros where it has none. x, y, yaw, valid (A, H); length (A,).

    What IDM reads (gap and closing speed), which each actor's own displacements only imply through the A2A fusion
    of the anchor's positions. The leader of an actor at a step is the nearest valid actor ahead (within
    LEADER_RANGE_M) whose centre lies within LEADER_HALF_WIDTH_M of its heading line, heading the same way (within
    60 degrees). Leaders are the sample's own actors (present at the anchor, within its radius), so a planner's
    observation gives the log's sample."""
    def by_step(a: np.ndarray, dtype) -> np.ndarray:  # (H, A): a step's actors side by side for the inner loop
        return np.ascontiguousarray(a.T, dtype=dtype)

    return _leaders(by_step(x, np.float64), by_step(y, np.float64), by_step(yaw, np.float64),
                    by_step(valid, np.bool_), length.astype(np.float64), LEADER_HALF_WIDTH_M, LEADER_RANGE_M)


@njit(cache=True)
def _leaders(x, y, yaw, valid, length, half_width, reach):
    """:func:`leader_channels` on (H, A) arrays, one follower and step at a time (the lowest index among equally
    near leaders)."""
    h_count, a_count = x.shape
    out = np.zeros((a_count, h_count, 3), dtype=np.float32)
    for t in range(h_count):
        for i in range(a_count):
            if not valid[t, i]:
                continue
            ux, uy = math.cos(yaw[t, i]), math.sin(yaw[t, i])
            best, lead = np.inf, -1
            for j in range(a_count):
                dx, dy = x[t, j] - x[t, i], y[t, j] - y[t, i]
                lon = dx * ux + dy * uy
                if not 0.0 < lon < reach or abs(dy * ux - dx * uy) >= half_width or not valid[t, j] or j == i:
                    continue
                gap = lon - (length[i] + length[j]) / 2
                if gap < best and math.cos(yaw[t, j] - yaw[t, i]) > 0.5:
                    best, lead = gap, j
            if lead < 0:
                continue
            out[i, t, 0] = 1.0 / max(best, 1.0)
            out[i, t, 2] = 1.0
            if t > 0 and valid[t - 1, i] and valid[t - 1, lead]:
                own = (x[t, i] - x[t - 1, i]) * ux + (y[t, i] - y[t - 1, i]) * uy
                theirs = (x[t, lead] - x[t - 1, lead]) * ux + (y[t, lead] - y[t - 1, lead]) * uy
                out[i, t, 1] = own - theirs
    return out


def anchor_steps(scenario: Scenario, settings: SampleSettings) -> tuple[int, list[int]]:
    """(history steps prepended, anchor steps of the log): every anchor_every_s with 2 s of past before it."""
    past = scenario.history.num_steps if scenario.history is not None else 0
    every = max(1, round(settings.anchor_every_s / scenario.dt))
    need = settings.history_steps
    steps = [s for s in range(0, scenario.num_steps, every) if past + s >= need and scenario.ego.valid[0, s]]
    return past, steps


def scenario_samples(scenario: Scenario, settings: SampleSettings = SampleSettings(),
                     nodes: LaneNodes | None = None) -> list[Sample]:
    """Every anchor of a scenario with an ego (see the module docstring); a one-line error where there is none."""
    if not scenario.has_ego:
        raise CosimError(f"scenario {scenario.id} has no recorded ego: BehaviorNet samples are centred on the ego")
    past, steps = anchor_steps(scenario, settings)
    if not steps:
        raise CosimError(f"scenario {scenario.id} has no history: neither a logged History nor "
                         f"{settings.history_steps * scenario.dt:.1f} s of log before an anchor "
                         f"({scenario.num_steps} steps)")
    nodes = nodes if nodes is not None else scene_nodes(scenario.lane_graph, settings.node_spacing_m)
    ego, agents = scenario.ego, scenario.agents

    def joined(name: str, tracks, hist_tracks) -> np.ndarray:
        now = getattr(tracks, name)
        if not past:
            return now
        return np.concatenate([getattr(hist_tracks, name), now], axis=1)

    hist = scenario.history
    arrays = {name: np.concatenate([joined(name, ego, hist.ego if hist else None),
                                    joined(name, agents, hist.agents if hist else None)])
              for name in ("x", "y", "valid", *(("yaw",) if settings.leaders else ()))}
    ids = ("ego", *agents.ids)
    types = ("ego", *agents.types)
    size = np.concatenate([np.stack([ego.length, ego.width], axis=1), np.stack([agents.length, agents.width], axis=1)])
    lights = scenario.traffic_lights
    out = []
    for step in steps:
        end = past + step + 1
        window = slice(end - settings.history_steps, end)
        tl = ({lane: int(state) for lane, state in zip(lights.lane_ids, lights.states[step], strict=True)}
              if lights is not None else None)
        out.append(build_sample(nodes, settings, ids, types, size, arrays["x"][:, window], arrays["y"][:, window],
                                arrays["valid"][:, window], float(ego.yaw[0, step]), tl, scenario.id, scenario.city,
                                round(step * scenario.dt, 6),
                                np.nan_to_num(arrays["yaw"][:, window]) if settings.leaders else None))
    return out


# ------------------------------------------------------------------------------------------------ the cache
def _pack(samples: list[Sample]) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for name in _ARRAY_FIELDS:
        parts = [getattr(s, name) for s in samples]
        out[name] = np.concatenate(parts) if parts else np.zeros((0,))
        out[f"{name}_count"] = np.array([len(p) for p in parts], dtype=np.int64)
    out["actor_ids"] = np.array([i for s in samples for i in s.actor_ids], dtype=np.str_)
    out["time"] = np.array([s.time for s in samples])
    return out


def _unpack(arrays, scenario_id: str, city: str) -> list[Sample]:
    n = len(arrays["time"])
    split = {name: np.split(arrays[name], np.cumsum(arrays[f"{name}_count"])[:-1]) if n else []
             for name in _ARRAY_FIELDS}
    ids = np.split(arrays["actor_ids"], np.cumsum(arrays["actor_hist_count"])[:-1]) if n else []
    return [Sample(scenario_id, city, float(arrays["time"][k]), tuple(str(i) for i in ids[k]),
                   **{name: split[name][k] for name in _ARRAY_FIELDS}) for k in range(n)]


def cache_key(folder: Path, settings: SampleSettings) -> str:
    from cosim.fileio import content_hash

    text = json.dumps({"scenario": content_hash(folder), "settings": settings.key(), "format": SAMPLE_FORMAT})
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def load_samples(folder: str | Path, settings: SampleSettings = SampleSettings(),
                 cache: Path | None = None) -> list[Sample]:
    """A scenario folder's samples, from the cache where its content and the settings are unchanged."""
    from cosim.fileio import cache_root
    from cosim.scenario import load

    folder = Path(folder)
    path = (cache or cache_root() / "samples") / f"{cache_key(folder, settings)}.npz"
    if path.exists():
        try:
            with np.load(path, allow_pickle=False) as arrays:
                head = json.loads(str(arrays["head"]))
                return _unpack(arrays, head["scenario_id"], head["city"])
        except (OSError, ValueError, KeyError):
            path.unlink(missing_ok=True)  # a damaged cache entry is rebuilt
    scenario = load(folder)
    samples = scenario_samples(scenario, settings)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")  # workers may build the same entry
    np.savez(tmp, head=np.array(json.dumps({"scenario_id": scenario.id, "city": scenario.city})), **_pack(samples))
    tmp.replace(path)
    return samples

