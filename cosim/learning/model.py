"""BehaviorNet: LaneGCN's encoder (ActorNet, MapNet, A2L -> L2L -> L2A -> A2A) with IDM-parameter heads.

Structure as in specs/lanegcn_behaviornet.md, in plain torch: every norm is GroupNorm(1, C), so one scene's output
does not depend on what else is in its batch; sums over edges and pairs use ``index_add_``. LaneConv evaluates its
14 relation matrices as one (H -> 14 H) product and gathers each edge's message from it, one op per block instead
of one per relation. Heads:

- ``city`` / ``log``: a scene-level softmax (the ego's feature, then the mean and max over the scene's actors);
- ``agent``: per actor, five numbers in (0, 1) mapped onto the fitting grid's range of each IDM parameter.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from cosim.learning.batch import Batch, Radii
from cosim.learning.graph import RELATIONS
from cosim.learning.samples import ACTOR_TYPES, NODE_META

HEADS = ("city", "log", "agent")


@dataclass(frozen=True)
class Architecture:
    """Sizes of a BehaviorNet. The compact default (about 0.34 M parameters: one LaneConv block each in MapNet and L2L,
    LaneGCN has four) is sized for CPU inference and CPU training."""

    head: str
    outputs: int  # classes of the city/log head; 5 for the agent head
    hidden: int = 64
    actor_channels: tuple[int, ...] = (32, 64)
    map_blocks: int = 1
    l2l_blocks: int = 1
    context_layers: int = 1
    history_steps: int = 20
    leaders: bool = False  # the samples' leader channels (samples.leader_channels) are inputs
    radii: Radii = field(default_factory=Radii)

    def to_dict(self) -> dict:
        return {**asdict(self), "actor_channels": list(self.actor_channels), "relations": list(RELATIONS),
                "node_meta": list(NODE_META), "actor_types": list(ACTOR_TYPES)}

    @staticmethod
    def from_dict(doc: dict) -> Architecture:
        names = set(Architecture.__dataclass_fields__)
        kwargs = {k: v for k, v in doc.items() if k in names}
        kwargs["actor_channels"] = tuple(kwargs["actor_channels"])
        kwargs["radii"] = Radii(**kwargs["radii"])
        return Architecture(**kwargs)


class GroupNorm1(nn.GroupNorm):
    """GroupNorm with one group. On (rows, C) features that is a layer norm over C with a per-channel affine, which
    torch computes several times faster than its generic group norm; (rows, C, T) take the generic path."""

    def __init__(self, channels: int) -> None:
        super().__init__(1, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 2:
            return nn.functional.layer_norm(x, (self.num_channels,), self.weight, self.bias, self.eps)
        return super().forward(x)


def _gn(channels: int) -> GroupNorm1:
    return GroupNorm1(channels)


class LinGN(nn.Sequential):
    """Linear (no bias) -> GroupNorm(1) -> ReLU (optional)."""

    def __init__(self, n_in: int, n_out: int, act: bool = True) -> None:
        super().__init__(nn.Linear(n_in, n_out, bias=False), _gn(n_out), *([nn.ReLU()] if act else []))


class ResLinear(nn.Module):
    def __init__(self, width: int) -> None:
        super().__init__()
        self.a, self.b = LinGN(width, width), LinGN(width, width, act=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(x + self.b(self.a(x)))


class Res1d(nn.Module):
    """LaneGCN's temporal residual block: two k=3 convolutions with GroupNorm, a 1x1 shortcut where shapes change."""

    def __init__(self, n_in: int, n_out: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv1d(n_in, n_out, 3, stride=stride, padding=1, bias=False)
        self.conv2 = nn.Conv1d(n_out, n_out, 3, padding=1, bias=False)
        self.norm1, self.norm2 = _gn(n_out), _gn(n_out)
        self.short = (nn.Sequential(nn.Conv1d(n_in, n_out, 1, stride=stride, bias=False), _gn(n_out))
                      if stride != 1 or n_in != n_out else nn.Identity())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = torch.relu(self.norm1(self.conv1(x)))
        return torch.relu(self.norm2(self.conv2(h)) + self.short(x))


class ActorNet(nn.Module):
    """1-D convolutional feature pyramid over an actor's history; the feature at the last (anchor) step."""

    def __init__(self, n_in: int, channels: tuple[int, ...], hidden: int) -> None:
        super().__init__()
        widths = (n_in, *channels)
        self.groups = nn.ModuleList(Res1d(widths[i], widths[i + 1], stride=1 if i == 0 else 2)
                                    for i in range(len(channels)))
        self.lateral = nn.ModuleList(nn.Sequential(nn.Conv1d(c, hidden, 3, padding=1, bias=False), _gn(hidden))
                                     for c in channels)
        self.out = Res1d(hidden, hidden)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        levels = []
        for group in self.groups:
            x = group(x)
            levels.append(x)
        out = self.lateral[-1](levels[-1])
        for i in range(len(levels) - 2, -1, -1):
            out = nn.functional.interpolate(out, size=levels[i].shape[-1], mode="linear", align_corners=False)
            out = out + self.lateral[i](levels[i])
        return self.out(out)[:, :, -1]


class LaneConv(nn.Module):
    """One residual LaneGCN block: self + sum over the 14 relations' edges of W_r x_source.

    The sum is one sparse product: Batch.lane_adjacency (ΣN, 14 ΣN) holds a 1 at (destination, source x 14 +
    relation) for every edge, and multiplies the (14 ΣN, H) stack of every node's 14 transformed features."""

    def __init__(self, hidden: int) -> None:
        super().__init__()
        self.hidden = hidden
        self.self_w = nn.Linear(hidden, hidden, bias=False)
        self.rel_w = nn.Linear(hidden, hidden * len(RELATIONS), bias=False)
        self.norm = _gn(hidden)
        self.out = LinGN(hidden, hidden, act=False)

    def forward(self, x: torch.Tensor, adjacency: torch.Tensor) -> torch.Tensor:
        h = self.self_w(x) + torch.sparse.mm(adjacency, self.rel_w(x).view(-1, self.hidden))
        return torch.relu(x + self.out(torch.relu(self.norm(h))))


class Context(nn.Module):
    """LaneGCN's context aggregation ("attention" in its code: an ungated sum over pairs, then GroupNorm).

    The message's first layer, a linear map of [offset feature; query; source], is applied as three maps summed,
    the query's and the source's before gathering them along the pairs (one product per node, not per pair); the
    message's last linear map is applied after the sum over each target's pairs, W sum m = sum W m (per target, not
    per pair: a sixth of the products at 10,000 A2A pairs)."""

    def __init__(self, target: int, source: int) -> None:
        super().__init__()
        self.dist = nn.Sequential(nn.Linear(2, source), nn.ReLU(), LinGN(source, source))
        self.query = LinGN(target, source)
        self.message_dist = nn.Linear(source, target, bias=False)
        self.message_query = nn.Linear(source, target, bias=False)
        self.message_source = nn.Linear(source, target, bias=False)
        self.message_norm = _gn(target)
        self.message_out = nn.Linear(target, target, bias=False)
        self.self_w = nn.Linear(target, target, bias=False)
        self.norm = _gn(target)
        self.out = LinGN(target, target, act=False)

    def forward(self, x: torch.Tensor, x_ctr: torch.Tensor, y: torch.Tensor, y_ctr: torch.Tensor,
                pairs: torch.Tensor) -> torch.Tensor:
        t, s = pairs[:, 0], pairs[:, 1]
        offset = x_ctr.index_select(0, t) - y_ctr.index_select(0, s)
        m = (self.message_dist(self.dist(offset)) + self.message_query(self.query(x)).index_select(0, t)
             + self.message_source(y).index_select(0, s))
        m = torch.relu(self.message_norm(m))
        h = self.self_w(x) + self.message_out(m.new_zeros(len(x), m.shape[1]).index_add_(0, t, m))
        return torch.relu(x + self.out(torch.relu(self.norm(h))))


class BehaviorNet(nn.Module):
    def __init__(self, arch: Architecture) -> None:
        super().__init__()
        if arch.head not in HEADS:
            raise ValueError(f"unknown head {arch.head!r}")
        h = arch.hidden
        self.arch = arch
        self.actor_net = ActorNet(3 + 3 * arch.leaders + 2 + len(ACTOR_TYPES), arch.actor_channels, h)
        self.lane_ctr = nn.Sequential(nn.Linear(2, h), nn.ReLU(), LinGN(h, h, act=False))
        self.lane_vec = nn.Sequential(nn.Linear(2, h), nn.ReLU(), LinGN(h, h, act=False))
        self.map_net = nn.ModuleList(LaneConv(h) for _ in range(arch.map_blocks))
        self.lane_meta = LinGN(h + len(NODE_META), h)
        self.a2l = nn.ModuleList(Context(h, h) for _ in range(arch.context_layers))
        self.l2l = nn.ModuleList(LaneConv(h) for _ in range(arch.l2l_blocks))
        self.l2a = nn.ModuleList(Context(h, h) for _ in range(arch.context_layers))
        self.a2a = nn.ModuleList(Context(h, h) for _ in range(arch.context_layers))
        if arch.head == "agent":
            self.head = nn.Sequential(ResLinear(h), nn.Linear(h, arch.outputs))
        else:
            self.head = nn.Sequential(LinGN(3 * h, h), ResLinear(h), nn.Linear(h, arch.outputs))

    def encode(self, batch: Batch) -> torch.Tensor:
        """(ΣA, H) fused actor features."""
        actors = self.actor_net(batch.actor_in)
        lanes = torch.relu(self.lane_ctr(batch.lane_ctr) + self.lane_vec(batch.lane_vec))
        for block in self.map_net:
            lanes = block(lanes, batch.lane_adjacency)
        lanes = self.lane_meta(torch.cat([lanes, batch.lane_meta], dim=1))
        for block in self.a2l:
            lanes = block(lanes, batch.lane_ctr, actors, batch.actor_ctr, batch.a2l)
        for block in self.l2l:
            lanes = block(lanes, batch.lane_adjacency)
        for block in self.l2a:
            actors = block(actors, batch.actor_ctr, lanes, batch.lane_ctr, batch.l2a)
        for block in self.a2a:
            actors = block(actors, batch.actor_ctr, actors, batch.actor_ctr, batch.a2a)
        return actors

    def forward(self, batch: Batch) -> torch.Tensor:
        """Logits (B, classes) of the city/log head, or (ΣA, 5) values in (0, 1) of the agent head."""
        actors = self.encode(batch)
        if self.arch.head == "agent":
            return torch.sigmoid(self.head(actors))
        b, width = batch.size, actors.shape[1]
        index = batch.actor_batch
        count = actors.new_zeros(b).index_add(0, index, actors.new_ones(len(index)))
        mean = actors.new_zeros(b, width).index_add(0, index, actors) / count[:, None]
        peak = actors.new_zeros(b, width).scatter_reduce(
            0, index[:, None].expand(-1, width), actors, "amax", include_self=False)
        return self.head(torch.cat([actors[batch.ego_index], mean, peak], dim=1))
