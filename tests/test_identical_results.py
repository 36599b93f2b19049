"""Closed-loop results are exactly what the code produced before the package restructuring: five shipped scenarios
(one per layout, every city) under every planner with log agents and with IDM agents at their true parameters,
digested as tools/check_identical.py does (result.json without timing and file names; every history array).

Bit-identity holds per floating-point environment (OpenBLAS picks its kernels for the CPU): the golden file keeps,
beside the original record, records of the same runs on other machines, keyed by the tool's float fingerprint, each
made from code whose results were shown unchanged there (its ``recorded_by``)."""

import importlib.util
import json
from pathlib import Path

import pytest
from conftest import ROOT, SHIPPED

from cosim.core import RunConfig
from cosim.experiment.runner import run_many

GOLDEN_DOC = json.loads((Path(__file__).parent / "golden" / "closed_loop_digests.json").read_text())
GOLDEN = GOLDEN_DOC["runs"]


def _tool():
    spec = importlib.util.spec_from_file_location("check_identical", ROOT / "tools" / "check_identical.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("setup", sorted(GOLDEN))
def test_runs_are_byte_identical_to_the_recorded_digests(setup, tmp_path):
    planner, agents, params = setup.split("/")
    tool = _tool()
    fingerprint = tool.float_fingerprint()
    runs, which = tool.golden_runs(GOLDEN_DOC, fingerprint)
    expected = runs[setup]
    folders = [p.parent for p in sorted(SHIPPED.rglob("scenario.json")) if p.parent.name in expected]
    assert len(folders) == len(expected)
    run_many(folders, RunConfig(planner=planner, agents=agents, params=params), tmp_path, workers=2, progress=False)
    got = {name: tool.digest_run(tmp_path / name) for name in expected}
    differ = {name: sorted(k for k in expected[name] if expected[name][k] != got[name].get(k))
              for name in expected if got[name] != expected[name]}
    assert not differ, (f"{setup}: results changed against {which} in {differ} (float fingerprint {fingerprint}; "
                        "a machine whose floating point differs needs its own record: tools/check_identical.py)")
