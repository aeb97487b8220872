"""What made a result: the packages and the machine."""

from __future__ import annotations

import functools
import importlib.metadata
import os
import platform
from collections.abc import Sequence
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
