"""PPO's pure pieces against plain Python, and (slow) that the fast preset learns."""

from __future__ import annotations

import csv
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from reverse_rl.agents.ppo import compute_gae
from reverse_rl.experiments import runs


def gae_loop(rewards, values, next_values, terminated, truncated, gamma, lam):  # type: ignore[no-untyped-def]
    """GAE one environment and one step at a time, in float64, as the textbook writes it."""
    steps, envs = rewards.shape
    advantages = np.zeros((steps, envs))
    for e in range(envs):
        following = 0.0
        for t in reversed(range(steps)):
            # A terminated step has no future; a truncated one bootstraps from the value of
            # its true final observation. Neither lets advantage flow in from the next episode.
            bootstrap = 0.0 if terminated[t, e] else float(next_values[t, e])
            delta = float(rewards[t, e]) + gamma * bootstrap - float(values[t, e])
            if terminated[t, e] or truncated[t, e]:
                following = 0.0
            following = delta + gamma * lam * following
            advantages[t, e] = following
    return advantages, advantages + values


@pytest.mark.parametrize(("seed", "gamma", "lam"), [(0, 0.99, 0.95), (1, 1.0, 1.0), (2, 0.9, 0.0)])
def test_compute_gae_equals_a_python_loop(seed: int, gamma: float, lam: float) -> None:
    rng = np.random.default_rng(seed)
    steps, envs = 37, 5
    rewards = rng.normal(size=(steps, envs)).astype(np.float32)
    values = rng.normal(size=(steps, envs)).astype(np.float32)
    next_values = rng.normal(size=(steps, envs)).astype(np.float32)
    terminated = rng.random((steps, envs)) < 0.15
    truncated = ~terminated & (rng.random((steps, envs)) < 0.15)

    adv, ret = compute_gae(
        jnp.asarray(rewards),
        jnp.asarray(values),
        jnp.asarray(next_values),
        jnp.asarray(terminated),
        jnp.asarray(truncated),
        gamma,
        lam,
    )
    want_adv, want_ret = gae_loop(rewards, values, next_values, terminated, truncated, gamma, lam)
    assert adv.shape == ret.shape == (steps, envs) and adv.dtype == jnp.float32
    # Equal up to float32 rounding: XLA fuses multiply-adds (one rounding where the loop
    # has two), so bitwise equality would test the compiler, not GAE.
    np.testing.assert_allclose(np.asarray(adv), want_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(ret), want_ret, rtol=1e-5, atol=1e-5)


@pytest.mark.slow
def test_fast_preset_solves_five_brick_assembly_in_every_seed(tmp_path: Path) -> None:
    cfg = runs.TrainConfig(structure="5", preset="fast", seeds=8, out=str(tmp_path / "run"))
    assert runs.train(cfg) == 0
    with (tmp_path / "run" / "evaluation.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8
    assert all(float(r["return_normalized"]) == 1.0 for r in rows), rows
    assert all(float(r["episode_length"]) == 4.0 for r in rows), rows
