"""TR-DRL-style potential shaping of Reverse RL's SAC assembly learner
(``--rrl.potential-shaping W``).

A potential ``phi`` (a sigmoid MLP over the observation's features, in ``(0, 1)``) is
regressed to the progress along every reversed disassembly episode that reaches the
assembled state: the ``k``-th kept step of such an episode of ``K`` kept steps leads to a
state of target ``k / K``, so the assembled state is worth 1
(:func:`progress_targets`; TR-DRL's ``linear`` potential). Those states and targets wait in
a ring (:mod:`reverse_rl.agents.replay`); every update takes ``potential_steps`` Adam steps
on batches of it.

Every batch the SAC learner draws, its own transitions and the reversed ones alike, is
paid ``W * (gamma * phi(s') - phi(s))`` beside its reward, ``phi(s')`` taken as 0 after a
termination (:func:`shaping`): shaping in Ng et al.'s sense, which leaves the task's
optimal policies as they are. TR-DRL pays ``clip(0.5 * H * (phi(s') - phi(s)), -0.5,
0.5)`` instead (``H`` the horizon), only where the task's reward is 0; that clipped,
undiscounted form is no potential-based shaping and can change which policy is best, so
it is not used here; ``W`` plays the part of its scale.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from reverse_rl.agents.replay import ReplayBuffer, Transitions, sample
from reverse_rl.agents.rrl.fit import Regressor
from reverse_rl.reversal import ReversedSteps

__all__ = ["PotentialShaping", "progress_targets", "shaping", "success_states"]


def progress_targets(
    keep: jax.Array, terminated: jax.Array, cut: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """The potential's targets along one reversed column ``[T]`` (assembly time order):
    ``(targets, success)``, float32 and bool ``[T]``.

    A run of the column ends at every step that terminates or is cut; a run is a success
    where its last step with ``keep`` terminates (the reversed episode reaches the
    assembled state). Its ``k``-th kept step (from 1) of ``K`` leads to a state of progress
    ``k / K``; ``success`` marks those steps, every other step's target is 0."""
    size = keep.shape[0]
    idx = jnp.arange(size)
    ends = terminated | cut
    run = jnp.cumsum(ends.astype(jnp.int32)) - ends.astype(jnp.int32)
    kept = keep.astype(jnp.int32)
    count = jax.ops.segment_sum(kept, run, num_segments=size)
    before = jnp.cumsum(count) - count  # kept steps in the runs before each run
    rank = jnp.cumsum(kept) - before[run]
    last = jax.ops.segment_max(jnp.where(keep, idx, -1), run, num_segments=size)
    reaches = (last >= 0) & terminated[jnp.maximum(last, 0)]
    success = keep & reaches[run]
    targets = jnp.where(success, rank / jnp.maximum(count[run], 1), 0.0)
    return targets.astype(jnp.float32), success


def success_states(steps: ReversedSteps, keep: jax.Array) -> tuple[Transitions, jax.Array]:
    """The states that reversed steps ``[T, E]`` lead to, with their progress targets
    (:func:`progress_targets` of the steps ``keep``, bool ``[T, E]``), as ring entries
    ``[T * E]`` (``observations`` the state, ``rewards`` its target, the other fields
    empty) and whether each is a success's."""
    targets, success = jax.vmap(progress_targets, in_axes=1, out_axes=1)(
        keep, steps.terminated, steps.cut
    )
    features = steps.next_features.reshape((-1, steps.next_features.shape[-1]))
    count = features.shape[0]
    none = jnp.zeros((count, 0), jnp.float32)
    flags = jnp.zeros(count, jnp.bool_)
    entries = Transitions(features, none, targets.reshape(-1), none, flags, flags)
    return entries, success.reshape(-1)


def shaping(phi: jax.Array, next_phi: jax.Array, terminated: jax.Array, gamma: float) -> jax.Array:
    """``gamma * phi(s') - phi(s)`` with ``phi(s')`` 0 where the step terminated (a
    truncated step keeps its ``phi(s')``: the episode would have gone on)."""
    return gamma * jnp.where(terminated, 0.0, next_phi) - phi


@dataclasses.dataclass(frozen=True)
class PotentialShaping:
    """The shaping a SAC learner's batches get (static, hashable): ``weight`` times
    :func:`shaping` under the potential ``regressor``'s parameters, added to each
    batch's rewards as it is drawn (:attr:`~reverse_rl.agents.sac.SACTrainer.relabel`)."""

    regressor: Regressor
    """The potential: features to one number in ``(0, 1)``."""
    weight: float
    """The shaping's weight (``--rrl.potential-shaping``)."""
    gamma: float
    """The learner's discount factor."""

    def phi(self, params: Any, features: jax.Array) -> jax.Array:
        """The potential ``[B]`` at features ``[B, F]``."""
        return self.regressor.predict(params, features)[..., 0]

    def bonus(self, params: tuple[Any, jax.Array], batch: Transitions) -> jax.Array:
        """The shaping ``[B]`` of ``batch`` under ``params`` (the potential's parameters
        and whether it has learned from any success yet: none before, when it knows
        nothing)."""
        potential, ready = params
        term = shaping(self.phi(potential, batch.observations),
                       self.phi(potential, batch.next_observations), batch.terminated,
                       self.gamma)  # fmt: skip
        return jnp.where(ready, self.weight * term, 0.0)

    def __call__(self, params: tuple[Any, jax.Array], batch: Transitions) -> Transitions:
        """``batch`` with its :meth:`bonus` added to its rewards."""
        return dataclasses.replace(batch, rewards=batch.rewards + self.bonus(params, batch))

    def fit_draw(self, data: ReplayBuffer, n: int) -> Any:
        """A draw of ``n`` states and targets ``[n, 1]`` from the ring ``data``, for
        :meth:`~reverse_rl.agents.rrl.fit.Regressor.fit`."""

        def draw(key: jax.Array) -> tuple[jax.Array, jax.Array]:
            batch = sample(data, key, n)
            return batch.observations, batch.rewards[:, None]

        return draw
