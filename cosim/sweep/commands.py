"""The ``cosim sweep`` and ``cosim export`` commands (parsers load nothing beyond the standard library)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from cosim.errors import CosimError


def add_parsers(sub) -> dict:
    p = sub.add_parser("sweep", help="run a behaviour-parameter sweep into a results database",
                       description="Run every job of a sweep config (scenarios x planners x agent modes x parameter "
                                   "sources x grid x seeds) and record one row per job in RESULTS.sqlite as it "
                                   "finishes. A rerun skips finished jobs; failed ones are rerun with "
                                   "--retry-failed. 'cosim sweep --example' prints a commented config.")
    p.add_argument("config", nargs="?", type=Path, metavar="CONFIG.toml", help="the sweep config")
    p.add_argument("--example", action="store_true", help="print an example config (runs on the shipped set)")
    p.add_argument("--out", type=Path, help="the results database (SQLite)")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                   help="parallel jobs, one libsumo simulation each (default: 2)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local process pool (default) or Ray (pip install 'cosim[ray]')")
    p.add_argument("--address", default=None, help="Ray: the address of an existing cluster (default: start one)")
    p.add_argument("--retry-failed", action="store_true", help="rerun the jobs recorded as failed")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    p = sub.add_parser("export", help="a results database as Parquet or CSV",
                       description="Write every row of a results database (one per job) as Parquet or CSV.")
    p.add_argument("results", type=Path, metavar="RESULTS.sqlite")
    p.add_argument("--format", choices=("parquet", "csv"), default="csv", help="output format (default csv)")
    p.add_argument("--out", type=Path, required=True, help="the file to write")

    return {"sweep": cmd_sweep, "export": cmd_export}


def cmd_sweep(args) -> int:
    from cosim.sweep.config import example_text, load_config
    from cosim.sweep.execute import run_sweep

    if args.example:
        sys.stdout.write(example_text())
        return 0
    if args.config is None or args.out is None:
        raise CosimError("give CONFIG.toml and --out RESULTS.sqlite (or --example for a config to start from)")
    config = load_config(args.config)
    counts = run_sweep(config, args.out, args.workers, args.backend, args.address, args.retry_failed,
                       progress=not args.quiet)
    elsewhere = f", {counts['elsewhere']} run by another sweep on it" if counts["elsewhere"] else ""
    print(f"{counts['jobs']} jobs: {counts['done']} done, {counts['failed']} failed, {counts['skipped']} already in "
          f"{args.out}{elsewhere}")
    return 0


def cmd_export(args) -> int:
    from cosim.sweep.store import COLUMNS, read_rows

    rows = read_rows(args.results)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(f".{args.out.name}.tmp")
    if args.format == "csv":
        import csv

        with open(tmp, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(COLUMNS))
            writer.writeheader()
            writer.writerows(rows)
    else:
        import pyarrow as pa
        import pyarrow.parquet as pq

        pq.write_table(pa.Table.from_pylist(rows) if rows else pa.table({c: [] for c in COLUMNS}), tmp)
    os.replace(tmp, args.out)
    print(f"{len(rows)} rows -> {args.out}")
    return 0
