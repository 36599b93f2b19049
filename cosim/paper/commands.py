"""The ``cosim experiment`` command (its parser loads nothing beyond the standard library)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from cosim.errors import CosimError

EXAMPLES = ("paper", "real")


def add_parsers(sub) -> dict:
    p = sub.add_parser("experiment", help="the paper's experiments from one config: tables, figures, verdicts",
                       description="Run the paper's experiments as cached steps into --out: data and splits, Eq. 1 "
                                   "fits, clusters, BehaviorNet heads (one log head per held-out city), the "
                                   "closed-loop grid (planners x world models x NR / R agents) in one results "
                                   "store, then results.md and results.json (Tables I-VI, Figures 1 and 3, the K "
                                   "sweep, paired comparisons with bootstrap intervals, a verdict per claim) and "
                                   "rows.csv. A rerun redoes nothing finished. 'cosim experiment --example paper' "
                                   "prints a commented config.")
    p.add_argument("config", nargs="?", type=Path, metavar="CONFIG.toml", help="the experiment config")
    p.add_argument("--example", choices=EXAMPLES,
                   help="print an example config: paper (the driver-style world) or real (recorded logs)")
    p.add_argument("--out", type=Path, help="the output folder (every step's results stay there)")
    p.add_argument("--quick", action="store_true", help="use the config's [quick] tables (the smoke-test size)")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                   help="processes for generation, fits and runs (default 2)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="closed-loop runs on the local process pool (default) or Ray (pip install 'cosim[ray]')")
    p.add_argument("--address", default=None, help="Ray: the address of an existing cluster (default: start one)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return {"experiment": cmd_experiment}


def cmd_experiment(args) -> int:
    from cosim.paper.plan import example_text, load_plan

    if args.example:
        sys.stdout.write(example_text(args.example))
        return 0
    if args.config is None or args.out is None:
        raise CosimError("give CONFIG.toml and --out DIR (or --example paper for a config to start from)")
    if args.workers < 1:
        raise CosimError(f"--workers must be at least 1, got {args.workers}")
    plan = load_plan(args.config, args.quick)
    from cosim.paper.pipeline import run_experiment

    path = run_experiment(plan, args.out, args.workers, args.backend, args.address, progress=not args.quiet)
    print(Path(path).read_text().split("## Table I")[0].rstrip())
    return 0
