"""Rebuild the shipped BehaviorNet checkpoints (cosim/learning/checkpoints/<head>/) from generated training sets.

    python tools/make_checkpoints.py city            # trains for about an hour on 2 cores (model.json: its seconds)
    python tools/make_checkpoints.py log agent --work /tmp/ckpt

Each head is trained on a generated split it is never evaluated on, with the cosim commands a user would type
(printed as they run): the city head on the synthetic-cities world made with another seed than the shipped set, the
log and agent heads on a generated driver-style split. The model is then evaluated on the shipped set
(scenarios/synthetic-cities or scenarios/synthetic-styles) and that evaluation is written into its model.json as
``metrics.test`` (what tests/test_learning.py reproduces).
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINTS = ROOT / "cosim" / "learning" / "checkpoints"
PYTHON = sys.executable


def run(args: list[str]) -> None:
    print("$ " + " ".join(shlex.quote(str(a)) for a in args), flush=True)
    subprocess.run([str(a) for a in args], check=True, cwd=ROOT)


def cosim(*args) -> list:
    return [PYTHON, "-m", "cosim.cli", *args]


#: The epochs each shipped checkpoint was trained for (a cap: training stops early on its val loss), so that
#: ``python tools/make_checkpoints.py HEAD`` rebuilds what its model.json records.
SHIPPED_EPOCHS = {"city": 20, "log": 25, "agent": 12}


def city(work: Path, epochs: int) -> None:
    data = work / "cities-train-3000"  # more logs with fewer anchors each: 0.415 per log on 600 fresh logs, 0.390
    # from 1,500 logs (README: 6,000 logs gave 0.44-0.45, a gain that does not resolve on those 600; 12,000 0.37);
    # with the leader channels 0.682
    if not (data / "ground_truth.json").exists():
        run([PYTHON, "tools/make_synthetic_cities.py", "--out", data, "--logs-per-layout", "120", "--seed", "3"])
    fits = work / "cities-train-city.json"  # the city fit of a 300-log set (seed 1): the label space's parameters
    if not fits.exists():
        small = work / "cities-train"
        run([PYTHON, "tools/make_synthetic_cities.py", "--out", small, "--logs-per-layout", "12", "--seed", "1"])
        run(cosim("fit", small, "--level", "city", "--out", fits, "--workers", "2"))
    run(cosim("train", data, "--head", "city", "--fits", fits, "--out", CHECKPOINTS / "city", "--epochs", epochs,
              "--train-every-s", "8", "--leaders", "--quiet"))
    record_test(CHECKPOINTS / "city", ROOT / "scenarios" / "synthetic-cities", epochs)


def styles_split(work: Path) -> tuple[Path, Path, Path]:
    """The driver-style training split with its log and agent fits and K = 16 clusters of its log fits, each log
    labelled with the centroid of least Eq. 1 cost on it (``cosim cluster --assign least-cost``)."""
    data = work / "styles-train"
    if not (data / "ground_truth.json").exists():
        run([PYTHON, "tools/make_synthetic_styles.py", "--logs", "600", "--seed", "11", "--out", data, "--workers",
             "2", "--quiet"])
    fits = {}
    for level in ("log", "agent"):
        fits[level] = work / f"styles-train-{level}.json"
        if not fits[level].exists():
            run(cosim("fit", data, "--level", level, "--out", fits[level], "--workers", "2"))
    clusters = work / "styles-train-clusters.json"  # each log in the cluster its motion picks (least Eq. 1 cost)
    if not clusters.exists() or json.loads(clusters.read_text()).get("assignment") != "least-cost":
        run(cosim("cluster", fits["log"], "--k", "16", "--assign", "least-cost", "--scenarios", data, "--quiet",
                  "--out", clusters))
    return data, fits["log"], clusters


def shipped_fits(work: Path, level: str) -> Path:
    """A fit of the shipped driver-style set (the log head's evaluation needs each log's true cluster)."""
    path = work / f"styles-shipped-{level}.json"
    if not path.exists():
        run(cosim("fit", ROOT / "scenarios" / "synthetic-styles", "--level", level, "--out", path, "--workers", "2"))
    return path


def log(work: Path, epochs: int) -> None:
    data, log_fits, clusters = styles_split(work)
    run(cosim("train", data, "--head", "log", "--fits", log_fits, "--clusters", clusters, "--out",
              CHECKPOINTS / "log", "--epochs", epochs, "--quiet"))
    record_test(CHECKPOINTS / "log", ROOT / "scenarios" / "synthetic-styles", epochs, fits=shipped_fits(work, "log"),
                city_fits=shipped_fits(work, "city"))


def agent(work: Path, epochs: int) -> None:
    data, _, _ = styles_split(work)
    run(cosim("train", data, "--head", "agent", "--fits", work / "styles-train-agent.json", "--out",
              CHECKPOINTS / "agent", "--epochs", epochs, "--quiet"))
    record_test(CHECKPOINTS / "agent", ROOT / "scenarios" / "synthetic-styles", epochs,
                fits=shipped_fits(work, "agent"))


def record_test(model: Path, shipped: Path, epochs: int, fits: Path | None = None, city_fits: Path | None = None
                ) -> None:
    """Evaluate ``model`` on a shipped set it never saw and keep the figures in its model.json."""
    from cosim.learning.evaluate import evaluate_model

    doc = json.loads((model / "model.json").read_text())
    flag = "" if epochs == SHIPPED_EPOCHS[model.name] else f" --epochs {epochs}"
    doc["training"]["rebuild"] = f"python tools/make_checkpoints.py {model.name}{flag}  # from a checkout, 2 cores"
    doc["metrics"]["test"] = {"scenarios": str(shipped.relative_to(ROOT)),
                              **evaluate_model(model, [shipped], fits, city_fits)}
    (model / "model.json").write_text(json.dumps(doc, indent=1))
    print(json.dumps(doc["metrics"]["test"], indent=1))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("heads", nargs="+", choices=("city", "log", "agent"))
    parser.add_argument("--work", type=Path, default=Path("/tmp/cosim-checkpoints"),
                        help="where the generated training sets and fits go (reused when present)")
    parser.add_argument("--epochs", type=int, help="epochs for every head named (default: each shipped checkpoint's, "
                        f"{', '.join(f'{h} {n}' for h, n in SHIPPED_EPOCHS.items())})")
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    for head in args.heads:
        started = time.perf_counter()
        {"city": city, "log": log, "agent": agent}[head](args.work, args.epochs or SHIPPED_EPOCHS[head])
        print(f"{head}: {time.perf_counter() - started:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
