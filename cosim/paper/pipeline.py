"""``cosim experiment``: the paper's experiments as cached steps, each written into the output folder.

1. **data**: generated driver-style splits (``data/<split>/``) or scenario folders split by log (per city, seeded);
   ``logs.json`` lists every log with its split, city and whether ground truth marks it interactive;
2. **fits** (Eq. 1): ``fits/city.json`` on the training logs (every log where there is no training split: the
   quick size), ``fits/log.json`` of every log (the log oracle and the real logs' own parameters);
3. **clusters**: k-means++ of the training logs' fits for K and every K of the sweep (``clusters/k<K>.json``), every
   log labelled with the centroid of least Eq. 1 cost on its motion (``[clusters] assign = "nearest"``: the
   training logs keep their k-means label, every other log gets the centroid nearest its fit), so each evaluated
   log has its target cluster;
4. **BehaviorNet**: a city and a log head on the training logs, and a log head per held-out city trained without
   that city (clusters also made without it), or the configured models;
5. **closed loop**: every set-up x mode on the test logs, the leave-one-city-out heads on their city's test logs and
   the K sweep on the val logs, as jobs of one results store (``runs.sqlite``, the sweep store: a job is done once);
6. **report** (:mod:`cosim.paper.results`): results.md, results.json, rows.csv and the figures.

A step is redone only when what it was made from changed: its key (the inputs' content hashes and the settings) is
stored beside its output. Outputs are written to a temporary name and renamed, so a killed run leaves nothing a
rerun would take for finished.
"""

from __future__ import annotations

import json
import platform
import re
import shlex
import zlib
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from cosim.core.params import PARAM_NAMES
from cosim.errors import CosimError
from cosim.fileio import atomic_write_text, content_hash
from cosim.paper.plan import SETUPS, ExperimentPlan
from cosim.sweep.config import Job, SweepConfig

STEP_VERSION = 1  # bump when a step's output changes meaning, so old outputs are remade


def _say(text: str) -> None:
    print(text, flush=True)


def cached_step(path: Path, key: dict, make) -> Path:
    """``make(path)`` unless ``path`` exists and was made from ``key``; the key is stored beside it after."""
    stamp = path.with_name(f".{path.name}.key.json")
    key = {"version": STEP_VERSION, **key}
    if path.exists() and stamp.is_file():
        try:
            if json.loads(stamp.read_text()) == json.loads(json.dumps(key)):
                return path
        except (OSError, json.JSONDecodeError):
            pass
    path.parent.mkdir(parents=True, exist_ok=True)
    make(path)
    atomic_write_text(stamp, json.dumps(key, sort_keys=True))
    return path


def _write_json(path: Path, doc: dict) -> None:
    atomic_write_text(path, json.dumps(doc, indent=1))


@dataclass(frozen=True)
class Log:
    id: str
    folder: str
    city: str
    split: str
    layout: str
    interactive: bool
    has_truth: bool  # ground-truth parameters of every agent (synthetic logs; also one without background traffic)
    truth_log: dict | None = None  # the log's true parameters (v0, s0, T, a, b) where known
    truth_city: dict | None = None  # its city's (synthetic cities: one profile per city)
    recording: str = ""  # the recorded log a window was cut from, where the importer names it (nuPlan: metadata.log)


def _logs(plan: ExperimentPlan, out: Path, workers: int, progress: bool) -> list[Log]:
    """Step 1: every log of the experiment with its split (generated splits are made here)."""
    from cosim.scenario import find_scenarios

    folders: dict[str, list[Path]] = {}
    if plan.data.generate:
        from cosim.io.styles import build_style_set, split_jobs

        for split, n, seed in plan.data.generate:
            target = out / "data" / split

            def make(path: Path, n=n, seed=seed, split=split) -> None:
                _say(f"data: generating the {split} split ({n} driver-style logs, seed {seed})")
                truth = build_style_set(path, split_jobs(n, seed), workers=workers, progress=progress)
                for reason in truth["failed"]:
                    _say(f"  left out: {reason}")

            cached_step(target, {"generate": [n, seed]}, make)
            folders[split] = find_scenarios([target])
    else:
        found = find_scenarios([Path(p) for p in plan.data.scenarios])
        folders = {"": found}
    inputs = {split: [(str(f), _DIGESTS.setdefault(str(f), content_hash(f))) for f in fs]
              for split, fs in folders.items()}
    path = out / "logs.json"

    def make(path: Path) -> None:
        _write_json(path, {"logs": [asdict(log) for log in _split_logs(plan, folders)]})

    cached_step(path, {"inputs": inputs, "split": plan.data.split, "group": plan.data.split_group, "seed": plan.seed,
                       "splitter": "recordings, a generator per city"}, make)
    logs = [Log(**row) for row in json.loads(path.read_text())["logs"]]
    ids = [log.id for log in logs]
    if len(set(ids)) != len(ids):
        duplicate = next(i for i in ids if ids.count(i) > 1)
        raise CosimError(f"scenario id {duplicate!r} appears twice among the experiment's logs", plan.path)
    return logs


def _split_logs(plan: ExperimentPlan, folders: dict[str, list[Path]]) -> list[Log]:
    from cosim.scenario import load

    rows = []
    for split, fs in folders.items():
        for folder in fs:
            scenario = load(folder)
            truth = scenario.metadata.get("truth", {})
            interactive = scenario.metadata.get("interactive", truth.get("interactive", False))
            rows.append(Log(scenario.id, str(folder), scenario.city, split, str(scenario.metadata.get("layout", "")),
                            bool(interactive), truth.get("agents") is not None, truth.get("log"), truth.get("city"),
                            str(scenario.metadata.get("log", ""))))
    return assign_splits(plan, rows) if "" in folders else rows


def assign_splits(plan: ExperimentPlan, rows: list[Log]) -> list[Log]:
    """Train / val / test per city by the config's fractions, over groups of logs that must share a split (a seeded
    permutation; every city keeps a test group).

    A log's group is its recording where the importer names one (the windows of one nuPlan log share vehicles and
    seconds of driving), else the first group of the ``split_group`` regex on its id (NGSIM's windows), else the log
    itself. Each city draws from its own generator (the seed and the city's name), so adding a dataset with new
    cities leaves the other cities' splits as they were."""
    train_f, val_f, _ = plan.data.split
    pattern = re.compile(plan.data.split_group) if plan.data.split_group else None
    out = []
    for city in sorted({r.city for r in rows}):
        groups: dict[str, list[Log]] = {}
        for r in sorted((r for r in rows if r.city == city), key=lambda r: r.id):
            match = pattern.match(r.id) if pattern and not r.recording else None
            key = r.recording or (match.group(1) if match and match.groups() else r.id)
            groups.setdefault(key, []).append(r)
        keys = sorted(groups)
        rng = np.random.default_rng([plan.seed, zlib.crc32(city.encode())])
        order = [keys[i] for i in rng.permutation(len(keys))]
        n_train, n_val = round(train_f * len(order)), round(val_f * len(order))
        n_val = max(0, min(n_val, len(order) - 1 - n_train))  # every city keeps a test group
        n_train = min(n_train, len(order) - 1 - n_val)
        for i, key in enumerate(order):
            split = "train" if i < n_train else "val" if i < n_train + n_val else "test"
            out += [replace(r, split=split) for r in groups[key]]
    return sorted(out, key=lambda r: (r.split, r.city, r.id))


def evaluated(plan: ExperimentPlan, logs: list[Log], split: str = "test") -> list[Log]:
    """The logs a split is scored on: interactive only where asked, at most test_logs_per_city per city."""
    chosen = [log for log in logs if log.split == split and (log.interactive or not plan.data.interactive_only)]
    cap = plan.data.test_logs_per_city
    if not cap:
        return chosen
    rng = np.random.default_rng(plan.seed)  # per city a seeded draw of ``cap`` logs, not the first by name
    kept = set()
    for city in sorted({log.city for log in chosen}):
        members = [log.id for log in chosen if log.city == city]
        kept.update(members[i] for i in sorted(rng.permutation(len(members))[:cap]))
    return [log for log in chosen if log.id in kept]


_DIGESTS: dict[str, str] = {}  # folder -> content hash, once per process


def log_digests(logs: list[Log]) -> list[tuple[str, str]]:
    """(log id, content hash) of each log: a step's key names its logs by what they are, not where they lie, so an
    experiment folder copied or moved elsewhere keeps its fits and models."""
    for log in logs:
        if log.folder not in _DIGESTS:
            _DIGESTS[log.folder] = content_hash(log.folder)
    return [(log.id, _DIGESTS[log.folder]) for log in logs]


def _fits(logs: list[Log], out: Path, workers: int, progress: bool) -> dict[str, Path]:
    """Step 2: the city fit of the training logs (all logs where none are training logs), every log's own fit."""
    from cosim.behavior.fit import fit
    from cosim.scenario import load

    train = [log for log in logs if log.split == "train"] or logs
    paths = {}
    for level, members in (("city", train), ("log", logs)):
        def make(path: Path, level=level, members=members) -> None:
            _say(f"fits: {level}-level Eq. 1 fit of {len(members)} logs")
            _write_json(path, fit([load(m.folder) for m in members], level, progress=progress, workers=workers))

        paths[level] = cached_step(out / "fits" / f"{level}.json", {"logs": log_digests(members)}, make)
    return paths


def assigned_clusters(clusters: dict, log_fit: dict, assign: str = "nearest", datas=None) -> dict:
    """A cluster file whose labels cover every fitted log of ``log_fit``. ``assign`` "nearest": the logs the
    centroids were made from keep their k-means label, every other one gets the nearest centroid in the clusters'
    standardised units; "least-cost": every fitted log gets the centroid of least Eq. 1 cost on its motion (with the
    fit's window; ``datas``: a callable giving the ``FollowingData`` of a list of log ids), as ``cosim cluster
    --assign least-cost`` labels the logs a log head learns from. ``assigned`` lists the logs the centroids were
    not made from."""
    from cosim.behavior.cluster import centroid_rows, fitted_rows, least_cost_labels
    from cosim.learning.evaluate import nearest_centroid

    keys, x = fitted_rows(log_fit)
    centroids = centroid_rows(clusters)
    assigned = sorted(k for k in keys if k not in clusters["labels"])
    if assign == "least-cost":
        window_s = float(log_fit.get("window_s", 0.0))
        labels = least_cost_labels(centroids, dict(zip(keys, datas(keys), strict=True)), window_s)
        return {**clusters, "labels": labels, "assigned": assigned, "assignment": "least-cost", "window_s": window_s}
    mean, std = np.array(clusters["mean"]), np.array(clusters["std"])
    nearest = nearest_centroid(x, centroids, mean, std) if len(keys) else np.zeros(0, dtype=int)
    labels = dict(clusters["labels"])
    labels.update({k: int(n) for k, n in zip(keys, nearest, strict=True) if k not in clusters["labels"]})
    return {**clusters, "labels": labels, "assigned": assigned, "assignment": "nearest"}


def following_data_of(logs: list[Log]):
    """A callable giving the ``FollowingData`` of a list of log ids, each log's extracted once (only a least-cost
    assignment that has to be made needs them)."""
    folders = {log.id: log.folder for log in logs}
    made: dict = {}

    def datas(ids: list[str]) -> list:
        from cosim.behavior.fit import following_datas
        from cosim.scenario import load

        missing = [i for i in ids if i not in made]
        made.update(zip(missing, following_datas([load(folders[i]) for i in missing], progress=False),
                        strict=True))
        return [made[i] for i in ids]

    return datas


def _clusters(plan: ExperimentPlan, logs: list[Log], log_fit: Path, cities: list[str]) -> dict[str, Path]:
    """Step 3: ``k<K>`` for K and the sweep's Ks (and ``k<K>-without-<CITY>`` per held-out city), each log in the
    cluster ``plan.assign`` picks."""
    from cosim.behavior.cluster import cluster_rows, fitted_rows

    doc = json.loads(log_fit.read_text())
    train_ids = {log.id for log in logs if log.split == "train"} or {log.id for log in logs}
    city_of = {log.id: log.city for log in logs}
    datas = following_data_of(logs)
    keys, x = fitted_rows(doc)
    out: dict[str, Path] = {}
    wanted = [(f"k{k}", k, "") for k in dict.fromkeys((plan.k, *plan.k_sweep))]
    wanted += [(f"k{plan.k}-without-{c}", plan.k, c) for c in cities]
    for name, k, without in wanted:
        chosen = [i for i, key in enumerate(keys) if key in train_ids and city_of.get(key) != without]

        def make(path: Path, k=k, chosen=chosen, without=without) -> None:
            base = cluster_rows([keys[i] for i in chosen], x[chosen], k, seed=plan.seed,
                                unit="training logs" + (f" outside {without}" if without else ""))
            _write_json(path, assigned_clusters(base, doc, plan.assign, datas))

        out[name] = cached_step(log_fit.parent.parent / "clusters" / f"{name}.json",
                            {"fit": content_hash(log_fit), "k": k, "without": without, "seed": plan.seed,
                             "train": sorted(train_ids), "assign": plan.assign}, make)
    return out


def model_clusters(model: str, log_fit: Path, out: Path, logs: list[Log]) -> Path:
    """A cluster file of a log head's own label space (its centroids, mean and std) with every fitted log of
    ``log_fit`` in its cluster as the head's labels were assigned (nearest, or least Eq. 1 cost: the model.json
    says): the log-oracle-cluster world of a model trained elsewhere."""
    from cosim.learning.predict import resolve

    model_json = resolve(model) / "model.json"
    space = json.loads(model_json.read_text())["labels"]
    if "clusters" not in space:
        raise CosimError("not a log head (its labels have no clusters)", model_json)
    centroids = [dict(c["params"]) for c in space["clusters"]]
    base = {"k": len(centroids), "features": list(PARAM_NAMES), "mean": space["mean"], "std": space["std"],
            "centroids": centroids, "labels": {}, "source": str(model)}
    assign = space.get("assignment", "nearest")

    def make(path: Path) -> None:
        _write_json(path, assigned_clusters(base, json.loads(log_fit.read_text()), assign, following_data_of(logs)))

    return cached_step(out / "clusters" / "model-log.json", {"model": content_hash(model_json),
                                                          "fit": content_hash(log_fit), "assign": assign}, make)


def with_history(logs: list[Log]) -> tuple[list[Log], list[str]]:
    """(the logs with at least one BehaviorNet anchor, notes on those without): a log shorter than the 2 s of
    history and without a logged History (e.g. a short NGSIM window) has no training sample at all; it still
    counts for the fits and the closed loop, only training leaves it out."""
    from cosim.learning.samples import SampleSettings, anchor_steps
    from cosim.scenario import load

    settings = SampleSettings()
    kept = [log for log in logs if anchor_steps(load(log.folder), settings)[1]]
    if len(kept) == len(logs):
        return kept, []
    kept_ids = {log.id for log in kept}
    short = [log.id for log in logs if log.id not in kept_ids]
    return kept, [f"behaviornet: {len(short)} of {len(logs)} training logs have no anchor with "
                  f"{settings.history_steps} steps of history and train no head ({', '.join(short[:3])}"
                  f"{', ...' if len(short) > 3 else ''})"]


def _train(plan: ExperimentPlan, logs: list[Log], fits: dict[str, Path], clusters: dict[str, Path],
           held_out: list[str], out: Path, progress: bool) -> tuple[dict[str, str], list[str]]:
    """Step 4: (model directories by name: city, log, log-without-<CITY> and, for the K sweep, log-k<K>; notes on
    training logs left out)."""
    from cosim.learning.labels import read_labels
    from cosim.learning.samples import SampleSettings
    from cosim.learning.train import TrainOptions, train

    if not plan.models.train:
        return {"city": plan.models.city, "log": plan.models.log}, []
    train_logs, notes = with_history([log for log in logs if log.split == "train"])
    for note in notes:
        _say(note)
    if len(train_logs) < 2:
        raise CosimError("[behaviornet] train = true needs training logs (a train split with 2 or more logs "
                         "that have 2 s of history)", plan.path)
    options = TrainOptions(epochs=plan.models.epochs, lr=plan.models.lr, batch=plan.models.batch, seed=plan.seed,
                           train_every_s=plan.models.train_every_s)
    settings = SampleSettings(leaders=plan.models.leaders)
    jobs = [("city", "city", fits["city"], None, None), ("log", "log", fits["log"], clusters[f"k{plan.k}"], None)]
    jobs += [(f"log-without-{c}", "log", fits["log"], clusters[f"k{plan.k}-without-{c}"], c) for c in held_out]
    if plan.k_sweep_heads:  # the K sweep's log heads (K = plan.k is the log head itself)
        jobs += [(f"log-k{k}", "log", fits["log"], clusters[f"k{k}"], None) for k in plan.k_sweep if k != plan.k]
    models = {}
    for name, head, fit_file, cluster_file, without in jobs:
        members = [log for log in train_logs if log.city != without]
        folders = [Path(log.folder) for log in members]
        files = tuple(f for f in (fit_file, cluster_file) if f is not None)

        def make(path: Path, head=head, fit_file=fit_file, cluster_file=cluster_file, without=without,
                 folders=folders, files=files, name=name) -> None:
            _say(f"behaviornet: training the {name} head on {len(folders)} logs ({options.epochs} epochs at most)")
            labels = read_labels(head, fit_file, cluster_file)
            command = (f"cosim train <{len(folders)} training logs> --head {head} --fits {shlex.quote(str(fit_file))}"
                       + (f" --clusters {shlex.quote(str(cluster_file))}" if cluster_file else "")
                       + f" --epochs {options.epochs} --lr {options.lr} --batch {options.batch} --seed {options.seed}"
                       + f" --train-every-s {options.train_every_s}" + (" --leaders" if settings.leaders else ""))
            train(folders, labels, path, options, settings=settings, hold_out_city=None, label_files=files,
                  command=command, progress=progress, report_epochs=False)

        key = {"logs": log_digests(members), "files": [content_hash(f) for f in files], "options": asdict(options),
               **({"samples": settings.key()} if settings.leaders else {})}  # earlier runs' keys stay as they were
        models[name] = str(cached_step(out / "models" / name, key, make))
    return models, notes


@dataclass(frozen=True)
class Setup:
    """One row of the grid: a named set-up, its agent mode, the logs it is scored on and the part of the report it
    belongs to (main, hold-out:<CITY>, k:<K>)."""

    name: str
    mode: str
    part: str
    sweep: SweepConfig


def _sweep_config(plan: ExperimentPlan, name: str, mode: str, logs: list[Log], options: dict, own_params: str
                  ) -> SweepConfig:
    planner, world = SETUPS[name]
    agents, params = {"NR": ("log", "default"), "R": ("idm", own_params), "R-default": ("idm", "default")}[mode]
    return SweepConfig(f"{name} {mode}", tuple(log.folder for log in logs), (planner,), (agents,), (params,),
                       plan.seeds, (), "absolute", plan.timeout_s, worlds=(world or "default",),
                       planner_options=tuple(sorted(options.items())))


def grid(plan: ExperimentPlan, logs: list[Log], fits: dict[str, Path], clusters: dict[str, Path],
         models: dict[str, str], log_clusters: Path, held_out: list[str]) -> tuple[list[Setup], list[str]]:
    """Every set-up of the closed loop, and notes on set-ups left out (and why)."""
    test = evaluated(plan, logs)
    if not test:
        raise CosimError("no test logs to score (check [data] and interactive_only)", plan.path)
    notes = []
    truth = all(log.has_truth for log in test)
    own = "truth" if truth else f"file:{fits['log']}"
    options = {"city-oracle": {"fits": str(fits["city"])}, "log-oracle": {"fits": str(fits["log"])},
               "log-oracle-cluster": {"fits": str(fits["log"]), "clusters": str(log_clusters)},
               "city-net": {"model": models["city"]}, "log-net": {"model": models["log"]},
               "ensemble": {"model": models["log"]}}
    setups = []
    fitted_cities = set(json.loads(Path(fits["city"]).read_text()).get("params", {}))
    unfitted = sorted({log.city for log in test} - fitted_cities)
    for name in plan.setups:
        if name == "truth" and not truth:
            notes.append("truth: left out (the test logs have no ground-truth parameters: real logs)")
            continue
        logs_of = test
        if name == "city-oracle" and unfitted:  # a city without training logs has no city fit: no oracle there
            logs_of = [log for log in test if log.city in fitted_cities]
            notes.append(f"city-oracle: {len(test) - len(logs_of)} test logs left out, of {', '.join(unfitted)} "
                         "(no training log there, so no city fit)")
        for mode in plan.modes:
            setups.append(Setup(name, mode, "main", _sweep_config(plan, name, mode, logs_of, options.get(name, {}),
                                                                  own)))
    untrained = sorted({log.city for log in test} - {log.city for log in logs if log.split == "train"})
    if held_out and untrained:
        notes.append(f"leave-one-city-out: {', '.join(untrained)} not held out (no training log there: a head "
                     "without it is the all-city head)")
    for city in held_out:
        members = [log for log in test if log.city == city]
        for mode in [m for m in plan.modes if m != "R-default"]:
            setups.append(Setup("log-net", mode, f"hold-out:{city}", _sweep_config(
                plan, "log-net", mode, members, {"model": models[f"log-without-{city}"]}, own)))
    val = evaluated(plan, logs, "val")
    if not val:
        val = test
        notes.append("K sweep: no val split, so it is scored on the test logs")
    val_own = "truth" if all(log.has_truth for log in val) else f"file:{fits['log']}"
    for k in plan.k_sweep:
        setups.append(Setup("log-oracle-cluster", "R", f"k:{k}", _sweep_config(
            plan, "log-oracle-cluster", "R", val, {"fits": str(fits["log"]), "clusters": str(clusters[f"k{k}"])},
            val_own)))
        if plan.k_sweep_heads:
            model = models["log"] if k == plan.k else models[f"log-k{k}"]
            setups.append(Setup("log-net", "R", f"k:{k}", _sweep_config(plan, "log-net", "R", val,
                                                                         {"model": model}, val_own)))
    return setups, notes


def held_out_cities(plan: ExperimentPlan, logs: list[Log]) -> list[str]:
    if not plan.models.train or not plan.models.hold_out:
        return []
    test_cities = sorted({log.city for log in evaluated(plan, logs)})
    trained = {log.city for log in logs if log.split == "train"}
    if "all" in plan.models.hold_out:
        return [c for c in test_cities if c in trained]  # the others are noted by grid()
    unknown = [c for c in plan.models.hold_out if c not in test_cities]
    if unknown:
        raise CosimError(f"[behaviornet] hold_out: no test logs in {', '.join(unknown)} (cities: "
                         f"{', '.join(test_cities)})", plan.path)
    untrained = [c for c in plan.models.hold_out if c not in trained]
    if untrained:
        raise CosimError(f"[behaviornet] hold_out: no training logs in {', '.join(untrained)}, so nothing to hold "
                         "out", plan.path)
    return list(plan.models.hold_out)


def run_experiment(plan: ExperimentPlan, out: Path, workers: int = 2, backend: str = "local",
                   address: str | None = None, progress: bool = True) -> Path:
    """Every step into ``out``; the path of results.md."""
    import time

    from cosim.paper.results import write_results
    from cosim.sweep.execute import run_jobs
    from cosim.sweep.store import read_rows

    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    logs = _logs(plan, out, workers, progress)
    counts = {s: sum(log.split == s for log in logs) for s in ("train", "val", "test")}
    _say(f"data: {len(logs)} logs ({', '.join(f'{n} {s}' for s, n in counts.items())}) in "
         f"{len({log.city for log in logs})} cities")
    fits = _fits(logs, out, workers, progress)
    held_out = held_out_cities(plan, logs)
    clusters = _clusters(plan, logs, fits["log"], held_out)
    models, train_notes = _train(plan, logs, fits, clusters, held_out, out, progress)
    log_clusters = (clusters[f"k{plan.k}"] if plan.models.train
                    else model_clusters(models["log"], fits["log"], out, logs))
    setups, notes = grid(plan, logs, fits, clusters, models, log_clusters, held_out)
    notes = train_notes + notes
    jobs: dict[str, Job] = {}
    setup_keys = []
    for setup in setups:
        setup_jobs = setup.sweep.jobs()
        setup_keys.append([job.key for job in setup_jobs])
        for job in setup_jobs:
            jobs.setdefault(job.key, job)
    _say(f"closed loop: {len(setups)} set-ups, {len(jobs)} runs")
    counts = run_jobs(list(jobs.values()), out / "runs.sqlite", plan.name, plan.timeout_s, workers, backend,
                      address, progress=progress)
    _say(f"closed loop: {counts['done']} run, {counts['skipped']} reused, {counts['failed']} failed")
    rows = {row["job"]: row for row in read_rows(out / "runs.sqlite")}
    machine = {"python": platform.python_version(), "platform": platform.platform(), "cpus": _cpus(),
               "workers": workers, "backend": backend}
    path = write_results(plan, out, logs, setups, setup_keys, rows, fits, clusters, log_clusters, models, held_out,
                         notes, machine)
    _say(f"experiment {plan.name}: {time.perf_counter() - t0:.0f} s -> {path}")
    return path


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)

