"""Atomic file writes: a reader sees the old file or the new one, never half of one.

A write goes to a temporary file beside its target (``.<name>.<8 hex>.tmp``), is
flushed to disk, renamed over the target, and the folder is flushed so that the
rename survives a power cut. A process killed in between leaves only its
temporary, which :func:`remove_temporaries` clears; new files get the permissions
the umask gives any file ``open()`` creates.

Test hook: ``REVERSE_RL_TEST_FAULT=<kill|pause>:<file name>:<n>`` makes the
``n``-th atomic write of a file of that name in the process, once its temporary
is written and before the rename, kill the process (SIGKILL) or print
``test fault: paused writing <path>`` on stderr and wait to be killed. The fault
tests use it to stop a run at a known point of a write; nothing else sets it.
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import signal
import sys
import time
from pathlib import Path

FAULT_VARIABLE = "REVERSE_RL_TEST_FAULT"
"""The environment variable of the test hook (see the module docstring)."""

_TEMPORARY = re.compile(r"\..+\.[0-9a-f]{8}\.tmp")
_writes: dict[str, int] = {}


def _create_temporary(folder: Path, name: str) -> tuple[int, Path]:
    """A new, empty temporary file beside ``name`` in ``folder``, opened for writing.

    Created with mode ``0o666`` so that the umask decides its permissions, as for
    any file ``open()`` creates (``tempfile.mkstemp`` would make it ``0o600``).
    """
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = folder / f".{name}.{secrets.token_hex(4)}.tmp"
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name for {folder / name}")


def _sync_folder(folder: Path) -> None:
    """Flush a folder's entries (a rename) to disk, where the system allows it."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:  # folders cannot be opened on some systems
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _test_fault(path: Path) -> None:
    """The test hook of the module docstring, where its variable names this write."""
    spec = os.environ.get(FAULT_VARIABLE)
    if not spec:
        return
    action, _, rest = spec.partition(":")
    name, _, nth = rest.rpartition(":")
    if name != path.name:
        return
    _writes[name] = _writes.get(name, 0) + 1
    if str(_writes[name]) != nth:
        return
    if action == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
    if action == "pause":
        print(f"test fault: paused writing {path}", file=sys.stderr, flush=True)
        while True:
            time.sleep(3600)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temporary(path.parent, path.name)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        _test_fault(path)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _sync_folder(path.parent)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_copy(source: str | os.PathLike[str], path: str | os.PathLike[str]) -> None:
    """Make ``path`` a copy of ``source`` atomically: a hard link where the file system
    has them (no bytes copied), else a copy, renamed into place either way."""
    source, path = Path(source), Path(path)
    fd, tmp = _create_temporary(path.parent, path.name)
    os.close(fd)
    try:
        tmp.unlink()
        try:
            os.link(source, tmp)
        except OSError:
            shutil.copyfile(source, tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _sync_folder(path.parent)


def remove_temporaries(folder: str | os.PathLike[str]) -> list[Path]:
    """Delete the temporaries that killed atomic writes left in ``folder`` and below;
    returns them. Only for a folder no other process is writing (see
    :mod:`reverse_rl.experiments.lock`)."""
    found = sorted(p for p in Path(folder).rglob(".*.tmp") if _TEMPORARY.fullmatch(p.name))
    for p in found:
        p.unlink(missing_ok=True)
    return found


def check_writable(path: str | os.PathLike[str]) -> None:
    """Raise ``OSError`` unless a file can be written at ``path`` (its folder is made)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temporary(path.parent, path.name)
    os.close(fd)
    tmp.unlink()
