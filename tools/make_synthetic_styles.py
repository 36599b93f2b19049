"""Build driver-style-world sets (cosim/io/styles.py): the shipped set, or train / val / test splits of any size.

    python tools/make_synthetic_styles.py --shipped    # scenarios/synthetic-styles: 1 log per city x layout
    python tools/make_synthetic_styles.py --logs 2000 --seed 1 --out data/styles-train --workers 2
    python tools/make_synthetic_styles.py --logs 300 --seed 2 --out data/styles-val

A split is named by its seed: log k of seed S is simulated from seed S * 100000 + 10 k (its retries take the next
seeds), so splits of different seeds share no log and the same seed rebuilds the same split. Logs cycle through
every city x layout. Prints the time taken and the size on disk per log.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from cosim.errors import CosimError
from cosim.io.styles import CITY_MIXTURES, STYLE_LAYOUTS, build_style_set, split_jobs
from cosim.io.synthetic import SyntheticConfig

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_SEED = 2026


def shipped_jobs() -> list[tuple[str, str, int, str]]:
    """One log per city and layout (seed SHIPPED_SEED's first round of the cycle), named CITY-LAYOUT-00."""
    return [(city, layout, seed, f"{city}-{layout}-00")
            for city, layout, seed, _ in split_jobs(len(CITY_MIXTURES) * len(STYLE_LAYOUTS), SHIPPED_SEED)]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shipped", action="store_true", help="rebuild scenarios/synthetic-styles")
    parser.add_argument("--logs", type=int, help="number of logs (cycling through every city x layout)")
    parser.add_argument("--seed", type=int, help="the split's seed (different seeds share no log)")
    parser.add_argument("--out", type=Path, help="the set's folder (replaced whole)")
    parser.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args()
    if args.shipped:
        jobs, out = shipped_jobs(), args.out or ROOT / "scenarios" / "synthetic-styles"
    elif args.logs is None or args.seed is None or args.out is None:
        parser.error("give --shipped, or --logs N --seed S --out DIR")
    elif args.logs < 1 or args.workers < 1:
        parser.error("--logs and --workers must be at least 1")
    else:
        jobs, out = split_jobs(args.logs, args.seed), args.out
    t0 = time.perf_counter()
    try:
        truth = build_style_set(out, jobs, SyntheticConfig(), workers=args.workers, progress=not args.quiet)
    except CosimError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    seconds = time.perf_counter() - t0
    for reason in truth["failed"]:
        print(f"left out: {reason}", file=sys.stderr)
    if args.shipped and truth["failed"]:
        print("error: the shipped set needs every city x layout", file=sys.stderr)
        return 2
    size = sum(p.stat().st_size for p in Path(out).rglob("*") if p.is_file())
    print(f"{len(truth['logs'])} logs -> {out} in {seconds:.1f} s with {args.workers} worker(s) "
          f"({seconds / len(truth['logs']):.3f} s per log); {size / 1e6:.1f} MB on disk, "
          f"{size / len(truth['logs']) / 1e3:.0f} kB per log")
    return 0


if __name__ == "__main__":
    sys.exit(main())
