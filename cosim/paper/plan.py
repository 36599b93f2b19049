"""The experiment config (``cosim experiment CONFIG``): what data, which fits, clusters and BehaviorNet heads, which
closed-loop set-ups, and the pre-declared thresholds of the verdicts. TOML; ``cosim experiment --example paper``
prints a commented one.

Tables under ``[quick]`` replace the table of the same name (whole, not merged) when ``--quick`` is given, so one
file holds the full experiment and its smoke-test size.
"""

from __future__ import annotations

import glob
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from cosim.errors import CosimError

#: Closed-loop set-ups by name: (planner, adaptive-driver world or "", extra planner options). ``pdm-closed-lc`` is
#: AdaptiveDriver with the constant-velocity world: PDM-Closed plus the same lane-change proposals, the baseline that
#: isolates the world model; ``log-oracle-cluster`` the log's own fit's cluster centroid (the log head's target).
SETUPS: dict[str, tuple[str, str]] = {
    "log-replay": ("log-replay", ""), "idm": ("idm", ""), "pdm-closed": ("pdm-closed", ""),
    "pdm-closed-lc": ("adaptive-driver", "constant-velocity"), "default": ("adaptive-driver", "default"),
    "city-oracle": ("adaptive-driver", "city-oracle"), "log-oracle": ("adaptive-driver", "log-oracle"),
    "log-oracle-cluster": ("adaptive-driver", "log-oracle"), "truth": ("adaptive-driver", "truth"),
    "city-net": ("adaptive-driver", "city-net"), "log-net": ("adaptive-driver", "log-net"),
    "ensemble": ("adaptive-driver", "ensemble"),
}
#: Agent modes of the grid: NR (log replay), R (IDM with the scenario's own parameters: the truth on synthetic
#: logs, the log's own fit on real ones) and R-default (IDM with nuPlan's defaults, as nuPlan's own R-CLS).
MODES = ("NR", "R", "R-default")
SPLITS = ("train", "val", "test")
DEFAULT_K_SWEEP = (4, 8, 16, 32)

EXAMPLE = """\
# cosim experiment: the paper's experiments (Tables I-VI, Figures 1 and 3, the K sweep, a verdict per claim).
#   cosim experiment --example paper > paper.toml
#   cosim experiment paper.toml --out exp            # full: generated splits, trained heads
#   cosim experiment paper.toml --out exp-quick --quick   # the [quick] tables: shipped set and checkpoints
# Every step is cached in --out (a rerun redoes nothing finished; kill -9 loses nothing finished).
name = "paper-synthetic"
seed = 0                       # splits, clusters and training

[data]
# generated driver-style-world splits (tools/make_synthetic_styles.py's logs; seeds keep the splits disjoint) ...
generate = { train = [240, 11], val = [60, 12], test = [60, 13] }   # split = [logs, seed]: 4 / 1 / 1 per city x layout
# ... or scenario folders split by log, per city:  scenarios = ["DIR", ...]; split = [0.6, 0.2, 0.2]
#     (split_group = "REGEX": logs whose ids share the regex's first group share a split, e.g. one recording)
#     (recorded logs: cosim convert them first, then name the converted folders here)
interactive_only = false       # score only the test logs ground truth marks interactive
test_logs_per_city = 0         # at most this many test logs per city (0: all)

[clusters]
k = 16                         # the paper's K
k_sweep = [4, 8, 16, 32]       # R-CLS of the log-oracle-cluster world on val for each K (as the paper tuned K)
k_sweep_heads = true           # and of AdaptiveDriver w/ Log-BehaviorNet, a log head trained per K (needs train)
assign = "least-cost"          # a log's cluster: the centroid of least Eq. 1 cost on its motion, or "nearest" its fit

[behaviornet]
train = true                   # false: use the models below (and no leave-one-city-out heads: Table V not run)
city = "shipped:city"
log = "shipped:log"
epochs = 10                    # the paper's 10 (lr: LaneGCN's 1e-3, see cosim train --help for why not 5e-5)
lr = 1e-3
batch = 32
train_every_s = 4.0
leaders = false                # true: the leader channels (cosim train --leaders), as shipped:city has them
hold_out = ["BOS", "LAS", "PIT", "SIN"]   # one log head per held-out city (Table V): the paper's four; or "all"

[closed_loop]
# log-replay idm pdm-closed pdm-closed-lc default city-oracle log-oracle log-oracle-cluster truth city-net
# log-net ensemble (pdm-closed-lc: AdaptiveDriver's constant-velocity world, PDM-Closed + lane changes)
setups = ["log-replay", "idm", "pdm-closed", "pdm-closed-lc", "default", "city-oracle", "log-oracle",
          "log-oracle-cluster", "truth", "city-net", "log-net", "ensemble"]
modes = ["NR", "R"]            # NR: log agents; R: IDM agents with the logs' own parameters; "R-default": nuPlan's
seeds = [0]
timeout_s = 600

[verdicts]
margin = 1.0                   # R-CLS points: the smallest difference that counts (see results.md for the rules)
resamples = 10000              # bootstrap resamples of the paired per-scenario differences

# --quick (at most 15 min on 2 cores): three interactive shipped driver-style logs per city as the test split,
# the shipped checkpoints (so no Table V), R-CLS only
[quick.data]
scenarios = ["{shipped}"]
split = [0.0, 0.0, 1.0]
interactive_only = true
test_logs_per_city = 3

[quick.behaviornet]
train = false
city = "shipped:city"
log = "shipped:log"

[quick.clusters]
k = 16
k_sweep = [4, 16]

[quick.closed_loop]
setups = ["pdm-closed", "pdm-closed-lc", "city-oracle", "log-oracle-cluster", "truth", "city-net", "log-net",
          "ensemble"]
modes = ["R"]
seeds = [0]
timeout_s = 300
"""


REAL_EXAMPLE = """\
# cosim experiment on recorded logs (no ground truth: R-CLS agents drive each log's own Eq. 1 fit, no truth world).
# Convert them first, beside this file (the README's "Converting recorded logs"):
#   cosim convert ../shared/data/commonroad_ngsim --format commonroad --out scen/ngsim
#   cosim convert ../shared/data/argoverse2 --out scen/av2
#   cosim convert ../shared/data/nuscenes_mini_scenarionet --format scenarionet --out scen/nusc
#   cosim convert ../shared/data/nuplan_db --format nuplan --infer-map --out scen/nuplan
#   cosim experiment --example real > real.toml && cosim experiment real.toml --out exp-real
name = "paper-real"
seed = 0

[data]
scenarios = ["scen/ngsim", "scen/av2", "scen/nusc", "scen/nuplan"]
split = [0.4, 0.2, 0.4]
# NGSIM's files are overlapping windows of a few recordings (they share vehicles): one recording, one split
# (nuPlan's windows need no regex: the importer names their log, and one log's windows always share a split)
split_group = '^(USA_[A-Za-z0-9]+-[0-9]+)_'

[clusters]
k = 4                          # a few dozen training logs: the paper's 16 would leave clusters of one or two
k_sweep = [2, 4, 8]

[behaviornet]
train = true
epochs = 10
train_every_s = 1.0            # short logs: every anchor
hold_out = ["all"]

[closed_loop]
setups = ["log-replay", "idm", "pdm-closed", "pdm-closed-lc", "default", "city-oracle", "log-oracle",
          "log-oracle-cluster", "city-net", "log-net", "ensemble"]
modes = ["NR", "R"]            # add "R-default" for nuPlan-default agents (nuPlan's own R-CLS)
seeds = [0]
timeout_s = 600
"""


@dataclass(frozen=True)
class DataPlan:
    generate: tuple[tuple[str, int, int], ...] = ()  # (split, logs, seed) of the driver-style world
    scenarios: tuple[str, ...] = ()  # scenario folders (or folders of them), resolved
    split: tuple[float, float, float] = (0.6, 0.2, 0.2)  # train, val, test fractions by log (per city)
    split_group: str = ""  # a regex whose first group names logs that must share a split (one recording's windows)
    interactive_only: bool = False
    test_logs_per_city: int = 0


@dataclass(frozen=True)
class ModelPlan:
    train: bool = True
    city: str = "shipped:city"
    log: str = "shipped:log"
    epochs: int = 25
    lr: float = 1e-3
    batch: int = 32
    train_every_s: float = 4.0
    hold_out: tuple[str, ...] = ("all",)
    leaders: bool = False  # the heads trained here read the leader channels (cosim train --leaders)


@dataclass(frozen=True)
class ExperimentPlan:
    name: str
    path: Path  # the config file
    seed: int = 0
    data: DataPlan = field(default_factory=DataPlan)
    k: int = 16
    k_sweep: tuple[int, ...] = DEFAULT_K_SWEEP
    models: ModelPlan = field(default_factory=ModelPlan)
    setups: tuple[str, ...] = tuple(SETUPS)
    modes: tuple[str, ...] = MODES
    seeds: tuple[int, ...] = (0,)
    timeout_s: float = 600.0
    margin: float = 1.0
    resamples: int = 10000
    k_sweep_heads: bool = False  # the K sweep also scores log-net with a log head trained per K
    assign: str = "least-cost"  # a log's cluster: "least-cost" (Eq. 1 cost on its motion) or "nearest" (to its fit)


def example_text(name: str = "paper") -> str:
    """The commented example config ``name``: ``paper`` (the driver-style world) or ``real`` (recorded logs)."""
    if name == "real":
        return REAL_EXAMPLE
    shipped = Path(__file__).resolve().parents[2] / "scenarios" / "synthetic-styles"
    return EXAMPLE.replace("{shipped}", str(shipped))


def _table(doc: dict, name: str, path: Path, known: set[str]) -> dict:
    table = doc.get(name, {})
    if not isinstance(table, dict):
        raise CosimError(f"[{name}] must be a table", path)
    unknown = sorted(set(table) - known)
    if unknown:
        raise CosimError(f"unknown keys in [{name}]: {', '.join(unknown)}", path)
    return table


def _number(table: dict, key: str, default, path: Path, kind=float, low: float = 0.0, what: str = "") -> float:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < low \
            or (kind is int and int(value) != value):
        raise CosimError(f"{what or key!r} must be a{'n integer' if kind is int else ' number'} >= {low:g}, got "
                         f"{value!r}", path)
    return kind(value)


def _names(table: dict, key: str, default, path: Path, allowed=None) -> tuple[str, ...]:
    value = table.get(key, list(default))
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise CosimError(f"{key!r} must be a list of strings", path)
    if allowed is not None:
        bad = [v for v in value if v not in allowed]
        if bad:
            raise CosimError(f"unknown {key} {', '.join(bad)} (available: {', '.join(allowed)})", path)
    return tuple(dict.fromkeys(value))


def _resolve(path: Path, text: str) -> str:
    return text if Path(text).is_absolute() or text.startswith("shipped:") else str((path.parent / text).resolve())


def _data(table: dict, path: Path) -> DataPlan:
    table = dict(table)
    if bool(table.get("generate")) == bool(table.get("scenarios")):
        raise CosimError("[data] needs exactly one of generate or scenarios", path)
    generate, scenarios = (), ()
    if "generate" in table:
        spec = table["generate"]
        if not isinstance(spec, dict) or "test" not in spec or set(spec) - set(SPLITS):
            raise CosimError("[data] generate must map train / val / test to [logs, seed] (test at least)", path)
        rows = []
        for split, value in spec.items():
            if not (isinstance(value, list) and len(value) == 2 and all(isinstance(v, int) and v >= 1 - (i == 1)
                                                                         for i, v in enumerate(value))):
                raise CosimError(f"[data] generate.{split} must be [logs >= 1, seed >= 0], got {value!r}", path)
            rows.append((split, value[0], value[1]))
        if len({seed for _, _, seed in rows}) != len(rows):
            raise CosimError("[data] generate: every split needs its own seed (splits of one seed share logs)", path)
        generate = tuple(rows)
    if "scenarios" in table:
        patterns = _names(table, "scenarios", (), path)
        found = []
        for pattern in patterns:
            full = _resolve(path, pattern)
            hits = sorted(glob.glob(full))
            if not hits:
                raise CosimError(f"[data] scenarios {pattern!r}: nothing there", path)
            found += hits
        scenarios = tuple(found)
    split = table.get("split", [0.6, 0.2, 0.2])
    if generate:
        split = [0.0, 0.0, 1.0]  # unused: the generated splits are the splits
    if not (isinstance(split, list) and len(split) == 3 and all(isinstance(v, int | float) and not isinstance(v, bool)
                                                                and 0 <= v <= 1 for v in split)
            and abs(sum(split) - 1.0) < 1e-9 and split[2] > 0):
        raise CosimError(f"[data] split must be [train, val, test] fractions summing to 1 with test > 0, got "
                         f"{split!r}", path)
    group = table.get("split_group", "")
    if not isinstance(group, str):
        raise CosimError("[data] split_group must be a string (a regular expression)", path)
    try:
        re.compile(group)
    except re.error as err:
        raise CosimError(f"[data] split_group is no regular expression: {err}", path) from None
    interactive = table.get("interactive_only", False)
    if not isinstance(interactive, bool):
        raise CosimError("[data] interactive_only must be true or false", path)
    return DataPlan(generate, scenarios, tuple(float(v) for v in split), group, interactive,
                    _number(table, "test_logs_per_city", 0, path, int, what="[data] test_logs_per_city"))


def load_plan(path: str | Path, quick: bool = False) -> ExperimentPlan:
    """Read and check an experiment config (with ``quick``, its [quick] tables replace the others); every problem
    is a one-line error naming the file."""
    from cosim.sweep.config import read_toml

    path = Path(path)
    doc = read_toml(path, "experiment config")
    tables = ("data", "clusters", "behaviornet", "closed_loop", "verdicts")
    unknown = sorted(set(doc) - {"name", "seed", "quick", *tables})
    if unknown:
        raise CosimError(f"unknown keys {', '.join(unknown)}", path)
    quick_doc = doc.get("quick", {})
    if not isinstance(quick_doc, dict) or set(quick_doc) - set(tables):
        raise CosimError(f"[quick] may only hold the tables {', '.join(tables)}", path)
    if quick:
        if not quick_doc:
            raise CosimError("--quick: the config has no [quick] tables", path)
        doc = {**doc, **quick_doc}
    data = _data(_table(doc, "data", path, {"generate", "scenarios", "split", "split_group", "interactive_only",
                                            "test_logs_per_city"}), path)
    clusters = _table(doc, "clusters", path, {"k", "k_sweep", "k_sweep_heads", "assign"})
    nets = _table(doc, "behaviornet", path, {"train", "city", "log", "epochs", "lr", "batch", "train_every_s",
                                             "hold_out", "leaders"})
    loop = _table(doc, "closed_loop", path, {"setups", "modes", "seeds", "timeout_s"})
    verdicts = _table(doc, "verdicts", path, {"margin", "resamples"})
    k = _number(clusters, "k", 16, path, int, 2, "[clusters] k")
    sweep = clusters.get("k_sweep", list(DEFAULT_K_SWEEP))
    if not isinstance(sweep, list) or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 2
                                              for v in sweep):
        raise CosimError("[clusters] k_sweep must be a list of integers >= 2", path)
    train, leaders = nets.get("train", True), nets.get("leaders", False)
    for name, value in (("train", train), ("leaders", leaders)):
        if not isinstance(value, bool):
            raise CosimError(f"[behaviornet] {name} must be true or false", path)
    sweep_heads = clusters.get("k_sweep_heads", False)
    if not isinstance(sweep_heads, bool):
        raise CosimError("[clusters] k_sweep_heads must be true or false", path)
    if sweep_heads and not train:
        raise CosimError("[clusters] k_sweep_heads = true trains a log head per K: it needs [behaviornet] "
                         "train = true", path)
    assign = clusters.get("assign", "least-cost")
    if assign not in ("least-cost", "nearest"):
        raise CosimError(f"[clusters] assign must be \"least-cost\" or \"nearest\", got {assign!r}", path)
    models = ModelPlan(train, _resolve(path, str(nets.get("city", "shipped:city"))),
                       _resolve(path, str(nets.get("log", "shipped:log"))),
                       _number(nets, "epochs", 25, path, int, 1, "[behaviornet] epochs"),
                       _number(nets, "lr", 1e-3, path, float, 1e-9, "[behaviornet] lr"),
                       _number(nets, "batch", 32, path, int, 1, "[behaviornet] batch"),
                       _number(nets, "train_every_s", 4.0, path, float, 1.0, "[behaviornet] train_every_s"),
                       _names(nets, "hold_out", ("all",), path), leaders)
    seeds = loop.get("seeds", [0])
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) and not isinstance(s, bool)
                                                           for s in seeds):
        raise CosimError("[closed_loop] seeds must be a non-empty list of integers", path)
    setups = _names(loop, "setups", tuple(SETUPS), path, SETUPS)
    modes = _names(loop, "modes", MODES, path, MODES)
    if not setups or not modes:
        raise CosimError("[closed_loop] needs at least one set-up and one mode", path)
    name = doc.get("name", path.stem)
    seed = doc.get("seed", 0)
    if not isinstance(name, str) or not isinstance(seed, int) or isinstance(seed, bool):
        raise CosimError("'name' must be a string and 'seed' an integer", path)
    return ExperimentPlan(name, path.resolve(), seed, data,
                          k,
                          tuple(dict.fromkeys(sweep)), models, setups, modes, tuple(seeds),
                          _number(loop, "timeout_s", 600, path, float, 1.0, "[closed_loop] timeout_s"),
                          _number(verdicts, "margin", 1.0, path, float, 0.0, "[verdicts] margin"),
                          _number(verdicts, "resamples", 10000, path, int, 100, "[verdicts] resamples"),
                          sweep_heads, assign)

