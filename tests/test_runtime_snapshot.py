"""Debug snapshots: newest kept by sequence, not by a wall clock that can step back."""
import time
from types import SimpleNamespace

import numpy as np

from runtime.snapshot import SnapshotWriter


def _write(writer, n):
    command = SimpleNamespace(direction="stop", reason="test")
    image = np.zeros((48, 64, 3), np.uint8)
    for i in range(n):
        before = writer.written
        writer.offer(10.0 * (i + 1), image, [], command)
        deadline = time.monotonic() + 10
        while writer.written == before and time.monotonic() < deadline:
            time.sleep(0.01)
        assert writer.written == before + 1


def test_newest_kept_when_the_clock_stepped_back(tmp_path):
    """Snapshots from before a restart carry a later wall-clock time than the new ones (a robot
    with no RTC boots in 1970 until NTP steps its clock). The new ones must be kept, the old
    pruned, and the numbering goes on past the old files."""
    old = [tmp_path / f"snapshot-{n:08d}-20991231-235959.jpg" for n in (4, 5)]
    for f in old:
        f.write_bytes(b"old")
    writer = SnapshotWriter(tmp_path, every_s=1.0, keep=2, log=lambda m: None)
    try:
        _write(writer, 3)
    finally:
        writer.close()
    kept = sorted(f.name for f in tmp_path.glob("snapshot-*.jpg"))
    assert [name.split("-")[1] for name in kept] == ["00000007", "00000008"]
    assert not any(f.exists() for f in old)


def test_numbering_starts_at_one_in_an_empty_folder(tmp_path):
    writer = SnapshotWriter(tmp_path / "snap", every_s=1.0, keep=5, log=lambda m: None)
    try:
        _write(writer, 2)
    finally:
        writer.close()
    assert [f.name.split("-")[1] for f in sorted((tmp_path / "snap").glob("snapshot-*.jpg"))] == ["00000001", "00000002"]
