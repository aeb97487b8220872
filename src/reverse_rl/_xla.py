"""XLA settings that must be in place before JAX is imported.

Each entry of :data:`DEFAULT_FLAGS` is appended to whatever the user already put in
``XLA_FLAGS``; a user who sets the same flag explicitly keeps their value.
``reverse_rl`` calls :func:`ensure_safe_xla_flags` on import, before any JAX import of
its own; the flags have no effect on a JAX that is already imported.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping

SAFE_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler"
"""On small CPU machines (two cores) XLA's concurrency-optimized scheduler can
deadlock its own thread pool: two threads each wait for work the other one holds.
Turning it off removed the hang in every run we tried, while
``--xla_cpu_multi_thread_eigen=false`` did not."""

OPT_LEVEL_FLAG = "--xla_backend_optimization_level"
"""LLVM's optimization level for XLA's CPU kernels (XLA's default: 3)."""

DEFAULT_FLAGS = {SAFE_FLAG: "false"}
"""The flags set unless the user set them, with their values.

Not among them, though it cuts compilation by a third to a half: :data:`OPT_LEVEL_FLAG`
at 1 (the test suite sets 0, ``tests/conftest.py``). It computed the same bits as level
3 on the fast preset's four programs and the paper preset's 5-brick PPO, but not on the
paper preset's 10-brick programs, whose results then differ from the published tables'
(docs/results/README.md, "Speed"). Set it in ``XLA_FLAGS`` for quicker exploratory runs."""


def flag_set(flag: str, environ: MutableMapping[str, str] | None = None) -> bool:
    """Whether ``XLA_FLAGS`` (in ``environ``, the process's by default) names ``flag``:
    a flag the user set is theirs, whatever this package would choose."""
    env = os.environ if environ is None else environ
    return flag in env.get("XLA_FLAGS", "")


def ensure_safe_xla_flags(
    environ: dict[str, str] | None = None, flags: dict[str, str] = DEFAULT_FLAGS
) -> str:
    """Add each of ``flags`` (:data:`DEFAULT_FLAGS`) to ``XLA_FLAGS`` unless the user set
    it.

    Returns the resulting value."""
    env = os.environ if environ is None else environ
    for flag, value in flags.items():
        if not flag_set(flag, env):
            env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {flag}={value}".strip()
    return env.get("XLA_FLAGS", "")
