"""BehaviorNet's acceptance figures (issue 16), from the shipped checkpoints and the generated splits.

    python tools/eval_behaviornet.py --work /tmp/cosim-checkpoints       # after tools/make_checkpoints.py

Prints, each from cosim commands a user could type (shown as they run):
1. the shipped city head on scenarios/synthetic-cities (unseen logs): accuracy per anchor and per log, right-hand
   cities only, the confusion matrix; beside it, how well a classifier that knows every city's true IDM profile
   names the city from the agents' motion alone (whole logs and 2-s windows);
2. a city head trained on the driver-style split, evaluated on scenarios/synthetic-styles, beside the best accuracy
   any classifier can reach knowing each log's style and driving side (from the ground-truth mixtures);
3. the shipped log head on scenarios/synthetic-styles: top-1 / top-3 against each log's cluster, against the
   majority and the nearest-city-fit baselines, how often the predicted centroid's nearest style prototype is
   the log's true style (next to the same for the log's own fit), and the top-1 of classifiers that know each
   log's true style (and layout) and nothing else (how much of a log's cluster its style decides), and how often
   the style prototype of least rollout error over a log, and over each 2-s window, is its true style;
4. the shipped agent head's MAE per parameter against the truth and against the agents' fits;
5. leave-one-city-out: a log head trained without CITY (default OSL), and the shipped one, on CITY's logs;
6. the world-model error: ADE of SUMO's IDM agents with the predicted parameters against the oracles, the city fit,
   nuPlan's default and the truth (tools/audit_realism.py on scenarios/synthetic-styles).

Real data (issue 16, item 6), from the heads a ``cosim experiment`` run trained on recorded logs:

    python tools/eval_behaviornet.py --experiment exp-real --work /tmp/cosim-real-eval [--epochs 10]

reads the experiment's split (``logs.json``), fits, clusters and models (``models/city``, ``models/log``,
``models/log-without-<CITY>``), trains the agent head it does not train (on the same training logs, their agent-level
fits as labels), and gives the same report on the experiment's test logs: the city head's accuracy and confusion,
the log head against its clusters and both baselines, the agent head's MAE against the test logs' agent fits (no truth
on real logs), leave-one-city-out per held-out city, and the ADE audit; with the number of logs and anchors behind
every figure. Logs too short for 2 s of history (short NGSIM windows) have no anchor and are left out, and said so.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
STYLES = ROOT / "scenarios" / "synthetic-styles"


def run(args: list) -> None:
    print("$ " + " ".join(shlex.quote(str(a)) for a in args), flush=True)
    subprocess.run([str(a) for a in args], check=True, cwd=ROOT)


def cosim(*args) -> list:
    return [PYTHON, "-m", "cosim.cli", *args]


def report(work: Path, name: str, model: str, scenarios: Path | list[Path], *extra) -> dict:
    out = work / "eval" / name
    if not (out / "evaluation.json").exists():
        folders = scenarios if isinstance(scenarios, list) else [scenarios]
        run(cosim("predict", model, *folders, "--out", work / "eval" / f"{name}.json", "--report", out, "--quiet",
                  *extra))
    return json.loads((out / "evaluation.json").read_text())


def motion_reference(folder: Path) -> dict:
    """cosim.behavior.identify.motion_city_accuracy on a synthetic set, with its ground truth's city profiles."""
    from cosim.behavior.identify import motion_city_accuracy
    from cosim.core.params import PARAM_NAMES
    from cosim.scenario import find_scenarios, load

    truth = json.loads((folder / "ground_truth.json").read_text())
    profiles = {c: np.array([p[k] for k in PARAM_NAMES]) for c, p in truth["cities"].items()}
    return motion_city_accuracy([load(f) for f in find_scenarios([folder])], profiles)


def motion_style_reference(folder: Path) -> dict:
    """cosim.behavior.identify.motion_label_accuracy with the style prototypes as profiles on a driver-style set:
    whether 2 s of history tell the styles apart, for a classifier that knows them."""
    from cosim.behavior.identify import motion_label_accuracy
    from cosim.io.styles import prototype_profiles
    from cosim.scenario import find_scenarios, load

    return motion_label_accuracy([load(f) for f in find_scenarios([folder])], prototype_profiles(),
                                 lambda s: s.metadata.get("truth", {}).get("style"))


def style_recovery(work: Path, pred_path: Path, log_fits: Path) -> tuple[float, float]:
    """(predicted centroid's nearest prototype == true style, log fit's nearest prototype == true style) over
    the shipped style logs."""
    from cosim.core.params import PARAM_NAMES
    from cosim.io.styles import nearest_style
    from cosim.learning.evaluate import prediction_digest

    truth = json.loads((STYLES / "ground_truth.json").read_text())
    pred = json.loads(pred_path.read_text())
    fits = json.loads(log_fits.read_text())["params"]
    hits_pred, hits_fit = [], []
    for sid, label in prediction_digest(pred).items():
        style = truth["logs"][sid]["style"]
        cluster = pred["labels"]["clusters"][int(label)]["params"]
        hits_pred.append(nearest_style(cluster) == style)
        if fits.get(sid, {}).get("fitted"):
            hits_fit.append(nearest_style({k: fits[sid][k] for k in PARAM_NAMES}) == style)
    return float(np.mean(hits_pred)), float(np.mean(hits_fit))


def cluster_bound(work: Path, model_doc: dict, log_fits: Path) -> dict[str, float]:
    """Top-1 on the shipped style logs of classifiers that know each log's true style (and layout) and nothing
    else, built from the training split's logs (cosim.learning.evaluate.best_cluster_accuracy); clusters are the
    log head's labels: the training clusters file's, and the shipped logs' assigned the same way
    (cosim.learning.evaluate.true_log_clusters)."""
    from cosim.behavior.fit import following_datas
    from cosim.learning.evaluate import best_cluster_accuracy, majority_cluster, true_log_clusters
    from cosim.scenario import find_scenarios, load

    majority = majority_cluster(model_doc)
    labels = json.loads((work / "styles-train-clusters.json").read_text())["labels"]
    truth = json.loads((work / "styles-train" / "ground_truth.json").read_text())["logs"]
    train = [(truth[sid], int(c)) for sid, c in labels.items() if sid in truth]
    truth = json.loads((STYLES / "ground_truth.json").read_text())["logs"]
    datas = {}
    if model_doc["labels"].get("assignment") == "least-cost":  # only that rule reads the logs' motion
        scenarios = [load(f) for f in find_scenarios([STYLES])]
        datas = dict(zip((s.id for s in scenarios), following_datas(scenarios, progress=False), strict=True))
    shipped = [(truth[sid], c) for sid, c in true_log_clusters(model_doc["labels"], json.loads(log_fits.read_text()),
                                                                datas).items() if sid in truth]
    keys = {"style": lambda g: g["style"], "style and layout": lambda g: (g["style"], g["layout"])}
    return {name: best_cluster_accuracy([(key(g), c) for g, c in train], [(key(g), c) for g, c in shipped], majority)
            for name, key in keys.items()}


def real_report(experiment: Path, work: Path, epochs: int, skip_ade: bool) -> int:
    """The module docstring's real-data report, from a cosim experiment folder."""
    from cosim.paper.pipeline import Log, with_history

    logs = [Log(**row) for row in json.loads((experiment / "logs.json").read_text())["logs"]]
    train_logs, notes = with_history([log for log in logs if log.split == "train"])
    test_logs, _ = with_history([log for log in logs if log.split == "test"])
    train, test = [Path(log.folder) for log in train_logs], [Path(log.folder) for log in test_logs]
    city_of = {log.id: log.city for log in logs}
    print(f"experiment {experiment}: {len(train)} training and {len(test)} test logs with an anchor (of "
          f"{sum(log.split == 'test' for log in logs)} test logs); cities in training "
          f"{sorted({log.city for log in train_logs})}, in test {sorted({log.city for log in test_logs})}", *notes,
          sep="\n", flush=True)
    fits = {}
    for split, folders in (("train", train), ("test", test)):
        fits[split] = work / f"real-{split}-agent.json"
        if not fits[split].exists():
            run(cosim("fit", *folders, "--level", "agent", "--out", fits[split], "--workers", "2"))
    agent_model = work / "models" / "real-agent"
    if not (agent_model / "model.json").exists():
        run(cosim("train", *train, "--head", "agent", "--fits", fits["train"], "--out", agent_model,
                  "--epochs", epochs, "--train-every-s", 1, "--quiet"))
    models = experiment / "models"
    k = len(json.loads((models / "log" / "model.json").read_text())["labels"]["clusters"])
    city = report(work, "real-city", models / "city", test)
    print("\n1. the experiment's city head on its test logs:", json.dumps(city, indent=1))
    log = report(work, "real-log", models / "log", test, "--fits", experiment / "fits" / "log.json",
                 "--city-fits", experiment / "fits" / "city.json")
    print(f"\n2. the experiment's log head (K = {k}) on its test logs:", json.dumps(log, indent=1))
    agent = report(work, "real-agent", agent_model, test, "--fits", fits["test"])
    print("\n3. an agent head trained on the experiment's training logs, on its test logs:",
          json.dumps(agent, indent=1))
    print("\n4. leave-one-city-out (log head), each on the held-out city's test logs:")
    for without in sorted(models.glob("log-without-*")):
        held = without.name.removeprefix("log-without-")
        mine = [f for f in test if city_of[f.name] == held]
        if not mine:
            print(f"   {held}: no test log with an anchor")
            continue
        fit_args = ("--fits", experiment / "fits" / "log.json")
        a = report(work, f"real-log-without-{held}", without, mine, *fit_args)
        b = report(work, f"real-log-all-on-{held}", models / "log", mine, *fit_args)
        print(f"   {held} ({len(mine)} test logs): trained without it log top-1 {a['log_top1']} / top-3 "
              f"{a['log_top3']}; trained on all {b['log_top1']} / {b['log_top3']} (majority baseline "
              f"{b['majority_baseline']})")
    if not skip_ade:
        print("\n5. world-model error (ADE of SUMO's IDM agents, log-replay ego) on the test logs:", flush=True)
        run([PYTHON, "tools/audit_realism.py", *test, "--model", models / "log", "--model", agent_model,
             "--model", models / "city", "--clusters", experiment / "clusters" / f"k{k}.json"])
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, default=Path("/tmp/cosim-checkpoints"))
    parser.add_argument("--experiment", type=Path, metavar="DIR",
                        help="evaluate the heads of this cosim experiment run (real data) on its test logs instead")
    parser.add_argument("--hold-out-city", default="OSL")
    parser.add_argument("--epochs", type=int, default=25)
    parser.add_argument("--skip-ade", action="store_true", help="leave out step 6 (SUMO runs, several minutes)")
    args = parser.parse_args()
    work = args.work
    (work / "eval").mkdir(parents=True, exist_ok=True)
    if args.experiment:
        return real_report(args.experiment, work, args.epochs, args.skip_ade)
    shipped_log, shipped_city = work / "styles-shipped-log.json", work / "styles-shipped-city.json"
    for level, path in (("log", shipped_log), ("city", shipped_city), ("agent", work / "styles-shipped-agent.json")):
        if not path.exists():
            run(cosim("fit", STYLES, "--level", level, "--out", path, "--workers", "2"))

    city = report(work, "city-shipped", "shipped:city", ROOT / "scenarios" / "synthetic-cities")
    print("\n1. shipped:city on scenarios/synthetic-cities:", json.dumps(city, indent=1))
    print("   a classifier knowing each city's true profile, from the agents' motion:",
          json.dumps(motion_reference(ROOT / "scenarios" / "synthetic-cities")))

    styles_city_fit = work / "styles-train-city.json"
    if not styles_city_fit.exists():
        run(cosim("fit", work / "styles-train", "--level", "city", "--out", styles_city_fit, "--workers", "2"))
    styles_city_model = work / "models" / "styles-city"
    if not (styles_city_model / "model.json").exists():
        run(cosim("train", work / "styles-train", "--head", "city", "--fits", styles_city_fit, "--out",
                  styles_city_model, "--epochs", args.epochs, "--quiet"))
    styles_city = report(work, "city-styles", styles_city_model, STYLES)
    print("\n2. city head trained on the driver-style split, on scenarios/synthetic-styles:",
          json.dumps(styles_city, indent=1))

    log = report(work, "log-shipped", "shipped:log", STYLES, "--fits", shipped_log, "--city-fits", shipped_city)
    predicted, fitted = style_recovery(work, work / "eval" / "log-shipped.json", shipped_log)
    print("\n3. shipped:log on scenarios/synthetic-styles:", json.dumps(log, indent=1))
    print(f"   nearest prototype = true style: predicted centroid {predicted:.3f}, the log's own fit {fitted:.3f}")
    from cosim.learning.predict import resolve

    bound = cluster_bound(work, json.loads((resolve("shipped:log") / "model.json").read_text()), shipped_log)
    print("   top-1 of a classifier that knows each log's true " + ", of one that knows its true ".join(
        f"{name} and nothing else: {value:.3f}" for name, value in bound.items()))
    styles = motion_style_reference(STYLES)
    print(f"   share of the {styles['logs']} logs whose style prototype of least rollout error is their true style: "
          f"{styles['log_accuracy']:.3f}; of the {styles['windows']} 2-s windows: {styles['window_accuracy']:.3f} "
          "(is 2 s of history enough to tell the styles apart?)")

    agent = report(work, "agent-shipped", "shipped:agent", STYLES, "--fits", work / "styles-shipped-agent.json")
    print("\n4. shipped:agent on scenarios/synthetic-styles:", json.dumps(agent, indent=1))

    held = args.hold_out_city
    loco_model = work / "models" / f"log-without-{held}"
    if not (loco_model / "model.json").exists():
        run(cosim("train", work / "styles-train", "--head", "log", "--fits", work / "styles-train-log.json",
                  "--clusters", work / "styles-train-clusters.json", "--hold-out-city", held, "--out", loco_model,
                  "--epochs", args.epochs, "--quiet"))
    without = report(work, f"log-without-{held}", loco_model, STYLES / held, "--fits", shipped_log)
    with_all = report(work, f"log-all-on-{held}", "shipped:log", STYLES / held, "--fits", shipped_log)
    print(f"\n5. leave-one-city-out on {held}'s shipped logs: trained without {held}:", json.dumps(without),
          f"\n   trained on all cities: {json.dumps(with_all)}")

    if not args.skip_ade:
        print("\n6. world-model error (ADE of SUMO's IDM agents, log-replay ego):", flush=True)
        run([PYTHON, "tools/audit_realism.py", STYLES, "--model", "shipped:log", "--model", "shipped:agent",
             "--model", styles_city_model, "--clusters", work / "styles-train-clusters.json"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
