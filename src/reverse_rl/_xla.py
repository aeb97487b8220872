"""XLA settings that must be in place before JAX is imported.

On small CPU machines (two cores) XLA's concurrency-optimized scheduler can
deadlock its own thread pool: two threads each wait for work the other one
holds. Turning that scheduler off removed the hang in every run we tried,
while ``--xla_cpu_multi_thread_eigen=false`` did not. The flag is appended to
whatever the user already put in ``XLA_FLAGS``; a user who sets the same flag
explicitly keeps their value.
"""

from __future__ import annotations

import os

SAFE_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler"


def ensure_safe_xla_flags(environ: dict[str, str] | None = None) -> str:
    """Add the safe scheduler flag to ``XLA_FLAGS`` unless the user set it.

    Returns the resulting value. Has no effect on a JAX that is already
    imported, which is why ``reverse_rl`` calls it on import, before any JAX
    import of its own.
    """
    env = os.environ if environ is None else environ
    current = env.get("XLA_FLAGS", "")
    if SAFE_FLAG not in current:
        current = f"{current} {SAFE_FLAG}=false".strip()
        env["XLA_FLAGS"] = current
    return current
