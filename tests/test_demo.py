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


def test_a_refitted_parameter_file_or_world_file_makes_the_run_anew(tmp_path):
    """The files a config reads besides the scenario (an IDM agents' fit file, an oracle world's fits) key its runs
    by content: the same path with other content is not the same run (a retrained checkpoint likewise)."""
    import json

    scenario = SHIPPED / "PIT" / "PIT-straight3-00"
    fits = tmp_path / "log.json"
    entry = {"v0": 12.0, "s0": 2.0, "T": 1.0, "a": 1.5, "b": 2.0, "fitted": True}
    fits.write_text(json.dumps({"level": "log", "params": {"PIT-straight3-00": entry}}))
    out = tmp_path / "runs"
    config = RunConfig(agents="idm", params=f"file:{fits}")
    ((first,), _), = run_batches([([scenario], config, out)], progress=False, reuse=True)
    assert finished_run(scenario, config, out) is not None
    fits.write_text(json.dumps({"level": "log", "params": {"PIT-straight3-00": {**entry, "T": 1.8}}}))
    assert finished_run(scenario, config, out) is None
    ((second,), _), = run_batches([([scenario], config, out)], progress=False, reuse=True)
    assert second.to_dict()["config"] == first.to_dict()["config"] and second.timing != first.timing  # run again
    world = RunConfig("adaptive-driver", world="log-oracle", fits=str(fits))
    run_batches([([scenario], world, tmp_path / "ad")], progress=False)
    assert finished_run(scenario, world, tmp_path / "ad") is not None
    fits.write_text(json.dumps({"level": "log", "params": {"PIT-straight3-00": entry}}))
    assert finished_run(scenario, world, tmp_path / "ad") is None
    fits.unlink()
    assert finished_run(scenario, config, out) is None  # gone: run again (the run then says what is missing)
