"""Rebuild the shipped synthetic-city scenario set (scenarios/synthetic-cities) from its seed.

    python tools/make_synthetic_cities.py                      # the shipped set
    python tools/make_synthetic_cities.py --out /tmp/cities --logs-per-layout 5 --seed 7
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cosim.errors import CosimError
from cosim.io.synthetic import SyntheticConfig, build_city_set

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=ROOT / "scenarios" / "synthetic-cities")
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--logs-per-layout", type=int, default=3, help="logs per city and layout (default 3)")
    parser.add_argument("--noise", type=float, default=SyntheticConfig.noise_sigma_m,
                        help="position noise sigma in metres (default 0.05)")
    args = parser.parse_args()
    try:
        truth = build_city_set(args.out, args.seed, args.logs_per_layout,
                               config=SyntheticConfig(noise_sigma_m=args.noise))
    except CosimError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"{len(truth['logs'])} logs -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
