"""A small MLP regressor trained by Adam on mean squared error, as a pure JAX value.

The TR-DRL-style pieces of Reverse RL's SAC assembly learner learn two of them: the
potential of :mod:`reverse_rl.agents.rrl.potential` (a sigmoid output) and the forward
model of :mod:`reverse_rl.agents.rrl.consistency` (a linear output). Their parameters and
Adam states are a :class:`FitState` carried in the runner, so they are vmapped over seeds
and checkpointed with it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from reverse_rl.agents.networks import MLP, init_params_batched

__all__ = ["FitState", "Regressor"]


@struct.dataclass
class FitState:
    """A regressor's parameters and their Adam state (one seed, or stacked ``[S]``)."""

    params: Any
    """The MLP's variables."""
    opt: Any
    """Adam's state for them."""


@dataclasses.dataclass(frozen=True)
class Regressor:
    """An MLP from ``inputs`` to ``outputs`` numbers (ReLU hidden layers, orthogonal
    kernels as :class:`~reverse_rl.agents.networks.MLP`), its output squashed into
    ``(0, 1)`` by a sigmoid where ``squash``; static (hashable), its state a
    :class:`FitState`."""

    inputs: int
    """The input's length."""
    outputs: int
    """The output's length."""
    hidden: tuple[int, ...]
    """Hidden layer widths."""
    learning_rate: float
    """Adam's step size."""
    squash: bool = False
    """A sigmoid on the output (a value in ``(0, 1)``); False: linear."""

    @property
    def network(self) -> MLP:
        """The MLP (output gain 1)."""
        return MLP(self.outputs, tuple(self.hidden), "relu", 1.0)

    @property
    def optimizer(self) -> optax.GradientTransformation:
        """Adam with PyTorch's defaults besides the step size."""
        return optax.adam(self.learning_rate)

    def init(self, keys: jax.Array) -> FitState:
        """Initial states for keys ``[S]``, stacked ``[S]``: parameters made one seed at a
        time (:func:`init_params_batched`: never vmapped, where the orthogonal
        initializer's batched QR deadlocks a 2-core machine)."""
        params = init_params_batched(self.network, keys, self.inputs)
        return FitState(params, jax.vmap(self.optimizer.init)(params))

    def predict(self, params: Any, x: jax.Array) -> jax.Array:
        """The outputs ``[..., outputs]`` at inputs ``[..., inputs]``."""
        out = jnp.asarray(self.network.apply(params, jnp.asarray(x, jnp.float32)))
        return jax.nn.sigmoid(out) if self.squash else out

    def loss(self, params: Any, x: jax.Array, y: jax.Array) -> jax.Array:
        """Mean squared error of the predictions at ``x [B, inputs]`` against
        ``y [B, outputs]``."""
        return jnp.mean(jnp.square(self.predict(params, x) - y))

    def fit(
        self, state: FitState, draw: Callable[[jax.Array], tuple[jax.Array, jax.Array]],
        key: jax.Array, steps: int,
    ) -> tuple[FitState, jax.Array]:  # fmt: skip
        """``steps`` Adam steps, each on its own batch ``(x, y) = draw(key)``; returns the
        new state and the mean loss over the steps (each measured before its step)."""

        def one(state: FitState, step_key: jax.Array) -> tuple[FitState, jax.Array]:
            x, y = draw(step_key)
            loss, grads = jax.value_and_grad(self.loss)(state.params, x, y)
            updates, opt = self.optimizer.update(grads, state.opt, state.params)
            return FitState(optax.apply_updates(state.params, updates), opt), loss

        state, losses = jax.lax.scan(one, state, jax.random.split(key, steps))
        return state, jnp.mean(losses)
