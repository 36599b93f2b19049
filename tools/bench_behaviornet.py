"""BehaviorNet latency: one scene of 20 / 50 / 100 agents with its lane graph, on one CPU core.

    python tools/bench_behaviornet.py [--calls 50] [--model shipped:log]

The scene is the shipped signalised intersection (scenarios/synthetic-cities/BOS/BOS-intersection-00: its lane
graph within 100 m of the ego is about 900 nodes) with N agents placed on random lane nodes within 60 m, each with a
2-s history along its lane. Figures, median and p95: the model's forward pass (batching included) and the sample
building (cropping the cached lane nodes, the actors' ego-frame histories). The baseline, measured in the same
process: one PDM-Closed planning call with 50 agents (tools/bench_planners.py's observations). Targets (issue 16):
the model at 100 agents at most 0.5x and sample building at most 1x that call. Also printed: the model's arithmetic
per call (the products and convolutions, torch's own FLOP counter) and the rate its median achieves, which says
whether a head is bound by its arithmetic or by the ops around it, and the training time of the shipped checkpoints
(from their model.json).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from bench_planners import latency  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

from cosim.learning.batch import collate  # noqa: E402
from cosim.learning.graph import scene_nodes  # noqa: E402
from cosim.learning.model import Architecture, BehaviorNet  # noqa: E402
from cosim.learning.predict import load_model, shipped_dir  # noqa: E402
from cosim.learning.samples import SampleSettings, build_sample  # noqa: E402
from cosim.planning.pdm import PDMClosedPlanner  # noqa: E402
from cosim.scenario import load  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenarios" / "synthetic-cities" / "BOS" / "BOS-intersection-00"


def scene_arrays(nodes, n_agents: int, rng: np.random.Generator, ego_xy: np.ndarray, ego_yaw: float):
    """Inputs of build_sample (ids, types, size, x, y, valid; then the headings): the ego at its logged anchor and
    n agents on lane nodes within 60 m."""
    near = np.flatnonzero(((nodes.ctr - ego_xy) ** 2).sum(axis=1) < 60.0 ** 2)
    at = rng.choice(near, n_agents, replace=len(near) < n_agents)
    heading = nodes.vec[at] / np.linalg.norm(nodes.vec[at], axis=1, keepdims=True)
    back = np.arange(19, -1, -1) * 0.8  # 8 m/s for 2 s, oldest first
    x = np.vstack([ego_xy[0] - np.cos(ego_yaw) * back, nodes.ctr[at, 0:1] - heading[:, 0:1] * back])
    y = np.vstack([ego_xy[1] - np.sin(ego_yaw) * back, nodes.ctr[at, 1:2] - heading[:, 1:2] * back])
    yaw = np.repeat(np.r_[ego_yaw, np.arctan2(heading[:, 1], heading[:, 0])][:, None], x.shape[1], axis=1)
    ids = ("ego", *(f"a{i}" for i in range(n_agents)))
    types = ("ego", *("vehicle",) * n_agents)
    return ids, types, np.tile([4.5, 1.9], (n_agents + 1, 1)), x, y, np.ones(x.shape, dtype=bool), yaw


def timed(fn, calls: int) -> tuple[float, float]:
    fn()
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times)), float(np.percentile(times, 95))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=50)
    parser.add_argument("--model", default=None, help="a model directory or shipped:HEAD (default: the compact "
                                                      "default architecture, log head, K = 16)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = load_model(args.model) if args.model else None
    net = model.net if model else BehaviorNet(Architecture("log", 16)).eval()
    scenario = load(SCENE)
    settings = model.settings if model else SampleSettings()
    started = time.perf_counter()
    nodes = scene_nodes(scenario.lane_graph, settings.node_spacing_m)
    graph_ms = (time.perf_counter() - started) * 1e3
    step = 50
    ego_xy = np.array([scenario.ego.x[0, step], scenario.ego.y[0, step]])
    ego_yaw = float(scenario.ego.yaw[0, step])
    pdm_med, pdm_p95 = latency(PDMClosedPlanner, 50, args.calls)
    print(f"machine: {os.cpu_count()} cores (benchmark pinned to one), python {sys.version.split()[0]}, torch "
          f"{torch.__version__}; model {args.model or 'default architecture'} "
          f"({sum(p.numel() for p in net.parameters()):,} parameters)")
    print(f"baseline: PDM-Closed planning call, 50 agents: median {pdm_med:.2f} ms, p95 {pdm_p95:.2f} ms")
    print(f"lane nodes of the whole map (once per scenario, cached): {nodes.num} nodes, {graph_ms:.1f} ms\n")
    print("| agents | lane nodes | model median / p95 (ms) | x PDM call | model MFLOP / GFLOP/s | "
          "sample building median / p95 (ms) | x PDM call |")
    print("|---|---|---|---|---|---|---|")
    rng = np.random.default_rng(0)
    left, right = torch.randn(10_000, 64), torch.randn(64, 64)
    product_ms, _ = timed(lambda: left @ right, args.calls)
    product_rate = 2 * left.numel() * right.shape[1] / 1e6 / product_ms  # GFLOP/s
    for n in (20, 50, 100):
        *arrays, yaw = scene_arrays(nodes, n, rng, ego_xy, ego_yaw)
        sample = build_sample(nodes, settings, *arrays, ego_yaw, yaw=yaw)
        with torch.no_grad():
            model_med, model_p95 = timed(lambda s=sample: net(collate([s], net.arch.radii)), args.calls)
            with FlopCounterMode(display=False) as counter:
                net(collate([sample], net.arch.radii))
        mflop = counter.get_total_flops() / 1e6
        build_med, build_p95 = timed(lambda a=arrays, w=yaw: build_sample(nodes, settings, *a, ego_yaw, yaw=w),
                                          args.calls)
        print(f"| {n} | {len(sample.lane_ctr)} | {model_med:.2f} / {model_p95:.2f} | {model_med / pdm_med:.2f} | "
              f"{mflop:.0f} / {mflop / model_med:.0f} | {build_med:.2f} / {build_p95:.2f} | "
              f"{build_med / pdm_med:.2f} |")
    print(f"\nthis core's float32 matrix product (10,000 x 64 by 64 x 64): {product_rate:.0f} GFLOP/s, so the "
          f"model's arithmetic alone takes at least {mflop / product_rate:.2f} ms at 100 agents "
          f"({mflop / product_rate / pdm_med:.2f}x)")
    print("targets: model at 100 agents <= 0.5x, sample building <= 1x the PDM-Closed call")
    for head in ("city", "log", "agent"):
        meta = shipped_dir() / head / "model.json"
        if meta.exists():
            training = json.loads(meta.read_text())["training"]
            print(f"shipped:{head}: trained in {training['seconds']:.0f} s on {training['threads']} threads, "
                  f"{training['epochs_run']} epochs, {training['train_samples']} samples")
    return 0


if __name__ == "__main__":
    sys.exit(main())
