"""Shared test setup: the package (and with it the safe XLA flag) before JAX."""

import reverse_rl  # noqa: F401  (sets XLA_FLAGS before any test imports JAX)
