import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "scenarios" / "synthetic-cities"
sys.path.insert(0, str(Path(__file__).parent))

#: The test files that take longest (minutes each on 2 cores), longest first, so that the two workers finish together
#: (seconds per file on the 2-core VM, 2026-12-18: experiment 214, readme_examples 196, learning 150, readme_demo 125,
#: sweep 102, readme_real 58, behavior 43, then board, runner and identical_results at 33 each; before, test_learning
#: was not in this list and started among the short files: 696 s in all for 555 s of work per worker).
LONGEST_FIRST = ("test_experiment.py", "test_readme_examples.py", "test_learning.py", "test_readme_demo.py",
                 "test_sweep.py", "test_readme_real.py", "test_behavior.py", "test_board.py", "test_runner.py",
                 "test_identical_results.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(Path(str(item.fspath)).name, len(rank)))


@pytest.fixture(scope="session", autouse=True)
def fresh_cache(tmp_path_factory):
    """Every test session converts networks (and builds BehaviorNet samples) from scratch into its own cache, one
    cache for the session's xdist workers together (entries are written atomically, for concurrent processes), so
    that a network or a sample two test files need is built once."""
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base  # xdist: the session's shared folder
    cache = root / "cosim-cache"
    cache.mkdir(exist_ok=True)
    old = os.environ.get("COSIM_CACHE")
    os.environ["COSIM_CACHE"] = str(cache)
    yield cache
    if old is None:
        os.environ.pop("COSIM_CACHE", None)
    else:
        os.environ["COSIM_CACHE"] = old
