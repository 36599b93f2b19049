"""The results store: one SQLite database in WAL mode, one row per job, committed as each job finishes.

WAL lets readers (``cosim export``, ``cosim report``, a notebook) query while a sweep writes; each row is its own
transaction, so a kill loses at most the jobs still running. Only the sweep's main process writes.

Table ``jobs``: ``job`` (the job hash, primary key), ``status`` ('done' or 'failed'), ``error``, the job's
configuration (``config`` as JSON, plus ``scenario``, ``scenario_id``, ``city``, ``planner``, ``agents``,
``params``, ``seed``, ``overrides`` (JSON), ``override_mode``), one column per closed-loop metric and ``score``,
``ade_m``, ``fde_m``, the validity counts (``teleports``, ``collisions``, ``insertion_failures``,
``emergency_brakes``), the full ``validity``, ``realism`` and ``timing`` JSON, ``wall_s``, ``finished_at`` (Unix time)
and ``attempts``.
"""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path

from cosim.core.run import RunResult
from cosim.errors import CosimError
from cosim.sweep.config import Job

METRICS = ("no_ego_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
           "ego_is_making_progress", "ego_progress_along_expert_route", "time_to_collision_within_bound",
           "speed_limit_compliance", "ego_is_comfortable", "score")
COLUMNS = ("job", "status", "error", "config", "scenario", "scenario_id", "city", "scenario_type", "planner",
           "agents", "params", "seed", "overrides", "override_mode", *METRICS, "ade_m", "fde_m", "teleports",
           "collisions", "insertion_failures", "emergency_brakes", "validity", "realism", "timing", "wall_s",
           "finished_at", "attempts")
_TYPES = {"seed": "INTEGER", "teleports": "INTEGER", "collisions": "INTEGER", "insertion_failures": "INTEGER",
          "emergency_brakes": "INTEGER", "attempts": "INTEGER", "wall_s": "REAL", "finished_at": "REAL",
          "ade_m": "REAL", "fde_m": "REAL", **dict.fromkeys(METRICS, "REAL")}


class ResultStore:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.con = sqlite3.connect(self.path, timeout=30.0)
            self.con.execute("PRAGMA journal_mode=WAL")
            self.con.execute("PRAGMA synchronous=NORMAL")
            columns = ", ".join(f"{c} {_TYPES.get(c, 'TEXT')}" + (" PRIMARY KEY" if c == "job" else "")
                                for c in COLUMNS)
            self.con.execute(f"CREATE TABLE IF NOT EXISTS jobs ({columns})")
            self.con.commit()
        except sqlite3.DatabaseError as err:
            raise CosimError(f"not a cosim results database: {err}", self.path) from None

    def status(self) -> dict[str, str]:
        """job hash -> status of every recorded job."""
        return dict(self.con.execute("SELECT job, status FROM jobs"))

    def record(self, job: Job, result: RunResult | None, error: str | None, wall_s: float) -> None:
        """Write one finished job (done with its result, or failed with its error), in its own transaction."""
        attempts = (self.con.execute("SELECT attempts FROM jobs WHERE job = ?", (job.key,)).fetchone() or (0,))[0]
        c = job.config
        row = {"job": job.key, "status": "done" if error is None else "failed", "error": error,
               "config": json.dumps({"scenario": job.scenario, **c.to_dict()}, sort_keys=True),
               "scenario": job.scenario, "planner": c.planner, "agents": c.agents, "params": c.params,
               "seed": c.seed, "overrides": json.dumps(dict(c.overrides), sort_keys=True),
               "override_mode": c.override_mode, "wall_s": round(wall_s, 4), "finished_at": time.time(),
               "attempts": attempts + 1}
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
        self.con.execute(f"INSERT OR REPLACE INTO jobs ({', '.join(names)}) VALUES ({', '.join('?' * len(names))})",
                         [row[n] for n in names])
        self.con.commit()

    def close(self) -> None:
        self.con.close()


def read_rows(path: str | Path) -> list[dict]:
    """Every row of a results database as dicts (read-only; works while a sweep writes)."""
    path = Path(path)
    if not path.is_file():
        raise CosimError("no such results database", path)
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=30.0)
        con.row_factory = sqlite3.Row
        rows = [dict(r) for r in con.execute("SELECT * FROM jobs ORDER BY job")]
        con.close()
    except sqlite3.DatabaseError as err:
        raise CosimError(f"not a cosim results database: {err}", path) from None
    return rows
