"""cosim board: the static results site, checked against cosim evaluate and in a real headless browser."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import SHIPPED

from cosim.errors import CosimError

SCENARIOS = [SHIPPED / "PIT" / "PIT-intersection-00", SHIPPED / "PIT" / "PIT-straight3-00"]
CLI = [sys.executable, "-m", "cosim.cli"]
CHROMIUM, CHROMEDRIVER = Path("/usr/bin/chromium"), Path("/usr/bin/chromedriver")


def _cli(*args):
    proc = subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def _board_data(site: Path) -> dict:
    text = (site / "data.js").read_text()
    return json.loads(text[text.index("=") + 1:].strip().rstrip(";"))


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """Two run folders (PDM-Closed and log replay over IDM agents), a two-job sweep, and the board over all three."""
    tmp = tmp_path_factory.mktemp("board")
    for planner in ("pdm-closed", "log-replay"):
        _cli("run", *SCENARIOS, "--planner", planner, "--agents", "idm", "--params", "truth", "--out",
             tmp / "runs" / planner, "--quiet")
    (tmp / "s.toml").write_text(f'name = "b"\nscenarios = ["{SCENARIOS[1]}"]\nplanners = ["idm"]\nagents = ["idm"]\n'
                                'params = ["truth"]\n[grid]\ns0 = [1.0, 3.0]\n')
    _cli("sweep", tmp / "s.toml", "--out", tmp / "s.sqlite", "--workers", "1", "--quiet")
    out = _cli("board", tmp / "runs", tmp / "s.sqlite", "--out", tmp / "site", "--gifs", "--workers", "2", "--quiet")
    assert "index.html" in out
    return tmp


def test_board_tables_match_cosim_evaluate(site):
    data = _board_data(site / "site")
    runs = {r["name"]: r for r in data["runs"]}
    assert set(runs) == {"runs/pdm-closed", "runs/log-replay", "s.sqlite: idm / idm:truth s0=1 (absolute)",
                         "s.sqlite: idm / idm:truth s0=3 (absolute)"}
    for planner in ("pdm-closed", "log-replay"):
        expected = json.loads(_cli("evaluate", site / "runs" / planner, "--by", "city", "--format", "json"))
        row = runs[f"runs/{planner}"]
        assert row["kind"] == "R-CLS" == expected["score_kind"]
        assert row["score"] == expected["overall"]["score"] and row["n"] == 2
        assert row["cities"] == {"PIT": expected["groups"]["PIT"]["score"]}
        for name, value in expected["overall"].items():
            if name not in ("n", "score"):
                assert row[name] == value
    # sweep rows: the database's own score per job
    import sqlite3

    con = sqlite3.connect(site / "s.sqlite")
    scores = {json.loads(o)["s0"]: s for o, s in con.execute("SELECT overrides, score FROM jobs").fetchall()}
    con.close()
    for s0, name in ((1.0, "s0=1"), (3.0, "s0=3")):
        row = runs[f"s.sqlite: idm / idm:truth {name} (absolute)"]
        assert row["score"] == pytest.approx(100 * scores[s0], abs=0.005)
    # a page per scenario; replays and GIFs for the run folders, none for sweep rows (no history kept)
    assert {p.name for p in (site / "site" / "scenarios").iterdir()} == {f"{s.name}.html" for s in SCENARIOS}
    for r in data["results"]:
        from_sweep = runs_by_key(data)[r["run"]].startswith("s.sqlite")
        assert r["replay"] is not from_sweep and (r["gif"] is None) is from_sweep
        if r["gif"]:
            assert (site / "site" / r["gif"]).read_bytes()[:4] == b"GIF8"


def runs_by_key(data):
    return {r["key"]: r["name"] for r in data["runs"]}


def test_replay_holds_the_run_history(site):
    from cosim.core.history import SimulationHistory

    data = _board_data(site / "site")
    key = next(k for k, name in runs_by_key(data).items() if name == "runs/pdm-closed")
    text = (site / "site" / "replays" / key / "PIT-intersection-00.js").read_text()
    replay = json.loads(text[text.index("] = ") + 4:].strip().rstrip(";"))
    history = SimulationHistory.load(site / "runs" / "pdm-closed" / "PIT-intersection-00" / "history.npz")
    np.testing.assert_allclose(np.array(replay["ego"]), history.ego, atol=0.006)
    assert len(replay["proposals"]) == len(history.proposals) and len(replay["proposals"][0]) == 15
    # a proposal's first point is the proposal's own first point (0.1 m rounding)
    np.testing.assert_allclose(replay["proposals"][3][0][0], history.proposals[3, 0, 0], atol=0.051)


def test_rebuild_reuses_gifs_of_unchanged_runs(site, monkeypatch):
    import cosim.viz.board as board

    def no_rendering(*args, **kwargs):
        raise AssertionError("a GIF of an unchanged run was rendered again")

    monkeypatch.setattr(board, "_render_gifs", no_rendering)
    board.write_board([site / "runs"], site / "site-again", gifs=False, progress=False)  # a fresh site: no GIFs
    shutil.copytree(site / "site", site / "site-copy")
    board.write_board([site / "runs", site / "s.sqlite"], site / "site-copy", gifs=True, progress=False)
    assert (site / "site-copy" / "gifs" / "manifest.json").is_file()


def test_board_refuses_bad_input_in_one_line(tmp_path):
    from cosim.viz.board import write_board

    proc = subprocess.run([*CLI, "board", str(tmp_path / "missing"), "--out", str(tmp_path / "site")],
                          capture_output=True, text=True)
    assert proc.returncode != 0 and proc.stderr.count("\n") == 1 and "missing" in proc.stderr
    assert not (tmp_path / "site").exists()
    (tmp_path / "empty").mkdir()
    with pytest.raises(CosimError, match="no run results here"):
        write_board([tmp_path / "empty"], tmp_path / "site")
    (tmp_path / "junk.sqlite").write_text("not a database")
    with pytest.raises(CosimError, match="not a cosim results database"):
        write_board([tmp_path / "junk.sqlite"], tmp_path / "site")
    assert not (tmp_path / "site").exists()


def _browser():
    """Debian's Chromium through its ChromeDriver (selenium), or a skip saying what is missing."""
    if not (CHROMIUM.exists() and CHROMEDRIVER.exists()):
        pytest.skip("no browser: install Debian's chromium and chromium-driver (.ci/run does where it can)")
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (pip install selenium)")
    from selenium.webdriver.chrome.service import Service

    os.environ["SE_OFFLINE"] = "true"  # never let selenium look for a driver online
    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run", "--window-size=1300,900"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)


def _column(driver, table, heading):
    from selenium.webdriver.common.by import By

    heads = [th.text for th in table.find_elements(By.CSS_SELECTOR, "thead th")]
    col = heads.index(heading)
    return [tr.find_elements(By.TAG_NAME, "td")[col].text for tr in table.find_elements(By.CSS_SELECTOR, "tbody tr")]


def _errors(driver):
    return [entry for entry in driver.get_log("browser") if entry["level"] in ("SEVERE", "WARNING")]


def test_board_in_a_headless_browser(site, tmp_path):
    from PIL import Image
    from selenium.webdriver.common.by import By

    data = _board_data(site / "site")
    driver = _browser()
    try:
        root = (site / "site").resolve().as_uri()
        driver.get(f"{root}/index.html")
        assert _errors(driver) == []
        runs = driver.find_element(By.CSS_SELECTOR, "#runs table")
        assert len(_column(driver, runs, "run")) == len(data["runs"])
        # sorting: the runs table opens sorted by score, highest first; one click sorts it lowest first
        expected = sorted((r["score"] for r in data["runs"]), reverse=True)
        assert [float(v) for v in _column(driver, runs, "score")] == expected
        score_head = next(th for th in runs.find_elements(By.CSS_SELECTOR, "thead th") if th.text == "score")
        score_head.click()
        assert [float(v) for v in _column(driver, runs, "score")] == sorted(expected)
        # filtering the scenario results to one scenario
        results = driver.find_element(By.CSS_SELECTOR, "#results")
        results.find_element(By.CSS_SELECTOR, "input.filter").send_keys("PIT-straight3")
        shown = _column(driver, results.find_element(By.TAG_NAME, "table"), "scenario")
        assert shown and set(shown) == {"PIT-straight3-00"}
        assert len(shown) == sum(r["id"] == "PIT-straight3-00" for r in data["results"])
        driver.save_screenshot(str(tmp_path / "index.png"))

        # a scenario page: the metrics of every run on it and a replay canvas that is drawn
        keys = {name: key for key, name in runs_by_key(data).items()}
        a, b = keys["runs/log-replay"], keys["runs/pdm-closed"]
        driver.get(f"{root}/scenarios/PIT-intersection-00.html?a={a}&b={b}")
        assert _errors(driver) == []
        assert len(driver.find_elements(By.CSS_SELECTOR, ".player canvas")) == 2
        rows = driver.find_elements(By.CSS_SELECTOR, "#scenario table tbody tr")
        assert len(rows) == sum(r["id"] == "PIT-intersection-00" for r in data["results"])
        slider = driver.find_elements(By.CSS_SELECTOR, ".player input[type=range]")
        driver.execute_script("arguments[0].value = 40; arguments[0].dispatchEvent(new Event('input'))", slider[0])
        assert slider[1].get_attribute("value") == "40"  # side-by-side replays share one clock
        canvas = driver.find_element(By.CSS_SELECTOR, ".player canvas")
        canvas.screenshot(str(tmp_path / "replay.png"))
        pixels = np.asarray(Image.open(tmp_path / "replay.png").convert("RGB")).reshape(-1, 3)
        lane_fill = np.array([0xCF, 0xE0, 0xF5])
        assert (np.abs(pixels.astype(int) - lane_fill).sum(axis=1) < 12).mean() > 0.02  # lanes drawn
        assert (np.abs(pixels.astype(int) - [0xF2, 0xC1, 0x2E]).sum(axis=1) < 12).any()  # the ego drawn
        driver.save_screenshot(str(tmp_path / "scenario.png"))

        # the comparison: B - A per shared scenario, as the data says
        driver.get(f"{root}/compare.html?a={a}&b={b}")
        assert _errors(driver) == []
        table = driver.find_element(By.CSS_SELECTOR, "#compare table")
        ids, diffs = _column(driver, table, "scenario"), _column(driver, table, "B − A")
        score = {(r["run"], r["id"]): r["score"] for r in data["results"]}
        assert sorted(ids) == sorted(s.name for s in SCENARIOS)
        for scenario_id, diff in zip(ids, diffs, strict=True):
            assert float(diff) == pytest.approx(score[b, scenario_id] - score[a, scenario_id], abs=0.006)
        driver.save_screenshot(str(tmp_path / "compare.png"))
    finally:
        driver.quit()
    for name in ("index.png", "scenario.png", "compare.png"):
        shot = np.asarray(Image.open(tmp_path / name).convert("L"), dtype=float)
        assert shot.std() > 10, f"{name} is blank"
