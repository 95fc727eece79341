"""File helpers every part shares: atomic writes (nothing half-written under the real name), image
reading, hashing."""
from __future__ import annotations

import glob
import hashlib
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

from .errors import TraceNetError


@contextmanager
def atomic_path(path, suffix: str = ".tmp"):
    """Yield a temporary path in `path`'s folder; on success it is fsynced and renamed onto
    `path` (os.replace, atomic on POSIX), and the folder is fsynced so that the rename itself
    survives a power cut (the robot's model and stats files); on any error it is removed.
    `suffix` lets writers that pick a format by extension (cv2.imwrite, matplotlib) see the
    right one.  A SIGKILL between mkstemp and the rename leaves the temporary file behind:
    long-lived writers call remove_stale_temps at start."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; outputs are ordinary files
        os.replace(tmp, path)
        fsync_folder(path.parent)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def fsync_folder(folder) -> None:
    """Make a rename inside `folder` durable (POSIX: the entry lives in the folder's data)."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:  # a folder that cannot be opened (some network or Windows file systems)
        return
    try:
        os.fsync(fd)
    except OSError:  # file systems that refuse fsync on folders: the rename is still atomic
        pass
    finally:
        os.close(fd)


def remove_stale_temps(path, suffix: str = ".tmp") -> list[Path]:
    """Remove the temporary files atomic_path(path, suffix) left when a writer was killed
    (.NAME.XXXXXXXX.tmp beside `path`); -> the files removed.  Call only where no other
    process writes `path` at the same time."""
    path = Path(path)
    removed = []
    for stale in path.parent.glob(f".{glob.escape(path.name)}.*{suffix}"):
        if stale.is_file():
            stale.unlink()
            removed.append(stale)
    return removed


class FolderInUse(TraceNetError):
    pass


@contextmanager
def folder_lock(folder, what: str):
    """Hold an exclusive lock on FOLDER/.lock for the block, or refuse at once (FolderInUse)
    when another process holds it: two writers of one folder (two trainings into one --out)
    would overwrite each other's files and remove each other's temporaries as stale.  An
    flock lock dies with its process, so a killed run leaves no lock behind to clear by hand;
    the file stays, naming the last holder.  Advisory: it binds only writers that take it."""
    import fcntl

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip()
            raise FolderInUse(f"{folder}: in use by another {what}" + (f" ({holder})" if holder else "")
                              + "; wait for it to end, or choose another folder") from None
        f.seek(0)
        f.truncate()
        f.write(f"{what}, pid {os.getpid()}\n")
        f.flush()
        yield


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)


def atomic_write_text(path, text: str) -> None:
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)


def imread_bgr(path):
    """An image file as 8-bit BGR, as its pixels are stored (None if it does not decode).  An
    EXIF orientation tag is ignored: camera.yaml and read_drive's size check describe the
    stored pixels, and a rotated frame would not match them."""
    import cv2

    return cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)


def not_text(e: UnicodeDecodeError, what: str = "a text file") -> str:
    """The one message for a binary file under a text file's name (the caller adds the path)."""
    return f"not UTF-8 text (byte {e.start}): not {what}?"


def sha256_file(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
