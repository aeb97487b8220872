"""SAC's policy and critics: a tanh-squashed Gaussian head, its actor, twin Q networks.

SAC's objective weighs each action's log-probability (its entropy term), so the policy
must be a distribution on the action box itself: the head draws ``u`` from a diagonal
Gaussian and acts ``a = tanh(u)`` inside ``(-1, 1)^K``, and the log-probability of ``a``
carries the change of variables, ``log p(u) - sum log(1 - tanh(u)^2)``. PPO's
:class:`~reverse_rl.agents.gaussian.GaussianHead` instead leaves its Gaussian unbounded
and lets the world clip what it receives; clipping keeps its log-probabilities and its
entropy exact, which PPO's ratios need, but the clipped action's density is not the
Gaussian's, which SAC's entropy term would need.

The networks are Stable-Baselines3 SAC's ``MlpPolicy``: the actor an MLP whose last layer
gives the means and the log standard deviations (both depend on the state, the latter
clipped to :data:`LOG_STD_RANGE`), each critic an MLP over the observation and the action
concatenated; ReLU between layers; every layer initialized as PyTorch's ``nn.Linear``
(weights and biases uniform in ``+-1/sqrt(fan_in)``), so both learners start from the same
distribution of networks.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from reverse_rl.agents.gaussian import GaussianHead
from reverse_rl.agents.networks import ACTIVATIONS, ActorCritic

__all__ = [
    "LOG_STD_RANGE",
    "SquashedActor",
    "TanhGaussianHead",
    "TwinQ",
    "tanh_log_det",
]

LOG_STD_RANGE = (-20.0, 2.0)
"""Bounds of the actor's log standard deviations (SB3 SAC's ``LOG_STD_MIN``, ``MAX``)."""

ACTION_EPS = 1e-6
"""How far inside the box a stored action is taken to lie when its ``atanh`` is needed
(an action of exactly +-1 has no finite pre-image)."""

_LOG_2PI = math.log(2.0 * math.pi)


def tanh_log_det(u: jax.Array) -> jax.Array:
    """``sum log(d tanh(u) / du) = sum log(1 - tanh(u)^2)`` over the last axis, written as
    ``2 (log 2 - u - softplus(-2 u))``, which stays finite where ``tanh(u)`` rounds to 1."""
    return jnp.sum(2.0 * (math.log(2.0) - u - jax.nn.softplus(-2.0 * u)), axis=-1)


@dataclasses.dataclass(frozen=True)
class TanhGaussianHead(GaussianHead):
    """``a = tanh(u)``, ``u`` a diagonal Gaussian over ``action_size`` dimensions.

    It reads the Gaussian head's ``2 K`` logits, the means, then the log standard
    deviations, but both come from the state (no free logits), the deviations clipped to
    :data:`LOG_STD_RANGE`; the mask is the same one-entry dummy. Unlike its parent, it
    accepts batched logits ``[..., 2 K]``."""

    @property
    def free_logits(self) -> int:
        """None: the actor makes the deviations from the state, as SB3's SAC actor."""
        return 0

    def split(self, logits: ArrayLike) -> tuple[jax.Array, jax.Array]:
        """``(mean, log_std)`` of ``logits [..., 2 K]``, the deviations clipped."""
        logits = jnp.asarray(logits)
        if logits.shape[-1] != self.num_logits:
            raise ValueError(f"TanhGaussianHead expects {self.num_logits} logits, got "
                             f"{logits.shape[-1]}")  # fmt: skip
        k = self.action_size
        return logits[..., :k], jnp.clip(logits[..., k:], *LOG_STD_RANGE)

    def _log_prob_of(self, mean: jax.Array, log_std: jax.Array, u: jax.Array) -> jax.Array:
        z = (u - mean) * jnp.exp(-log_std)
        gaussian = jnp.sum(-0.5 * z * z - log_std - 0.5 * _LOG_2PI, axis=-1)
        return gaussian - tanh_log_det(u)

    def sample_and_log_prob(self, key: jax.Array, logits: ArrayLike) -> tuple[jax.Array, jax.Array]:
        """A draw ``a [..., K]`` and its log-density on the box, from the pre-image ``u``
        itself (exact, also where ``a`` rounds to +-1): what SAC's losses use. The draw is
        reparameterized, so gradients flow from ``a`` to the logits."""
        mean, log_std = self.split(logits)
        u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
        return jnp.tanh(u), self._log_prob_of(mean, log_std, u)

    def sample(self, key: jax.Array, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """A draw, float32 ``[K]`` in ``(-1, 1)``."""
        return self.sample_and_log_prob(key, logits)[0]

    def mode(self, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """``tanh(mean)``: SB3's deterministic action."""
        return jnp.tanh(self.split(logits)[0])

    def log_prob(self, logits: ArrayLike, mask: ArrayLike, action: ArrayLike) -> jax.Array:
        """The log-density of a stored ``action`` on the box, through its ``atanh`` (the
        action taken :data:`ACTION_EPS` inside the box)."""
        mean, log_std = self.split(logits)
        a = jnp.clip(jnp.asarray(action, mean.dtype), -1.0 + ACTION_EPS, 1.0 - ACTION_EPS)
        return self._log_prob_of(mean, log_std, jnp.arctanh(a))

    def entropy(self, logits: ArrayLike, mask: ArrayLike) -> jax.Array:
        """The entropy of the Gaussian before the squashing: an upper bound of the
        squashed one, which is lower by ``-E[log(1 - tanh(u)^2)] >= 0`` and has no closed
        form (SAC estimates it by its samples' ``-log_prob``)."""
        _, log_std = self.split(logits)
        return jnp.sum(log_std + 0.5 * (1.0 + _LOG_2PI), axis=-1)


def _torch_uniform(fan_in: int) -> Any:
    """PyTorch ``nn.Linear``'s default initializer of weights and biases alike."""
    bound = 1.0 / math.sqrt(fan_in)

    def init(key: jax.Array, shape: tuple[int, ...], dtype: Any = jnp.float32) -> jax.Array:
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


class TorchMLP(nn.Module):
    """Dense layers initialized as PyTorch's, the activation between them, a linear output
    layer; parameters ``hidden_0 .. hidden_{k-1}`` and ``out``."""

    features: int
    hidden: tuple[int, ...]
    activation: str = "relu"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """Map ``[..., F]`` to ``[..., features]``."""
        act = ACTIVATIONS[self.activation]
        for i, width in enumerate((*self.hidden, self.features)):
            init = _torch_uniform(x.shape[-1])
            name = f"hidden_{i}" if i < len(self.hidden) else "out"
            x = nn.Dense(width, kernel_init=init, bias_init=init, name=name)(x)
            if i < len(self.hidden):
                x = act(x)
        return x


class SquashedActor(ActorCritic):
    """SAC's actor: ``features [..., F] -> (logits [..., 2 K], zeros [...])``.

    The logits are :class:`TanhGaussianHead`'s (``num_logits = 2 K``). It keeps the
    actor-critic's call so that every consumer of a saved policy (greedy evaluation,
    ``rrl evaluate``) reads it unchanged; it has no value (SAC's critics are Q functions
    of the action, :class:`TwinQ`, kept with the learner, not in the policy), so the second
    output is zeros. Parameters live under ``actor``."""

    @nn.compact
    def __call__(self, features: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The head's logits and a zero value."""
        x = jnp.asarray(features, jnp.float32)
        logits = TorchMLP(self.num_logits, tuple(self.hidden), self.activation, name="actor")(x)
        return logits, jnp.zeros(logits.shape[:-1], logits.dtype)


class QNetwork(nn.Module):
    """One critic: ``(features [..., F], action [..., K]) -> Q [...]``."""

    hidden: tuple[int, ...]
    activation: str = "relu"

    @nn.compact
    def __call__(self, features: jax.Array, action: jax.Array) -> jax.Array:
        """The action's value in the state."""
        x = jnp.concatenate([jnp.asarray(features, jnp.float32), action], axis=-1)
        return TorchMLP(1, self.hidden, self.activation, name="q")(x)[..., 0]


class TwinQ(nn.Module):
    """``count`` critics of one shape with their own parameters (stacked on a leading
    axis, initialized apart), evaluated together: ``-> Q [count, ...]``."""

    hidden: tuple[int, ...]
    activation: str = "relu"
    count: int = 2

    @nn.compact
    def __call__(self, features: jax.Array, action: jax.Array) -> jax.Array:
        """Every critic's value of the action, stacked ``[count, ...]``."""
        critics = nn.vmap(
            QNetwork, variable_axes={"params": 0}, split_rngs={"params": True},
            in_axes=None, out_axes=0, axis_size=self.count,
        )  # fmt: skip
        return critics(self.hidden, self.activation, name="critics")(features, action)
