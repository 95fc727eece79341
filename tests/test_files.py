"""runtime/files.py: atomic writes are durable (the folder is fsynced after the rename) and the
temporary files a killed writer leaves are found and removed, and only those."""
import os
import stat

import pytest

import runtime.files as files


def test_atomic_write_fsyncs_the_file_then_its_folder(tmp_path, monkeypatch):
    synced = []
    real = os.fsync

    def record(fd):
        synced.append(stat.S_ISDIR(os.fstat(fd).st_mode))
        real(fd)

    monkeypatch.setattr(files.os, "fsync", record)
    files.atomic_write_text(tmp_path / "a.json", "{}")
    assert (tmp_path / "a.json").read_text() == "{}"
    # the data first (a file), then the rename's folder entry (a folder)
    assert synced == [False, True]


def test_a_failed_write_syncs_nothing_and_leaves_no_temp(tmp_path, monkeypatch):
    synced = []
    monkeypatch.setattr(files.os, "fsync", lambda fd: synced.append(fd))
    with pytest.raises(RuntimeError):
        with files.atomic_path(tmp_path / "b.bin"):
            raise RuntimeError("writer failed")
    assert synced == [] and os.listdir(tmp_path) == []


def test_stale_temps_of_one_name_are_removed_and_no_others(tmp_path):
    target = tmp_path / "last[1].pt"   # glob metacharacters in the name are taken literally
    target.write_bytes(b"ckpt")
    stale = [tmp_path / ".last[1].pt.k3j9x_2a.tmp", tmp_path / ".last[1].pt.00000000.tmp"]
    keep = [tmp_path / ".last1.pt.k3j9x_2a.tmp",       # what an unescaped [1] would match
            tmp_path / ".other.pt.k3j9x_2a.tmp",       # another writer's
            tmp_path / ".last[1].pt.k3j9x_2a.png"]     # another suffix
    for p in stale + keep:
        p.write_bytes(b"half")
    removed = files.remove_stale_temps(target)
    assert sorted(removed) == sorted(stale)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([target.name] + [p.name for p in keep])
    assert files.remove_stale_temps(target) == []
