"""Actor-critic MLP in the layout of Stable-Baselines3's default ``MlpPolicy``.

Actor and critic are separate MLPs (no shared layers). Hidden kernels are
orthogonal with gain ``sqrt(2)``, the policy output with gain ``0.01`` (so the
initial policy is close to uniform over allowed actions) and the value output
with gain ``1``; every bias starts at zero.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from typing import Any, ClassVar, cast

import flax.linen as nn
import jax
import jax.numpy as jnp

from reverse_rl._xla import OPT_LEVEL_FLAG, flag_set

__all__ = [
    "ACTIVATIONS",
    "HIDDEN_GAIN",
    "MLP",
    "POLICY_GAIN",
    "VALUE_GAIN",
    "ActorCritic",
    "forward",
    "init_params",
    "init_params_batched",
    "init_per_seed",
]

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {"tanh": nn.tanh, "relu": nn.relu}
"""Activation functions accepted by :class:`ActorCritic`, by name."""

HIDDEN_GAIN = math.sqrt(2.0)
"""Orthogonal gain of every hidden layer (SB3's ``np.sqrt(2)``)."""
POLICY_GAIN = 0.01
"""Orthogonal gain of the policy output layer."""
VALUE_GAIN = 1.0
"""Orthogonal gain of the value output layer."""


class MLP(nn.Module):
    """Dense layers with orthogonal kernels and zero biases, linear output layer.

    Parameters are named ``hidden_0 .. hidden_{k-1}`` and ``out``.
    """

    features: int
    hidden: tuple[int, ...]
    activation: str
    out_gain: float

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """Map ``[..., F]`` to ``[..., features]``."""
        if self.activation not in ACTIVATIONS:
            raise ValueError(
                f"unknown activation {self.activation!r}; expected one of {sorted(ACTIVATIONS)}"
            )
        act = ACTIVATIONS[self.activation]
        zeros = nn.initializers.zeros_init()
        for i, width in enumerate(self.hidden):
            dense = nn.Dense(
                width,
                kernel_init=nn.initializers.orthogonal(HIDDEN_GAIN),
                bias_init=zeros,
                name=f"hidden_{i}",
            )
            x = act(dense(x))
        out = nn.Dense(
            self.features,
            kernel_init=nn.initializers.orthogonal(self.out_gain),
            bias_init=zeros,
            name="out",
        )
        return out(x)


class ActorCritic(nn.Module):
    """Separate policy and value MLPs: ``features [..., F] -> (logits [..., L], value [...])``.

    ``num_logits`` is the action head's ``num_logits``; ``hidden`` is the width
    of each hidden layer, used by both networks; ``activation`` is ``"tanh"``
    (SB3's default) or ``"relu"``. Parameters live under ``actor`` and
    ``critic``.
    """

    num_logits: int
    hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    free_logits: int = 0
    """How many of the last logits are free parameters, the same in every state (the
    Gaussian head's log standard deviations, ``log_std``, starting at 0 as SB3's);
    0 adds no parameter."""

    along_action: ClassVar[bool] = False
    """Whether ``apply(params, features, action)`` gives the logits along the action's
    prefix only (:meth:`AutoregressiveHead.along`); the MLP's output layer has no rows
    to skip."""

    @nn.compact
    def __call__(self, features: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Policy logits and state value for a (possibly batched) feature vector."""
        x = jnp.asarray(features, jnp.float32)
        hidden = tuple(self.hidden)
        free = self.free_logits
        logits = MLP(self.num_logits - free, hidden, self.activation, POLICY_GAIN,
                     name="actor")(x)  # fmt: skip
        if free:
            log_std = self.param("log_std", nn.initializers.zeros_init(), (free,))
            logits = jnp.concatenate(
                [logits, jnp.broadcast_to(log_std, (*logits.shape[:-1], free))], axis=-1
            )
        value = MLP(1, hidden, self.activation, VALUE_GAIN, name="critic")(x)
        return logits, value[..., 0]


def forward(network: ActorCritic, params: Any, features: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``network.apply(params, features)`` with its result typed: ``(logits, value)``."""
    out = network.apply(params, features)
    return cast(tuple[jax.Array, jax.Array], out)


def init_params(network: nn.Module, key: jax.Array, feature_size: int) -> Any:
    """Initialize ``network`` for one seed; returns the variables for ``network.apply``.

    Never vmap it (the orthogonal initializer's QR would be batched): many seeds go
    through :func:`init_params_batched`.
    """
    return network.init(key, jnp.zeros((feature_size,), jnp.float32))


def init_params_batched(
    network: nn.Module, keys: jax.Array | Sequence[jax.Array], feature_size: int
) -> Any:
    """Initialize one parameter set per key and stack them on a new leading axis.

    ``keys`` is a batch of PRNG keys (typed ``[S]`` or raw ``uint32 [S, 2]``)
    or a sequence of keys. The result equals ``init_params`` for each key,
    stacked, bit for bit, and can be used with ``jax.vmap(network.apply)``.
    """
    return init_per_seed(network, keys, (feature_size,))


def init_per_seed(
    network: nn.Module, keys: jax.Array | Sequence[jax.Array], *shapes: tuple[int, ...]
) -> Any:
    """``network.init(key, *zeros)`` of each key, with float32 zeros of ``shapes`` as the
    example inputs, stacked on a new leading axis.

    One jitted program per network and input shapes, kept for the process: the seeds
    go through it in a loop (``lax.map``), never a ``vmap``, because vmapping an
    initializer batches the orthogonal initializer's QR, and a batched QR inside a
    jit deadlocked XLA's CPU thread pool on 2-core machines. In the loop each
    seed's QR is an ordinary unbatched call, its result the same as an eager
    ``network.init``. Compiling the program once costs less than dispatching the
    initializers' many small operations one by one, and every later run with the
    same network in the process reuses it.
    """
    if len(keys) == 0:
        raise ValueError("init_per_seed needs at least one key")
    batch = keys if isinstance(keys, jax.Array) else jnp.stack(list(keys))
    return _init_program(network, shapes)(batch)


INIT_COMPILER_OPTIONS = {OPT_LEVEL_FLAG.lstrip("-"): 1}
"""The initialization programs compile with LLVM's level 1 (XLA's CPU default is 3)
unless ``XLA_FLAGS`` names a level: they run once and compile in about half the time,
and their parameters came out bit for bit the same as at level 3 for every network of
the PPO, Reverse RL, SAC, gripper and entity trainers (at level 0 they did not)."""


@functools.cache
def _init_program(network: nn.Module, shapes: tuple[tuple[int, ...], ...]) -> Callable[..., Any]:
    def one(key: jax.Array) -> Any:
        return network.init(key, *(jnp.zeros(shape, jnp.float32) for shape in shapes))

    # A level the user chose in XLA_FLAGS (the test suite's 0) holds here too.
    options = None if flag_set(OPT_LEVEL_FLAG) else INIT_COMPILER_OPTIONS
    return jax.jit(lambda keys: jax.lax.map(one, keys), compiler_options=options)
