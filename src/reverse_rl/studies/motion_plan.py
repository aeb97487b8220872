"""The inverted plan of any world with a :class:`~reverse_rl.reversal.Reversal`: one
successful greedy disassembly, reversed by the world's reversal, replayed open-loop.

The brick world's plan (:mod:`reverse_rl.agents.plan`) reads brick triples; this one
reads only what the reversal protocol reads (:class:`~reverse_rl.reversal.Trajectory`)
and what every environment's step gives (``effective`` and ``augmented_action`` in its
extras, ``task_reward``), so it serves the gripper world, whose actions are motions.

A replay starts from a fresh assembly reset and never looks at the state. In the gripper
world the tip is drawn at reset, so a plan reversed from a disassembly that ended
elsewhere starts its moves from the wrong place and may miss every grasp: how often it
still builds the structure is what the plan measures.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from reverse_rl.evaluation import EpisodeStats, Policy, normalized

__all__ = [
    "MotionPlan",
    "Steps",
    "evaluate_plan",
    "greedy_steps",
    "invert",
    "replay_plan",
    "reversed_plan",
]


@struct.dataclass
class Steps:
    """One disassembly episode as the reversal reads it (:class:`~reverse_rl.reversal.
    Trajectory`), fields ``[T, ...]``; steps after the episode's end repeat its last state
    and took no effect."""

    state: Any
    next_state: Any
    features: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    effective: jax.Array
    augmented_action: jax.Array
    task: Any = None
    """None: every step under the same params."""


@struct.dataclass
class MotionPlan:
    """Assembly actions to play in order; fields ``[L, ...]``."""

    action: jax.Array
    """float32 [L, A]: the kept reversed actions, in assembly order (padding: zeros)."""
    valid: jax.Array
    """bool [L]: which entries are actions (the first ``count``)."""
    found: jax.Array
    """bool []: a successful disassembly was found to invert."""


def greedy_steps(
    env: Any, params: Any, policy: Policy, key: jax.Array, length: int
) -> tuple[Steps, jax.Array]:
    """One episode of ``policy`` on ``env`` from a reset drawn from ``key``, ``length``
    steps of a scan (at least the episode limit, which ends it): ``(steps, success)``."""
    reset_key, act_key = jax.random.split(key)
    state, ts = env.reset(reset_key, params)

    def step(carry: tuple[Any, ...], k: jax.Array) -> tuple[tuple[Any, ...], Any]:
        state, ts, over = carry
        nxt, new_ts = env.step(state, policy(k, ts.observation), params)
        live = ~over
        row = Steps(
            state=state, next_state=jax.tree.map(lambda a, b: jnp.where(live, a, b), nxt, state),
            features=ts.observation.features, terminated=live & new_ts.terminated,
            truncated=live & new_ts.truncated, effective=live & new_ts.extras["effective"],
            augmented_action=new_ts.extras["augmented_action"],
        )  # fmt: skip
        # After the episode's end nothing changes any more.
        state, ts = jax.tree.map(lambda a, b: jnp.where(live, a, b), (nxt, new_ts), (state, ts))
        return (state, ts, over | new_ts.done), row

    keys = jax.random.split(act_key, length)
    _, steps = jax.lax.scan(step, (state, ts, jnp.bool_(False)), keys)
    return steps, steps.terminated.any()


def invert(reversal: Any, steps: Steps, params: Any, found: jax.Array) -> MotionPlan:
    """The plan of one disassembly episode: its steps reversed by ``reversal``
    (:meth:`~reverse_rl.reversal.Reversal.reverse`), the ones its self-check keeps packed
    at the front in assembly order; empty unless ``found``."""
    rev = reversal.reverse(steps, params)
    kept = rev.weight > 0
    size = kept.shape[0]
    order = jnp.argsort(jnp.where(kept, jnp.arange(size), size), stable=True)
    valid = kept[order] & found
    return MotionPlan(jnp.where(valid[:, None], rev.action[order], 0.0), valid, found)


def reversed_plan(
    reversal: Any, params: Any, policy: Policy, key: jax.Array, length: int, tries: int = 8
) -> MotionPlan:
    """The inverted plan of the first successful of ``tries`` greedy disassemblies of
    ``policy`` (resets drawn from ``key``); empty and not ``found`` where none succeeds."""
    env = reversal.disassembly
    steps, success = jax.vmap(lambda k: greedy_steps(env, params, policy, k, length))(
        jax.random.split(key, tries)
    )
    first = jnp.argmax(success)
    return invert(reversal, jax.tree.map(lambda x: x[first], steps), params, success[first])


def replay_plan(env: Any, params: Any, plan: MotionPlan, state: Any) -> EpisodeStats:
    """One open-loop episode of ``plan`` in ``env`` from ``state`` (a start state: its step
    count is the episode's): every action is played once, in order, whatever happens; the
    episode ends with the plan (or earlier, where the task is complete or the step limit
    is reached). Its return counts the task's reward (no shaping)."""

    def step(carry: tuple[Any, ...], xs: tuple[jax.Array, jax.Array]) -> tuple[Any, None]:
        state, total, last, played, over, done = carry
        action, valid = xs
        play = valid & ~over
        nxt, ts = env.step(state, action, params)
        state = jax.tree.map(lambda a, b: jnp.where(play, a, b), nxt, state)
        total = total + jnp.where(play, ts.task_reward, 0.0)
        last = jnp.where(play & ts.extras["effective"], ts.extras["augmented_action"], last)
        played = played + play.astype(jnp.int32)
        ended = play & ts.done
        return (state, total, last, played, over | ended, done | (play & ts.terminated)), None

    _, ts = env.step(state, plan.action[0], params)  # only the shape of the effect
    last = jnp.full_like(ts.extras["augmented_action"], -1)
    no = jnp.bool_(False)
    start = (state, jnp.float32(0.0), last, jnp.int32(0), no, no)
    (state, total, last, played, _, done), _ = jax.lax.scan(step, start, (plan.action, plan.valid))
    return EpisodeStats(
        return_normalized=normalized(total, params),
        length=played,
        success=done | env.is_done_state(state, params),
        last_effect=last,
    )


def evaluate_plan(
    env: Any, params: Any, plan: MotionPlan, key: jax.Array, episodes: int
) -> EpisodeStats:
    """``episodes`` open-loop replays of ``plan``, each from an assembly reset drawn from
    ``key`` (in the gripper world: the tip somewhere in the tray zone); fields
    ``[episodes]``."""

    def one(k: jax.Array) -> EpisodeStats:
        state, _ = env.reset(k, params)
        return replay_plan(env, params, plan, state)

    return jax.vmap(one)(jax.random.split(key, episodes))
