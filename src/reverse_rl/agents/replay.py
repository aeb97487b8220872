"""A replay buffer as a pure JAX value: a fixed-capacity ring of transitions.

:class:`ReplayBuffer` is a ``flax.struct`` pytree, so it lives inside a jitted training
scan, is vmapped over seeds with the rest of a runner, and is checkpointed with it.
Every operation is a module-level function that returns a new buffer:

- :func:`empty` makes one of a given capacity for example transitions' shapes;
- :func:`add` writes a batch of ``[E]`` transitions (one step of every environment),
  overwriting the oldest once the ring is full;
- :func:`sample` draws ``n`` transitions uniformly, with replacement, from the filled
  slots only (what SB3's ``ReplayBuffer.sample`` draws);
- :func:`sample_mixed` draws from two buffers at a fixed ratio: the learner's own
  transitions beside prior ones (reversed experience, demonstrations), as RLPD's
  symmetric sampling does with a ratio of one half.

The buffer holds whatever :class:`Transitions` it is given: float actions of a box, or
integer ones of a discrete world alike. ``terminated`` and ``truncated`` stay apart, so a
learner bootstraps the steps that a time limit cut (SB3's ``handle_timeout_termination``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

__all__ = ["ReplayBuffer", "Transitions", "add", "add_where", "empty", "sample", "sample_mixed"]


@struct.dataclass
class Transitions:
    """Transitions of one or more steps; every field has the same leading shape ``[B]``."""

    observations: jax.Array
    """float32 [B, F]: the observation acted on."""
    actions: jax.Array
    """[B, K]: the action taken (float32 for a box; any dtype the example gives)."""
    rewards: jax.Array
    """float32 [B]: the reward the learner sees (shaping included)."""
    next_observations: jax.Array
    """float32 [B, F]: the observation the step really led to (at an episode's end, its
    final one, not the next episode's first)."""
    terminated: jax.Array
    """bool [B]: the task ended at the step; do not bootstrap."""
    truncated: jax.Array
    """bool [B]: the time limit cut the episode at the step; bootstrap from
    ``next_observations``."""


@struct.dataclass
class ReplayBuffer:
    """A ring of ``capacity`` transitions and where it is written next."""

    data: Transitions
    """[C] the stored transitions; slots at and past ``size`` hold zeros."""
    position: jax.Array
    """int32 []: the slot the next transition is written to."""
    size: jax.Array
    """int32 []: filled slots, at most the capacity."""

    @property
    def capacity(self) -> int:
        """``C``: the slots of the ring (static)."""
        return int(self.data.rewards.shape[-1])


def empty(capacity: int, example: Transitions) -> ReplayBuffer:
    """An empty buffer of ``capacity`` slots for transitions shaped like one ``example``
    (fields without the leading axis: ``observations [F]``, ``actions [K]``, ...)."""
    if capacity < 1:
        raise ValueError(f"capacity must be at least 1, got {capacity}")
    data = jax.tree.map(
        lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.asarray(x).dtype), example
    )
    return ReplayBuffer(data, jnp.int32(0), jnp.int32(0))


def add(buffer: ReplayBuffer, batch: Transitions) -> ReplayBuffer:
    """``buffer`` with the ``[E]`` transitions of ``batch`` written at its position, in
    order, wrapping around; ``E`` must not exceed the capacity (no two writes may share
    a slot: XLA leaves the winner of colliding scatter writes unspecified)."""
    return add_where(buffer, batch, jnp.ones(batch.rewards.shape[0], jnp.bool_))


def add_where(buffer: ReplayBuffer, batch: Transitions, keep: jax.Array) -> ReplayBuffer:
    """``buffer`` with the transitions of ``batch`` (``[E]``) where ``keep`` (bool ``[E]``)
    written at its position, in order, wrapping around: a batch whose size is only known at
    run time (the others are scattered out of bounds, which drops them). ``E`` must not
    exceed the capacity."""
    count = batch.rewards.shape[0]
    capacity = buffer.capacity
    if count > capacity:
        raise ValueError(f"a batch of {count} transitions does not fit a buffer of {capacity}")
    offset = jnp.cumsum(keep.astype(jnp.int32)) - 1
    slots = jnp.where(keep, (buffer.position + offset) % capacity, capacity)
    data = jax.tree.map(lambda store, new: store.at[slots].set(new, mode="drop"), buffer.data,
                        batch)  # fmt: skip
    kept = jnp.sum(keep.astype(jnp.int32))
    return ReplayBuffer(
        data=data,
        position=((buffer.position + kept) % capacity).astype(jnp.int32),
        size=jnp.minimum(buffer.size + kept, capacity).astype(jnp.int32),
    )


def sample(buffer: ReplayBuffer, key: jax.Array, n: int) -> Transitions:
    """``n`` transitions drawn uniformly with replacement from the filled slots. An empty
    buffer gives its zero slot ``n`` times (a learner draws only once it has data)."""
    slots = jax.random.randint(key, (n,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda store: store[slots], buffer.data)


def sample_mixed(
    online: ReplayBuffer, prior: ReplayBuffer, key: jax.Array, n: int, prior_fraction: float
) -> Transitions:
    """``n`` transitions: ``round(n * prior_fraction)`` drawn uniformly from ``prior``, the
    rest from ``online``, prior ones first (RLPD's symmetric sampling is a fraction of
    one half). The split is static, so every batch has the same mix."""
    if not 0.0 <= prior_fraction <= 1.0:
        raise ValueError(f"prior_fraction must be in [0, 1], got {prior_fraction}")
    from_prior = round(n * prior_fraction)
    prior_key, online_key = jax.random.split(key)
    parts = (sample(prior, prior_key, from_prior), sample(online, online_key, n - from_prior))
    return jax.tree.map(lambda *x: jnp.concatenate(x), *parts)
