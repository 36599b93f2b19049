"""What a closed-loop run is asked to do (:class:`RunConfig`) and what it reports (:class:`RunResult`)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from cosim.errors import CosimError

#: Raised for a planner ("*": for every planner) by each change of cosim that moves its results (a fix of its
#: world model, of the simulation, of a metric), so that sweep stores, experiment folders and run folders made
#: before the change do not hand its old runs back as current ones. Keys and results hold the revision only where
#: it is not 0, so the runs no change has touched keep their keys. adaptive-driver 1: ad8de8d (the world model keeps
#: agents' lateral offsets and sees the ego on the lane its front matches); 2: the truth world keeps the cars a test
#: device drove (scripted_agents) at constant velocity; 3: the cut-in margin 1.5 m plus 0.95 s of closing speed; 4: a
#: vehicle standing now stays standing for the world's start delay (world.START_DELAY_S); 5: the truth world drove
#: the scripted cars with their parameters, never yielding to the ego; 6: in a reactive world the scorer's
#: time-to-collision look-aheads translate the agents from the step (pdm.Occupancy.ttc_from_step); 7: 5 reverted
#: (on a stop-and-go validation split it cost 1.85 points: the wave maker's stops are not IDM); (8: the world's agents
#: reacting over the scored 4 s only, reverted before any run was published: the results are 7's again).
#: "lane-change" counts for the runs with lane-change proposals (adaptive-driver's default, pdm-closed's
#: ``--lane-change on``): 1: a lane change ends before the ego's lane does; (2: a lane commitment, reverted before
#: any run was published); 3: an agent ahead that overlaps the strip the ego's box covers now leads the proposals
#: along the ego's lane (pdm.leader_inputs); (4: no lane change away from the lanes the route goes on in, reverted
#: before any run was published); 5: the path's end stops the front bumper s0 short of it (pdm.leader_inputs).
RESULTS_REVISION: dict[str, int] = {"adaptive-driver": 7, "lane-change": 5}


def results_revision(planner: str, lane_change: str = "") -> int:
    """The revision of ``planner``'s results with ``lane_change`` (RunConfig.lane_change: "" is the planner's
    default) (:data:`RESULTS_REVISION`; it only grows)."""
    changes_lanes = lane_change == "on" or (planner == "adaptive-driver" and lane_change != "off")
    return (RESULTS_REVISION.get("*", 0) + RESULTS_REVISION.get(planner, 0)
            + (RESULTS_REVISION.get("lane-change", 0) if changes_lanes else 0))


@dataclass(frozen=True)
class RunConfig:
    """One closed-loop set-up. Names are checked where they are resolved (``cosim.experiment.check_config``).

    planner: a planner name (``cosim.planning.PLANNERS``); agents: ``log`` (replayed) or ``idm`` (SUMO's IDM);
    params: a parameter-source spec (``cosim.agents.sources``); overrides: sweep values on top of the source, e.g.
    (("s0", 2.0),), set (``absolute``) or multiplied (``scale``); corrected_metrics: nuPlan's quirks fixed (see
    ``cosim.metrics.closed_loop``). world, fits, clusters, model, ensemble, unroll: AdaptiveDriver's world model
    (``cosim.planning.worlds``; empty / unused for the other planners); lane_change: ``on`` / ``off`` lane-change
    proposals (empty: the planner's default, on for adaptive-driver, off for pdm-closed).
    """

    planner: str = "log-replay"
    agents: str = "log"
    params: str = "default"
    seed: int = 0
    corrected_metrics: bool = False
    overrides: tuple[tuple[str, float], ...] = ()
    override_mode: str = "absolute"
    world: str = ""
    fits: str = ""
    clusters: str = ""
    model: str = ""
    ensemble: str = "weighted"
    unroll: str = "coupled"
    lane_change: str = ""

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(doc: dict) -> RunConfig:
        fields = dict(doc)
        fields["overrides"] = tuple((str(k), float(v)) for k, v in fields.get("overrides") or ())
        return RunConfig(**fields)


@dataclass(frozen=True)
class RunResult:
    """The record of one scenario's run, as ``result.json`` stores it (keys in this order).

    validity: teleports, collisions (SUMO's reports), insertion_failures, placement errors, emergency_brakes,
    unmatched_agents. timing: steps, sim_ms_per_step, planner_ms_median/p95, metrics_ms, wall_s, conversion_s.
    realism: ADE/FDE of the simulated agents against their log. metrics: the nuPlan metrics and ``score`` (0-1);
    metric_details: what the metrics found (collisions, progress, ...). warnings: what the run's set-up had to
    warn about (a parameter fallback, an unreliable fit; the key is written only where there is one). files: the
    run folder's files, once written.
    """

    scenario_id: str
    dataset: str
    city: str
    scenario_type: str
    config: RunConfig
    validity: dict[str, Any]
    timing: dict[str, Any]
    realism: dict[str, Any]
    metrics: dict[str, float]
    metric_details: dict[str, Any]
    files: dict[str, str] | None = None
    warnings: tuple[str, ...] = ()
    revision: int = 0

    @property
    def score(self) -> float:
        """nuPlan's closed-loop score of the scenario (0-1): NR-CLS with log agents, R-CLS with IDM agents."""
        return float(self.metrics["score"])

    def to_dict(self) -> dict:
        doc = {"scenario_id": self.scenario_id, "dataset": self.dataset, "city": self.city,
               "scenario_type": self.scenario_type, "config": self.config.to_dict(), "validity": self.validity,
               "timing": self.timing, "realism": self.realism, "metrics": self.metrics,
               "metric_details": self.metric_details}
        if self.warnings:
            doc["warnings"] = list(self.warnings)
        if self.files is not None:
            doc["files"] = self.files
        if self.revision:
            doc["results_revision"] = self.revision
        return doc

    @staticmethod
    def from_dict(doc: dict, where: str | Path | None = None) -> RunResult:
        try:
            return RunResult(doc["scenario_id"], doc["dataset"], doc["city"], doc["scenario_type"],
                             RunConfig.from_dict(doc["config"]), doc["validity"], doc["timing"], doc["realism"],
                             doc["metrics"], doc["metric_details"], doc.get("files"),
                             tuple(str(w) for w in doc.get("warnings", ())), int(doc.get("results_revision", 0)))
        except KeyError as err:
            raise CosimError(f"not a run result: no {err.args[0]!r} (written by an older cosim?)", where) from None
        except (TypeError, ValueError) as err:
            raise CosimError(f"not a run result: {err}", where) from None

    @staticmethod
    def load(path: str | Path) -> RunResult:
        """A ``result.json``; a one-line error naming the file if it is missing or corrupt."""
        try:
            doc = json.loads(Path(path).read_text())
        except FileNotFoundError:
            raise CosimError("no such result file", path) from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise CosimError(f"corrupt result file: {err}", path) from None
        if not isinstance(doc, dict):
            raise CosimError("corrupt result file: not a JSON object", path)
        return RunResult.from_dict(doc, path)


def load_run_folder(run_dir: str | Path) -> tuple[list[RunResult], list[str]]:
    """The results of a ``cosim run --out`` folder (``*/result.json``) and what says it holds less than its run:
    no summary (interrupted, or still running), scenarios the summary lists without a result, temporary folders of
    runs that never finished."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CosimError("no such run folder", run_dir)
    results = [RunResult.load(path) for path in sorted(run_dir.glob("*/result.json"))]
    problems = []
    summary = run_dir / "summary.json"
    if not summary.is_file():
        problems.append("no summary.json: the run was interrupted or is still going; only the results there count")
    else:
        try:
            listed = json.loads(summary.read_text()).get("scenarios", [])
        except (OSError, json.JSONDecodeError, AttributeError):
            listed = []
        missing = sorted(set(listed) - {r.scenario_id for r in results})
        if missing:
            problems.append(f"{len(missing)} of the {len(listed)} scenarios in summary.json have no result "
                            f"(e.g. {missing[0]})")
    unfinished = [p for p in run_dir.iterdir() if p.is_dir() and p.name.startswith(".")]
    if unfinished:
        problems.append(f"{len(unfinished)} runs did not finish (their temporary folders remain, e.g. "
                        f"{unfinished[0].name})")
    return results, problems
