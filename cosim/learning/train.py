"""``cosim train``: fit a BehaviorNet head to labelled samples and write a model directory.

Logs are split into train and val (no log on both sides), per city so every city is in both, from the seed. Adam
with a cosine decay of the learning rate to a tenth, early stopping on the val loss (the best epoch's weights are
kept). On CPU the run is deterministic for a seed and a thread count.

The default learning rate is 1e-3, LaneGCN's own, not the paper's 5e-5: the paper fine-tuned for 10 epochs on
nuPlan's millions of samples; here a few thousand samples and CPU budgets of minutes need the larger steps LaneGCN
was trained with.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from cosim.errors import CosimError
from cosim.learning.allocator import keep_freed_memory
from cosim.learning.batch import collate
from cosim.learning.labels import Labels
from cosim.learning.model import Architecture, BehaviorNet
from cosim.learning.samples import Sample, SampleSettings, load_samples

MODEL_FORMAT = 1


@dataclass(frozen=True)
class TrainOptions:
    epochs: int = 30
    lr: float = 1e-3
    batch: int = 32
    seed: int = 0
    val_fraction: float = 0.15
    patience: int = 6  # epochs without a better val loss before stopping
    device: str = "cpu"
    #: Train on the anchors every so many seconds only (val: val_every_s): a log's anchors 1 s apart are
    #: nearly the same scene, so for a fixed budget of samples more logs with fewer anchors each generalise better.
    train_every_s: float = 1.0
    #: Evaluate val on its logs' anchors every so many seconds only (default 1: every anchor). With thousands of val
    #: logs every anchor every epoch is a large share of the epoch (1,800 val logs hold 32,400 anchors; a
    #: 12,000-log run with --train-every-s 16 trains on 10,200 a pass).
    val_every_s: float = 1.0


@dataclass(frozen=True)
class Example:
    """A sample and its target: a class (city/log heads) or per-actor unit-range targets and weights (agent head,
    targets (A, 5), weights (A,), 0 where an actor has no label)."""

    sample: Sample
    target: int
    agent_targets: np.ndarray | None = None
    agent_weights: np.ndarray | None = None


def examples_of(samples: list[Sample], labels: Labels) -> list[Example]:
    """The samples that have a target under ``labels``."""
    out = []
    for s in samples:
        if labels.space.head == "agent":
            rows = [labels.by_agent.get(f"{s.scenario_id}/{a}") for a in s.actor_ids]
            weights = np.array([r[1] if r else 0.0 for r in rows], dtype=np.float32)
            if not weights.any():
                continue
            targets = np.stack([labels.unit(r[0]) if r else np.zeros(5) for r in rows]).astype(np.float32)
            out.append(Example(s, -1, targets, weights))
        else:
            target = labels.scene_class(s.scenario_id, s.city)
            if target is not None:
                out.append(Example(s, target))
    return out


def split_logs(log_cities: dict[str, str], val_fraction: float, seed: int) -> tuple[set[str], set[str]]:
    """(train, val) log ids: per city a seeded shuffle, at least one log of a city with two or more on each side."""
    rng = np.random.default_rng(seed)
    train, val = set(), set()
    for city in sorted(set(log_cities.values())):
        logs = sorted(k for k, c in log_cities.items() if c == city)
        order = [logs[i] for i in rng.permutation(len(logs))]
        n_val = max(1, round(val_fraction * len(logs))) if len(logs) >= 2 else 0
        val.update(order[:n_val])
        train.update(order[n_val:])
    return train, val


def data_hash(folders: list[Path], label_files: list[Path], settings: SampleSettings) -> str:
    """What the model was trained on: every scenario folder's content, the label files' bytes, the settings."""
    from cosim.fileio import content_hash

    digest = hashlib.sha256(json.dumps(settings.key(), sort_keys=True).encode())
    for path in sorted(str(f) for f in folders):
        digest.update(content_hash(path).encode())
    for path in label_files:
        digest.update(content_hash(path).encode())
    return digest.hexdigest()[:20]


def _folder_examples(folder: Path, settings: SampleSettings, labels: Labels,
                     hold_out_city: str | None) -> list[Example]:
    """One folder's labelled samples (cached per folder), without the held-out city's."""
    return examples_of([s for s in load_samples(folder, settings) if s.city != hold_out_city], labels)


def read_examples(folders: list[Path], settings: SampleSettings, labels: Labels, hold_out_city: str | None,
                  keep_anchor: Callable[[float], bool] | None = None, progress: bool = True
                  ) -> tuple[list[Example], dict[str, str], dict[str, set[Path]]]:
    """(the labelled examples whose anchor time passes ``keep_anchor`` (None: all), every labelled log's city, each
    log's folders), folder by folder with a progress bar. Only the kept examples stay in memory: a training run that
    uses one anchor in 16 holds about that share of the samples, rereading the val logs' folders for the rest."""
    from tqdm import tqdm

    kept, log_cities, folders_of = [], {}, {}
    for folder in tqdm(folders, desc="samples", disable=not progress, leave=False):
        examples = _folder_examples(folder, settings, labels, hold_out_city)
        for e in examples:
            log_cities[e.sample.scenario_id] = e.sample.city
            folders_of.setdefault(e.sample.scenario_id, set()).add(folder)
        chosen = [e for e in examples if keep_anchor is None or keep_anchor(e.sample.time)]
        if len(chosen) < len(examples):  # the others' memory is freed only once no kept sample views it
            chosen = [replace(e, sample=e.sample.detached()) for e in chosen]
        kept.extend(chosen)
    return kept, log_cities, folders_of


def _loss(model: BehaviorNet, examples: list[Example], device: str) -> tuple[torch.Tensor, torch.Tensor]:
    """(loss, output) of one batch."""
    batch = collate([e.sample for e in examples], model.arch.radii).to(device)
    out = model(batch)
    if model.arch.head == "agent":
        targets = torch.from_numpy(np.concatenate([e.agent_targets for e in examples])).to(device)
        weights = torch.from_numpy(np.concatenate([e.agent_weights for e in examples])).to(device)
        per = torch.nn.functional.smooth_l1_loss(out, targets, reduction="none", beta=0.1).sum(dim=1)
        return (per * weights).sum() / weights.sum().clamp_min(1e-9), out
    targets = torch.tensor([e.target for e in examples], dtype=torch.int64, device=device)
    return torch.nn.functional.cross_entropy(out, targets), out


def evaluate_examples(model: BehaviorNet, examples: list[Example], labels: Labels, device: str = "cpu",
                      batch: int = 64) -> dict:
    """Loss and accuracy metrics of ``examples`` (city/log: per anchor top-1 / top-3 and per log, from the mean
    log-probability over its anchors; agent: mean absolute error per parameter, physical units)."""
    model.eval()
    losses, weights, outputs = [], [], []
    with torch.no_grad():
        for start in range(0, len(examples), batch):
            chunk = examples[start:start + batch]
            loss, out = _loss(model, chunk, device)
            losses.append(float(loss) * len(chunk))
            weights.append(len(chunk))
            outputs.append(out.cpu().numpy())
    metrics = {"loss": round(sum(losses) / max(sum(weights), 1), 5), "samples": len(examples),
               "logs": len({e.sample.scenario_id for e in examples})}
    if not examples:
        return metrics
    out = np.concatenate(outputs)
    if model.arch.head == "agent":
        lo, hi = labels.space.ranges[:, 0], labels.space.ranges[:, 1]
        targets = np.concatenate([e.agent_targets for e in examples])
        mask = np.concatenate([e.agent_weights for e in examples]) > 0
        error = np.abs(out[mask] - targets[mask]) * (hi - lo)
        from cosim.core.params import PARAM_NAMES

        metrics["mae"] = {k: round(float(v), 4) for k, v in zip(PARAM_NAMES, error.mean(axis=0), strict=True)}
        metrics["agents"] = int(mask.sum())
        return metrics
    targets = np.array([e.target for e in examples])
    log_probs = out - np.logaddexp.reduce(out, axis=1, keepdims=True)
    ranked = np.argsort(-out, axis=1)
    metrics["top1"] = round(float((ranked[:, 0] == targets).mean()), 4)
    metrics["top3"] = round(float((ranked[:, :3] == targets[:, None]).any(axis=1).mean()), 4)
    rows_of: dict[str, list[int]] = {}
    for i, e in enumerate(examples):
        rows_of.setdefault(e.sample.scenario_id, []).append(i)
    hits = [int(log_probs[rows].mean(axis=0).argmax() == targets[rows[0]]) for _, rows in sorted(rows_of.items())]
    metrics["log_top1"] = round(float(np.mean(hits)), 4)
    return metrics


def _curve(history: list[dict], path: Path, head: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [h["epoch"] for h in history]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    axes[0].plot(epochs, [h["train_loss"] for h in history], label="train")
    axes[0].plot(epochs, [h["val"]["loss"] for h in history], label="val")
    axes[0].set_xlabel("epoch")
    axes[0].set_ylabel("loss")
    axes[0].legend()
    if head == "agent":
        for name in history[0]["val"].get("mae", {}):
            axes[1].plot(epochs, [h["val"]["mae"][name] for h in history], label=name)
        axes[1].set_ylabel("val MAE (physical units)")
    else:
        axes[1].plot(epochs, [h["val"].get("top1", np.nan) for h in history], label="top-1 (anchors)")
        axes[1].plot(epochs, [h["val"].get("log_top1", np.nan) for h in history], label="top-1 (logs)")
        axes[1].set_ylabel("val accuracy")
        axes[1].set_ylim(0, 1)
    axes[1].set_xlabel("epoch")
    axes[1].legend()
    fig.suptitle(f"BehaviorNet {head} head")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _stride(every_s: float) -> Callable[[float], bool] | None:
    """Whether an anchor time lies on a stride of ``every_s`` seconds counted from 0; None where that is every
    anchor (they are 1 s apart)."""
    return None if every_s <= 1.0 else (lambda t: abs(t / every_s - round(t / every_s)) < 1e-6)


def train(folders: list[Path], labels: Labels, out: Path, options: TrainOptions = TrainOptions(),
          architecture: dict | None = None, settings: SampleSettings | None = None,
          hold_out_city: str | None = None, label_files: tuple[Path, ...] = (), command: str = "",
          progress: bool = True, report_epochs: bool | None = None) -> dict:
    """Train ``labels``' head on the scenario folders and write ``out/`` (model.pt, model.json, curve.png); returns
    model.json's document. ``progress``: bars; ``report_epochs`` (default: as progress): a line per epoch."""
    from tqdm import tqdm

    from cosim.fileio import atomic_folder

    settings = settings or SampleSettings()
    report_epochs = progress if report_epochs is None else report_epochs
    if options.device == "cuda" and not torch.cuda.is_available():
        raise CosimError("--device cuda: no CUDA device is available to torch here")
    keep_freed_memory()  # batches of several-MB tensors reuse freed memory (about 5-8 % faster on the 2-core VM)
    started = time.perf_counter()
    on_stride, on_val_stride = _stride(options.train_every_s), _stride(options.val_every_s)
    examples, log_cities, folders_of = read_examples(folders, settings, labels, hold_out_city, on_stride, progress)
    if len(log_cities) < 2:
        raise CosimError(f"{len(log_cities)} labelled log(s) among the scenarios: training needs at least 2 "
                         f"(do the fit file's keys match these scenarios?)")
    train_logs, val_logs = split_logs(log_cities, options.val_fraction, options.seed)
    train_set = [e for e in examples if e.sample.scenario_id in train_logs]
    def in_val(e: Example) -> bool:
        return e.sample.scenario_id in val_logs and (on_val_stride is None or on_val_stride(e.sample.time))

    if on_stride is None or options.val_every_s == options.train_every_s:  # every val anchor it needs was read
        val_set = [e for e in examples if in_val(e)]
    else:  # val keeps anchors off the training stride: its logs' folders are read again, in the same order
        val_folders = set().union(*(folders_of[sid] for sid in val_logs))
        val_set = [e for f in folders if f in val_folders
                   for e in _folder_examples(f, settings, labels, hold_out_city) if in_val(e)]
    del examples
    for name, chosen, flag, every in (("training", train_set, "--train-every-s", options.train_every_s),
                                      ("val", val_set, "--val-every-s", options.val_every_s)):
        if not chosen:
            raise CosimError(f"no {name} anchor lies on the {flag} {every:g} stride (anchors are 1 s apart, their "
                             f"times counted from each log's start)")
    outputs = 5 if labels.space.head == "agent" else len(labels.space.names)
    arch = Architecture(head=labels.space.head, outputs=outputs, history_steps=settings.history_steps,
                        leaders=settings.leaders,
                        **(architecture or {}))
    torch.manual_seed(options.seed)
    model = BehaviorNet(arch).to(options.device)
    optimiser = torch.optim.Adam(model.parameters(), lr=options.lr)
    steps_per_epoch = max(1, -(-len(train_set) // options.batch))
    total = options.epochs * steps_per_epoch
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimiser, lambda step: 0.1 + 0.9 * 0.5 * (1 + np.cos(np.pi * min(step, total) / total)))
    rng = np.random.default_rng(options.seed)
    history: list[dict] = []
    best = (np.inf, None, 0)
    for epoch in range(1, options.epochs + 1):
        model.train()
        order = rng.permutation(len(train_set))
        bar = tqdm(range(steps_per_epoch), desc=f"epoch {epoch}/{options.epochs}", disable=not progress,
                   leave=False)
        running = []
        for step in bar:
            chunk = [train_set[i] for i in order[step * options.batch:(step + 1) * options.batch]]
            loss, _ = _loss(model, chunk, options.device)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            schedule.step()
            running.append(loss.item())
            bar.set_postfix(loss=f"{np.mean(running[-20:]):.4f}")
        val = evaluate_examples(model, val_set, labels, options.device)
        history.append({"epoch": epoch, "train_loss": round(float(np.mean(running)), 5), "val": val})
        if report_epochs:
            shown = (f"top-1 {val.get('top1', 0):.3f} (logs {val.get('log_top1', 0):.3f})"
                     if "top1" in val else f"MAE {val.get('mae')}")
            tqdm.write(f"epoch {epoch}: train loss {np.mean(running):.4f}, val loss {val['loss']:.4f}, {shown}")
        if val["loss"] < best[0]:
            best = (val["loss"], {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}, epoch)
        elif epoch - best[2] >= options.patience:
            break
    model.load_state_dict(best[1])
    final_val = evaluate_examples(model, val_set, labels, options.device)
    doc = {
        "format": MODEL_FORMAT,
        "head": labels.space.head,
        "architecture": arch.to_dict(),
        "labels": labels.space.to_dict(),
        "normalisation": {
            "frame": "ego-centred, x along the ego's heading at the anchor, metres",
            "speed_limit_divisor": 20.0,
            "agent_output": "sigmoid in (0, 1), mapped linearly onto labels.ranges per parameter",
        },
        "samples": asdict(settings),
        "training": {
            "command": command, "data_hash": data_hash(folders, list(label_files), settings), "seed": options.seed,
            "options": asdict(options), "hold_out_city": hold_out_city, "epochs_run": len(history),
            "best_epoch": best[2], "train_logs": len(train_logs), "val_logs": sorted(val_logs),
            "train_samples": len(train_set), "val_samples": len(val_set),
            "seconds": round(time.perf_counter() - started, 1), "threads": torch.get_num_threads(),
            "parameters": sum(p.numel() for p in model.parameters()),
            "class_counts": _class_counts(train_set, labels),
            **({"label_median": _label_median(train_set, labels)} if labels.space.head == "agent" else {}),
        },
        "history": history,
        "metrics": {"val": final_val},
    }
    with atomic_folder(Path(out)) as tmp:
        torch.save(model.state_dict(), tmp / "model.pt")
        (tmp / "model.json").write_text(json.dumps(doc, indent=1))
        _curve(history, tmp / "curve.png", labels.space.head)
    return doc


def _label_median(examples: list[Example], labels: Labels) -> dict[str, float]:
    """The training labels' median per parameter (physical units): the agent head's constant baseline."""
    from cosim.core.params import PARAM_NAMES

    lo, hi = labels.space.ranges[:, 0], labels.space.ranges[:, 1]
    rows = np.concatenate([e.agent_targets[e.agent_weights > 0] for e in examples])
    return {k: round(float(v), 4) for k, v in zip(PARAM_NAMES, lo + np.median(rows, axis=0) * (hi - lo),
                                                  strict=True)}


def _class_counts(examples: list[Example], labels: Labels) -> dict[str, int]:
    """Training logs per class (the majority baseline of an evaluation reads it)."""
    if labels.space.head == "agent":
        return {}
    per_log = {e.sample.scenario_id: e.target for e in examples}
    counts = np.bincount(list(per_log.values()), minlength=len(labels.space.names))
    return {name: int(c) for name, c in zip(labels.space.names, counts, strict=True)}
