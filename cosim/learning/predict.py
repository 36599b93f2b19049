"""Loading a model directory (or a shipped checkpoint) and predicting IDM parameters for scenes.

``shipped:city|log|agent`` names the checkpoints inside the package (``cosim/learning/checkpoints/<head>/``).
A checkpoint is a state dict loaded with ``weights_only=True``; one that does not match its model.json's
architecture is refused in one line.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from cosim.core.params import PARAM_NAMES
from cosim.errors import CosimError
from cosim.learning.allocator import keep_freed_memory
from cosim.learning.batch import collate
from cosim.learning.labels import LabelSpace
from cosim.learning.model import Architecture, BehaviorNet
from cosim.learning.samples import Sample, SampleSettings

SHIPPED = ("city", "log", "agent")


def shipped_dir() -> Path:
    return Path(__file__).resolve().parent / "checkpoints"


def resolve(spec: str | Path) -> Path:
    """The model directory a ``--model`` argument names: ``shipped:HEAD`` or a folder."""
    text = str(spec)
    if text.startswith("shipped:"):
        head = text.split(":", 1)[1]
        if head not in SHIPPED:
            raise CosimError(f"unknown shipped model {text!r}: choose one of "
                             f"{', '.join('shipped:' + h for h in SHIPPED)}")
        folder = shipped_dir() / head
        if not (folder / "model.json").exists():
            raise CosimError(f"the shipped {head} checkpoint is missing from this installation", folder)
        return folder
    return Path(spec)


@dataclass(frozen=True)
class LoadedModel:
    doc: dict
    net: BehaviorNet
    space: LabelSpace
    settings: SampleSettings

    @property
    def head(self) -> str:
        return self.space.head


def load_model(spec: str | Path) -> LoadedModel:
    """A model directory's network in eval mode, its label space and sample settings."""
    folder = resolve(spec)
    meta, weights = folder / "model.json", folder / "model.pt"
    for path in (meta, weights):
        if not path.exists():
            raise CosimError("not a model directory (model.json and model.pt expected): missing " + path.name, folder)
    try:
        doc = json.loads(meta.read_text())
        arch = Architecture.from_dict(doc["architecture"])
        space = LabelSpace.from_dict(doc["head"], doc["labels"])
        settings = SampleSettings(**doc["samples"])
    except (ValueError, KeyError, TypeError) as err:
        raise CosimError(f"not a BehaviorNet model.json ({type(err).__name__}: {err})", meta) from None
    try:
        state = torch.load(weights, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for a damaged or foreign file
        raise CosimError(f"not a loadable state dict: {str(err).splitlines()[0]}", weights) from None
    net = BehaviorNet(arch)
    try:
        net.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError) as err:
        first = str(err).splitlines()[1 if len(str(err).splitlines()) > 1 else 0].strip()
        raise CosimError(f"checkpoint of another architecture than model.json describes ({first})", weights) from None
    net.eval()
    keep_freed_memory()  # its forward passes reuse freed memory instead of faulting fresh pages in
    return LoadedModel(doc, net, space, settings)


def _record(row: np.ndarray) -> dict:
    return {k: round(float(v), 4) for k, v in zip(PARAM_NAMES, row, strict=True)}


def predict_samples(model: LoadedModel, samples: list[Sample], batch: int = 64) -> list[dict]:
    """One PRED.json anchor record per sample: time, label, probs, params (and agents for the agent head)."""
    out = []
    lo, hi = model.space.ranges[:, 0], model.space.ranges[:, 1]
    with torch.no_grad():
        for start in range(0, len(samples), batch):
            chunk = samples[start:start + batch]
            result = model.net(collate(chunk, model.net.arch.radii)).numpy().astype(np.float64)
            if model.head == "agent":
                rows = lo + result * (hi - lo)
                offset = 0
                for s in chunk:
                    mine = rows[offset:offset + len(s.actor_ids)]
                    offset += len(s.actor_ids)
                    agents = {a: _record(r) for a, r in zip(s.actor_ids[1:], mine[1:], strict=True)}
                    world = np.median(mine[1:], axis=0) if len(mine) > 1 else np.full(5, np.nan)
                    out.append({"time": s.time, "label": None, "probs": {},
                                "params": _record(world) if np.isfinite(world).all() else None, "agents": agents})
                continue
            probs = np.exp(result - np.logaddexp.reduce(result, axis=1, keepdims=True))
            for s, p in zip(chunk, probs, strict=True):
                k = int(p.argmax())
                label = model.space.names[k] if model.head == "city" else k
                out.append({"time": s.time, "label": label,
                            "probs": {name: round(float(v), 5) for name, v in zip(model.space.names, p, strict=True)},
                            "params": _record(model.space.params[k])})
    return out


def predict(spec: str | Path, folders: list[Path], progress: bool = True) -> dict:
    """The PRED.json document of ``folders`` (see ../shared/DESIGN.md): per scenario its anchors' predictions, plus
    the scenario's city and driving side (what an evaluation compares against)."""
    from tqdm import tqdm

    from cosim.learning.samples import load_samples

    model = load_model(spec)
    scenarios: dict[str, dict] = {}
    for folder in tqdm(folders, desc="predict", disable=not progress, leave=False):
        samples = load_samples(folder, model.settings)
        scenarios[samples[0].scenario_id] = {"city": samples[0].city, "anchors": predict_samples(model, samples)}
    return {"model": str(spec), "head": model.head, "labels": model.doc["labels"], "scenarios": scenarios}
