"""The :class:`Reversal` protocol, what a reversal reads and gives, and the one reversal in time.

Re-exported by :mod:`reverse_rl.reversal`, whose page says how they fit together; the
worlds' reversals import them from here.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
from flax import struct

__all__ = [
    "Reversal",
    "ReversedSteps",
    "Trajectory",
    "fraction_kept",
    "loop_steps",
    "reverse_episodes",
    "segment_bounds",
    "segment_permutation",
    "splice_loops",
    "step_tasks",
]


class Trajectory(Protocol):
    """What a reversal reads of one column ``[T]`` of a disassembly rollout: the fields of
    :class:`~reverse_rl.agents.rollout.Transition` by name (any pytree with them will do)."""

    @property
    def state(self) -> Any:
        """[T]: the state each disassembly step acted in."""
        ...

    @property
    def next_state(self) -> Any:
        """[T]: the state it really led to (at an episode's end the final state, not the
        next episode's first)."""
        ...

    @property
    def features(self) -> jax.Array:
        """float32 [T, F]: the observation features of ``state``."""
        ...

    @property
    def terminated(self) -> jax.Array:
        """bool [T]: the disassembly episode ended here by reaching its goal."""
        ...

    @property
    def truncated(self) -> jax.Array:
        """bool [T]: it ended here at its time limit."""
        ...

    @property
    def effective(self) -> jax.Array:
        """bool [T]: the step changed the state (``TimeStep.extras["effective"]``)."""
        ...

    @property
    def augmented_action(self) -> jax.Array:
        """[T, A]: what the step did, as the world describes it
        (``TimeStep.extras["augmented_action"]``): what a reversal turns into the assembly
        action."""
        ...

    @property
    def task(self) -> Any:
        """[T] the params of each step's episode where the environments draw their tasks
        at reset (a bank), else None."""
        ...


@struct.dataclass
class ReversedSteps:
    """Assembly experience made from one column of a disassembly rollout; fields ``[T, ...]``.

    Within every episode segment, position ``i`` holds the assembly transition of
    disassembly step ``start + end - i``, so each segment runs forward in assembly time.
    """

    state: Any
    """[T]: the assembly state before the step (the disassembly step's next state, or
    where the world's own rule really leaves the assembly step before it)."""
    obs: Any
    """[T]: its assembly observation (an ``Observation``, with the assembly mask)."""
    action: jax.Array
    """[T, A]: the assembly action (the world's reversal of the augmented action); an
    allowed placeholder where ``weight`` is 0."""
    reward: jax.Array
    """float32 [T]: the assembly reward of the transition."""
    next_state: Any
    """[T]: the state the step leads to (the disassembly step's state, or where the
    world's own rule really leads it)."""
    next_features: jax.Array
    """float32 [T, F]: its observation's features."""
    terminated: jax.Array
    """bool [T]: the step completes the assembly."""
    cut: jax.Array
    """bool [T]: the segment ends here without completing (the rollout boundary cut the
    disassembly episode): bootstrap from ``next_features``."""
    weight: jax.Array
    """float32 [T]: 1 for an assembly step the world's check accepts (``Reversal.replays``),
    0 for no-ops and for the steps it drops."""
    source: jax.Array
    """int32 [T]: the disassembly step each position came from."""
    effective: jax.Array
    """bool [T]: the candidates of the check (``weight`` is 1 only among them): the
    disassembly steps that took effect, less any the world leaves out before checking
    (a step from an assembly already complete: the assembly episode ended before it)."""

    @property
    def kept_fraction(self) -> jax.Array:
        """float32 []: the fraction of the candidates that the check kept, over every
        position of any batch shape (``reversal/kept_fraction``; 1 where there were none)."""
        return fraction_kept(self.effective, jnp.mean(self.weight))


def fraction_kept(effective: jax.Array, weighted: jax.Array) -> jax.Array:
    """float32 []: the fraction of the ``effective`` steps (bool, any shape) that the
    self-checking reversal kept, from the fraction ``weighted`` of all steps that carry
    weight (1 where none took effect: nothing was dropped)."""
    candidates = jnp.mean(effective.astype(jnp.float32))
    return jnp.where(candidates > 0, weighted / jnp.maximum(candidates, 1e-9), 1.0)


# --------------------------------------------------------------------------------------------
# The reversal in time (pure, one environment column; vmap over columns)
# --------------------------------------------------------------------------------------------


def segment_permutation(done: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The within-segment time reversal of one column.

    ``done`` [T] marks the last step of each episode; the rollout's end closes
    the last segment. Returns ``(perm, starts)``: position ``i`` of the reversed
    column takes step ``perm[i]``, and ``starts[t]`` says step ``t`` opens its segment.
    """
    first, last, starts = segment_bounds(done)
    return first + last - jnp.arange(done.shape[0]), starts


def segment_bounds(done: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(first, last, starts)`` [T] of one column whose episodes end where ``done``: the
    first and last step of each step's episode within the column (the rollout's end
    closes the last one), and whether each step opens its episode."""
    size = done.shape[0]
    idx = jnp.arange(size)
    starts = jnp.concatenate([jnp.ones((1,), bool), done[:-1]])
    ends = done.at[-1].set(True)
    first = jax.lax.cummax(jnp.where(starts, idx, 0))
    last = jax.lax.cummin(jnp.where(ends, idx, size - 1), reverse=True)
    return first, last, starts


def loop_steps(key: jax.Array, segment: jax.Array, effective: jax.Array) -> jax.Array:
    """bool [T]: the steps of a reversed column that lie on a loop: from a state to the
    same state again later in its segment (``key`` [T] equal, ``segment`` [T] the same),
    beginning with a step that changed the state (``effective``; a no-op alone is no loop).

    A loop makes no progress and ends where it began, so the steps around it make a
    trajectory by the same rules without it; as data it says only that a detour is
    almost free, where the detour costs nothing but discounting (a grasp of a placed
    brick and its release, each the other's undoing). From every state the furthest
    later visit is taken, in time order, so nested and chained loops go at once."""
    idx = jnp.arange(key.shape[0])
    later = (key[:, None] == key[None, :]) & (segment[:, None] == segment[None, :])
    later &= (idx[None, :] > idx[:, None]) & effective[:, None]
    last = jnp.max(jnp.where(later, idx[None, :], -1), axis=1)

    def visit(until: jax.Array, k: jax.Array) -> tuple[jax.Array, jax.Array]:
        inside = k < until
        opens = ~inside & (last[k] > k)
        return jnp.where(opens, last[k], until), inside | opens

    return jax.lax.scan(visit, jnp.int32(0), idx)[1]


def splice_loops(rev: ReversedSteps, traj: Trajectory, key: jax.Array) -> ReversedSteps:
    """``rev`` ``[T]``, the reversal of the column ``traj``, with the steps of every loop
    (:func:`loop_steps`; ``key`` [T] names ``rev``'s states, equal for equal states) taken
    out of their segments: the others close up in order, so the step after a loop follows
    the step before it (which ended in the state the loop began and ended in), and GAE
    runs on as if the loop had not been; the loop's steps follow at the column's end,
    each a segment of its own (cut) with weight, reward and action 0 and no
    termination."""
    first, _, _ = segment_bounds(traj.terminated | traj.truncated)
    loop = loop_steps(key, first[rev.source], rev.effective)  # an episode by its first step
    order = jnp.argsort(loop, stable=True)
    rev = jax.tree.map(lambda x: x[order], rev)
    out = loop[order]
    return dataclasses.replace(
        rev,
        weight=jnp.where(out, 0.0, rev.weight),
        reward=jnp.where(out, 0.0, rev.reward),
        action=jnp.where(out[:, None], 0.0, rev.action),
        terminated=rev.terminated & ~out,
        cut=rev.cut | out,
    )


def step_tasks(traj: Trajectory, params: Any) -> tuple[Any, int | None]:
    """``(task, axis)``: the params to read each step of ``traj`` under, and the axis to
    vmap them over: each step's own where the rollout stored them (tasks drawn from a
    bank; ``params`` is then unused), else ``params`` for every step (axis None)."""
    if traj.task is None:
        return params, None
    return traj.task, 0


def reverse_episodes(
    traj: Trajectory,
    *,
    obs: Any,
    action: jax.Array,
    reward: jax.Array,
    next_features: jax.Array,
    terminated: jax.Array,
    weight: jax.Array,
    effective: jax.Array | None = None,
    state: Any = None,
    next_state: Any = None,
) -> ReversedSteps:
    """A world's per-step assembly transitions of the column ``traj`` ``[T]``, reversed in
    time within each episode: the one reversal in time that every world's
    :meth:`Reversal.reverse` ends with.

    The arguments are given in disassembly time order, position ``t`` for disassembly
    step ``t``, whose assembly transition goes from ``traj.next_state[t]`` (observed as
    ``obs``) to ``traj.state[t]`` (``next_features``) by ``action`` and pays ``reward``;
    ``terminated`` where it completes the assembly; ``weight`` 1 where the world keeps
    it; ``effective`` the candidates of its check (:attr:`ReversedSteps.effective`;
    by default ``traj.effective``); ``state`` and ``next_state`` where a world's assembly
    transition starts or ends elsewhere than where the disassembly step it reverses ended
    and began (by default ``traj.next_state`` and ``traj.state``). The segment of an
    episode that began before the column (its reversed end is the column's first step)
    ends ``cut`` unless it terminates there, so it is bootstrapped from its open end."""
    perm, starts = segment_permutation(traj.terminated | traj.truncated)
    steps = ReversedSteps(
        state=traj.next_state if state is None else state,
        obs=obs,
        action=action,
        reward=reward,
        next_state=traj.state if next_state is None else next_state,
        next_features=next_features,
        terminated=terminated,
        cut=starts & ~terminated,
        weight=weight,
        source=jnp.arange(perm.shape[0], dtype=jnp.int32),
        effective=traj.effective if effective is None else effective,
    )
    return jax.tree.map(lambda x: x[perm], steps)


# --------------------------------------------------------------------------------------------
# The protocol
# --------------------------------------------------------------------------------------------


@runtime_checkable
class Reversal(Protocol):
    """What Reverse RL needs from a world (hashable: trainers close over it).

    ``reverse`` and ``replays`` are pure and jittable; ``reverse`` works on one column
    and is vmapped over a rollout's environments by the trainer. Implementations end
    ``reverse`` with :func:`reverse_episodes`."""

    @property
    def assembly(self) -> Any:
        """The assembly environment object: the task the reversed experience trains."""
        ...

    @property
    def disassembly(self) -> Any:
        """The disassembly environment object whose rollouts are reversed."""
        ...

    def reverse(self, traj: Trajectory, params: Any) -> ReversedSteps:
        """Assembly experience of one disassembly rollout column ``traj`` ``[T]`` under
        ``params`` (shared by both directions): every step that took effect and
        :meth:`replays` carries weight 1, every other one weight 0."""
        ...

    def replays(self, before: Any, action: jax.Array, after: Any, params: Any) -> jax.Array:
        """bool []: the assembly action ``action`` taken in state ``before`` leads to
        ``after`` by the assembly world's rules (exactly, or within a tolerance the world
        documents)."""
        ...
