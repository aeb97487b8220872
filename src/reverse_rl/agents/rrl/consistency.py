"""TR-DRL's dynamics-consistency filter for Reverse RL's SAC assembly learner
(``--rrl.prior-filter learned``): a world-free alternative to the reversal's own check.

A forward model ``f(s, a) = s + g(s, a)`` (an MLP ``g``) is trained on transitions of the
world's dynamics: in Reverse RL, as TR-DRL trains it on both tasks', the assembly
learner's own and the disassembly learner's steps forward, half of every batch from each.
A reversed step ``(s, a, s')`` enters the prior buffer where
the model's prediction is close to ``s'`` in every feature: ``max_k |s'_k - f(s, a)_k| /
range_k < threshold``, ``range_k`` the spread of feature ``k`` over the model's data
(:func:`consistent`; TR-DRL's ``state_max_diff`` rule, its default threshold
0.01). A feature that never varied in the model's data is left out of the maximum (the
model cannot have learned how it moves), and a model that has seen no variation at all
keeps nothing.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from reverse_rl.agents.replay import ReplayBuffer, Transitions, sample
from reverse_rl.agents.rrl.fit import FitState, Regressor

__all__ = ["ForwardModel", "consistent", "feature_range"]


def feature_range(*buffers: ReplayBuffer) -> jax.Array:
    """float32 ``[F]``: the spread ``max - min`` of each feature over the filled slots'
    observations of all ``buffers`` (0 where all are empty)."""
    highs, lows = [], []
    for buffer in buffers:
        obs = buffer.data.observations
        filled = (jnp.arange(obs.shape[0]) < buffer.size)[:, None]
        highs.append(jnp.max(jnp.where(filled, obs, -jnp.inf), axis=0))
        lows.append(jnp.min(jnp.where(filled, obs, jnp.inf), axis=0))
    high, low = jnp.max(jnp.stack(highs), axis=0), jnp.min(jnp.stack(lows), axis=0)
    size = sum(buffer.size for buffer in buffers)
    return jnp.where(size > 0, high - low, 0.0)


def consistent(
    predicted: jax.Array, observed: jax.Array, spread: jax.Array, threshold: float
) -> jax.Array:
    """bool ``[B]``: the predicted next features ``[B, F]`` lie within ``threshold`` of
    the observed ones in every feature, as a fraction of its ``spread [F]``; features of
    spread 0 do not count, and where none has any spread nothing is consistent."""
    varies = spread > 0
    error = jnp.abs(observed - predicted) / jnp.where(varies, spread, 1.0)
    worst = jnp.max(jnp.where(varies, error, 0.0), axis=-1)
    return jnp.any(varies) & (worst < threshold)


def _rows(flags: jax.Array, like: jax.Array) -> jax.Array:
    """bool ``[B]`` flags shaped to broadcast over ``like``'s rows ``[B, ...]``."""
    return flags.reshape((-1,) + (1,) * (like.ndim - 1))


@dataclasses.dataclass(frozen=True)
class ForwardModel:
    """The forward model of a world of ``features``-long observations and
    ``action_size``-long actions (static, hashable; its state a
    :class:`~reverse_rl.agents.rrl.fit.FitState`)."""

    regressor: Regressor
    """``g``: features and action to the change of the features."""

    @classmethod
    def of(
        cls, features: int, action_size: int, hidden: tuple[int, ...], learning_rate: float
    ) -> ForwardModel:
        """The model with an MLP of ``hidden`` widths trained at ``learning_rate``."""
        return cls(Regressor(features + action_size, features, hidden, learning_rate))

    def init(self, keys: jax.Array) -> FitState:
        """Initial states for keys ``[S]`` (:meth:`Regressor.init`)."""
        return self.regressor.init(keys)

    def predict(self, params: Any, obs: jax.Array, action: jax.Array) -> jax.Array:
        """The next features ``[B, F]`` of actions ``[B, K]`` at features ``[B, F]``."""
        return obs + self.regressor.predict(params, jnp.concatenate([obs, action], axis=-1))

    def fit(
        self, state: FitState, data: tuple[ReplayBuffer, ReplayBuffer], key: jax.Array,
        steps: int, batch: int,
    ) -> tuple[FitState, jax.Array]:  # fmt: skip
        """``steps`` Adam steps on batches of ``batch`` transitions, half from each buffer
        of ``data`` (the learner's own and the other task's), regressing the change of the
        features; returns the mean loss."""
        first, second = data

        # Half of every batch from each; all from one while the other is still empty.
        half = jnp.arange(batch) < batch // 2
        from_first = jnp.where(second.size == 0, True, (first.size > 0) & half)

        def draw(k: jax.Array) -> tuple[jax.Array, jax.Array]:
            one, other = (sample(buffer, key, batch) for buffer, key in
                          zip(data, jax.random.split(k), strict=True))  # fmt: skip
            b = jax.tree.map(lambda x, y: jnp.where(_rows(from_first, x), x, y), one, other)
            x = jnp.concatenate([b.observations, b.actions], axis=-1)
            return x, b.next_observations - b.observations

        return self.regressor.fit(state, draw, key, steps)

    def keep(
        self, params: Any, data: Transitions, candidate: jax.Array, spread: jax.Array,
        threshold: float,
    ) -> jax.Array:  # fmt: skip
        """bool ``[B]``: the ``candidate`` transitions of ``data`` that the model finds
        :func:`consistent`."""
        predicted = self.predict(params, data.observations, data.actions)
        return candidate & consistent(predicted, data.next_observations, spread, threshold)
