"""A mixture of diagonal Gaussians as an action head, for worlds whose actions are points of a
box.

Reverse RL's assembly learner fits reversed data by weighted regression. Where the data
holds several actions for one state (several bricks that can be placed next, from
disassemblies that took them apart in different orders), the single Gaussian of
:class:`~reverse_rl.agents.gaussian.GaussianHead` fits their average, an action none of
them took. ``C`` Gaussians with weights that depend on the state can keep the modes apart.

The head reads ``C + 2 C K`` logits for ``K`` action dimensions: the ``C`` mixture logits,
then the ``C K`` means, then the ``C K`` log standard deviations (component by component).
As in :class:`~reverse_rl.agents.gaussian.GaussianHead` the network makes the mixture
logits and the means from the state and holds the log standard deviations as free
parameters (``free_logits``), the same in every state and starting at 0; they are clipped
to :data:`~reverse_rl.agents.gaussian.LOG_STD_RANGE`. The distribution is unbounded and the
world clips what it receives to its box.

Components that start alike stay alike: the network's output layer has small weights and
zero biases, so every mean would start near 0 and the gradients of the components would be
nearly the same. The head adds a fixed offset to each component's means, spread evenly
from ``-spread`` to ``spread`` along the box's diagonal (0 with one component): the same as
starting the output layer's biases of the means at those values.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from reverse_rl.agents.config import MIXTURE_COMPONENTS
from reverse_rl.agents.gaussian import (
    LOG_STD_RANGE,
    GaussianHead,
    diagonal_entropy,
    diagonal_log_density,
)
from reverse_rl.agents.heads import ActionHead

__all__ = ["GaussianMixtureHead"]


@dataclasses.dataclass(frozen=True)
class GaussianMixtureHead(ActionHead):
    """A mixture of ``components`` diagonal Gaussians over ``action_size`` real dimensions."""

    n_bricks: int = 0
    """Unused (the action does not name bricks); kept for the head's common fields."""
    action_size: int = 3
    """``K``: the action's dimensions."""
    components: int = MIXTURE_COMPONENTS
    """``C``: the Gaussians mixed."""
    spread: float = 0.5
    """The largest offset of a component's means from the network's output: the
    components start at ``-spread`` to ``spread`` in every dimension, apart inside the
    gripper world's box ``[-1, 1]^K`` and overlapping at the starting deviation of 1."""

    def __post_init__(self) -> None:
        if self.components < 1 or self.action_size < 1:
            raise ValueError(f"need components >= 1 and action_size >= 1, got "
                             f"{self.components}, {self.action_size}")  # fmt: skip

    @property
    def num_logits(self) -> int:
        """``C + 2 C K``: mixture logits, means, then log standard deviations."""
        return self.components * (1 + 2 * self.action_size)

    @property
    def free_logits(self) -> int:
        """``C K``: the log standard deviations do not depend on the state."""
        return self.components * self.action_size

    # No mask: the same one-entry mask as the unimodal head's.
    mask_shape = GaussianHead.mask_shape
    compress = GaussianHead.compress

    @property
    def offsets(self) -> np.ndarray:
        """Each component's fixed offset of its means, ``[C]``."""
        if self.components == 1:
            return np.zeros(1, np.float32)
        return np.linspace(-self.spread, self.spread, self.components, dtype=np.float32)

    def split(self, logits: ArrayLike) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``(log_weights [C], means [C, K], log_std [C, K])`` of ``logits``: the weights
        normalized, the offsets added, the deviations clipped."""
        logits = jnp.asarray(logits)
        if logits.shape != (self.num_logits,):
            raise ValueError(
                f"GaussianMixtureHead expects logits of shape ({self.num_logits},), got "
                f"{logits.shape}; vmap over batch axes"
            )
        c, k = self.components, self.action_size
        log_weights = jax.nn.log_softmax(logits[:c])
        means = logits[c : c + c * k].reshape(c, k) + self.offsets[:, None]
        log_std = jnp.clip(logits[c + c * k :].reshape(c, k), *LOG_STD_RANGE)
        return log_weights, means, log_std

    def sample(self, key: jax.Array, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """A draw, float32 ``[K]``: a component by its weight, then its Gaussian
        (unclipped: the world clips it to its box)."""
        log_weights, means, log_std = self.split(logits)
        pick, noise = jax.random.split(key)
        c = jax.random.categorical(pick, log_weights)
        normal = jax.random.normal(noise, means.shape[1:], means.dtype)
        return means[c] + jnp.exp(log_std[c]) * normal

    def mode(self, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """The mean of the heaviest component: one of the modes the data holds, where the
        mixture's mean would be the average that the single Gaussian stalls at (the
        density's exact maximum has no closed form)."""
        log_weights, means, _ = self.split(logits)
        return means[jnp.argmax(log_weights)]

    def log_prob(self, logits: ArrayLike, mask: ArrayLike, action: ArrayLike) -> jax.Array:
        """The log-density of ``action``: ``logsumexp_c (log w_c + log N_c(action))``."""
        log_weights, means, log_std = self.split(logits)
        action = jnp.asarray(action, means.dtype)
        return jax.nn.logsumexp(log_weights + diagonal_log_density(means, log_std, action))

    def entropy(self, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """An upper bound of the entropy, which has no closed form: ``H(w) + sum_c w_c
        H(N_c)``, the joint entropy of the component and the action. It is exact where the
        components do not overlap and exceeds the true one by at most ``H(w) <= log C``;
        deterministic and differentiable, so it serves as the entropy bonus (which then
        also rewards spreading the weight) and as the logged metric."""
        log_weights, _, log_std = self.split(logits)
        weights = jnp.exp(log_weights)
        return jnp.sum(weights * (diagonal_entropy(log_std) - log_weights))
