"""The brick world's reversal: a removal, reversed, is the placement of the same connection.

Each effective removal's augmented action ``(brick, parent, position)`` is the assembly
action of the transition ``s_{t+1} -> s_t`` (:func:`reverse_rollout`, which reads the
states it swaps from the rollout's transitions). Steps that did nothing are sanitized
into no-ops of weight 0 with an allowed placeholder action; every kept step is replayed
in the assembly world (:func:`replays`), exactly: a removal that freed more than its own
brick (drag) does not replay. :class:`BrickReversal` is the world's
:class:`~reverse_rl.reversal.Reversal`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from reverse_rl.env import rules as R
from reverse_rl.env.assembly import AssemblyEnv
from reverse_rl.env.bank import Tasks
from reverse_rl.env.disassembly import DisassemblyEnv
from reverse_rl.env.types import EnvParams, Observation, State
from reverse_rl.reversal.protocol import ReversedSteps, Trajectory, reverse_episodes, step_tasks

__all__ = ["BrickReversal", "first_allowed", "placeholders", "replays", "reverse_rollout"]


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


def reverse_rollout(traj: Trajectory, assembly_env: AssemblyEnv, params: Tasks) -> ReversedSteps:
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
    task, axis = step_tasks(traj, params)
    obs = jax.vmap(assembly_env.observe, in_axes=(0, axis))(before, task)
    reached = traj.effective & jax.vmap(R.is_complete, in_axes=(0, axis))(after, task)
    check = jax.vmap(replays, in_axes=(0, 0, 0, None, axis))
    effective = traj.effective & check(before, traj.augmented_action, after, assembly_env, task)
    completes = effective & reached
    placeholder = placeholders(obs, assembly_env)
    return reverse_episodes(
        traj,
        obs=obs,
        action=jnp.where(effective[:, None], traj.augmented_action, placeholder),
        reward=jax.vmap(R.step_reward, in_axes=(0, 0, axis))(effective, completes, task),
        next_features=traj.features,
        terminated=reached,
        weight=effective.astype(jnp.float32),
    )


@dataclasses.dataclass(frozen=True)
class BrickReversal:
    """The brick world's :class:`~reverse_rl.reversal.Reversal`: both directions of one
    size, rule set, mask and observation (hashable config, as the environments are)."""

    assembly: AssemblyEnv
    """The assembly environment the reversed experience trains."""
    disassembly: DisassemblyEnv
    """The disassembly environment whose rollouts are reversed."""

    @classmethod
    def of(cls, env: DisassemblyEnv) -> BrickReversal:
        """The reversal of ``env``: its assembly environment has the same size, rules, mask
        and observation."""
        assembly = AssemblyEnv(max_bricks=env.max_bricks, rules=env.rules, mask=env.mask,
                               goal_in_obs=env.goal_in_obs)  # fmt: skip
        return cls(assembly, env)

    def reverse(self, traj: Trajectory, params: Any) -> ReversedSteps:
        """:func:`reverse_rollout` of one column in this world."""
        return reverse_rollout(traj, self.assembly, params)

    def replays(self, before: Any, action: jax.Array, after: Any, params: Any) -> jax.Array:
        """:func:`replays` in this world's assembly environment."""
        return replays(before, action, after, self.assembly, params)
