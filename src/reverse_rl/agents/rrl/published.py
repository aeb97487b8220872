"""Reverse RL as published, kept as the ablation ``reversal="reference"``.

The published update flips the whole disassembly buffer at once
(:func:`reverse_rollout_reference`: episode boundaries ignored, failed removals kept with
weight 1), stores actions whose target and position come from a side channel that
outlives the step that wrote it (:func:`stale_augmentation`, also the actions the
disassembly learner's own update sees: :func:`relabel`), and borrows
log-probabilities and values from the wrong state-action pairs
(:func:`reference_batch`). It reproduces the paper's numbers on the same code as the
corrected reversal (:mod:`reverse_rl.agents.rrl.corrected`).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp

from reverse_rl.agents.losses import Batch, compute_gae
from reverse_rl.agents.networks import forward
from reverse_rl.agents.ppo import Learner
from reverse_rl.agents.rollout import Transition
from reverse_rl.agents.rrl.corrected import reversed_batch
from reverse_rl.env.assembly import AssemblyEnv
from reverse_rl.env.disassembly import DisassemblyEnv
from reverse_rl.env.types import EnvParams, State
from reverse_rl.reversal import ReversedSteps


def stale_augmentation(
    traj: Transition, channel: jax.Array, evaluation: jax.Array, side_channel: str = "removals"
) -> tuple[jax.Array, jax.Array]:
    """The published augmentation of one column: ``(actions int32 [T, 3], channel [2])``.

    The reference's side channel holds the last ``(parent, position)`` it was sent;
    after every step, branches 1 and 2 of the stored action are overwritten with it.
    A successful removal sends its connection. With ``side_channel`` ``every_step``
    every step first sends the action's own target and position (so a failed removal
    keeps its sampled branches); with ``removals`` a failed removal sends nothing and
    leaves the previous values. ``every_step_reset`` is ``every_step`` where the reset
    that follows an episode's end (termination or time limit) sends ``(0, 0)`` before
    the ending step's action is stored, so that step stores ``(0, 0)``: the 10-brick
    published runs' buffers. ``channel`` [2] is its value before the column's first
    step (zeros at the start of training). An evaluation on the training environment
    after a step (``traj.restarted``) leaves the last removal of its episodes,
    ``evaluation`` ``(brick, parent, position)`` (-1s where it removed nothing, which
    leaves the channel as it was), or ``(0, 0)`` under ``every_step_reset``, whose
    evaluation episodes end in resets too."""
    moved = evaluation[0] >= 0
    every_step = side_channel in ("every_step", "every_step_reset")
    reset_zero = side_channel == "every_step_reset"

    def step(last: jax.Array, xs: tuple[jax.Array, ...]) -> tuple[jax.Array, jax.Array]:
        action, augmented, effective, done, restarted = xs
        if every_step:
            last = action[1:]
        last = jnp.where(effective, augmented[1:], last)
        if reset_zero:
            last = jnp.where(done, jnp.zeros_like(last), last)
        stored = jnp.concatenate([action[:1], last])
        after_eval = jnp.zeros_like(last) if reset_zero else evaluation[1:]
        return jnp.where(restarted & (moved | reset_zero), after_eval, last), stored

    done = traj.terminated | traj.truncated
    xs = (traj.action, traj.augmented_action, traj.effective, done, traj.restarted)
    channel, actions = jax.lax.scan(step, channel, xs)
    return actions, channel


def stored_actions(
    traj: Transition, channel: jax.Array, evaluation: jax.Array, side_channel: str = "removals"
) -> tuple[jax.Array, jax.Array]:
    """The published code's stored actions of a rollout ``[T, E]`` and the side channel
    after it ``[E, 2]`` (:func:`stale_augmentation`, per column, from ``channel`` [E, 2])."""
    per_column = jax.vmap(
        functools.partial(stale_augmentation, side_channel=side_channel),
        in_axes=(1, 0, None), out_axes=(1, 0),
    )  # fmt: skip
    actions, channel = per_column(traj, channel, evaluation)
    return actions, channel


def relabel(
    traj: Transition, channel: jax.Array, evaluation: jax.Array, side_channel: str = "removals"
) -> tuple[Transition, jax.Array]:
    """The rollout ``[T, E]`` as the published code stored it for the disassembly
    learner's own update, and the side channel after it ``[E, 2]``: the published code
    wrote the augmentation into the action array that the disassembly buffer stores too,
    so that update sees the stored actions (:func:`stored_actions`), not the sampled
    ones."""
    actions, channel = stored_actions(traj, channel, evaluation, side_channel)
    return dataclasses.replace(traj, action=actions), channel


def reverse_rollout_reference(
    traj: Transition,
    actions: jax.Array,
    assembly_env: AssemblyEnv,
    params: EnvParams,
    reset_state: State,
) -> ReversedSteps:
    """The published reversal of one column: the whole buffer flipped at once.

    ``actions`` [T, 3] are the stored, augmented actions (:func:`stale_augmentation`).
    The second buffer stored each step's *returned* observation, which at an
    episode's end is already the next episode's first, ``reset_state`` (the
    disassembly start), not the state the episode ended in.
    Episode boundaries are ignored (a ``done`` only stops GAE, at a flipped
    position), failed removals keep weight 1 and a stale augmented action,
    and the extra final disassembly step enters the data. The borrowed
    log-probabilities and values are added by the trainer, which owns the
    assembly network.
    """
    done = traj.terminated | traj.truncated
    stored = jax.tree.map(lambda r, s: jnp.where(done.reshape((-1,) + (1,) * r.ndim), r, s),
                          reset_state, traj.next_state)  # fmt: skip
    obs = jax.vmap(assembly_env.observe, in_axes=(0, None))(stored, params)
    # The second buffer stores each step's own ``done`` as the episode start of the
    # entry before it (and of the last entry), so after the flip SB3's GAE, which
    # cuts where the next entry starts an episode, cuts flipped position i at the
    # done of original step T-1-i; at the last position it reads the rollout's
    # last ``done`` (reference README, detail 5).
    next_start = jnp.concatenate([done[::-1][:-1], done[-1:]])
    steps = ReversedSteps(
        state=stored,
        obs=obs,
        action=actions,
        reward=traj.reward,
        next_state=traj.state,
        next_features=traj.features,
        terminated=jnp.zeros_like(done),
        cut=jnp.zeros_like(done),
        weight=jnp.ones_like(traj.reward),
        source=jnp.arange(done.shape[0], dtype=jnp.int32),
        effective=traj.effective,
    )
    flipped = jax.tree.map(lambda x: x[::-1], steps)
    return flipped.replace(terminated=next_start)


def reference_batch(
    traj: Transition,
    actions: jax.Array,
    learner: Learner,
    params: Any,
    env: AssemblyEnv,
    env_params: EnvParams,
    key: jax.Array,
    last_value: jax.Array,
) -> tuple[Batch, jax.Array]:
    """The published assembly batch of a disassembly rollout ``[T, E]`` with its stored
    actions ``[T, E, 3]``: the whole buffer flipped (:func:`reverse_rollout_reference`),
    with the borrowed numbers.

    The assembly policy is queried at ``s_t`` (the disassembly observation, under
    the assembly mask), samples its own action there with ``key`` and keeps that
    action's log-probability and the value of ``s_t``, stored beside
    ``(s_{t+1}, a^_t)``; GAE runs over the flipped buffer, bootstrapped at its end
    with ``last_value`` [E], the *disassembly* critic's value of the rollout's last
    next state, as the published code passed it. Returns the batch ``[T, E]`` and the
    weights (all 1)."""
    cfg = learner.config
    network, head = learner.network, learner.head
    reset_state = DisassemblyEnv(env.max_bricks, env.rules, env.mask).initial_state(env_params)
    rev = jax.vmap(reverse_rollout_reference, in_axes=(1, 1, None, None, None), out_axes=1)(
        traj, actions, env, env_params, reset_state
    )
    logits_t, values_t = forward(network, params, traj.features)
    observe = jax.vmap(jax.vmap(env.observe, in_axes=(0, None)), in_axes=(0, None))
    asm_mask_t = observe(traj.state, env_params).action_mask
    sample_keys = jax.random.split(key, traj.reward.size)
    own = jax.vmap(head.sample)(
        sample_keys, logits_t.reshape(-1, logits_t.shape[-1]),
        asm_mask_t.reshape(-1, *asm_mask_t.shape[2:]),
    ).reshape((*traj.reward.shape, 3))  # fmt: skip
    own_log_prob = jax.vmap(jax.vmap(head.log_prob))(logits_t, asm_mask_t, own)
    log_prob = own_log_prob[::-1]
    values = values_t[::-1]
    next_values = jnp.concatenate([values[1:], last_value[None]], axis=0)
    advantages, targets = compute_gae(
        rev.reward, values, next_values, rev.terminated, jnp.zeros_like(rev.terminated),
        cfg.gamma, cfg.gae_lambda,
    )  # fmt: skip
    return reversed_batch(rev, learner, log_prob, values, advantages, targets), rev.weight
