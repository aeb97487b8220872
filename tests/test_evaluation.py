"""Greedy evaluation episodes: a stuck deterministic policy is scored without playing out."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reverse_rl.env import make
from reverse_rl.env.types import Observation
from reverse_rl.evaluation import DeterministicPolicy, run_episode

pytestmark = pytest.mark.timeout(300)


def first_allowed(key: jax.Array, obs: Observation) -> jax.Array:
    """Deterministic and always feasible: builds (or takes apart) the whole structure."""
    del key
    flat = jnp.argmax(obs.action_mask.reshape(-1))
    return jnp.stack(jnp.unravel_index(flat, obs.action_mask.shape)).astype(jnp.int32)


def hashed(key: jax.Array, obs: Observation) -> jax.Array:
    """Deterministic, sometimes feasible: an action read from the observation's numbers,
    so that an episode makes a few effective steps and then gets stuck."""
    del key
    n, _, p = obs.action_mask.shape
    h = jnp.sum((obs.features + 2.0) * jnp.arange(1, obs.features.shape[0] + 1)).astype(jnp.int32)
    return jnp.stack([h % n, (h // 3) % n, (h // 7) % p]).astype(jnp.int32)


def counting(policy: Any, calls: list[int]) -> Any:
    """``policy`` that records each call through a host callback."""

    def record() -> None:
        calls[0] += 1

    def act(key: jax.Array, obs: Observation) -> jax.Array:
        jax.debug.callback(record)
        return policy(key, obs)

    return act


CASES = [
    # Each direction under each rule set, each mask twice, and both policies: a stuck
    # episode (hashed) and one that ends by success (first_allowed).
    ("assembly", "reference", "none", hashed),
    ("assembly", "physical", "feasible", hashed),
    ("disassembly", "reference", "feasible", hashed),
    ("disassembly", "physical", "none", hashed),
    ("assembly", "reference", "feasible", first_allowed),
    ("disassembly", "physical", "feasible", first_allowed),
]


@pytest.mark.parametrize(("direction", "rules", "mask", "policy"), CASES)
def test_stuck_episodes_score_as_played_out(direction: str, rules: str, mask: str,
                                            policy: Any) -> None:  # fmt: skip
    env, params = make(direction, "10", rules=rules, mask=mask, max_steps=60)
    keys = jax.random.split(jax.random.key(0), 4)
    played = jax.jit(jax.vmap(lambda k: run_episode(env, params, policy, k)))(keys)
    greedy = DeterministicPolicy(policy)
    scored = jax.jit(jax.vmap(lambda k: run_episode(env, params, greedy, k)))(keys)
    for name in ("return_normalized", "length", "success", "last_effect"):
        np.testing.assert_array_equal(getattr(scored, name), getattr(played, name), err_msg=name)


def test_a_stuck_policy_is_asked_once_more_only() -> None:
    env, params = make("assembly", "10", max_steps=500)
    calls = [0]
    stats = run_episode(env, params, DeterministicPolicy(counting(hashed, calls)),
                        jax.random.key(0))  # fmt: skip
    jax.block_until_ready(stats)
    assert int(stats.length) == 500 and not bool(stats.success)
    effective = round(float(stats.return_normalized) * 9)  # 9 connections in all
    assert calls[0] == effective + 1
    calls[0] = 0
    jax.block_until_ready(run_episode(env, params, counting(hashed, calls), jax.random.key(0)))
    assert calls[0] == 500


def test_worlds_with_chances_are_played_out() -> None:
    # A placement that slipped off a full slot did nothing this time but may land the
    # next: no shortcut, the policy is asked at every step as without the flag.
    env, params = make("assembly", "10", rules="physical", max_steps=80, slip=0.3)
    runs = {}
    for deterministic in (False, True):
        calls = [0]
        policy = counting(hashed, calls)
        if deterministic:
            policy = DeterministicPolicy(policy)
        stats = run_episode(env, params, policy, jax.random.key(1))
        runs[deterministic] = (jax.device_get(stats), calls[0])
    (played, asked), (scored, asked_again) = runs[False], runs[True]
    assert asked_again == asked == int(played.length)
    for name in ("return_normalized", "length", "success", "last_effect"):
        np.testing.assert_array_equal(getattr(scored, name), getattr(played, name), err_msg=name)


def test_the_sampled_policy_draws_what_the_greedy_one_fixes() -> None:
    from reverse_rl.agents.config import PPOConfig
    from reverse_rl.agents.ppo import Learner
    from reverse_rl.agents.rollout import sampled_policy

    env, params = make("assembly", "5", mask="feasible")
    learner = Learner.of(PPOConfig(hidden=(8,), head="joint"), env)  # the mask, jointly
    p = jax.tree.map(lambda x: x[0], learner.init(jax.random.split(jax.random.key(0), 1)).params)
    _, first = env.reset(jax.random.key(1), params)
    obs = first.observation
    keys = jax.random.split(jax.random.key(2), 32)
    sampled = jax.vmap(sampled_policy(learner.network, learner.head, p), (0, None))(keys, obs)
    greedy = jax.vmap(learner.policy(p), (0, None))(keys, obs)
    assert isinstance(learner.policy(p), DeterministicPolicy)
    assert len({tuple(a) for a in np.asarray(greedy).tolist()}) == 1
    assert len({tuple(a) for a in np.asarray(sampled).tolist()}) > 1
    mask = np.asarray(obs.action_mask)
    assert all(mask[tuple(a)] for a in np.asarray(sampled).tolist())  # drawn under the mask
