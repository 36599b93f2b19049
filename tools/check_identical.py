"""Digests of closed-loop runs, to prove a refactoring changed no result.

Runs ``cosim run`` (the command line only, so the same script measures any two versions of the code) over a matrix
of planners x agent set-ups on a scenario set and writes one SHA-256 per scenario and set-up: of its result.json
without the fields that legitimately differ between runs (``timing``, ``files``), and of every array of its
history.npz. ``compare`` prints the set-ups whose digests differ and exits non-zero if any do.

    python tools/check_identical.py record --out before.json                     # on the old code
    python tools/check_identical.py record --out after.json                      # on the new code
    python tools/check_identical.py compare before.json after.json
    python tools/check_identical.py record --ngsim ../shared/data/commonroad_ngsim --out ngsim.json

tests/golden/closed_loop_digests.json holds such digests of five shipped scenarios, recorded before the package
restructuring; tests/test_identical_results.py checks the current code against them. A change that is meant to
alter results records them anew (``record --only ...``, the ids and set-ups that file lists) and says why.

Bit-identical holds on one machine, not across machines: the planners' small matrix products and solves go through
OpenBLAS, whose kernels are chosen for the CPU (``OPENBLAS_CORETYPE=Nehalem`` alone changes PDM-Closed's ego
trajectory in the last bits), and numpy picks its ufunc loops by CPU feature too. So the golden file holds, beside
the original record, records of the same runs for other floating-point environments, keyed by
:func:`float_fingerprint`; ``golden`` adds this machine's (run it on code whose results are known to be unchanged,
and say which in ``--note``).

    python tools/check_identical.py golden --note "commit X, identical to the original on ..."
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "golden" / "closed_loop_digests.json"
SHIPPED = ROOT / "scenarios" / "synthetic-cities"
#: Every planner under log agents (NR), IDM agents with nuPlan's defaults and with the true parameters (R).
MATRIX = tuple((planner, agents, params) for planner in ("log-replay", "idm", "idm-pdm", "pdm-closed")
               for agents, params in (("log", "default"), ("idm", "default"), ("idm", "truth")))
VOLATILE = ("timing", "files")
#: Run-configuration fields added after the golden digests were recorded, with their defaults: a result.json
#: whose config holds them at these values is digested as if it did not have them (its results are what count).
ADDED_CONFIG_DEFAULTS = {"world": "", "fits": "", "clusters": "", "model": "", "ensemble": "weighted",
                         "unroll": "coupled", "lane_change": ""}
#: Validity counts and event lists added since, with their empty values: digested as if absent likewise.
ADDED_VALIDITY_DEFAULTS = {"continuations_removed": 0}
ADDED_EVENT_DEFAULTS = {"continuations_removed": []}


def digest_run(folder: Path) -> dict[str, str]:
    """SHA-256 of the stable part of result.json and of each array of history.npz of one scenario's run folder."""
    result = json.loads((folder / "result.json").read_text())
    for key in VOLATILE:
        result.pop(key, None)
    config = result.get("config", {})
    for key, default in ADDED_CONFIG_DEFAULTS.items():
        if key in config and config[key] == default:
            del config[key]
    validity = result.get("validity", {})
    for key, default in ADDED_VALIDITY_DEFAULTS.items():
        if key in validity and validity[key] == default:
            del validity[key]
    out = {"result": hashlib.sha256(json.dumps(result, sort_keys=False).encode()).hexdigest()}
    with np.load(folder / "history.npz", allow_pickle=False) as npz:
        for name in sorted(npz.files):
            array = npz[name]
            if name == "events":
                events = json.loads(str(array))
                for key, default in ADDED_EVENT_DEFAULTS.items():
                    if key in events and events[key] == default:
                        del events[key]
                array = np.array(json.dumps(events))
            buf = io.BytesIO()
            buf.write(str(array.dtype).encode() + str(array.shape).encode())
            buf.write(np.ascontiguousarray(array).tobytes())
            out[name] = hashlib.sha256(buf.getvalue()).hexdigest()
    return out


def float_fingerprint() -> str:
    """16 hex digits of SHA-256 over the bits of the operations whose last bits depend on the machine (OpenBLAS's
    CPU-chosen kernels for small products and solves, numpy's ufunc loops chosen by CPU feature) on fixed inputs:
    two machines with the same fingerprint give the planners the same arithmetic."""
    rng = np.random.default_rng(20261218)
    m = rng.standard_normal((16, 10, 10))
    x = rng.uniform(-60.0, 60.0, 4096)
    parts = (m @ m, m[0] @ m[1].T, np.linalg.solve(m @ m.transpose(0, 2, 1) + np.eye(10), m[..., :1]),
             np.sin(x), np.cos(x), np.tan(x), np.arctan2(x, x[::-1]), np.exp(x / 10.0), np.log(np.abs(x) + 1e-3),
             np.hypot(x, x[::-1]), np.sqrt(np.abs(x)))
    h = hashlib.sha256()
    for part in parts:
        h.update(np.ascontiguousarray(part).tobytes())
    return h.hexdigest()[:16]


def golden_runs(doc: dict, fingerprint: str) -> tuple[dict, str]:
    """The golden runs for a floating-point environment and which record they are: this fingerprint's where the
    file has one, else the original record."""
    machines = doc.get("machines", {})
    if fingerprint in machines:
        return machines[fingerprint]["runs"], f"machine {fingerprint}"
    return doc["runs"], "the original record"


def _run(scenarios: list[Path], planner: str, agents: str, params: str, out: Path, workers: int) -> None:
    cmd = [sys.executable, "-m", "cosim.cli", "run", *map(str, scenarios), "--planner", planner, "--agents", agents,
           "--params", params, "--out", str(out), "--workers", str(workers), "--quiet"]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)


def record(scenarios: list[Path], matrix, workers: int) -> dict:
    doc: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="cosim-identical-") as tmp:
        for planner, agents, params in matrix:
            key = f"{planner}/{agents}/{params}"
            t0 = time.perf_counter()
            out = Path(tmp) / key.replace("/", "-")
            _run(scenarios, planner, agents, params, out, workers)
            doc[key] = {p.parent.name: digest_run(p.parent) for p in sorted(out.glob("*/result.json"))}
            print(f"{key}: {len(doc[key])} runs in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return doc


def _convert_ngsim(source: Path, out: Path) -> Path:
    cmd = [sys.executable, "-m", "cosim.cli", "convert", str(source), "--format", "commonroad", "--out", str(out),
           "--quiet"]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return out


def compare(before: dict, after: dict) -> int:
    differ = 0
    total = 0
    for key in sorted(set(before) | set(after)):
        a, b = before.get(key, {}), after.get(key, {})
        for scenario in sorted(set(a) | set(b)):
            total += 1
            if a.get(scenario) != b.get(scenario):
                differ += 1
                parts = sorted(k for k in set(a.get(scenario, {})) | set(b.get(scenario, {}))
                               if a.get(scenario, {}).get(k) != b.get(scenario, {}).get(k))
                print(f"differs: {key} {scenario}: {', '.join(parts)}")
    print(f"{total - differ} of {total} runs identical")
    return 1 if differ else 0


def _folders(scenarios: Path, names: set[str]) -> list[Path]:
    """The scenario folders of the set ``scenarios`` whose ids are in ``names``, in path order."""
    return [p.parent for p in sorted(scenarios.rglob("scenario.json")) if p.parent.name in names]


def add_golden(note: str, workers: int) -> int:
    """Record the golden file's scenarios and set-ups here and store them under this machine's fingerprint."""
    from cosim.fileio import atomic_write_text

    doc = json.loads(GOLDEN.read_text())
    matrix = [tuple(key.split("/")) for key in sorted(doc["runs"])]
    fingerprint = float_fingerprint()
    runs = record(_folders(SHIPPED, set(next(iter(doc["runs"].values())))), matrix, workers)
    doc.setdefault("machines", {})[fingerprint] = {"recorded_by": note, "runs": runs}
    atomic_write_text(GOLDEN, json.dumps(doc, indent=1, sort_keys=True))
    same = sum(runs[k][n] == doc["runs"][k][n] for k in runs for n in runs[k])
    print(f"machine {fingerprint}: {same} of {sum(len(v) for v in runs.values())} runs as the original record "
          f"-> {GOLDEN}", file=sys.stderr)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("record", help="run the matrix and write the digests")
    p.add_argument("--scenarios", type=Path, default=SHIPPED, help="scenario set (default: the shipped one)")
    p.add_argument("--ngsim", type=Path, default=None,
                   help="instead: convert this CommonRoad/NGSIM folder and digest its log replay (log agents)")
    p.add_argument("--only", default=None, metavar="ID,ID", help="only these scenario ids of the set")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, required=True)
    p = sub.add_parser("golden", help="record the golden file's runs on this machine, under its float fingerprint")
    p.add_argument("--note", required=True, help="the commit recorded and why its results are known to be right")
    p.add_argument("--workers", type=int, default=2)
    p = sub.add_parser("compare", help="compare two digest files")
    p.add_argument("before", type=Path)
    p.add_argument("after", type=Path)
    args = parser.parse_args()
    if args.command == "compare":
        return compare(json.loads(args.before.read_text()), json.loads(args.after.read_text()))
    if args.command == "golden":
        return add_golden(args.note, args.workers)
    if args.ngsim is not None:
        with tempfile.TemporaryDirectory(prefix="cosim-ngsim-") as tmp:
            scenarios = _convert_ngsim(args.ngsim, Path(tmp) / "ngsim")
            doc = record([scenarios], [("log-replay", "log", "default"), ("log-replay", "idm", "default")],
                         args.workers)
    else:
        chosen = [args.scenarios]
        if args.only:
            chosen = _folders(args.scenarios, set(args.only.split(",")))
        doc = record(chosen, MATRIX, args.workers)
    args.out.write_text(json.dumps(doc, indent=1, sort_keys=True))
    print(f"{sum(len(v) for v in doc.values())} runs -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
