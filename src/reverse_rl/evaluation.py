"""Deterministic evaluation of a policy, as pure jittable functions.

The brick tasks and a greedy policy are both deterministic, so one episode
gives the exact evaluation result; :func:`evaluate` still runs as many
episodes as asked (vmapped, in parallel) to report the same statistics as the
reference's ``EvalCallback`` and to cover stochastic policies.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from reverse_rl.env.bank import StructureBank
from reverse_rl.env.base import BrickEnv
from reverse_rl.env.types import EnvParams, Observation

Policy = Callable[[jax.Array, Observation], jax.Array]
"""``policy(key, observation) -> action int32 [3]`` for one environment."""


@dataclasses.dataclass(frozen=True)
class DeterministicPolicy:
    """A :data:`Policy` that ignores its key (a greedy one), so that :func:`run_episode`
    may end its episode when it is stuck."""

    act: Policy
    """The policy itself."""

    def __call__(self, key: jax.Array, obs: Observation) -> jax.Array:
        """``act(key, obs)``."""
        return self.act(key, obs)


@struct.dataclass
class EpisodeStats:
    """Outcome of evaluation episodes; every field has the episodes' shape."""

    return_normalized: jax.Array
    """float32: return divided by the best possible, ``reward * (n_bricks - 1)``."""
    length: jax.Array
    """int32: decisions in the episode."""
    success: jax.Array
    """bool: the task was completed (terminated, not truncated)."""
    last_effect: jax.Array
    """int32 [..., 3]: the augmented action of the episode's last effective step, -1 where
    no step had an effect (what the reference's side channel holds after the episode)."""


def normalized(total_reward: jax.Array, params: EnvParams) -> jax.Array:
    """Return as a fraction of the best one: the paper's normalized return."""
    return total_reward / (params.reward * (params.n_bricks - 1).astype(jnp.float32))


def run_episode(
    env: BrickEnv, params: EnvParams | StructureBank, policy: Policy, key: jax.Array
) -> EpisodeStats:
    """Play one episode to its end (at most ``params.max_steps`` decisions); given a
    bank, on a structure drawn from it.

    A :class:`DeterministicPolicy` (every greedy policy) ignores its key. In a world
    without chances (no slips, no drag) such a policy that takes a step without effect
    is then stuck: the state and so the observation are unchanged, it chooses the same
    action again, and nothing changes until the time limit. The episode is scored at that
    step as the time limit would score it (no success, no more reward, the full length)
    instead of being played out: a failing greedy policy costs a few steps instead of
    ``max_steps``, with the same statistics."""
    if isinstance(params, StructureBank):
        key, draw_key = jax.random.split(key)
        params = params.draw(draw_key)
    reset_key, key = jax.random.split(key)
    state, ts = env.reset(reset_key, params)

    deterministic = isinstance(policy, DeterministicPolicy)
    can_stick = env.deterministic(params) if deterministic else jnp.bool_(False)

    def cond(carry: tuple[Any, ...]) -> jax.Array:
        return ~carry[1].done & ~carry[5]

    def body(carry: tuple[Any, ...]) -> tuple[Any, ...]:
        state, ts, total, last, key, _ = carry
        key, act_key = jax.random.split(key)
        state, ts = env.step(state, policy(act_key, ts.observation), params)
        last = jnp.where(ts.extras["effective"], ts.extras["augmented_action"], last)
        stuck = can_stick & ~ts.extras["effective"] & ~ts.done
        return state, ts, total + ts.task_reward, last, key, stuck

    start = (state, ts, jnp.float32(0.0), ts.extras["augmented_action"], key, jnp.bool_(False))
    state, ts, total, last, _, stuck = jax.lax.while_loop(cond, body, start)
    return EpisodeStats(
        return_normalized=normalized(total, params),
        length=jnp.where(stuck, params.max_steps, state.step_count).astype(state.step_count.dtype),
        success=ts.terminated,
        last_effect=last,
    )


def evaluate(
    env: BrickEnv, params: EnvParams | StructureBank, policy: Policy, key: jax.Array, episodes: int
) -> EpisodeStats:
    """``episodes`` episodes in parallel (each on its own draw from a bank); fields have
    shape ``[episodes]``."""
    keys = jax.random.split(key, episodes)
    return jax.vmap(lambda k: run_episode(env, params, policy, k))(keys)


def bucket_metrics(
    env: BrickEnv, params: EnvParams | StructureBank, policy: Policy, key: jax.Array,
    prefix: str = "eval",
) -> dict[str, jax.Array]:  # fmt: skip
    """Given a bank, one episode on a structure drawn from each of its size buckets:
    ``{prefix}/success_rate/bricks_LOW-HIGH`` and ``{prefix}/return_normalized/...``;
    nothing for one task."""
    if not isinstance(params, StructureBank):
        return {}
    out = {}
    for low, high in params.buckets:
        key, draw_key, run_key = jax.random.split(key, 3)
        stats = run_episode(env, params.draw_sized(draw_key, low, high), policy, run_key)
        out[f"{prefix}/success_rate/bricks_{low}-{high}"] = stats.success.astype(jnp.float32)
        out[f"{prefix}/return_normalized/bricks_{low}-{high}"] = stats.return_normalized
    return out


def eval_metrics(stats: EpisodeStats, prefix: str = "eval") -> dict[str, jax.Array]:
    """The metrics of evaluation episodes, under ``prefix``: mean normalized return,
    mean length and the fraction of successes."""
    return {
        f"{prefix}/return_normalized": jnp.mean(stats.return_normalized),
        f"{prefix}/episode_length": jnp.mean(stats.length.astype(jnp.float32)),
        f"{prefix}/success_rate": jnp.mean(stats.success.astype(jnp.float32)),
    }
