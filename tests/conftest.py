import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "scenarios" / "synthetic-cities"
sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="session", autouse=True)
def fresh_cache(tmp_path_factory):
    """Every test session converts networks from scratch into its own cache."""
    cache = tmp_path_factory.mktemp("cosim-cache")
    old = os.environ.get("COSIM_CACHE")
    os.environ["COSIM_CACHE"] = str(cache)
    yield cache
    if old is None:
        os.environ.pop("COSIM_CACHE", None)
    else:
        os.environ["COSIM_CACHE"] = old
