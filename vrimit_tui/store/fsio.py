"""File-system primitives the store's crash safety rests on: atomic replace, fsync, directory swap, lock.

Every metadata file is written to a temporary name and ``os.replace``d, so a reader or a
process killed at any instant sees the old or the new content, never a torn one. The writer
lock is ``flock`` on the store directory itself: the kernel drops it when its holder dies.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import json
import os
import shutil
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vrimit_tui.store.errors import StoreCorruptError, StoreLockedError

TMP_SUFFIX = ".vrimit-tmp"
"""Suffix of our temporary files; zarr's own end in ``.partial``."""


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists (one of another user counts: it may still hold what it named)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def fsync_path(path: Path) -> None:
    """Flush one file or directory to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def sync_filesystem(path: Path) -> bool:
    """Flush every dirty file of the file system holding ``path`` (Linux ``syncfs``); False if unsupported.

    One call instead of an fsync per chunk file: a save touches ~25 files, and on ext4 each fsync
    may wait for its own journal commit.
    """
    if not sys.platform.startswith("linux"):
        return False
    fn = getattr(ctypes.CDLL(None, use_errno=True), "syncfs", None)
    if fn is None:
        return False
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        if fn(fd) != 0:
            err = ctypes.get_errno()
            raise OSError(err, f"syncfs: {os.strerror(err)}")
    finally:
        os.close(fd)
    return True


def atomic_write_bytes(path: Path, data: bytes, *, durable: bool) -> None:
    """Replace ``path`` by ``data`` in one step; with ``durable``, fsync the file and its directory."""
    tmp = path.with_name(f"{path.name}.{os.getpid()}{TMP_SUFFIX}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    if durable:
        fsync_path(path.parent)


def dumps(obj: Any) -> str:
    """Compact strict JSON (no NaN), the encoding of every attribute file the store writes."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)


def write_json(path: Path, obj: Any, *, durable: bool) -> None:
    """Atomically write ``obj`` as JSON (zarr's own attribute format, so zarr readers see it)."""
    atomic_write_bytes(path, dumps(obj).encode(), durable=durable)


def read_json(path: Path) -> Any | None:
    """The parsed JSON at ``path``; None when the file does not exist."""
    try:
        text = path.read_bytes()
    except (FileNotFoundError, NotADirectoryError):
        return None
    try:
        return json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise StoreCorruptError(f"{path} is not valid JSON ({exc}); the store is damaged") from None


def fsync_tree(path: Path) -> None:
    """Flush every file and directory under ``path``."""
    for root, _dirs, files in os.walk(path):
        for name in files:
            fsync_path(Path(root) / name)
        fsync_path(Path(root))


def remove_tree(path: Path) -> None:
    """Delete the directory ``path`` and everything in it, if it is there."""
    shutil.rmtree(path, ignore_errors=True)


def dir_bytes(path: Path) -> int:
    """Bytes the files under ``path`` take (files vanishing meanwhile are skipped)."""
    total = 0
    for root, _dirs, files in os.walk(path):
        for name in files:
            with contextlib.suppress(OSError):
                total += os.stat(os.path.join(root, name)).st_size
    return total


_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def _renameat2_exchange(a: Path, b: Path) -> None:
    """Swap two directory entries in one atomic step (Linux ``renameat2(RENAME_EXCHANGE)``)."""
    if not sys.platform.startswith("linux"):
        raise OSError(errno.ENOSYS, "renameat2 is Linux only")
    libc = ctypes.CDLL(None, use_errno=True)
    fn = getattr(libc, "renameat2", None)
    if fn is None:
        raise OSError(errno.ENOSYS, "this C library has no renameat2")
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))


def exchange_dirs(a: Path, b: Path) -> bool:
    """Atomically swap directories ``a`` and ``b``; False when the system cannot (nothing changed)."""
    try:
        _renameat2_exchange(a, b)
    except OSError as exc:
        if exc.errno in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV):
            return False
        raise
    return True


@dataclass(frozen=True, slots=True)
class Holder:
    """Who holds (or last held) a store's writer lock."""

    pid: int
    host: str
    command: str
    since: str

    def describe(self) -> str:
        return f"pid {self.pid} on {self.host} ({self.command}, since {self.since})"

    def to_json(self) -> dict[str, Any]:
        return {"pid": self.pid, "host": self.host, "command": self.command, "since": self.since}

    @classmethod
    def from_json(cls, d: Any) -> Holder | None:
        if not isinstance(d, dict):
            return None
        try:
            return cls(int(d["pid"]), str(d["host"]), str(d["command"]), str(d["since"]))
        except (KeyError, TypeError, ValueError):
            return None

    @classmethod
    def me(cls) -> Holder:
        command = " ".join(Path(sys.argv[0]).name.split() + sys.argv[1:])[:120] if sys.argv else "python"
        since = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        return cls(os.getpid(), socket.gethostname(), command or "python", since)


class DirLock:
    """An exclusive ``flock`` on a directory, held through an open descriptor."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    @classmethod
    def try_acquire(cls, path: Path, *, wait_s: float = 0.3) -> DirLock | None:
        """The lock on directory ``path``, or None if another process holds it (after ``wait_s``).

        The short wait rides out a reader's probe (``is_locked``), which holds a shared lock for
        microseconds. After locking, the descriptor must still be the directory at ``path``: a
        compaction may have swapped a new one in meanwhile, and then we lock that one instead.
        """
        deadline = time.monotonic() + wait_s
        while True:
            fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                if time.monotonic() >= deadline:
                    return None
                time.sleep(0.01)
                continue
            except BaseException:
                os.close(fd)
                raise
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(path))
            except FileNotFoundError:
                same = False
            if same:
                return cls(fd)
            os.close(fd)
            if time.monotonic() >= deadline:
                return None

    def release(self) -> None:
        """Unlock (closing the descriptor drops the flock). Idempotent."""
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


def is_locked(path: Path) -> bool:
    """True while some process holds the writer lock on directory ``path``; takes no lock itself."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
    return False


def lock_holder_pid(path: Path) -> int | None:
    """The pid the kernel says holds the exclusive ``flock`` on directory ``path`` (Linux ``/proc/locks``)."""
    try:
        st = os.stat(path)
        text = Path("/proc/locks").read_text()
    except OSError:
        return None
    where = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    for line in text.splitlines():
        fields = line.split()
        if len(fields) >= 6 and "->" not in fields and fields[1] == "FLOCK" and fields[3] == "WRITE" \
                and fields[5] == where and fields[4].isdigit():
            return int(fields[4])
    return None


def _process_command(pid: int) -> str:
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return "?"
    return " ".join(a.decode(errors="replace") for a in raw.split(b"\0") if a)[:120] or "?"


def locked_error(path: Path, holder: Holder | None) -> StoreLockedError:
    """The error for a store someone else writes to, naming the holder: the one the kernel says holds the
    lock, when it tells (the recorded writer may be an earlier one that exited, or one not yet recorded)."""
    actual = lock_holder_pid(path)
    if actual is not None and (holder is None or holder.pid != actual or holder.host != socket.gethostname()):
        holder = Holder(actual, socket.gethostname(), _process_command(actual), "now")
    who = holder.describe() if holder is not None else "another process"
    return StoreLockedError(
        f"demo store {path} is open for writing by {who}; only one writer at a time: "
        "close it there, or open the store read-only"
    )
