"""How fast the ``cosim`` command answers before it does any work: ``--help`` and argument errors.

Each command runs ``--repeats`` times in a fresh interpreter (median wall time); with ``--baseline DIR`` (a
checkout of another commit, e.g. ``git worktree add /tmp/old REV``) the same commands run on that code in the same
process, alternating, for a ratio on the same machine state.

    python tools/bench_startup.py --baseline /tmp/old
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = {
    "cosim --help": ["--help"],
    "cosim run --help": ["run", "--help"],
    "cosim run (missing --out)": ["run", "x"],
    "cosim run --workers 0": ["run", "x", "--out", "y", "--workers", "0"],
}


def _time(args: list[str], code_dir: Path) -> float:
    env = {**os.environ, "PYTHONPATH": str(code_dir)}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "cosim.cli", *args], env=env, cwd=code_dir, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", type=Path, default=None, help="a checkout of the code to compare with")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    trees = {"this": ROOT, **({"baseline": args.baseline.resolve()} if args.baseline else {})}
    print("| command | " + " | ".join(f"{name} (median of {args.repeats}) s" for name in trees)
          + (" | ratio |" if args.baseline else " |"))
    print("|---" * (len(trees) + 1 + bool(args.baseline)) + "|")
    for label, cmd in COMMANDS.items():
        times: dict[str, list[float]] = {name: [] for name in trees}
        for _ in range(args.repeats):
            for name, tree in trees.items():
                times[name].append(_time(cmd, tree))
        med = {name: statistics.median(v) for name, v in times.items()}
        cells = " | ".join(f"{med[name]:.3f}" for name in trees)
        ratio = f" | {med['baseline'] / med['this']:.1f}x |" if args.baseline else " |"
        print(f"| {label} | {cells}{ratio}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
