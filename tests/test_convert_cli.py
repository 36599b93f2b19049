"""cosim convert across formats: detection, one-line errors, nothing written when a source is bad."""

import shutil
import subprocess
import sys

from builders import SHARED_DATA, needs_data

from cosim.scenario import find_scenarios, load

AV2 = SHARED_DATA / "argoverse2"
NUSC_0061 = SHARED_DATA / "nuscenes_mini_scenarionet" / "sd_nuscenes_v1.0-mini_scene-0061.pkl"


def _convert(*args):
    return subprocess.run([sys.executable, "-m", "cosim.cli", "convert", *map(str, args), "--quiet"],
                          capture_output=True, text=True)


@needs_data("argoverse2")
@needs_data("nuscenes_mini_scenarionet")
def test_auto_detects_every_source_and_reports_per_format(tmp_path):
    out = tmp_path / "out"
    proc = _convert(AV2, NUSC_0061, "--out", out)
    assert proc.returncode == 0, proc.stderr
    found = {load(f).dataset for f in find_scenarios([out])}
    assert found == {"argoverse2", "nuscenes"} and len(find_scenarios([out])) == 7
    assert "av2: 6 sources -> 6 scenarios" in proc.stdout and "scenarionet: 1 sources -> 1 scenarios" in proc.stdout


@needs_data("nuscenes_mini_scenarionet")
def test_a_bad_source_stops_everything_before_writing(tmp_path):
    folder = tmp_path / "in"
    folder.mkdir()
    shutil.copy(NUSC_0061, folder / "good.pkl")
    (folder / "zz-truncated.pkl").write_bytes(NUSC_0061.read_bytes()[:1000])
    out = tmp_path / "out"
    proc = _convert(folder, "--out", out)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "zz-truncated.pkl: corrupt pickle" in lines[0]
    assert not out.exists()
    wrong = _convert(folder / "good.pkl", "--format", "commonroad", "--out", out)
    assert wrong.returncode == 2 and "this is scenarionet, not commonroad" in wrong.stderr
    gap = _convert(folder / "good.pkl", "--min-gap-s", "0", "--out", out)
    assert gap.returncode == 2 and "--min-gap-s must be positive" in gap.stderr


def test_unknown_file_is_named(tmp_path):
    odd = tmp_path / "notes.txt"
    odd.write_text("hello")
    proc = _convert(odd, "--out", tmp_path / "out")
    assert proc.returncode == 2 and "notes.txt: format not recognised" in proc.stderr


@needs_data("nuscenes_mini_scenarionet")
def test_skipped_files_and_duplicate_ids_are_named(tmp_path):
    folder = tmp_path / "in"
    (folder / "b").mkdir(parents=True)
    shutil.copy(NUSC_0061, folder / "a.pkl")
    shutil.copy(NUSC_0061, folder / "b" / "again.pkl")  # the same scenario id twice
    (folder / "README.txt").write_text("not a log")
    proc = _convert(folder, "--out", tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    assert "(1 duplicate ids kept once; 1 other files skipped)" in proc.stdout
    assert f"again.pkl (kept the one from {folder / 'a.pkl'})" in proc.stdout
    assert f"skipped (not a known format): {folder / 'README.txt'}" in proc.stdout
