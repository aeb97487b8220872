"""XLA settings that must be in place before JAX is imported.

Each entry of :data:`DEFAULT_FLAGS` is appended to whatever the user already put in
``XLA_FLAGS``; a user who sets the same flag explicitly keeps their value.
``reverse_rl`` calls :func:`ensure_safe_xla_flags` on import, before any JAX import of
its own; the flags have no effect on a JAX that is already imported.
"""

from __future__ import annotations

import os

SAFE_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler"
"""On small CPU machines (two cores) XLA's concurrency-optimized scheduler can
deadlock its own thread pool: two threads each wait for work the other one holds.
Turning it off removed the hang in every run we tried, while
``--xla_cpu_multi_thread_eigen=false`` did not."""

OPT_LEVEL_FLAG = "--xla_backend_optimization_level"
"""LLVM's optimization level for XLA's CPU kernels (XLA's default: 3). Compiling our
programs is mostly LLVM work on a thousand small kernels (1,185 fusions in the fast
preset's published-RRL program), and level 1 halves it (that program: 51 s of CPU to
23 s) while every program of Table 1 we checked computed the same bits and ran as
fast (``benchmarks/program_timing.py``, docs/results/README.md). Level 0 changed the
results and ran 2.5x slower."""

DEFAULT_FLAGS = {SAFE_FLAG: "false", OPT_LEVEL_FLAG: "1"}
"""The flags set unless the user set them, with their values."""


def ensure_safe_xla_flags(environ: dict[str, str] | None = None) -> str:
    """Add each of :data:`DEFAULT_FLAGS` to ``XLA_FLAGS`` unless the user set it.

    Returns the resulting value."""
    env = os.environ if environ is None else environ
    current = env.get("XLA_FLAGS", "")
    for flag, value in DEFAULT_FLAGS.items():
        if flag not in current:
            current = f"{current} {flag}={value}".strip()
    env["XLA_FLAGS"] = current
    return current
