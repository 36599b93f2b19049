"""Every example command of the README runs as written, in order, on the shipped data (and on ../shared/data
where it is there), so the README cannot drift from the code.

The commands run in a scratch folder that holds the README's relative paths: ``scenarios`` (the shipped set) and
``../shared`` (the real data beside the checkout). Left out, each for the reason beside it in SKIPPED: commands that
need the reader's own files (upper-case placeholders), a display (sumo-gui), the set-up lines themselves (CI runs
the test command; the demo line runs here without them) and the maintenance tools (benchmarks, minutes each).
"""

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from builders import SHARED_DATA
from conftest import ROOT

#: Command prefixes not run here, and why.
SKIPPED = {
    "cosim convert LOG.db": "needs the reader's nuPlan log and maps (placeholders)",
    "sumo-gui": "needs a display",
    "python \"$(python -c": "opens sumo-gui",
    "python tools/": "a benchmark or audit tool (minutes; run by hand)",
    ". .venv/bin/activate": "shell set-up",
    "cosim experiment paper.toml": "minutes to hours; tests/test_experiment.py runs a smaller --quick of its own",
    "python3 -m venv .venv && .venv/bin/pip install torch==2.13.0 -e \".[test]\" && .venv/bin/python -m pytest":
        "the test command: CI runs it",
}


def readme_commands() -> list[str]:
    """The README's bash lines in order, continuations joined, trailing comments and [optional parts] dropped."""
    text = (ROOT / "README.md").read_text()
    lines = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        joined = block.replace("\\\n", " ")
        for line in joined.splitlines():
            line = re.sub(r"\s+#\s.*$", "", line).strip()
            if line and not line.startswith("#"):
                lines.append(re.sub(r"\s+\[[^\]]*\]", "", line))
    return lines


def _runnable(line: str) -> str | None:
    """The command to run for a README line, or None where SKIPPED says why not."""
    if any(line.startswith(prefix) for prefix in SKIPPED):
        return None
    if line.startswith("python3 -m venv") and "cosim demo" in line:  # the main job, without the set-up
        return "cosim demo"
    return line


#: The README's commands in three groups that share no files, each run by its own test file: the main job
#: (tests/test_readme_demo.py), the recorded-data block (tests/test_readme_real.py) and every other command, in
#: order (here).
GROUPS = ("demo", "real", "rest")


def group_of(command: str) -> str:
    if command == "cosim demo":
        return "demo"
    return "real" if "../shared" in command or " scen/" in command else "rest"


def run_readme_group(group: str, tmp_path: Path, at_least: int) -> None:
    """Run the README's commands of ``group`` in order in a scratch folder; every one must succeed."""
    work = tmp_path / "work"
    work.mkdir()
    (work / "scenarios").symlink_to(ROOT / "scenarios")
    has_data = SHARED_DATA.is_dir()
    if has_data:
        (tmp_path / "shared").symlink_to(SHARED_DATA.parent)
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    ran, left_out, failures = [], [], []
    for line in readme_commands():
        command = _runnable(line)
        if command is not None and group_of(command) != group:
            continue
        if command is None or (not has_data and group == "real"):
            left_out.append(line)
            continue
        t0 = time.perf_counter()
        proc = subprocess.run(["bash", "-c", command], cwd=work, env=env, capture_output=True, text=True,
                              stdin=subprocess.DEVNULL)
        ran.append((command, round(time.perf_counter() - t0, 1)))
        if proc.returncode != 0:
            failures.append(f"{command}\n    exit {proc.returncode}: {proc.stderr.strip()[-400:]}")
    assert not failures, "README commands that fail:\n" + "\n".join(failures)
    if group == "real" and not has_data:
        pytest.skip(f"real data not found at {SHARED_DATA} (set COSIM_SHARED_DATA): the README's recorded-data "
                    "commands did not run")
    assert len(ran) >= at_least, ran  # the README's examples did run (not everything skipped)
    for line in left_out:  # every line left out is left out for a stated reason (or for missing data)
        assert any(line.startswith(p) for p in SKIPPED) or group == "real", line


def test_every_readme_example_runs(tmp_path):
    run_readme_group("rest", tmp_path, at_least=15)
