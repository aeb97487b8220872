"""The inverted plan: one successful disassembly, reversed, replayed open-loop.

The simplest use of a disassembly is to play it backwards. The plan is the list of the
augmented actions of one successful greedy disassembly, last removal first, keeping only
the steps that the reversal's self-check (:func:`~reverse_rl.agents.rrl.corrected.replays`)
accepts. Replayed in the assembly world it builds the structure exactly when the world
is reversible; it never looks at the state, so a slipped brick is never taken off again.
This is the baseline that Reverse RL's closed-loop policy has to beat where the reversal
is not exact.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from reverse_rl.agents.rrl.corrected import replays
from reverse_rl.env.assembly import AssemblyEnv
from reverse_rl.env.disassembly import DisassemblyEnv
from reverse_rl.env.types import EnvParams
from reverse_rl.evaluation import EpisodeStats, Policy, normalized


@struct.dataclass
class Plan:
    """Assembly actions to play in order; fields ``[L, ...]``."""

    action: jax.Array
    """int32 [L, 3]: the placements, in assembly order (padding: zeros)."""
    valid: jax.Array
    """bool [L]: which entries are placements (the first ``count``)."""
    found: jax.Array
    """bool []: a successful disassembly was found to invert."""


def disassembly_plan(
    env: DisassemblyEnv, assembly_env: AssemblyEnv, params: EnvParams, policy: Policy,
    key: jax.Array, length: int, tries: int = 8,
) -> Plan:  # fmt: skip
    """The inverted plan of the first successful episode of ``policy`` on ``env``, out of
    ``tries`` episodes of at most ``length`` steps each (keys split from ``key``).

    Where no episode succeeds the plan is empty and ``found`` is False."""

    def episode(key: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        reset_key, act_key = jax.random.split(key)
        state, ts = env.reset(reset_key, params)

        def step(carry: tuple[Any, ...], k: jax.Array) -> tuple[tuple[Any, ...], Any]:
            state, ts, over = carry
            nxt, new_ts = env.step(state, policy(k, ts.observation), params)
            action = new_ts.extras["augmented_action"]
            kept = ~over & new_ts.extras["effective"]
            kept &= replays(nxt, action, state, assembly_env, params)
            ended = ~over & new_ts.terminated
            # After the episode's end nothing changes any more.
            state, ts = jax.tree.map(lambda a, b: jnp.where(over, b, a), (nxt, new_ts),
                                     (state, ts))  # fmt: skip
            return (state, ts, over | new_ts.done), (action, kept, ended)

        keys = jax.random.split(act_key, length)
        _, (actions, kept, ended) = jax.lax.scan(step, (state, ts, jnp.bool_(False)), keys)
        return actions, kept, ended.any()

    actions, kept, success = jax.vmap(episode)(jax.random.split(key, tries))
    first = jnp.argmax(success)
    actions, kept, found = actions[first], kept[first], success[first]
    # The kept removals, last one first, packed at the front.
    order = jnp.argsort(jnp.where(kept, -jnp.arange(length), length), stable=True)
    valid = kept[order] & found
    return Plan(jnp.where(valid[:, None], actions[order], 0), valid, found)


def replay_plan(env: AssemblyEnv, params: EnvParams, plan: Plan, key: jax.Array) -> EpisodeStats:
    """One open-loop episode of ``plan`` in ``env`` (its effects draw from ``key``): every
    placement is played once, in order, whatever happens; the episode ends with the
    plan (or earlier, where the structure is complete or the step limit is reached)."""
    state, _ = env.reset(key, params)

    def step(carry: tuple[Any, ...], xs: tuple[jax.Array, jax.Array]) -> tuple[Any, None]:
        state, total, last, over = carry
        action, valid = xs
        play = valid & ~over
        nxt, new_ts = env.step(state, action, params)
        state = jax.tree.map(lambda a, b: jnp.where(play, a, b), nxt, state)
        total = total + jnp.where(play, new_ts.reward, 0.0)
        moved = play & new_ts.extras["effective"]
        last = jnp.where(moved, new_ts.extras["augmented_action"], last)
        return (state, total, last, over | (play & new_ts.done)), None

    start = (state, jnp.float32(0.0), jnp.full((3,), -1, jnp.int32), jnp.bool_(False))
    (state, total, last, _), _ = jax.lax.scan(step, start, (plan.action, plan.valid))
    return EpisodeStats(
        return_normalized=normalized(total, params),
        length=state.step_count,
        success=env.is_done_state(state, params),
        last_effect=last,
    )


def evaluate_plan(
    env: AssemblyEnv, params: EnvParams, plan: Plan, key: jax.Array, episodes: int
) -> EpisodeStats:
    """``episodes`` open-loop replays of ``plan``; fields ``[episodes]``."""
    keys = jax.random.split(key, episodes)
    return jax.vmap(lambda k: replay_plan(env, params, plan, k))(keys)
