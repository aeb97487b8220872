"""The XLA flags the package sets before JAX starts."""

from __future__ import annotations

import os

from reverse_rl._xla import DEFAULT_FLAGS, OPT_LEVEL_FLAG, ensure_safe_xla_flags


def test_defaults_are_added_to_an_empty_environment() -> None:
    env: dict[str, str] = {}
    value = ensure_safe_xla_flags(env)
    assert env["XLA_FLAGS"] == value
    for flag, default in DEFAULT_FLAGS.items():
        assert f"{flag}={default}" in value.split()


def test_the_users_own_flags_and_values_are_kept() -> None:
    env = {"XLA_FLAGS": "--xla_cpu_enable_concurrency_optimized_scheduler=true --xla_dump_to=x"}
    value = ensure_safe_xla_flags(env).split()
    assert "--xla_cpu_enable_concurrency_optimized_scheduler=true" in value
    assert "--xla_cpu_enable_concurrency_optimized_scheduler=false" not in value
    assert "--xla_dump_to=x" in value
    # Idempotent: a second call adds nothing.
    assert ensure_safe_xla_flags(env).split() == value


def test_this_process_got_them() -> None:
    # conftest imports reverse_rl before JAX, so the test process runs with the flags.
    for flag in DEFAULT_FLAGS:
        assert flag in os.environ["XLA_FLAGS"]


def test_other_flags_follow_the_same_rule() -> None:
    # What the test suite does with the LLVM level: added where absent, a user's kept.
    assert ensure_safe_xla_flags({}, flags={OPT_LEVEL_FLAG: "1"}) == f"{OPT_LEVEL_FLAG}=1"
    mine = {"XLA_FLAGS": f"{OPT_LEVEL_FLAG}=3"}
    assert ensure_safe_xla_flags(mine, flags={OPT_LEVEL_FLAG: "1"}) == f"{OPT_LEVEL_FLAG}=3"
