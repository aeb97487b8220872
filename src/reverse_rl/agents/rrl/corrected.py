"""Reverse RL's corrected reversal: each episode of a disassembly rollout reversed on its own.

Every disassembly rollout, reversed in time per episode by the world's
:class:`~reverse_rl.reversal.Reversal` (the brick world's:
:func:`~reverse_rl.reversal.bricks.reverse_rollout`, which replays every kept step in
the assembly world, :func:`~reverse_rl.reversal.bricks.replays`), is assembly
experience: the assembly transition of disassembly step ``t`` goes from ``s_{t+1}`` to
``s_t``. In the brick world, where placements slip, each kept placement can be followed
by its repair (:func:`repair_rollout`). :func:`corrected_batch` turns the reversed steps
into the assembly learner's batch, with the assembly networks' own log-probabilities and
values.

The reversal's pieces are still importable from here by their old names.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from reverse_rl.agents.losses import Batch, action_terms, compute_gae
from reverse_rl.agents.networks import forward
from reverse_rl.agents.ppo import Learner
from reverse_rl.agents.rollout import Transition
from reverse_rl.env import effects
from reverse_rl.env import rules as R
from reverse_rl.env.assembly import AssemblyEnv
from reverse_rl.env.bank import Tasks
from reverse_rl.env.types import EnvParams, State
from reverse_rl.reversal import Reversal, ReversedSteps, fraction_kept, segment_permutation
from reverse_rl.reversal.bricks import (
    BrickReversal,
    first_allowed,
    placeholders,
    replays,
    reverse_rollout,
)
from reverse_rl.reversal.protocol import step_tasks

__all__ = [
    "ReversedSteps", "corrected_batch", "first_allowed", "kept_fraction", "observed_repairs",
    "placeholders", "repair_rollout", "repair_steps", "replays", "reverse_rollout",
    "reversed_batch", "segment_permutation", "slipped_repair",
]  # fmt: skip

# --------------------------------------------------------------------------------------------
# The brick world's repairs (pure, one environment column; vmap over columns)
# --------------------------------------------------------------------------------------------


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
    repair = R.repair_action(brick)
    ok = kept & lands & replays(slipped, repair, before, assembly_env, params)
    return slipped, repair, ok


def repair_rollout(
    traj: Transition, rev: ReversedSteps, assembly_env: AssemblyEnv, params: Tasks,
    key: jax.Array,
) -> ReversedSteps:  # fmt: skip
    """For one column ``[T]``: the repair of every kept placement of the reversed steps
    ``rev`` (of the rollout column ``traj``), slipped (:func:`slipped_repair`).

    Each repair is a one-step segment ``slipped -> before`` (:func:`repair_steps`); a
    placement whose slip would leave the brick loose, or one that was not kept, gives a
    step of weight 0."""
    task: Any = params if traj.task is None else jax.tree.map(lambda x: x[rev.source], traj.task)
    axis = None if traj.task is None else 0
    draws = jax.random.uniform(key, rev.weight.shape)
    check = jax.vmap(slipped_repair, in_axes=(0, 0, 0, None, axis, 0))
    slipped, repair, ok = check(rev.state, rev.action, rev.weight > 0, assembly_env, task, draws)
    return repair_steps(slipped, repair, ok, rev.state, rev.obs.features, rev.source,
                        rev.weight > 0, assembly_env, task, axis)  # fmt: skip


def observed_repairs(traj: Transition, assembly_env: AssemblyEnv, params: Tasks) -> ReversedSteps:
    """For one column ``[T]`` of the assembly learner's own rollout: the repair of every
    placement that did not land where the world's deterministic rules put it.

    Nothing here knows why a placement landed elsewhere: the step's start state, action
    and the state it really led to are compared with the rules without effects
    (:func:`replays`). Where they disagree and taking the placed brick off again,
    ``(b, b, 0)``, leads back to the start state by those rules, that repair is a
    one-step segment ``landed -> before`` (:func:`repair_steps`); every other step has
    weight 0. The effects' own rules (:mod:`reverse_rl.env.effects`) are never read."""
    task, axis = step_tasks(traj, params)
    check = jax.vmap(replays, in_axes=(0, 0, 0, None, axis))
    nominal = check(traj.state, traj.action, traj.next_state, assembly_env, task)
    repair = R.repair_action(traj.action[:, 0])
    undoes = check(traj.next_state, repair, traj.state, assembly_env, task)
    ok = traj.effective & ~nominal & undoes
    source = jnp.arange(ok.shape[0], dtype=jnp.int32)
    return repair_steps(traj.next_state, repair, ok, traj.state, traj.features, source,
                        traj.effective, assembly_env, task, axis)  # fmt: skip


def repair_steps(
    landed: State, repair: jax.Array, ok: jax.Array, before: State, before_features: jax.Array,
    source: jax.Array, effective: jax.Array, assembly_env: AssemblyEnv, task: Any,
    axis: int | None,
) -> ReversedSteps:  # fmt: skip
    """Repairs ``[T]`` as assembly steps: each a one-step segment from the state a
    placement ``landed`` in back to ``before`` (whose observation's features are
    ``before_features``) with the repair's reward (0: the brick was not at its goal),
    bootstrapped from ``before`` (``cut``), so its advantage is ``gamma V(before) -
    V(landed)``. Steps not ``ok`` carry weight 0 and an allowed placeholder action."""
    obs = jax.vmap(assembly_env.observe, in_axes=(0, axis))(landed, task)
    no_gain = jnp.zeros_like(source)
    reward = jax.vmap(R.step_reward, in_axes=(0, 0, axis, 0))(ok, jnp.zeros_like(ok), task, no_gain)
    return ReversedSteps(
        state=landed,
        obs=obs,
        action=jnp.where(ok[:, None], repair, placeholders(obs, assembly_env)),
        reward=reward,
        next_state=before,
        next_features=before_features,
        terminated=jnp.zeros_like(ok),
        cut=jnp.ones_like(ok),
        weight=ok.astype(jnp.float32),
        source=source,
        effective=effective,  # a repair is tried for every candidate placement
    )


# --------------------------------------------------------------------------------------------
# The assembly learner's batch
# --------------------------------------------------------------------------------------------


def corrected_batch(
    traj: Transition, learner: Learner, params: Any, reversal: Reversal, env_params: Any,
    repair_key: jax.Array | None = None, extra: ReversedSteps | None = None,
) -> tuple[Batch, ReversedSteps, jax.Array]:  # fmt: skip
    """The assembly batch of a disassembly rollout ``[T, E]``, reversed per episode by the
    world's ``reversal`` (:meth:`~reverse_rl.reversal.Reversal.reverse`, per column), with
    the assembly learner's own log-probabilities and values of the stored ``(s_{t+1},
    a^_t)`` pairs and GAE per reversed segment (a segment cut by the rollout boundary
    bootstraps from its open end). Given a ``repair_key`` (brick world only), the repair of
    every kept placement slipped (:func:`repair_rollout`) follows the reversed steps in
    time: ``[2 T, E]`` (each repair is a segment of its own, and every reversed segment
    ends terminated or cut, so GAE never crosses between them). Steps ``extra`` (``[T', E]``,
    each segment ending terminated or cut, such as :func:`observed_repairs`) follow them.

    Returns the batch ``[T, E]`` (or ``[2 T, E]``, not flattened), the reversed steps
    ``[T, E]`` (their weights and :attr:`~reverse_rl.reversal.ReversedSteps.kept_fraction`)
    and the repairs' weights (zeros ``[0, E]`` without them)."""
    cfg = learner.config
    network, head = learner.network, learner.head
    steps = jax.vmap(reversal.reverse, in_axes=(1, None), out_axes=1)(traj, env_params)
    rev = steps
    fixed = jnp.zeros((0, rev.weight.shape[1]), rev.weight.dtype)
    if repair_key is not None:
        if not isinstance(reversal, BrickReversal):
            raise ValueError("repairs are the brick world's: its slips and repair action")
        keys = jax.random.split(repair_key, rev.weight.shape[1])
        fix = jax.vmap(repair_rollout, in_axes=(1, 1, None, None, 0), out_axes=1)(
            traj, rev, reversal.assembly, env_params, keys
        )
        fixed = fix.weight
        rev = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), rev, fix)
    if extra is not None:
        rev = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), rev, extra)
    # Only the log-probabilities are kept: the logits along each stored action suffice.
    log_prob, _, values = jax.vmap(
        lambda f, m, a: action_terms(network, head, params, f, m, a, exact_entropy=False)
    )(rev.obs.features, rev.obs.action_mask, rev.action)
    _, next_values = forward(network, params, rev.next_features)
    advantages, targets = compute_gae(
        rev.reward, values, next_values, rev.terminated, rev.cut, cfg.gamma, cfg.gae_lambda
    )
    return reversed_batch(rev, learner, log_prob, values, advantages, targets), steps, fixed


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
    no removal took effect: nothing was dropped; :func:`~reverse_rl.reversal.fraction_kept`)."""
    return fraction_kept(traj.effective, weighted)
