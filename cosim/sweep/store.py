"""The results store: one SQLite database in WAL mode, one row per job, schema version SCHEMA_VERSION.

WAL lets readers (``cosim export``, ``cosim report``, a notebook) query while a sweep writes; each finished job is
its own transaction, so a kill loses at most the jobs still running.

Several sweeps may share a database, at once or one after another: a sweep claims the jobs it will run in one
transaction (status ``running``, ``claimed_by`` its owner token), skipping what is done, failed (unless retried)
or claimed by a live sweep, and records a result only on a row it holds, so no sweep overwrites another's ``done``
row and every job runs once. Claims of a sweep that died (on this machine: its process is gone) are taken over by
the next sweep; a sweep that stops cleanly releases the claims it did not finish.

Table ``jobs``: ``job`` (the job hash, primary key), ``status`` ('running', 'done' or 'failed'), ``error``, the job's
configuration (``config`` as JSON, plus ``scenario``, ``scenario_id``, ``city``, ``planner``, ``agents``,
``params``, ``seed``, ``overrides`` (JSON), ``override_mode``), one column per closed-loop metric and ``score``,
``ade_m``, ``fde_m``, the validity counts (``teleports``, ``collisions``, ``insertion_failures``,
``emergency_brakes``), the full ``validity``, ``realism`` and ``timing`` JSON, ``wall_s``, ``finished_at`` (Unix time),
``attempts``, ``inputs`` (JSON: the content hash of every input file), ``claimed_by`` and ``claimed_at``.
"""

from __future__ import annotations

import json
import os
import socket
import sqlite3
import time
import uuid
from pathlib import Path

from cosim.core.run import RunResult
from cosim.errors import CosimError
from cosim.sweep.config import Job, job_key

#: 1: the first store (no claims, no inputs); 2: claims, input hashes, the version in PRAGMA user_version;
#: 3: job keys without paths (:func:`cosim.sweep.config.job_key`), older rows re-keyed from their config and inputs.
SCHEMA_VERSION = 3
METRICS = ("no_ego_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
           "ego_is_making_progress", "ego_progress_along_expert_route", "time_to_collision_within_bound",
           "speed_limit_compliance", "ego_is_comfortable", "score")
COLUMNS = ("job", "status", "error", "config", "scenario", "scenario_id", "city", "scenario_type", "planner",
           "agents", "params", "seed", "overrides", "override_mode", *METRICS, "ade_m", "fde_m", "teleports",
           "collisions", "insertion_failures", "emergency_brakes", "validity", "realism", "timing", "wall_s",
           "finished_at", "attempts", "inputs", "claimed_by", "claimed_at")
_ADDED_IN_2 = ("inputs", "claimed_by", "claimed_at")
_TYPES = {"seed": "INTEGER", "teleports": "INTEGER", "collisions": "INTEGER", "insertion_failures": "INTEGER",
          "emergency_brakes": "INTEGER", "attempts": "INTEGER", "wall_s": "REAL", "finished_at": "REAL",
          "claimed_at": "REAL", "ade_m": "REAL", "fde_m": "REAL", **dict.fromkeys(METRICS, "REAL")}


def _owner_alive(token: str | None) -> bool:
    """Whether the sweep that holds a claim still runs (known on this machine only; elsewhere assumed alive)."""
    if not token:
        return False
    host, _, rest = token.partition(":")
    if host != socket.gethostname():
        return True
    try:
        os.kill(int(rest.split(":")[0]), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, ValueError):
        return True
    return True


class ResultStore:
    """One sweep's connection to a results database: claim jobs, record them, release the rest."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.token = f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"
        self._previous: dict[str, str | None] = {}  # job -> status before this sweep claimed it (None: no row)
        try:
            self.con = sqlite3.connect(self.path, timeout=60.0, isolation_level=None)
            self.con.execute("PRAGMA journal_mode=WAL")
            self.con.execute("PRAGMA synchronous=NORMAL")
            self._schema()
        except sqlite3.DatabaseError as err:
            raise CosimError(f"not a cosim results database: {err}", self.path) from None

    def _schema(self) -> None:
        con = self.con
        con.execute("BEGIN IMMEDIATE")
        try:
            version = con.execute("PRAGMA user_version").fetchone()[0]
            exists = con.execute("SELECT name FROM sqlite_master WHERE type='table' AND name='jobs'").fetchone()
            if version > SCHEMA_VERSION:
                raise CosimError(f"results database of schema {version}, newer than this cosim's {SCHEMA_VERSION}",
                                 self.path)
            if exists and version < 2:  # schema 1: add the claim and input columns (its job keys had no inputs)
                for column in _ADDED_IN_2:
                    con.execute(f"ALTER TABLE jobs ADD COLUMN {column} {_TYPES.get(column, 'TEXT')}")
            if exists and version < 3:
                _rekey(con)
            elif not exists:
                columns = ", ".join(f"{c} {_TYPES.get(c, 'TEXT')}" + (" PRIMARY KEY" if c == "job" else "")
                                    for c in COLUMNS)
                con.execute(f"CREATE TABLE jobs ({columns})")
            con.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            con.execute("COMMIT")
        except BaseException:
            con.execute("ROLLBACK")
            raise

    def status(self) -> dict[str, str]:
        """job hash -> status of every recorded job."""
        return dict(self.con.execute("SELECT job, status FROM jobs"))

    def claim(self, jobs: list[Job], retry_failed: bool = False) -> list[Job]:
        """The jobs this sweep will run, claimed in one transaction: not done, not failed (unless ``retry_failed``),
        not held by another live sweep."""
        con = self.con
        now = time.time()
        claimed = []
        con.execute("BEGIN IMMEDIATE")
        try:
            rows = {job: (status, owner) for job, status, owner in
                    con.execute("SELECT job, status, claimed_by FROM jobs")}
            for job in jobs:
                status, owner = rows.get(job.key, (None, None))
                takes = (status is None or (status == "failed" and retry_failed)
                         or (status == "running" and not _owner_alive(owner)))
                if not takes:
                    continue
                if status is None:
                    c = job.config
                    con.execute("INSERT INTO jobs (job, status, config, scenario, planner, agents, params, seed, "
                                "overrides, override_mode, attempts, inputs, claimed_by, claimed_at) VALUES "
                                "(?, 'running', ?, ?, ?, ?, ?, ?, ?, ?, 0, ?, ?, ?)",
                                (job.key, _config_json(job), job.scenario, c.planner, c.agents, c.params, c.seed,
                                 json.dumps(dict(c.overrides), sort_keys=True), c.override_mode,
                                 json.dumps(job.inputs), self.token, now))
                else:
                    con.execute("UPDATE jobs SET status = 'running', claimed_by = ?, claimed_at = ? WHERE job = ?",
                                (self.token, now, job.key))
                self._previous[job.key] = "failed" if status == "running" else status
                claimed.append(job)
            con.execute("COMMIT")
        except BaseException:
            con.execute("ROLLBACK")
            raise
        return claimed

    def record(self, job: Job, result: RunResult | None, error: str | None, wall_s: float) -> None:
        """Write one finished job (done with its result, or failed with its error) on the row this sweep holds."""
        c = job.config
        row = {"status": "done" if error is None else "failed", "error": error, "config": _config_json(job),
               "scenario": job.scenario, "planner": c.planner, "agents": c.agents, "params": c.params,
               "seed": c.seed, "overrides": json.dumps(dict(c.overrides), sort_keys=True),
               "override_mode": c.override_mode, "wall_s": round(wall_s, 4), "finished_at": time.time(),
               "inputs": json.dumps(job.inputs), "claimed_by": None, "claimed_at": None}
        if result is not None:
            validity = result.validity
            row.update({"scenario_id": result.scenario_id, "city": result.city,
                        "scenario_type": result.scenario_type,
                        **{m: float(result.metrics[m]) for m in METRICS},
                        "ade_m": result.realism["ade_m"], "fde_m": result.realism["fde_m"],
                        "teleports": validity["teleports"], "collisions": len(validity["collisions"]),
                        "insertion_failures": validity["insertion_failures"],
                        "emergency_brakes": validity["emergency_brakes"], "validity": json.dumps(validity),
                        "realism": json.dumps(result.realism), "timing": json.dumps(result.timing)})
        names = list(row)
        self.con.execute(f"UPDATE jobs SET {', '.join(f'{n} = ?' for n in names)}, attempts = attempts + 1 "
                         "WHERE job = ? AND status = 'running' AND claimed_by = ?",
                         [*(row[n] for n in names), job.key, self.token])
        self._previous.pop(job.key, None)

    def release(self) -> None:
        """Give back the claims not finished: rows this sweep made are dropped, others get their old status."""
        con = self.con
        con.execute("BEGIN IMMEDIATE")
        try:
            for key, before in self._previous.items():
                if before is None:
                    con.execute("DELETE FROM jobs WHERE job = ? AND status = 'running' AND claimed_by = ?",
                                (key, self.token))
                else:
                    con.execute("UPDATE jobs SET status = ?, claimed_by = NULL, claimed_at = NULL "
                                "WHERE job = ? AND status = 'running' AND claimed_by = ?", (before, key, self.token))
            con.execute("COMMIT")
        except BaseException:
            con.execute("ROLLBACK")
            raise
        self._previous.clear()

    def close(self) -> None:
        self.con.close()


def _rekey(con: sqlite3.Connection) -> None:
    """Schema 2 -> 3: every row with recorded inputs gets the key its job has now (the same configuration and
    inputs, no paths). Rows that become one job (the same inputs under two paths) keep one: a done one, the newest.
    Rows of schema 1 have no inputs; their jobs' keys changed with schema 2 already, so no job finds them."""
    best: dict[str, tuple] = {}
    for job, config, inputs, status, finished in con.execute(
            "SELECT job, config, inputs, status, finished_at FROM jobs WHERE inputs IS NOT NULL"):
        doc = json.loads(config)
        key = job_key(Path(doc.pop("scenario", "")).name, doc, [tuple(pair) for pair in json.loads(inputs)])
        rank = (status == "done", finished or 0.0)
        if key not in best or rank > best[key][0]:
            best[key] = (rank, job)
    keep = {job: key for key, (_, job) in best.items()}
    for (job,) in con.execute("SELECT job FROM jobs WHERE inputs IS NOT NULL").fetchall():
        if job not in keep:
            con.execute("DELETE FROM jobs WHERE job = ?", (job,))
    for job, key in keep.items():
        con.execute("UPDATE jobs SET job = ? WHERE job = ?", (key, job))


def _config_json(job: Job) -> str:
    return json.dumps({"scenario": job.scenario, **job.config.to_dict()}, sort_keys=True)


def read_rows(path: str | Path) -> list[dict]:
    """Every row of a results database as dicts (read-only; works while a sweep writes)."""
    path = Path(path)
    if not path.is_file():
        raise CosimError("no such results database", path)
    try:
        con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True, timeout=30.0)
        con.row_factory = sqlite3.Row
        rows = [dict(r) for r in con.execute("SELECT * FROM jobs ORDER BY job")]
        con.close()
    except sqlite3.DatabaseError as err:
        raise CosimError(f"not a cosim results database: {err}", path) from None
    return rows
