"""Sweeps: config expansion, the results store under crashes, hangs, kills and readers, backends, export, report."""

import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import ROOT, SHIPPED
from sweep_helpers import misbehaving_job

from cosim.core.history import SimulationHistory
from cosim.errors import CosimError
from cosim.experiment.runner import RunConfig, simulate
from cosim.scenario import load
from cosim.sweep.config import example_text, load_config
from cosim.sweep.execute import run_sweep
from cosim.sweep.store import read_rows

PIT = SHIPPED / "PIT" / "PIT-straight3-00"
BOS = SHIPPED / "BOS" / "BOS-onramp-01"


def _config(tmp_path, scenarios, grid="", name="t.toml", **keys):
    """A sweep config file: the defaults below, ``keys`` replacing them, then the [grid] table."""
    doc = {"name": '"test"', "scenarios": keys.pop("scenario_paths", str([str(s) for s in scenarios])),
           "planners": '["log-replay", "idm"]', "agents": '["idm"]', "params": '["truth"]', "timeout_s": "60", **keys}
    path = tmp_path / name
    path.write_text("".join(f"{k} = {v}\n" for k, v in doc.items()) + (f"[grid]\n{grid}\n" if grid else ""))
    return path


def test_jobs_expand_as_the_product_and_log_agents_skip_the_grid(tmp_path):
    path = _config(tmp_path, [PIT, BOS], 'mode = "scale"\ns0 = [0.5, 1.0, 2.0]', agents='["log", "idm"]',
                   seeds="[0, 1]")
    jobs = load_config(path).jobs()
    # 2 scenarios x 2 planners x 2 seeds x (1 for log agents + 3 grid values for idm agents)
    assert len(jobs) == 2 * 2 * 2 * (1 + 3) == len({j.key for j in jobs})
    assert {j.config.overrides for j in jobs if j.config.agents == "idm"} == {(("s0", v),) for v in (0.5, 1.0, 2.0)}
    assert all(j.config.overrides == () for j in jobs if j.config.agents == "log")
    assert [j.key for j in jobs] == [j.key for j in load_config(path).jobs()]  # stable identities
    example = tmp_path / "example.toml"
    example.write_text(example_text())
    assert len(load_config(example).jobs()) == 5 * 2 * 4  # 5 cities' intersection logs x 2 planners x 4 points


@pytest.mark.parametrize("keys, grid, fragment", [
    ({"colour": '"red"'}, "", "unknown keys colour"),
    ({"timeout_s": "-1"}, "", "'timeout_s' must be a positive"),
    ({}, "headway = [1.0]", "unknown grid parameter 'headway'"),
    ({}, 'mode = "relative"\ns0 = [1.0]', "grid mode must be absolute or scale"),
    ({}, "s0 = [-3.0]", "outside the plausible range"),
    ({"planners": '["teleporter"]'}, "", "unknown planner"),
    ({"scenario_paths": '["nowhere/*"]'}, "", "no such file or folder"),
    ({"seeds": "[1.5]"}, "", "'seeds' must be a non-empty list of integers"),
])
def test_bad_configs_give_one_line_errors(tmp_path, keys, grid, fragment):
    path = _config(tmp_path, [PIT], grid, **keys)
    with pytest.raises(CosimError, match=fragment) as info:
        load_config(path)
    assert "t.toml" in str(info.value) and "\n" not in str(info.value)
    (tmp_path / "bad.toml").write_text("name = ")
    with pytest.raises(CosimError, match="corrupt sweep config"):
        load_config(tmp_path / "bad.toml")


def test_rows_hold_the_run_and_a_rerun_skips_them(tmp_path):
    path = _config(tmp_path, [PIT], "s0 = [1.0, 3.0]")
    db = tmp_path / "r.sqlite"
    counts = run_sweep(load_config(path), db, workers=2, progress=False)
    assert counts == {"jobs": 4, "skipped": 0, "elsewhere": 0, "done": 4, "failed": 0}
    rows = read_rows(db)
    assert len(rows) == 4 and {r["status"] for r in rows} == {"done"}
    row = next(r for r in rows if r["planner"] == "idm" and '"s0": 3.0' in r["overrides"])
    direct, _ = simulate(load(PIT), RunConfig("idm", "idm", "truth", 0, False, (("s0", 3.0),)))
    assert row["score"] == pytest.approx(float(direct.metrics["score"]))
    assert row["ade_m"] == pytest.approx(direct.realism["ade_m"])
    assert run_sweep(load_config(path), db, workers=2, progress=False)["skipped"] == 4
    assert sqlite3.connect(db).execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_crash_hang_and_corrupt_scenario_are_recorded_and_the_sweep_goes_on(tmp_path):
    folders = {}
    for name in ("crash-a", "hang-b", "corrupt-c", "good-d"):
        folders[name] = tmp_path / "scen" / name
        shutil.copytree(PIT, folders[name])
    (folders["corrupt-c"] / "arrays.npz").write_bytes(b"\x00" * 100)  # loads fine at config time, fails in the job
    path = _config(tmp_path, [tmp_path / "scen" / "*"], planners='["log-replay"]', timeout_s="8")
    db = tmp_path / "r.sqlite"
    counts = run_sweep(load_config(path), db, workers=2, progress=False, job_fn=misbehaving_job)
    assert counts["done"] == 1 and counts["failed"] == 3
    errors = {os.path.basename(r["scenario"]): r["error"] for r in read_rows(db)}
    assert errors["good-d"] is None
    assert errors["crash-a"] == "worker crashed (exit code 3)"
    assert errors["hang-b"].startswith("timeout")
    assert "corrupt array file" in errors["corrupt-c"]
    shutil.rmtree(folders["corrupt-c"])
    shutil.copytree(PIT, folders["corrupt-c"])
    again = run_sweep(load_config(path), db, workers=2, progress=False, retry_failed=True, job_fn=misbehaving_job)
    assert again["skipped"] == 1 and again["done"] == 1 and again["failed"] == 2
    rows = read_rows(db)
    attempts = {os.path.basename(r["scenario"]): r["attempts"] for r in rows
                if os.path.basename(r["scenario"]) != "corrupt-c"}
    assert attempts == {"good-d": 1, "crash-a": 2, "hang-b": 2}
    # the repaired scenario has other content, so it is another job: the corrupt one's failure stays on record
    repaired = sorted((r["status"], r["attempts"]) for r in rows if os.path.basename(r["scenario"]) == "corrupt-c")
    assert repaired == [("done", 1), ("failed", 1)]


def test_kill_minus_nine_loses_nothing_finished_and_readers_read_meanwhile(tmp_path):
    path = _config(tmp_path, [PIT, BOS], "s0 = [0.5, 1.0, 2.0]")
    db = tmp_path / "r.sqlite"
    script = ("import sys; sys.path.insert(0, 'tests'); from sweep_helpers import slow_job; "
              "from cosim.sweep.config import load_config; from cosim.sweep.execute import run_sweep; "
              f"run_sweep(load_config({str(path)!r}), {str(db)!r}, workers=2, progress=False, job_fn=slow_job)")
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, start_new_session=True)
    seen: list[dict] = []
    deadline = time.time() + 120
    while time.time() < deadline and len(seen) < 3:
        time.sleep(0.3)
        if db.exists():
            try:
                seen = [r for r in read_rows(db) if r["status"] == "done"]  # a reader while the sweep writes
            except CosimError:
                seen = []
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert 3 <= len(seen) < 12, "the sweep should have been killed part-way"
    rows = read_rows(db)
    before = {r["job"]: r["finished_at"] for r in rows if r["status"] == "done"}
    assert {r["status"] for r in rows} == {"done", "running"}  # the dead sweep's claims, taken over below
    counts = run_sweep(load_config(path), db, workers=2, progress=False)
    rows = read_rows(db)
    assert len(rows) == 12 == len({r["job"] for r in rows}) and counts["skipped"] == len(before)
    assert all(r["status"] == "done" for r in rows)
    assert all(next(r for r in rows if r["job"] == job)["finished_at"] == t for job, t in before.items())


def test_ray_backend_gives_the_local_rows(tmp_path):
    ray = pytest.importorskip("ray")
    # a generous timeout: on a loaded machine Ray's workers start slowly, and a timed-out job is not what this
    # compares (a CI run beside two other experiments timed one out at the default 60 s)
    path = _config(tmp_path, [PIT], "s0 = [0.5, 2.0]", timeout_s="600")
    local, remote = tmp_path / "local.sqlite", tmp_path / "ray.sqlite"
    run_sweep(load_config(path), local, workers=2, progress=False)
    try:
        run_sweep(load_config(path), remote, workers=2, backend="ray", progress=False)
    finally:
        ray.shutdown()
    keep = ("job", "status", "score", "ade_m", "fde_m", "collisions", "teleports", "validity", "config")
    a = [{k: r[k] for k in keep} for r in read_rows(local)]
    b = [{k: r[k] for k in keep} for r in read_rows(remote)]
    assert a == b and len(a) == 4


def test_export_report_and_render(tmp_path):
    path = _config(tmp_path, [PIT], "s0 = [0.5, 2.0]\nT = [0.5, 1.5]")
    db = tmp_path / "r.sqlite"
    run_sweep(load_config(path), db, workers=2, progress=False)
    cli = [sys.executable, "-m", "cosim.cli"]
    for fmt in ("csv", "parquet"):
        proc = subprocess.run([*cli, "export", str(db), "--format", fmt, "--out", str(tmp_path / f"r.{fmt}")],
                              capture_output=True, text=True)
        assert proc.returncode == 0 and "8 rows" in proc.stdout, proc.stderr
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "r.parquet")
    assert table.num_rows == 8 and "score" in table.column_names
    proc = subprocess.run([*cli, "report", str(db), "--out", str(tmp_path / "rep")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    names = {p.name for p in (tmp_path / "rep").iterdir()}
    assert {"report.md", "sensitivity_s0.png", "sensitivity_T.png", "heatmap_T_s0.png"} <= names
    assert "| idm / idm:truth (absolute) |" in (tmp_path / "rep" / "report.md").read_text()
    run = tmp_path / "run"
    subprocess.run([*cli, "run", str(PIT), "--planner", "pdm-closed", "--agents", "idm", "--params", "truth", "--out",
                    str(run), "--quiet", "--fcd"], check=True, capture_output=True)
    assert (run / PIT.name / "fcd.xml").stat().st_size > 0
    proc = subprocess.run([*cli, "report", str(run), "--out", str(tmp_path / "rep-run")], capture_output=True,
                          text=True)
    assert proc.returncode == 0 and "| pdm-closed / idm:truth |" in (tmp_path / "rep-run" / "report.md").read_text()
    history = SimulationHistory.load(run / PIT.name / "history.npz")
    assert history.proposals.shape[:2] == (load(PIT).num_steps - 1, 15)  # PDM-Closed's 15 proposals per step
    for suffix in ("png", "gif"):
        out = tmp_path / f"r.{suffix}"
        proc = subprocess.run([*cli, "render", str(run / PIT.name), "--out", str(out), "--fps", "20", "--plans"],
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        assert out.read_bytes()[:4] in (b"\x89PNG", b"GIF8")
    from PIL import Image

    with Image.open(tmp_path / "r.gif") as gif:
        assert gif.n_frames == load(PIT).num_steps
    # a fixed frame keeps the map still: only the vehicles change between the first and last frames, while a view
    # that follows the ego (which drives tens of metres) also moves the lane map and its markings
    proc = subprocess.run([*cli, "render", str(run / PIT.name), "--out", str(tmp_path / "fixed.gif"), "--frame",
                           "fixed"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr

    def changed(path):
        with Image.open(path) as gif:
            first = np.asarray(gif.convert("RGB"))
            gif.seek(gif.n_frames - 1)
            return float((first != np.asarray(gif.convert("RGB"))).any(axis=2).mean())

    assert 2 * changed(tmp_path / "fixed.gif") < changed(tmp_path / "r.gif")
