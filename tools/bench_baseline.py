"""A benchmark of this checkout beside the same benchmark of another checkout, on the same machine in one run.

    python tools/bench_baseline.py --baseline ../old-checkout [--tool bench_planners.py] [--rounds 2]
    python tools/bench_baseline.py --baseline ../old-checkout --tool bench_adaptive.py --key-columns 2
    python tools/bench_baseline.py --baseline ../old-checkout --tool bench_adaptive.py --key-columns 2 --column 5

Speed targets are stated against an earlier commit ("at most 0.6x of the call before the speed work"), and absolute
times differ several-fold between machines (and drift on a shared one), so both checkouts are measured here, in
alternation (this, baseline, this, baseline, ...), each by its own copy of the tool run with its own code
(``PYTHONPATH`` set to the checkout). Every table row both print (named by its first ``--key-columns`` cells) is
shown with the median over the rounds of the first number in the next cell (bench_planners.py: the PDM-Closed
column; bench_adaptive.py with 2 key columns, planner and agents: the median call; ``--column`` picks another cell,
e.g. 5 for bench_adaptive's ratio to PDM-Closed measured in the same process, which the machine's drift between
the two checkouts' runs does not move) for each checkout and their ratio (this / baseline).
Make the baseline with ``git worktree add ../old-checkout COMMIT``.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?")


def figures(output: str, keys: int = 1, column: int | None = None) -> dict[str, float]:
    """The first number of cell ``column`` (default ``keys``, the one after the keys; 0-based) of every Markdown
    table row of a benchmark's output, by its first ``keys`` cells."""
    column = keys if column is None else column
    rows = {}
    for line in output.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) <= max(keys, column) or set(cells[0]) <= {"-"}:
            continue
        found = NUMBER.search(cells[column])
        if found:
            rows[" | ".join(cells[:keys])] = float(found.group())
    return rows


def measure(checkout: Path, tool: str, extra: list[str], keys: int, column: int | None) -> dict[str, float]:
    script = checkout / "tools" / tool
    if not script.is_file():
        raise SystemExit(f"bench_baseline: {script}: no such benchmark in that checkout")
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    proc = subprocess.run([sys.executable, str(script), *extra], capture_output=True, text=True, env=env,
                          cwd=checkout)
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise SystemExit(f"bench_baseline: {script} failed: {tail}")
    return figures(proc.stdout, keys, column)


def _commit(checkout: Path) -> str:
    done = subprocess.run(["git", "-C", str(checkout), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    return done.stdout.strip() or "?"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", required=True, type=Path, help="the other checkout (e.g. a git worktree)")
    parser.add_argument("--tool", default="bench_planners.py", help="the benchmark under tools/ (both must have it)")
    parser.add_argument("--rounds", type=int, default=2, help="alternations of the two (median over rounds)")
    parser.add_argument("--key-columns", type=int, default=1, help="cells naming a row (the figure is the next)")
    parser.add_argument("--column", type=int, default=None,
                        help="the cell (0-based) holding the figure (default: the one after the key columns)")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="arguments for the tool (after --)")
    opts = parser.parse_args()
    extra = [a for a in opts.args if a != "--"]
    baseline = opts.baseline.resolve()
    runs: dict[str, list[dict[str, float]]] = {"this": [], "baseline": []}
    for _ in range(max(opts.rounds, 1)):
        runs["this"].append(measure(ROOT, opts.tool, extra, opts.key_columns, opts.column))
        runs["baseline"].append(measure(baseline, opts.tool, extra, opts.key_columns, opts.column))
    print(f"{opts.tool}, {len(runs['this'])} alternating rounds on {os.cpu_count()} cores; this = {_commit(ROOT)}, "
          f"baseline = {_commit(baseline)} ({baseline})\n")
    print("| figure " + "| " * (opts.key_columns - 1) + "| this | baseline | this / baseline |")
    print("|---" * (opts.key_columns + 3) + "|")
    for label in runs["this"][0]:
        if all(label in r for r in runs["this"] + runs["baseline"]):
            a = statistics.median(r[label] for r in runs["this"])
            b = statistics.median(r[label] for r in runs["baseline"])
            print(f"| {label} | {a:.2f} | {b:.2f} | {a / b if b else float('nan'):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
