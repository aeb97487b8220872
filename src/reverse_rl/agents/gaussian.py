"""A diagonal Gaussian action head, for worlds whose actions are points of a box.

The head reads ``2 K`` logits for ``K`` action dimensions: the means, then the log
standard deviations. The network makes the means from the state and holds the log
standard deviations as free parameters, the same in every state (the actor-critic's
``free_logits``; SB3's ``log_std`` for Box actions). The distribution is unbounded and
the world clips what it receives to its box (``[-1, 1]^K`` in the gripper world): a
sample's log-probability is that of the unclipped sample, which the rollout stores, as
SB3's PPO does. Clipping rather than squashing by ``tanh`` keeps the log-probability and
the entropy exact and the greedy action (the mean) inside the box wherever the mean is.

There is no action mask: the head keeps a one-entry mask so that rollouts store the same
fields in every world.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from reverse_rl.agents.heads import ActionHead

__all__ = ["LOG_STD_RANGE", "GaussianHead", "diagonal_entropy", "diagonal_log_density"]

LOG_STD_RANGE = (-5.0, 2.0)
"""Bounds of the log standard deviation the head reads: a collapsed or exploding
deviation would make the log-probabilities of stored actions overflow."""

_LOG_2PI = math.log(2.0 * math.pi)


def diagonal_log_density(mean: jax.Array, log_std: jax.Array, x: jax.Array) -> jax.Array:
    """The log-density of ``x`` under diagonal Gaussians, summed over the last axis (the
    arguments broadcast: one action against the ``[C, K]`` means of several components)."""
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z * z - log_std - 0.5 * _LOG_2PI, axis=-1)


def diagonal_entropy(log_std: jax.Array) -> jax.Array:
    """The differential entropy of diagonal Gaussians, summed over the last axis."""
    return jnp.sum(log_std + 0.5 * (1.0 + _LOG_2PI), axis=-1)


@dataclasses.dataclass(frozen=True)
class GaussianHead(ActionHead):
    """A diagonal Gaussian over ``action_size`` real action dimensions."""

    n_bricks: int = 0
    """Unused (the action does not name bricks); kept for the head's common fields."""
    action_size: int = 3
    """``K``: the action's dimensions."""

    @property
    def num_logits(self) -> int:
        """``2 K``: means, then log standard deviations."""
        return 2 * self.action_size

    @property
    def free_logits(self) -> int:
        """``K``: the log standard deviations do not depend on the state."""
        return self.action_size

    @property
    def mask_shape(self) -> tuple[int, ...]:
        """One entry, always True."""
        return (1,)

    def compress(self, mask: ArrayLike) -> jax.Array:
        """A one-entry mask: nothing is masked."""
        return jnp.ones((1,), bool)

    def _split(self, logits: ArrayLike) -> tuple[jax.Array, jax.Array]:
        logits = jnp.asarray(logits)
        if logits.shape != (self.num_logits,):
            raise ValueError(
                f"GaussianHead expects logits of shape ({self.num_logits},), got "
                f"{logits.shape}; vmap over batch axes"
            )
        k = self.action_size
        return logits[:k], jnp.clip(logits[k:], *LOG_STD_RANGE)

    def sample(self, key: jax.Array, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """A draw, float32 ``[K]`` (unclipped: the world clips it to its box)."""
        mean, log_std = self._split(logits)
        return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)

    def mode(self, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """The mean."""
        return self._split(logits)[0]

    def log_prob(self, logits: ArrayLike, mask: ArrayLike, action: ArrayLike) -> jax.Array:
        """The log-density of ``action``, summed over its dimensions."""
        mean, log_std = self._split(logits)
        return diagonal_log_density(mean, log_std, jnp.asarray(action, mean.dtype))

    def entropy(self, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """The differential entropy, summed over the dimensions."""
        return diagonal_entropy(self._split(logits)[1])
