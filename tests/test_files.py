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


def test_a_locked_folder_refuses_a_second_holder_and_names_the_first(tmp_path):
    with files.folder_lock(tmp_path / "run", "training"):
        with pytest.raises(files.FolderInUse, match=rf"{tmp_path}/run: in use by another training "
                                                    rf"\(training, pid {os.getpid()}\)"):
            with files.folder_lock(tmp_path / "run", "training"):
                pass
    with files.folder_lock(tmp_path / "run", "training"):  # released at the end of the block
        pass


def test_a_killed_holder_leaves_no_lock_behind(tmp_path):
    import subprocess
    import sys

    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; sys.path.insert(0, sys.argv[1]); import runtime.files as f\n"
        "with f.folder_lock(sys.argv[2], 'training'):\n"
        "    print('held', flush=True); time.sleep(60)"),
        os.getcwd(), str(tmp_path / "run")], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(files.FolderInUse, match=rf"pid {holder.pid}"):
            with files.folder_lock(tmp_path / "run", "training"):
                pass
    finally:
        holder.kill()
        holder.wait()
    with files.folder_lock(tmp_path / "run", "training"):  # SIGKILL released it: no stale lock
        pass
