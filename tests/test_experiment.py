"""cosim experiment: a --quick run end to end (CI's smoke test), its tables checked against the runs' own rows and
a hand computation, the cache on a rerun, and bad configs."""

import csv
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
STYLES = ROOT / "scenarios" / "synthetic-styles"
CLI = [sys.executable, "-m", "cosim.cli"]

# the full tables would train on generated splits; [quick] is what runs: two cities, four layouts, R mode only
CONFIG = f"""
name = "smoke"
[data]
generate = {{ train = [12, 5], test = [6, 6] }}
[quick.data]
scenarios = {json.dumps([str(STYLES / c / f"{c}-{lay}-00") for c in ("BOS", "LAS")
                         for lay in ("merge", "cutin", "street", "stopgo")])}
split = [0.5, 0.0, 0.5]
[quick.clusters]
k = 2
k_sweep = [2, 3]
k_sweep_heads = true
[quick.behaviornet]
train = true
epochs = 1
leaders = true
hold_out = ["LAS"]
[quick.closed_loop]
setups = ["pdm-closed", "pdm-closed-lc", "city-oracle", "log-oracle-cluster", "log-net"]
modes = ["R"]
timeout_s = 300
"""


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    work = tmp_path_factory.mktemp("experiment")
    config = work / "smoke.toml"
    config.write_text(CONFIG)
    out = work / "out"
    proc = subprocess.run([*CLI, "experiment", str(config), "--out", str(out), "--quick", "--quiet"],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return config, out, proc.stdout


def _rows(out: Path) -> list[dict]:
    with open(out / "rows.csv") as fh:
        return list(csv.DictReader(fh))


def test_quick_run_writes_every_table_and_a_verdict_per_claim(experiment):
    _, out, stdout = experiment
    doc = json.loads((out / "results.json").read_text())
    assert set(doc["tables"]) == {"I", "II", "III", "IV", "V", "VI"}
    assert set(doc["claims"]) == {"cities_differ", "log_clusters_beat_cities", "reactive_world_beats_constant_velocity",
                                  "net_close_to_oracle", "generalises_to_unseen_city"}
    assert set(doc["claims"].values()) <= {"holds", "does not hold", "cannot tell"}
    for name, rows in doc["tables"].items():
        assert rows, f"table {name} is empty"
        for row in rows:
            for value in row.values():
                assert not (isinstance(value, float) and math.isnan(value)), (name, row)
    assert "## Verdicts" in stdout and "## Table VI" in (out / "results.md").read_text()
    assert [row["K"] for row in doc["k_sweep"]] == [2, 3]  # each K with its own log head's R-CLS
    assert all(row["log-net R-CLS"] is not None and row["n"] > 0 for row in doc["k_sweep"])
    assert json.loads((out / "models" / "log-k3" / "model.json").read_text())["labels"]["clusters"][2]
    for figure in ("fig1_min_gap.png", "fig3_tsne.png", "fig3_cluster_min_gap.png"):
        assert (out / "figures" / figure).stat().st_size > 1000


def test_splits_are_disjoint_by_log_and_every_city_is_tested(experiment):
    _, out, _ = experiment
    logs = json.loads((out / "logs.json").read_text())["logs"]
    assert len(logs) == 8
    by_split = {s: {r["id"] for r in logs if r["split"] == s} for s in ("train", "val", "test")}
    assert not by_split["train"] & by_split["test"]
    assert {r["city"] for r in logs if r["split"] == "test"} == {"BOS", "LAS"}
    assert len(by_split["train"]) == 4 and len(by_split["test"]) == 4  # half of each city's four logs


def test_table_rows_are_the_runs_scores(experiment):
    """Table II's R-CLS per set-up is the mean of its test logs' scores in rows.csv (x100), n the logs scored;
    Table IV's difference is the mean of the paired per-log differences, computed here by hand."""
    _, out, _ = experiment
    doc = json.loads((out / "results.json").read_text())
    rows = [r for r in _rows(out) if r["part"] == "main" and r["mode"] == "R"]
    test_ids = {r["id"] for r in json.loads((out / "logs.json").read_text())["logs"] if r["split"] == "test"}
    for row in doc["tables"]["II"]:
        mine = {r["scenario_id"]: float(r["score"]) for r in rows if r["setup"] == row["setup"]}
        assert set(mine) == test_ids
        assert row["n"] == len(test_ids)
        assert row["R-CLS"] == pytest.approx(100 * np.mean(list(mine.values())), abs=0.006)
    net = {r["scenario_id"]: float(r["score"]) for r in rows if r["setup"] == "log-net"}
    oracle = {r["scenario_id"]: float(r["score"]) for r in rows if r["setup"] == "log-oracle-cluster"}
    by_hand = 100 * np.mean([net[k] - oracle[k] for k in test_ids])
    comparison = next(c for c in doc["comparisons"] if c["a"] == "log-net" and c["b"] == "log-oracle-cluster")
    assert comparison["mean"] == pytest.approx(by_hand, abs=0.006)
    assert comparison["lo"] <= comparison["mean"] <= comparison["hi"]


def test_held_out_head_never_saw_its_city(experiment):
    """The leave-one-city-out head's clusters are made without LAS's logs (LAS logs only assigned to them) and it is
    scored on LAS's test logs only."""
    _, out, _ = experiment
    clusters = json.loads((out / "clusters" / "k2-without-LAS.json").read_text())
    made_from = set(clusters["labels"]) - set(clusters["assigned"])
    assert made_from and not any(k.startswith("LAS-") for k in made_from)
    held = [r for r in _rows(out) if r["part"] == "hold-out:LAS"]
    assert held and {r["city"] for r in held} == {"LAS"}
    model = json.loads((out / "models" / "log-without-LAS" / "model.json").read_text())
    assert not any(v.startswith("LAS-") for v in model["training"]["val_logs"])


def test_every_log_is_in_the_cluster_whose_centroid_drives_it_best(experiment):
    """The default assignment: each log, training or test, labelled with the centroid of least Eq. 1 cost on its own
    motion (costs computed here from the definition), as the log head's shipped data is labelled."""
    from cosim.behavior.fit import following_datas, log_cost
    from cosim.core.params import PARAM_NAMES
    from cosim.scenario import load

    _, out, _ = experiment
    clusters = json.loads((out / "clusters" / "k2.json").read_text())
    window_s = json.loads((out / "fits" / "log.json").read_text())["window_s"]
    assert clusters["assignment"] == "least-cost" and clusters["window_s"] == window_s > 0
    logs = {r["id"]: r["folder"] for r in json.loads((out / "logs.json").read_text())["logs"]}
    assert set(clusters["labels"]) == set(logs)  # every log of the experiment is fitted here
    centroids = np.array([[c[k] for k in PARAM_NAMES] for c in clusters["centroids"]])
    for sid, label in clusters["labels"].items():
        costs = log_cost(centroids, following_datas([load(logs[sid])], progress=False)[0], window_s)
        assert costs[label] == costs.min(), sid


# what a rerun writes again: the report, its figures and the run store's journal; every step's output stays untouched
REPORT_FILES = {"results.md", "results.json", "rows.csv", "fig1_min_gap.png", "fig3_tsne.png",
                "fig3_cluster_min_gap.png"}


def _step_outputs(out: Path) -> dict[str, tuple[int, bytes]]:
    return {str(p.relative_to(out)): (p.stat().st_mtime_ns, p.read_bytes()) for p in sorted(out.rglob("*"))
            if p.is_file() and p.name not in REPORT_FILES and not p.name.startswith("runs.sqlite")}


def test_rerun_reuses_every_step_and_gives_the_same_report(experiment):
    """Reuse is checked by what the rerun leaves alone (every fit, cluster file, model and cache key keeps its bytes
    and its modification time), not by how long it takes: a time bound fails on a loaded machine."""
    config, out, _ = experiment
    before, steps = (out / "results.md").read_text(), _step_outputs(out)
    assert any(k.startswith("models/") for k in steps) and any(k.startswith("fits/") for k in steps)
    proc = subprocess.run([*CLI, "experiment", str(config), "--out", str(out), "--quick", "--quiet"],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "0 run," in proc.stdout and "0 failed" in proc.stdout
    assert "fits:" not in proc.stdout and "behaviornet:" not in proc.stdout  # nothing refitted or retrained
    assert (out / "results.md").read_text() == before
    assert _step_outputs(out) == steps


def test_a_copied_experiment_folder_reuses_every_step(experiment, tmp_path):
    config, out, _ = experiment
    moved = tmp_path / "copied"
    shutil.copytree(out, moved)
    proc = subprocess.run([*CLI, "experiment", str(config), "--out", str(moved), "--quick", "--quiet"],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "0 run," in proc.stdout and "0 failed" in proc.stdout  # runs keyed by content, not by path
    assert "fits:" not in proc.stdout and "behaviornet:" not in proc.stdout
    assert (moved / "results.md").read_text() == (out / "results.md").read_text().replace(str(out), str(moved))


def test_example_config_parses_in_both_sizes(tmp_path):
    from cosim.paper.plan import load_plan

    proc = subprocess.run([*CLI, "experiment", "--example", "paper"], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0
    path = tmp_path / "paper.toml"
    path.write_text(proc.stdout)
    full, quick = load_plan(path), load_plan(path, quick=True)
    assert full.k == 16 and full.data.generate and full.models.train and full.k_sweep_heads
    assert full.assign == "least-cost"
    assert quick.data.scenarios == (str(STYLES),) and not quick.models.train


@pytest.mark.parametrize("text, message", [
    ('[data]\nscenarios = ["nowhere-at-all"]', "nothing there"),
    ('[data]\ngenerate = { test = [5, 1] }\nscenarios = ["x"]', "exactly one of generate or scenarios"),
    ('[data]\ngenerate = { train = [5, 1], test = [5, 1] }', "its own seed"),
    (f'[data]\nscenarios = ["{STYLES}"]\n[closed_loop]\nsetups = ["pdm-closed", "telepathy"]', "unknown setups"),
    (f'[data]\nscenarios = ["{STYLES}"]\n[clusters]\nk = 1', "[clusters] k"),
    (f'[data]\nscenarios = ["{STYLES}"]\n[verdicts]\nmargin = nan', "[verdicts] margin"),
    (f'[data]\nscenarios = ["{STYLES}"]\n[clusters]\nassign = "closest"', "[clusters] assign must be"),
    (f'[data]\nscenarios = ["{STYLES}"]\n[clusters]\nk_sweep_heads = true\n[behaviornet]\ntrain = false',
     "k_sweep_heads = true trains a log head per K"),
    (f'bogus = 1\n[data]\nscenarios = ["{STYLES}"]', "unknown keys bogus"),
    (f'[data]\nscenarios = ["{STYLES}"]\nbogus = 1', "unknown keys in [data]: bogus"),
    (f'[data]\nscenarios = ["{STYLES}"]\n[behaviornet]\nleaders = "yes"', "[behaviornet] leaders must be true"),
    ('[data\n', "corrupt experiment config"),
])
def test_bad_configs_get_a_one_line_error_naming_the_file(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "out"
    proc = subprocess.run([*CLI, "experiment", str(path), "--out", str(out)], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2
    assert message in proc.stderr and str(path) in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_the_heads_an_experiment_trains_read_the_leader_channels_it_asks_for(experiment):
    _, out, _ = experiment
    docs = [json.loads(path.read_text()) for path in sorted((out / "models").glob("*/model.json"))]
    assert len(docs) >= 3  # city, log, log-without-LAS (and the K sweep's)
    for doc in docs:
        assert doc["samples"]["leaders"] and doc["architecture"]["leaders"]
        assert doc["training"]["command"].endswith("--leaders")


def test_quick_without_quick_tables_is_refused(tmp_path):
    path = tmp_path / "plain.toml"
    path.write_text(f'[data]\nscenarios = ["{STYLES}"]\n')
    proc = subprocess.run([*CLI, "experiment", str(path), "--out", str(tmp_path / "o"), "--quick"],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2 and "no [quick] tables" in proc.stderr


def test_splits_keep_a_group_together_and_every_city_tested(tmp_path):
    """NGSIM-like ids: the windows of one recording (same prefix) never straddle two splits; each city keeps a test
    log; the fractions are met over groups."""
    from cosim.paper.pipeline import Log, assign_splits
    from cosim.paper.plan import DataPlan, ExperimentPlan

    rows = [Log(f"USA_US101-{rec}_{win}_T-1", "f", "US101", "", "", False, False)
            for rec in range(1, 11) for win in range(1, 4)]
    rows += [Log("solo-1", "f", "TINY", "", "", False, False)]
    plan = ExperimentPlan("t", tmp_path / "x.toml", data=DataPlan(scenarios=("x",), split=(0.6, 0.2, 0.2),
                                                                 split_group=r"^(USA_[A-Za-z0-9]+-[0-9]+)_"))
    out = assign_splits(plan, rows)
    split_of = {}
    for log in out:
        recording = log.id.split("_")[1] if log.city == "US101" else log.id
        split_of.setdefault(recording, set()).add(log.split)
    assert all(len(s) == 1 for s in split_of.values())
    counts = {s: sum(1 for v in split_of.values() if v == {s}) for s in ("train", "val", "test")}
    assert counts == {"train": 6, "val": 2, "test": 3}  # 10 recordings 6/2/2 plus the lone TINY log as test
    assert next(log for log in out if log.city == "TINY").split == "test"
    again = assign_splits(plan, list(reversed(rows)))
    assert sorted((log.id, log.split) for log in again) == sorted((log.id, log.split) for log in out)


def test_splits_keep_a_recordings_windows_together_and_other_cities_unmoved(tmp_path):
    """nuPlan-like windows (ids are tokens; metadata.log names the recording): a recording's windows share a split
    whatever the regex says; adding a city leaves the other cities' splits as they were."""
    from cosim.paper.pipeline import Log, assign_splits
    from cosim.paper.plan import DataPlan, ExperimentPlan

    windows = [Log(f"{rec:02d}{win:02d}token", "f", "us-pa-pittsburgh-hazelwood", "", "", False, False,
                   recording=f"2021.08.24.veh-{rec}") for rec in range(5) for win in range(6)]
    others = [Log(f"scene-{i}", "f", "boston", "", "", False, False) for i in range(10)]
    plan = ExperimentPlan("t", tmp_path / "x.toml", data=DataPlan(scenarios=("x",), split=(0.4, 0.2, 0.4),
                                                                 split_group=r"^([0-9]{2})"))
    out = assign_splits(plan, windows + others)
    split_of: dict[str, set[str]] = {}
    for log in out:
        if log.recording:
            split_of.setdefault(log.recording, set()).add(log.split)
    assert all(len(s) == 1 for s in split_of.values()) and len(split_of) == 5
    assert sorted(next(iter(s)) for s in split_of.values()) == ["test", "test", "train", "train", "val"]
    boston = {log.id: log.split for log in out if log.city == "boston"}
    alone = {log.id: log.split for log in assign_splits(plan, others)}
    more = [Log(f"a-{i}", "f", "austin", "", "", False, False) for i in range(7)]  # sorts before boston
    assert boston == alone == {log.id: log.split for log in assign_splits(plan, more + others) if log.city == "boston"}


def _first_steps(tracks, steps: int):
    """The tracks' first ``steps`` steps."""
    import dataclasses

    return dataclasses.replace(tracks, **{name: getattr(tracks, name)[:, :steps]
                                          for name in ("x", "y", "yaw", "vx", "vy", "valid")})


def test_training_leaves_out_logs_shorter_than_the_history(tmp_path):
    """A 1.5 s log with no logged History (like NGSIM's shortest windows) has no BehaviorNet anchor: training
    leaves it out with a note naming it, the full-length log stays."""
    import dataclasses

    from cosim.paper.pipeline import Log, with_history
    from cosim.scenario import load, save

    full = load(STYLES / "BOS" / "BOS-merge-00")
    short = dataclasses.replace(full, id="BOS-short", history=None, traffic_lights=None,
                                ego=_first_steps(full.ego, 15), agents=_first_steps(full.agents, 15))
    save(short, tmp_path / "short")
    logs = [Log(full.id, str(STYLES / "BOS" / "BOS-merge-00"), "BOS", "train", "merge", True, True),
            Log("BOS-short", str(tmp_path / "short"), "BOS", "train", "merge", True, True)]
    kept, notes = with_history(logs)
    assert [log.id for log in kept] == [full.id]
    assert len(notes) == 1 and "1 of 2 training logs" in notes[0] and "BOS-short" in notes[0]


def test_setups_that_cannot_exist_for_a_city_are_left_out_with_a_note(tmp_path):
    """A test city without training logs has no city fit (no city oracle there) and nothing to hold out: the grid
    leaves those runs out and says so, rather than failing them."""
    from cosim.paper.pipeline import Log, grid, held_out_cities
    from cosim.paper.plan import ExperimentPlan, ModelPlan

    logs = [Log("a-train", "f/a1", "A", "train", "", False, False),
            Log("a-test", "f/a2", "A", "test", "", False, False), Log("b-test", "f/b1", "B", "test", "", False, False)]
    city_fits = tmp_path / "city.json"
    city_fits.write_text(json.dumps({"level": "city", "params": {"A": {"v0": 10.0}}}))
    plan = ExperimentPlan("t", tmp_path / "x.toml", models=ModelPlan(train=True, hold_out=("all",)),
                          setups=("pdm-closed", "city-oracle"), modes=("R",), k_sweep=())
    held_out = held_out_cities(plan, logs)
    assert held_out == ["A"]
    models = {"city": "m/city", "log": "m/log", "log-without-A": "m/log-a"}
    setups, notes = grid(plan, logs, {"city": city_fits, "log": tmp_path / "log.json"}, {}, models,
                         tmp_path / "k.json", held_out)
    scenarios = {(s.name, s.part): s.sweep.scenarios for s in setups}
    assert scenarios[("pdm-closed", "main")] == ("f/a2", "f/b1")
    assert scenarios[("city-oracle", "main")] == ("f/a2",)
    assert scenarios[("log-net", "hold-out:A")] == ("f/a2",)
    assert any("city-oracle: 1 test logs left out, of B" in n for n in notes)
    assert any("B not held out" in n for n in notes)
    with pytest.raises(Exception, match="no training logs in B"):
        held_out_cities(ExperimentPlan("t", tmp_path / "x.toml", models=ModelPlan(train=True, hold_out=("B",))), logs)


def test_each_mode_drives_the_agents_it_names(tmp_path):
    """NR replays the log; R drives SUMO's IDM agents with the logs' own parameters (the truth where every test log
    has one, else each log's fit); R-default with nuPlan's defaults, as nuPlan's own R-CLS."""
    from cosim.paper.pipeline import Log, grid
    from cosim.paper.plan import ExperimentPlan, ModelPlan

    city_fits = tmp_path / "city.json"
    city_fits.write_text(json.dumps({"level": "city", "params": {"A": {"v0": 10.0}}}))
    plan = ExperimentPlan("t", tmp_path / "x.toml", models=ModelPlan(train=True, hold_out=()),
                          setups=("pdm-closed",), modes=("NR", "R", "R-default"), k_sweep=())
    for truth, own in ((True, "truth"), (False, f"file:{tmp_path / 'log.json'}")):
        logs = [Log(f"a-{split}", f"f/{split}", "A", split, "", True, truth) for split in ("train", "test")]
        fits = {"city": city_fits, "log": tmp_path / "log.json"}
        setups, _ = grid(plan, logs, fits, {}, {"city": "m/c", "log": "m/l"}, tmp_path / "k.json", [])
        agents = {s.mode: (s.sweep.agents, s.sweep.params) for s in setups if s.part == "main"}
        assert agents == {"NR": (("log",), ("default",)), "R": (("idm",), (own,)),
                          "R-default": (("idm",), ("default",))}


def test_k_sweep_heads_score_a_log_head_trained_per_k_on_val(tmp_path):
    """With k_sweep_heads the K sweep scores log-net on the val logs with the head trained for each K (the log
    head itself for the config's K), beside the log-oracle-cluster world of each K's clusters."""
    from cosim.paper.pipeline import Log, grid
    from cosim.paper.plan import ExperimentPlan, ModelPlan

    logs = [Log("a-train", "f/a1", "A", "train", "", True, False), Log("a-val", "f/a2", "A", "val", "", True, False),
            Log("a-test", "f/a3", "A", "test", "", True, False)]
    city_fits = tmp_path / "city.json"
    city_fits.write_text(json.dumps({"level": "city", "params": {"A": {"v0": 10.0}}}))
    plan = ExperimentPlan("t", tmp_path / "x.toml", models=ModelPlan(train=True, hold_out=()), k=8,
                          setups=("pdm-closed",), modes=("R",), k_sweep=(4, 8), k_sweep_heads=True)
    models = {"city": "m/city", "log": "m/log", "log-k4": "m/log-k4"}
    clusters = {"k4": tmp_path / "k4.json", "k8": tmp_path / "k8.json"}
    setups, _ = grid(plan, logs, {"city": city_fits, "log": tmp_path / "log.json"}, clusters, models,
                     tmp_path / "k.json", [])
    sweep = {(s.name, s.part): (s.sweep.scenarios, dict(s.sweep.planner_options)) for s in setups
             if s.part.startswith("k:")}
    assert sweep[("log-net", "k:4")] == (("f/a2",), {"model": "m/log-k4"})
    assert sweep[("log-net", "k:8")] == (("f/a2",), {"model": "m/log"})
    assert sweep[("log-oracle-cluster", "k:4")][1]["clusters"] == str(clusters["k4"])
    assert len(sweep) == 4



def test_the_ordering_is_also_checked_on_the_interactive_logs_alone(tmp_path):
    """Where the test split mixes interactive and free-flow logs, the paper's ordering (and truth over PDM-Closed)
    is also compared on the interactive logs only: n and the mean difference are those of the interactive logs,
    computed here by hand."""
    from types import SimpleNamespace

    from cosim.paper.pipeline import Log
    from cosim.paper.plan import ExperimentPlan
    from cosim.paper.results import Scores, _claims

    ids = [f"x{i}" for i in range(6)]
    logs = [Log(i, f"f/{i}", "A", "test", "merge" if n < 4 else "street", n < 4, True) for n, i in enumerate(ids)]
    rng = np.random.default_rng(3)
    setups, keys, rows = [], [], {}
    for name in ("pdm-closed", "pdm-closed-lc", "log-net", "log-oracle-cluster", "truth"):
        setups.append(SimpleNamespace(name=name, mode="R", part="main"))
        keys.append([f"{name}/{i}" for i in ids])
        for i in ids:
            rows[f"{name}/{i}"] = {"status": "done", "score": float(rng.uniform(0.5, 1.0)), "scenario_id": i,
                                   "city": "A", "timing": "{}"}
    fits = tmp_path / "log.json"
    fits.write_text(json.dumps({"params": {}}))
    plan = ExperimentPlan("t", tmp_path / "x.toml", modes=("R",), k_sweep=())
    comparisons, _ = _claims(plan, Scores(setups, keys, rows), logs, {"log": fits}, [], 1.0, 200)
    row = next(c for c in comparisons if c["claim"] == "ordering on the interactive logs: pdm-closed < truth")
    by_hand = 100 * np.mean([rows[f"truth/{i}"]["score"] - rows[f"pdm-closed/{i}"]["score"] for i in ids[:4]])
    assert row["n"] == 4 and row["mean"] == pytest.approx(by_hand, abs=0.006)  # rounded to 0.01
    everything = next(c for c in comparisons if c["claim"] == "ordering: pdm-closed < log-net")
    assert everything["n"] == 6
    assert sum(c["claim"].startswith("ordering on the interactive logs") for c in comparisons) == 5


def test_a_comparison_names_the_logs_it_rests_on():
    """decided_by counts the logs whose own difference exceeds half a point and names the largest first; computed
    here by hand on four logs (x100: 0, -50, +0.4, +2)."""
    from cosim.paper.results import decided_by

    a = {"x": 1.0, "y": 0.5, "z": 0.904, "w": 0.92, "only-in-a": 0.0}
    b = {"x": 1.0, "y": 1.0, "z": 0.9, "w": 0.9}
    assert decided_by(a, b) == "2 of 4: y (-50.0), w (+2.0)"
    assert decided_by(b, b) == "no log by more than 0.5"
    many = {f"l{i}": 1.0 for i in range(5)}
    assert decided_by(many, {k: 0.0 for k in many}) == ("5 of 5: l0 (+100.0), l1 (+100.0), l2 (+100.0), ...")
