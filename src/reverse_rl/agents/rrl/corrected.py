"""Reverse RL's corrected reversal: each episode of a disassembly rollout reversed on its own.

Every disassembly rollout, reversed in time per episode, with each removal's augmented
action ``(brick, parent, position)`` as the assembly action, is assembly experience: the
assembly transition of disassembly step ``t`` goes from ``s_{t+1}`` to ``s_t``
(:func:`reverse_rollout`, which reads the states it swaps from the rollout's transitions).
Steps that did nothing are sanitized into no-ops of weight 0; every kept step is replayed
in the assembly world (:func:`replays`); where placements slip, each kept placement can
be followed by its repair (:func:`repair_rollout`). :func:`corrected_batch` turns the
reversed steps into the assembly learner's batch, with the assembly networks' own
log-probabilities and values.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from reverse_rl.agents.losses import Batch, action_terms, compute_gae
from reverse_rl.agents.networks import forward
from reverse_rl.agents.ppo import Learner
from reverse_rl.agents.rollout import Transition
from reverse_rl.env import effects
from reverse_rl.env import rules as R
from reverse_rl.env.assembly import AssemblyEnv
from reverse_rl.env.bank import Tasks
from reverse_rl.env.types import EnvParams, Observation, State

# --------------------------------------------------------------------------------------------
# The reversal (pure, one environment column; vmap over columns)
# --------------------------------------------------------------------------------------------


@struct.dataclass
class ReversedSteps:
    """Assembly experience made from one column of a disassembly rollout; fields ``[T, ...]``.

    Within every episode segment, position ``i`` holds the assembly transition of
    disassembly step ``start + end - i``, so each segment runs forward in
    assembly time.
    """

    state: State
    """[T]: the assembly state before the placement (the disassembly step's next state)."""
    obs: Observation
    """Its assembly observation (and assembly mask)."""
    action: jax.Array
    """int32 [T, 3]: the augmented action; an allowed placeholder where ``weight`` is 0."""
    reward: jax.Array
    """float32 [T]: the assembly reward of the transition."""
    next_state: State
    """[T]: the state the placement leads to (the disassembly step's state)."""
    next_features: jax.Array
    """float32 [T, F]: its features."""
    terminated: jax.Array
    """bool [T]: the placement completes the structure."""
    cut: jax.Array
    """bool [T]: the segment ends here without completing (the rollout boundary cut the
    disassembly episode): bootstrap from ``next_features``."""
    weight: jax.Array
    """float32 [T]: 1 for a real placement, 0 for sanitized no-op steps and for steps whose
    replay in the assembly world does not reproduce them (:func:`replays`)."""
    source: jax.Array
    """int32 [T]: the disassembly step each position came from."""


def segment_permutation(done: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The within-segment time reversal of one column.

    ``done`` [T] marks the last step of each episode; the rollout's end closes
    the last segment. Returns ``(perm, starts)``: position ``i`` of the reversed
    column takes step ``perm[i]``, and ``starts[t]`` says step ``t`` opens its segment.
    """
    size = done.shape[0]
    idx = jnp.arange(size)
    starts = jnp.concatenate([jnp.ones((1,), bool), done[:-1]])
    ends = done.at[-1].set(True)
    first = jax.lax.cummax(jnp.where(starts, idx, 0))
    last = jax.lax.cummin(jnp.where(ends, idx, size - 1), reverse=True)
    return first + last - idx, starts


def first_allowed(mask: jax.Array) -> jax.Array:
    """int32 [3]: some action the mask allows (a harmless placeholder)."""
    flat = jnp.argmax(mask.reshape(-1))
    return jnp.stack(jnp.unravel_index(flat, mask.shape)).astype(jnp.int32)


def placeholders(obs: Observation, assembly_env: AssemblyEnv) -> jax.Array:
    """int32 [T, 3]: an allowed action for each of the observations ``[T]``, for the steps
    that carry no weight."""
    if assembly_env.mask == "none":
        # Everything is allowed. (Searching the constant all-True mask instead makes
        # XLA constant-fold an argmax over [T, N, N, P] for seconds.)
        return jnp.zeros((obs.features.shape[0], 3), jnp.int32)
    return jax.vmap(first_allowed)(obs.action_mask)


def replays(
    before: State, action: jax.Array, after: State, assembly_env: AssemblyEnv, params: EnvParams
) -> jax.Array:
    """bool []: the placement ``action`` in ``before`` is allowed by the assembly mask,
    succeeds by the assembly world's deterministic rules and leads exactly to ``after``.

    This is the reversal's self-check. In an exactly reversible world every effective
    removal passes it; a removal that freed more than its own brick (drag) does not,
    because one placement puts back one brick."""
    allowed = assembly_env.action_mask(before, params)[action[0], action[1], action[2]]
    placed = assembly_env.act(before, action, params)[0]  # no draws: the effects are off
    same = (placed.parent == after.parent).all() & (placed.position == after.position).all()
    return allowed & assembly_env.can_act(before, action, params) & same


def slipped_repair(
    before: State, action: jax.Array, kept: jax.Array, assembly_env: AssemblyEnv,
    params: EnvParams, draw: jax.Array,
) -> tuple[State, jax.Array, jax.Array]:  # fmt: skip
    """The kept placement ``action`` in ``before`` as a slip lands it, and its repair.

    Where placements slip, a reversed disassembly only shows placements that landed:
    the assembly policy never sees a brick one position off, nor the repair ``(b, b, 0)``
    it then needs. The assembly world's own rule (:func:`effects.slip_outcome`, made to
    slip, ``draw`` choosing the side where both are free) says where the brick would
    land; taking it off again from there leads back to ``before``. Returns ``(slipped,
    repair, ok)``: ``ok`` where the placement was kept, the slip lands the brick on a
    slot (not loose) and the repair replays (:func:`replays`: allowed by the mask, a
    repair in this world, back to exactly ``before``)."""
    brick, target, position = action[0], action[1], action[2]
    forced = jnp.stack([jnp.float32(-1.0), draw])  # below any slip chance: it slips
    lands, where = effects.slip_outcome(
        before, params, target, position, forced, assembly_env.rules
    )
    slipped = R.place(before, brick, target, where)
    repair = jnp.stack([brick, brick, jnp.zeros_like(brick)]).astype(jnp.int32)
    ok = kept & lands & replays(slipped, repair, before, assembly_env, params)
    return slipped, repair, ok


def repair_rollout(
    traj: Transition, rev: ReversedSteps, assembly_env: AssemblyEnv, params: Tasks,
    key: jax.Array,
) -> ReversedSteps:  # fmt: skip
    """For one column ``[T]``: the repair of every kept placement of the reversed steps
    ``rev`` (of the rollout column ``traj``), slipped (:func:`slipped_repair`).

    Each repair is a one-step segment ``slipped -> before`` with the repair's reward (0:
    the brick was not at its goal), bootstrapped from ``before`` (``cut``), so its
    advantage is ``gamma V(before) - V(slipped)``; a placement whose slip would leave
    the brick loose, or one that was not kept, gives a step of weight 0."""
    task: Any = params if traj.task is None else jax.tree.map(lambda x: x[rev.source], traj.task)
    axis = None if traj.task is None else 0
    draws = jax.random.uniform(key, rev.weight.shape)
    check = jax.vmap(slipped_repair, in_axes=(0, 0, 0, None, axis, 0))
    slipped, repair, ok = check(rev.state, rev.action, rev.weight > 0, assembly_env, task, draws)
    obs = jax.vmap(assembly_env.observe, in_axes=(0, axis))(slipped, task)
    no_gain = jnp.zeros_like(rev.source)
    reward = jax.vmap(R.step_reward, in_axes=(0, 0, axis, 0))(ok, jnp.zeros_like(ok), task, no_gain)
    return ReversedSteps(
        state=slipped,
        obs=obs,
        action=jnp.where(ok[:, None], repair, placeholders(obs, assembly_env)),
        reward=reward,
        next_state=rev.state,
        next_features=rev.obs.features,  # the reversed step's own observation of ``before``
        terminated=jnp.zeros_like(ok),
        cut=jnp.ones_like(ok),
        weight=ok.astype(jnp.float32),
        source=rev.source,
    )


def reverse_rollout(traj: Transition, assembly_env: AssemblyEnv, params: Tasks) -> ReversedSteps:
    """Assembly experience from one column ``[T]`` of a disassembly rollout.

    Each episode segment is reversed in time on its own. A removal that took
    effect becomes the placement ``s_{t+1} -> s_t`` with its augmented action;
    a step that did nothing becomes a no-op of weight 0 with a placeholder
    action (never a stale one). Reaching the complete structure terminates;
    the segment whose disassembly episode began before the rollout ends open
    (``cut``) and must be bootstrapped. Rewards follow the environment's reward
    mode: per placement, or all of it on completion. The reference rules' extra
    final disassembly step did nothing and so carries no weight. The states are
    the transitions' own (``next_state`` before the placement, ``state`` after).
    Every effective step is replayed from its start state (:func:`replays`); one
    that does not reproduce its end state is dropped like a no-op (weight 0,
    reward 0, a placeholder action), while the segment keeps its states, so GAE
    runs through it and a segment that reaches the complete structure still
    terminates there. In an exactly reversible world nothing is dropped.

    Where the rollout stored each step's task (structures drawn from a bank), each
    step is read under it and ``params`` is unused.
    """
    before, after = traj.next_state, traj.state
    # Structures drawn from a bank: each step is read under its own episode's task.
    task: Any = params if traj.task is None else traj.task
    axis = None if traj.task is None else 0
    obs = jax.vmap(assembly_env.observe, in_axes=(0, axis))(before, task)
    reached = traj.effective & jax.vmap(R.is_complete, in_axes=(0, axis))(after, task)
    check = jax.vmap(replays, in_axes=(0, 0, 0, None, axis))
    effective = traj.effective & check(before, traj.augmented_action, after, assembly_env, task)
    completes = effective & reached
    placeholder = placeholders(obs, assembly_env)
    perm, starts = segment_permutation(traj.terminated | traj.truncated)
    steps = ReversedSteps(
        state=before,
        obs=obs,
        action=jnp.where(effective[:, None], traj.augmented_action, placeholder),
        reward=jax.vmap(R.step_reward, in_axes=(0, 0, axis))(effective, completes, task),
        next_state=after,
        next_features=traj.features,
        terminated=reached,
        cut=starts & ~reached,
        weight=effective.astype(jnp.float32),
        source=jnp.arange(perm.shape[0], dtype=jnp.int32),
    )
    return jax.tree.map(lambda x: x[perm], steps)


# --------------------------------------------------------------------------------------------
# The assembly learner's batch
# --------------------------------------------------------------------------------------------


def corrected_batch(
    traj: Transition, learner: Learner, params: Any, env: AssemblyEnv, env_params: Tasks,
    repair_key: jax.Array | None = None,
) -> tuple[Batch, jax.Array, jax.Array]:  # fmt: skip
    """The assembly batch of a disassembly rollout ``[T, E]``, reversed per episode
    (:func:`reverse_rollout`), with the assembly learner's own log-probabilities and
    values of the stored ``(s_{t+1}, a^_t)`` pairs and GAE per reversed segment (a
    segment cut by the rollout boundary bootstraps from its open end). Given a
    ``repair_key``, the repair of every kept placement slipped (:func:`repair_rollout`)
    follows the reversed steps in time: ``[2 T, E]`` (each repair is a segment of its own,
    and every reversed segment ends terminated or cut, so GAE never crosses between them).

    Returns the batch ``[T, E]`` (or ``[2 T, E]``, not flattened), the reversed steps'
    weights ``[T, E]`` and the repairs' (zeros ``[0, E]`` without them)."""
    cfg = learner.config
    network, head = learner.network, learner.head
    rev = jax.vmap(reverse_rollout, in_axes=(1, None, None), out_axes=1)(traj, env, env_params)
    weight = rev.weight
    fixed = jnp.zeros((0, weight.shape[1]), weight.dtype)
    if repair_key is not None:
        keys = jax.random.split(repair_key, weight.shape[1])
        fix = jax.vmap(repair_rollout, in_axes=(1, 1, None, None, 0), out_axes=1)(
            traj, rev, env, env_params, keys
        )
        fixed = fix.weight
        rev = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), rev, fix)
    # Only the log-probabilities are kept: the logits along each stored action suffice.
    log_prob, _, values = jax.vmap(
        lambda f, m, a: action_terms(network, head, params, f, m, a, exact_entropy=False)
    )(rev.obs.features, rev.obs.action_mask, rev.action)
    _, next_values = forward(network, params, rev.next_features)
    advantages, targets = compute_gae(
        rev.reward, values, next_values, rev.terminated, rev.cut, cfg.gamma, cfg.gae_lambda
    )
    return reversed_batch(rev, learner, log_prob, values, advantages, targets), weight, fixed


def reversed_batch(
    rev: ReversedSteps,
    learner: Learner,
    log_prob: jax.Array,
    values: jax.Array,
    advantages: jax.Array,
    targets: jax.Array,
) -> Batch:
    """The assembly learner's batch ``[T, E]`` of the reversed steps ``rev``, with what its
    networks made of them: the old ``log_prob`` and ``values``, and the ``advantages`` and
    ``targets`` of GAE over them (both reversals build theirs here)."""
    # What the reversal gives, then what the assembly networks made of it.
    return Batch(
        features=rev.obs.features,
        mask=jax.vmap(jax.vmap(learner.head.compress))(rev.obs.action_mask),
        action=rev.action,
        weight=rev.weight,
        log_prob=log_prob,
        value=values,
        advantage=advantages,
        target=targets,
    )


def kept_fraction(traj: Transition, weighted: jax.Array) -> jax.Array:
    """float32 []: the fraction of a rollout's effective removals that the self-checking
    reversal kept, from the fraction ``weighted`` of its steps that carry weight (1 where
    no removal took effect: nothing was dropped)."""
    effective = jnp.mean(traj.effective.astype(jnp.float32))
    return jnp.where(effective > 0, weighted / jnp.maximum(effective, 1e-9), 1.0)
