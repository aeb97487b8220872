"""One writer per run folder: ``<run>/.lock``, held for the run's life.

The lock is an exclusive ``fcntl.flock`` on ``<run>/.lock``, which names its
holder (``<pid> <host>``). The kernel drops the lock when its process ends, however
it ends, so a lock file left by a killed run is stale by construction: the next
writer takes it over and says so. A second writer while the first lives is refused
in one line. Where ``flock`` is not available (no ``fcntl``, or a file system
without locks), the holder's pid decides on the same host: a lock whose process is
gone is taken over, any other is refused.
"""

from __future__ import annotations

import contextlib
import errno
import os
import socket
import sys
from collections.abc import Iterator
from pathlib import Path

from reverse_rl.errors import UsageError

__all__ = ["LOCK_NAME", "hold"]

LOCK_NAME = ".lock"
"""The lock file's name in a run folder."""

try:
    import fcntl
except ImportError:  # not on this system: the pid alone decides
    fcntl = None  # type: ignore[assignment]


def _holder(text: str) -> tuple[int, str] | None:
    """``(pid, host)`` from a lock file's text, or None."""
    parts = text.split()
    if len(parts) == 2 and parts[0].isdigit():
        return int(parts[0]), parts[1]
    return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def _take(fd: int, before: tuple[int, str] | None, host: str) -> bool:
    """Whether this process now holds the lock file ``fd``, whose holder was ``before``."""
    if fcntl is not None:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EACCES):
                return False
            # Any other error: a file system without locks; the pid decides.
    return before is None or (before[1] == host and not _alive(before[0]))


def _same_file(fd: int, path: Path) -> bool:
    try:
        return os.path.samestat(os.fstat(fd), os.stat(path))
    except FileNotFoundError:
        return False


def _refusal(folder: Path, holder: tuple[int, str] | None) -> UsageError:
    who = f"process {holder[0]} on {holder[1]}" if holder else "another process"
    return UsageError(
        f"{folder} is being written by {who} (it holds {folder / LOCK_NAME}); "
        "wait for it to end or stop it"
    )


def _acquire(folder: Path, host: str) -> tuple[int, tuple[int, str] | None]:
    """The open, locked lock file and the stale holder it named (None if none)."""
    path = folder / LOCK_NAME
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            before = _holder(os.read(fd, 256).decode(errors="replace"))
            if not _take(fd, before, host):
                raise _refusal(folder, before)
        except BaseException:
            os.close(fd)
            raise
        # A holder that ended may have removed the file while this one opened it: hold
        # the file that is there now, not a removed one.
        if _same_file(fd, path):
            return fd, before
        os.close(fd)


@contextlib.contextmanager
def hold(folder: str | os.PathLike[str], name: str = "rrl train") -> Iterator[Path]:
    """Hold ``folder``'s lock for the block (``folder`` exists); :class:`UsageError`
    naming the holder when another live process holds it. Taking over the lock of a
    process that is gone is reported on stderr, prefixed by ``name``."""
    folder = Path(folder)
    host = socket.gethostname() or "localhost"
    try:
        fd, stale = _acquire(folder, host)
    except FileNotFoundError:
        raise UsageError(f"--out: {folder} does not exist") from None
    except PermissionError as exc:
        raise UsageError(f"--out: cannot write in {folder}: {exc.strerror}") from None
    if stale is not None and stale != (os.getpid(), host):
        print(
            f"{name}: taking over the lock of process {stale[0]} on {stale[1]}, which ended",
            file=sys.stderr,
        )
    path = folder / LOCK_NAME
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()} {host}\n".encode(), 0)
        os.fsync(fd)
        yield path
    finally:
        # Removed while still held, so that no second writer can lock the old file.
        with contextlib.suppress(OSError):
            path.unlink()
        os.close(fd)
