"""Atomic outputs: a reader always finds the old or the new file or folder, never none and never half of one."""

import threading
from pathlib import Path

import pytest

from cosim.fileio import atomic_folder, atomic_write_text, content_hash


def _complete_copies(root: Path) -> list[str]:
    return sorted(f.read_text() for f in root.glob("*/a.txt"))


def test_replacing_a_folder_always_keeps_a_complete_copy(tmp_path, monkeypatch):
    final = tmp_path / "out"
    final.mkdir()
    (final / "a.txt").write_text("old")
    seen = []
    real_rename = Path.rename

    def watching_rename(self, target):
        seen.append(_complete_copies(tmp_path))
        return real_rename(self, target)

    monkeypatch.setattr(Path, "rename", watching_rename)
    with atomic_folder(final) as tmp:
        (tmp / "a.txt").write_text("new")
    assert (final / "a.txt").read_text() == "new" and seen == [["new", "old"], ["new", "old"]]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_failed_swap_puts_the_old_folder_back(tmp_path, monkeypatch):
    final = tmp_path / "out"
    final.mkdir()
    (final / "a.txt").write_text("old")
    real_rename = Path.rename

    def failing_rename(self, target):
        if Path(target) == final and self.name.startswith(".out.") and ".old." not in self.name:
            raise OSError("disk full")
        return real_rename(self, target)

    monkeypatch.setattr(Path, "rename", failing_rename)
    with pytest.raises(OSError, match="disk full"), atomic_folder(final) as tmp:
        (tmp / "a.txt").write_text("new")
    assert (final / "a.txt").read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_failed_block_leaves_the_old_folder(tmp_path):
    final = tmp_path / "out"
    final.mkdir()
    (final / "a.txt").write_text("old")
    with pytest.raises(RuntimeError), atomic_folder(final) as tmp:
        (tmp / "a.txt").write_text("half")
        raise RuntimeError
    assert (final / "a.txt").read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_concurrent_text_writers_never_share_a_temporary_file(tmp_path):
    path = tmp_path / "summary.json"
    texts = [str(i) * 10000 for i in range(8)]
    threads = [threading.Thread(target=lambda t=t: [atomic_write_text(path, t) for _ in range(20)]) for t in texts]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert path.read_text() in texts and sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


def test_content_hash_follows_bytes_and_names(tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "x").write_bytes(b"1")
    first = content_hash(tmp_path / "d")
    (tmp_path / "d" / "x").write_bytes(b"2")
    second = content_hash(tmp_path / "d")
    (tmp_path / "d" / "x").rename(tmp_path / "d" / "y")
    assert len({first, second, content_hash(tmp_path / "d")}) == 3
