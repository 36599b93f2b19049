"""cosim demo's reuse of finished work: a run folder's result is taken again only for the same config and the same
scenario files."""

import shutil

from conftest import SHIPPED

from cosim.core import RunConfig
from cosim.experiment.runner import finished_run, run_batches


def test_finished_runs_are_reused_only_for_the_same_config_and_scenario(tmp_path):
    scenario = tmp_path / "s"
    shutil.copytree(SHIPPED / "PIT" / "PIT-straight3-00", scenario)
    config = RunConfig(agents="idm", params="truth")
    out = tmp_path / "runs"
    ((first,), _), = run_batches([([scenario], config, out)], progress=False, reuse=True)
    again = finished_run(scenario, config, out)
    assert again is not None and again.to_dict() == first.to_dict()
    ((second,), _), = run_batches([([scenario], config, out)], progress=False, reuse=True)
    assert second.timing == first.timing  # taken from the folder, not run again
    assert finished_run(scenario, RunConfig(agents="idm", params="default"), out) is None
    (scenario / "scenario.json").write_text((scenario / "scenario.json").read_text().replace('"city"', '"city" '))
    assert finished_run(scenario, config, out) is None  # the scenario's files changed
