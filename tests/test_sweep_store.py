"""The results store shared by several sweeps: claims in one transaction, a failure never overwrites `done`, every
job runs once; job keys follow the content of every input file; the schema is versioned; odd paths are proper
URIs."""

import ast
import json
import shutil
import sqlite3
import subprocess
import sys
import time

import pytest
from conftest import ROOT, SHIPPED
from sweep_helpers import failing_job

from cosim.errors import CosimError
from cosim.sweep.config import load_config
from cosim.sweep.execute import run_sweep
from cosim.sweep.store import COLUMNS, SCHEMA_VERSION, ResultStore, read_rows

PIT = SHIPPED / "PIT" / "PIT-straight3-00"


def _config(tmp_path, name, s0, params="truth"):
    path = tmp_path / f"{name}.toml"
    path.write_text(f'name = "{name}"\nscenarios = ["{PIT}"]\nplanners = ["log-replay"]\nagents = ["idm"]\n'
                    f'params = ["{params}"]\ntimeout_s = 60\n[grid]\ns0 = {s0}\n')
    return path


def _sweep_process(config, db, job_fn):
    script = ("import sys; sys.path.insert(0, 'tests'); import sweep_helpers; "
              "from cosim.sweep.config import load_config; from cosim.sweep.execute import run_sweep; "
              f"print(run_sweep(load_config({str(config)!r}), {str(db)!r}, workers=1, progress=False, "
              f"job_fn=sweep_helpers.{job_fn}))")
    return subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.PIPE, text=True)


def test_two_sweeps_at_once_one_failing_keep_every_done_row_and_run_each_job_once(tmp_path):
    db = tmp_path / "shared.sqlite"
    good = _config(tmp_path, "good", "[0.5, 1.0, 2.0, 2.5]")  # s0 1.0 and 2.0 are in both sweeps
    bad = _config(tmp_path, "bad", "[1.0, 2.0, 3.0, 3.5]")
    a = _sweep_process(good, db, "slow_job")
    time.sleep(0.5)
    b = _sweep_process(bad, db, "failing_job")
    out_a, out_b = a.communicate(timeout=300)[0], b.communicate(timeout=300)[0]
    assert a.returncode == 0 and b.returncode == 0
    rows = read_rows(db)
    overrides = [json.loads(r["overrides"])["s0"] for r in rows]
    assert sorted(overrides) == [0.5, 1.0, 2.0, 2.5, 3.0, 3.5]  # one row per job
    assert all(r["attempts"] == 1 for r in rows) and {r["status"] for r in rows} <= {"done", "failed"}
    by = {json.loads(r["overrides"])["s0"]: r for r in rows}
    assert by[0.5]["status"] == by[2.5]["status"] == "done" and by[3.0]["status"] == by[3.5]["status"] == "failed"
    counts_a, counts_b = (ast.literal_eval(out.strip().splitlines()[-1]) for out in (out_a, out_b))
    assert counts_a["done"] + counts_b["failed"] == 6  # the shared jobs ran in exactly one of the two sweeps
    done = {r["job"]: r["finished_at"] for r in rows if r["status"] == "done"}
    # the failing sweep again, retrying its failures: it never touches the done rows
    again = run_sweep(load_config(bad), db, workers=1, progress=False, retry_failed=True, job_fn=failing_job)
    assert again["done"] == 0 and again["failed"] == 4 - sum(by[v]["status"] == "done" for v in (1.0, 2.0))
    after = {r["job"]: r for r in read_rows(db)}
    assert all(after[job]["status"] == "done" and after[job]["finished_at"] == t for job, t in done.items())


def test_a_refit_is_a_new_job(tmp_path):
    fit = tmp_path / "fit.json"
    entry = {"v0": 10.0, "s0": 2.0, "T": 0.5, "a": 1.5, "b": 3.0, "error": 0.1, "n_agents": 5}
    fit.write_text(json.dumps({"level": "city", "params": {"PIT": entry}}))
    config = _config(tmp_path, "fit", "[1.0]", params=f"file:{fit}")
    keys = [j.key for j in load_config(config).jobs()]
    assert keys == [j.key for j in load_config(config).jobs()]
    fit.write_text(json.dumps({"level": "city", "params": {"PIT": {**entry, "T": 0.9}}}))
    assert set(keys).isdisjoint(j.key for j in load_config(config).jobs())
    assert any(str(fit.resolve()) == path for job in load_config(config).jobs() for path, _ in job.inputs)


def _moved_copy(tmp_path, name):
    """A folder holding a copy of PIT-straight3-00, a fit file and a sweep config naming both, and its store."""
    folder = tmp_path / name
    shutil.copytree(PIT, folder / PIT.name)
    entry = {"v0": 10.0, "s0": 2.0, "T": 0.5, "a": 1.5, "b": 3.0, "error": 0.1, "n_agents": 5}
    (folder / "fit.json").write_text(json.dumps({"level": "city", "params": {"PIT": entry}}))
    return _folder_config(folder), folder / "runs.sqlite"


def _folder_config(folder):
    config = folder / "sweep.toml"
    config.write_text(f'name = "moved"\nscenarios = ["{PIT.name}"]\nplanners = ["log-replay"]\nagents = ["idm"]\n'
                      f'params = ["file:{folder / "fit.json"}"]\ntimeout_s = 60\n[grid]\ns0 = [1.0]\n')
    return load_config(config)


def test_a_store_moved_with_its_inputs_finds_every_finished_job(tmp_path):
    config, db = _moved_copy(tmp_path, "first")
    assert run_sweep(config, db, workers=1, progress=False)["done"] == 1
    first_scenario = config.jobs()[0].scenario
    shutil.copytree(tmp_path / "first", tmp_path / "elsewhere")
    shutil.rmtree(tmp_path / "first")  # nothing of the first place is left to read
    moved, moved_db = _folder_config(tmp_path / "elsewhere"), tmp_path / "elsewhere" / "runs.sqlite"
    assert moved.jobs()[0].scenario != first_scenario  # the same job under another path
    counts = run_sweep(moved, moved_db, workers=1, progress=False)
    assert counts["done"] == 0 and counts["skipped"] == 1
    # and the content still counts: another fit in the moved folder is another job
    fit = tmp_path / "elsewhere" / "fit.json"
    fit.write_text(fit.read_text().replace('"T": 0.5', '"T": 0.9'))
    assert run_sweep(_folder_config(tmp_path / "elsewhere"), moved_db, workers=1, progress=False)["done"] == 1


def test_schema_2_rows_get_their_jobs_keys_and_duplicates_keep_the_done_one(tmp_path):
    config, db = _moved_copy(tmp_path, "here")
    run_sweep(config, db, workers=1, progress=False)
    job = config.jobs()[0]
    con = sqlite3.connect(db)
    row = dict(zip(COLUMNS, con.execute(f"SELECT {', '.join(COLUMNS)} FROM jobs").fetchone(), strict=True))
    # as a schema-2 store held it: keyed with paths; beside it a failed row of the same job under another folder
    con.execute("UPDATE jobs SET job = 'path-keyed-done'")
    here = str((tmp_path / "here").resolve())
    other = {**row, "job": "path-keyed-failed", "status": "failed", "finished_at": row["finished_at"] + 1,
             "config": row["config"].replace(here, "/elsewhere" + here),
             "inputs": json.dumps([["/elsewhere" + path, digest] for path, digest in json.loads(row["inputs"])])}
    assert other["config"] != row["config"]
    con.execute(f"INSERT INTO jobs ({', '.join(COLUMNS)}) VALUES ({', '.join('?' * len(COLUMNS))})",
                [other[c] for c in COLUMNS])
    con.execute("PRAGMA user_version = 2")
    con.commit()
    con.close()
    ResultStore(db).close()
    rows = read_rows(db)
    assert [(r["job"], r["status"], r["finished_at"]) for r in rows] == [(job.key, "done", row["finished_at"])]
    assert run_sweep(config, db, workers=1, progress=False)["done"] == 0


def test_schema_1_is_migrated_and_a_newer_schema_refused(tmp_path):
    old = tmp_path / "old.sqlite"
    con = sqlite3.connect(old)
    v1 = [c for c in COLUMNS if c not in ("inputs", "claimed_by", "claimed_at")]
    con.execute(f"CREATE TABLE jobs ({', '.join(c + (' PRIMARY KEY' if c == 'job' else '') for c in v1)})")
    con.execute("INSERT INTO jobs (job, status, score) VALUES ('abc', 'done', 0.9)")
    con.commit()
    con.close()
    ResultStore(old).close()
    con = sqlite3.connect(old)
    assert con.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    assert con.execute("SELECT status, score, claimed_by FROM jobs").fetchall() == [("done", 0.9, None)]
    con.close()
    newer = tmp_path / "newer.sqlite"
    con = sqlite3.connect(newer)
    con.execute("PRAGMA user_version = 99")
    con.close()
    with pytest.raises(CosimError, match="schema 99, newer than"):
        ResultStore(newer)


def test_paths_with_uri_characters_open_the_right_file(tmp_path):
    folder = tmp_path / "odd #1 ?x"
    db = folder / "r.sqlite"
    run_sweep(load_config(_config(tmp_path, "odd", "[1.0]")), db, workers=1, progress=False)
    assert not (tmp_path / "odd ").exists()
    rows = read_rows(db)
    assert len(rows) == 1 and rows[0]["status"] == "done"


def test_report_keeps_scale_and_absolute_overrides_of_one_value_apart(tmp_path):
    from cosim.viz.sweep_report import write_report

    db = tmp_path / "r.sqlite"
    for mode in ("absolute", "scale"):
        path = _config(tmp_path, mode, "[2.0]")
        path.write_text(path.read_text().replace("[grid]\n", f'[grid]\nmode = "{mode}"\n'))
        run_sweep(load_config(path), db, workers=1, progress=False)
    text = write_report(db, tmp_path / "rep").read_text()
    assert "| log-replay / idm:truth (absolute) |" in text and "| log-replay / idm:truth (scale) |" in text


def test_a_planner_whose_results_moved_runs_again_and_the_others_keep_their_runs(tmp_path, monkeypatch):
    """A change of cosim that moves a planner's results raises its RESULTS_REVISION: a store made before hands
    back none of that planner's runs, and a run folder's finished run is not reused; other planners are untouched."""
    from cosim.core.run import RESULTS_REVISION, RunConfig
    from cosim.experiment.runner import finished_run, run_scenario

    config = _config(tmp_path, "revision", "[1.0]")
    db = tmp_path / "runs.sqlite"
    assert run_sweep(load_config(config), db, workers=1, progress=False)["done"] == 1
    assert run_sweep(load_config(config), db, workers=1, progress=False)["skipped"] == 1
    other = _config(tmp_path, "other", "[1.0]").read_text().replace('"log-replay"', '"idm-pdm"')
    (tmp_path / "other.toml").write_text(other)
    other_keys = [j.key for j in load_config(tmp_path / "other.toml").jobs()]
    run_scenario(PIT, RunConfig(), tmp_path / "folder")
    assert finished_run(PIT, RunConfig(), tmp_path / "folder") is not None

    monkeypatch.setitem(RESULTS_REVISION, "log-replay", RESULTS_REVISION.get("log-replay", 0) + 1)
    assert run_sweep(load_config(config), db, workers=1, progress=False)["done"] == 1
    assert [j.key for j in load_config(tmp_path / "other.toml").jobs()] == other_keys
    assert finished_run(PIT, RunConfig(), tmp_path / "folder") is None
    run_scenario(PIT, RunConfig(), tmp_path / "folder")
    assert finished_run(PIT, RunConfig(), tmp_path / "folder").revision == RESULTS_REVISION["log-replay"]
