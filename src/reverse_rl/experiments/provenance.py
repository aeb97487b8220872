"""What made a result: the command line, the time, the code, the packages and the machine."""

from __future__ import annotations

import datetime
import functools
import importlib.metadata
import os
import platform
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any


@functools.cache
def versions(extra: Sequence[str] = ()) -> dict[str, str]:
    """Versions of Python and of the packages that decide a run's numbers (and ``extra``)."""
    out = {"python": platform.python_version()}
    for package in ("jax", "jaxlib", "numpy", "flax", "optax", "reverse-rl", *extra):
        try:
            out[package.replace("-", "_")] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            out[package.replace("-", "_")] = "unknown"
    return out


def machine() -> dict[str, Any]:
    """Where the run ran (imports JAX for its backend and devices)."""
    import jax

    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor(),
        "cpus": os.cpu_count(),
        "jax_backend": jax.default_backend(),
        "devices": [d.device_kind for d in jax.devices()],
    }


@functools.cache
def git_commit() -> str | None:
    """The commit of the package's source folder when it is a git checkout, else None."""
    try:
        done = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):  # no git, or it hung
        return None
    commit = done.stdout.strip()
    return commit if done.returncode == 0 and commit else None


def invocation(command: Sequence[str] | None = None) -> dict[str, Any]:
    """The command line (``sys.argv`` unless given), the UTC time, the package's version
    and, in a git checkout, its commit."""
    from reverse_rl import __version__

    out: dict[str, Any] = {
        "command": list(sys.argv if command is None else command),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "version": __version__,
    }
    commit = git_commit()
    if commit is not None:
        out["git_commit"] = commit
    return out
