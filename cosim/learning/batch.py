"""Many samples as one graph, without torch-geometric (LaneGCN's batching, with a global index per node).

Every scene's actors and lane nodes are concatenated; edge and pair indices are offset by the running node counts
(always advanced, also for a scene without pairs: the bug of LaneGCN's original loop cannot happen). Fusion pairs
(actor -> lane within 7 m, lane -> actor within 6 m, actor -> actor within 100 m) depend only on positions, so they
are found here, per scene, and the network only gathers along them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from cosim.learning.graph import RELATIONS
from cosim.learning.samples import Sample


@dataclass(frozen=True)
class Radii:
    a2l: float = 7.0
    l2a: float = 6.0
    a2a: float = 100.0


@dataclass(frozen=True)
class Batch:
    """B scenes; ΣA actors and ΣN lane nodes in all.

    actor_in: (ΣA, C, H) float32 history channels (dx, dy, mask) then the actor attributes repeated over time.
    actor_ctr: (ΣA, 2); actor_batch: (ΣA,) scene of each actor; ego_index: (B,) the row of each scene's ego.
    lane_ctr, lane_vec: (ΣN, 2); lane_meta: (ΣN, M); lane_edges: (E, 3) int64 destination, source, relation.
    lane_adjacency: sparse CSR (ΣN, len(RELATIONS) ΣN), 1 at (destination, source x len(RELATIONS) + relation).
    a2l, l2a, a2a: (P, 2) int64 (target, source) pairs within the Radii, each index into its own node set.
    """

    actor_in: torch.Tensor
    actor_ctr: torch.Tensor
    actor_batch: torch.Tensor
    ego_index: torch.Tensor
    lane_ctr: torch.Tensor
    lane_vec: torch.Tensor
    lane_meta: torch.Tensor
    lane_adjacency: torch.Tensor
    a2l: torch.Tensor
    l2a: torch.Tensor
    a2a: torch.Tensor

    @property
    def size(self) -> int:
        return len(self.ego_index)

    def to(self, device) -> Batch:
        return Batch(**{name: getattr(self, name).to(device) for name in self.__dataclass_fields__})


def _squared_distances(targets: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """(T, S) squared distances. Swapping the two sets gives the transpose bit for bit (x - y = -(y - x) exactly)."""
    dx = targets[:, None, 0] - sources[None, :, 0]
    dy = targets[:, None, 1] - sources[None, :, 1]
    return dx * dx + dy * dy


def _pairs(within: np.ndarray) -> np.ndarray:
    """(P, 2) int64 (target, source) indices of the True entries of a (T, S) mask, in row-major order: argwhere's,
    from the flat indices (argwhere's own 2-D path is ten times slower)."""
    if not within.size:
        return np.zeros((0, 2), dtype=np.int64)
    flat = np.flatnonzero(within)
    return np.stack(np.divmod(flat, within.shape[1]), axis=1).astype(np.int64)


def adjacency(edges: np.ndarray, nodes: int) -> torch.Tensor:
    """The sparse CSR (nodes, R x nodes) matrix of LaneConv's sum over edges (an edge listed twice counts once)."""
    import warnings

    width = nodes * len(RELATIONS)
    key = np.sort(edges[:, 0] * width + edges[:, 1] * len(RELATIONS) + edges[:, 2])
    key = key[np.concatenate([[True], key[1:] != key[:-1]])] if len(key) else key
    rows = np.bincount(key // width, minlength=nodes) if nodes else np.zeros(0, np.int64)
    crow = np.concatenate([[0], np.cumsum(rows)]).astype(np.int64)
    with warnings.catch_warnings():  # "sparse CSR support is in beta": the CSR product used here is long stable
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(torch.from_numpy(crow), torch.from_numpy(key % width),
                                       torch.ones(len(key)), (nodes, width))


def collate(samples: Sequence[Sample], radii: Radii = Radii()) -> Batch:
    """One Batch of ``samples`` (see the module docstring)."""
    actor_in, actor_ctr, actor_batch, ego, lane_ctr, lane_vec, lane_meta, edges = [], [], [], [], [], [], [], []
    a2l, l2a, a2a = [], [], []
    actors = nodes = 0
    for b, s in enumerate(samples):
        a, n = len(s.actor_ctr), len(s.lane_ctr)
        hist = np.transpose(s.actor_hist, (0, 2, 1))  # (A, 3, H)
        attr = np.repeat(s.actor_attr[:, :, None], hist.shape[2], axis=2)
        actor_in.append(np.concatenate([hist, attr], axis=1))
        actor_ctr.append(s.actor_ctr)
        actor_batch.append(np.full(a, b, dtype=np.int64))
        ego.append(actors)  # the ego is each sample's first actor
        lane_ctr.append(s.lane_ctr)
        lane_vec.append(s.lane_vec)
        lane_meta.append(s.lane_meta)
        e = s.lane_edges.astype(np.int64)
        edges.append(np.stack([e[:, 0] + nodes, e[:, 1] + nodes, e[:, 2]], axis=1))
        lane_actor = _squared_distances(s.lane_ctr, s.actor_ctr)  # (N, A), once for both directions
        a2l.append(_pairs(lane_actor <= radii.a2l * radii.a2l) + np.array([nodes, actors]))
        l2a.append(_pairs((lane_actor <= radii.l2a * radii.l2a).T) + np.array([actors, nodes]))
        a2a.append(_pairs(_squared_distances(s.actor_ctr, s.actor_ctr) <= radii.a2a * radii.a2a) + actors)
        actors += a
        nodes += n

    def cat(parts, dtype, width) -> torch.Tensor:
        parts = [p for p in parts if len(p)]
        if not parts:
            return torch.zeros((0, *width), dtype=dtype)
        return torch.from_numpy(np.ascontiguousarray(np.concatenate(parts))).to(dtype)

    channels = samples[0].actor_hist.shape[2] + samples[0].actor_attr.shape[1] if samples else 0
    history = samples[0].actor_hist.shape[1] if samples else 0
    meta = samples[0].lane_meta.shape[1] if samples else 0
    lane_edges = np.concatenate(edges) if edges else np.zeros((0, 3), np.int64)
    return Batch(
        actor_in=cat(actor_in, torch.float32, (channels, history)),
        actor_ctr=cat(actor_ctr, torch.float32, (2,)),
        actor_batch=cat(actor_batch, torch.int64, ()),
        ego_index=torch.tensor(ego, dtype=torch.int64),
        lane_ctr=cat(lane_ctr, torch.float32, (2,)),
        lane_vec=cat(lane_vec, torch.float32, (2,)),
        lane_meta=cat(lane_meta, torch.float32, (meta,)),
        lane_adjacency=adjacency(lane_edges, nodes),
        a2l=cat(a2l, torch.int64, (2,)),
        l2a=cat(l2a, torch.int64, (2,)),
        a2a=cat(a2a, torch.int64, (2,)),
    )
