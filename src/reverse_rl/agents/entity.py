"""The entity policy: one token per brick, a graph network over them, pointer heads.

It reads the goal-conditioned observation (``goal_in_obs``: per brick its
current ``(connected, parent, position)``, its goal ``(parent, position)`` and
whether it is a real brick or padding) and never a brick's number: indices
only say which bricks are related, as the edges of a graph, so the network is
equivariant to renumbering the bricks (the base is brick 0 by definition and
is marked as such) and its weights do not depend on ``N``. A policy trained on
structures of up to 16 bricks runs unchanged on 40.

Layout, per actor and critic (separate networks, as the MLP actor-critic):

- tokens: per brick whether it is connected, in the structure, real and the
  base, and its current and goal positions one-hot;
- edges: four relations, ``j`` is ``i``'s current parent, ``i`` is ``j``'s
  current parent, and the same for the goal; with ``studs`` (the
  ``entity-studs`` network) two more, ``i`` covers studs of ``j`` from the layer
  above in the goal, and the reverse: under ``held_by_studs`` rules a brick
  cannot slide in under one that covers it, so the order of placements hangs on
  bricks that are neither parent nor child (a brick's goal layer and left edge
  are computed from the goal columns, one pass per layer);
- ``len(hidden)`` residual message-passing layers: each token adds, per
  relation, the sum of its neighbours' transformed tokens (a brick has at most
  one parent and seven children, so these sums are bounded for every ``N``)
  and the mean of all real tokens;
- actor: pointer heads, a brick logit per token, a target logit per ordered
  pair (brick, target) and position logits per pair, in the layout of the
  autoregressive head (``N + N * N + N * N * P``), which chains them
  ``pi(b) pi(w | b) pi(p | b, w)`` under the exact joint mask; or only the
  brick logits (the ``brick`` head). The cost grows with ``N^2``;
- critic: one message-passing layer of its own, the mean and the scaled sum of the
  real tokens, then an MLP.

Padding tokens are zeroed and never reach a real token, so a structure's
logits and value do not depend on how far it is padded.
"""

from __future__ import annotations

from typing import ClassVar

import flax.linen as nn
import jax
import jax.numpy as jnp

from reverse_rl.agents.networks import (
    ACTIVATIONS,
    HIDDEN_GAIN,
    POLICY_GAIN,
    VALUE_GAIN,
    ActorCritic,
)
from reverse_rl.env.rules import GOAL_FEATURES
from reverse_rl.env.types import NUM_POSITIONS
from reverse_rl.geometry import overlap, stud_x

__all__ = ["ENTITY_HEADS", "EntityActorCritic", "EntityEncoder", "brick_graph", "goal_geometry"]

ENTITY_HEADS = ("autoregressive", "brick")
"""Heads whose logit layout the entity network produces."""

SUM_SCALE = 1.0 / 16.0
"""Scale of the critic's sum over tokens: returns grow with the bricks left, a mean
cannot count them, and a sum of 16 unscaled tokens would dwarf the mean."""


def _one_hot_position(position: jax.Array) -> jax.Array:
    # -1 (none) gets its own slot 0, positions 0..P-1 the slots 1..P.
    return jax.nn.one_hot(position + 1, NUM_POSITIONS + 1)


def goal_geometry(goal_parent: jax.Array, goal_position: jax.Array) -> tuple[jax.Array, jax.Array]:
    """int32 ``(layer, x)`` ``[..., N]`` of every brick in the goal, from its goal parent
    and position (the base, brick 0, is layer 0 at stud 0).

    The traced twin of :func:`reverse_rl.geometry.tree_geometry`: each of ``N - 1``
    passes places one more layer, so every chain of parents is reached. Bricks
    without a goal parent other than the base (padding) get meaningless values.
    """
    size = goal_parent.shape[-1]
    base = jnp.arange(size) == 0
    parent = jnp.clip(goal_parent, 0, size - 1)

    def one_layer(_: int, carry: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
        layer, x = carry
        below_layer = jnp.take_along_axis(layer, parent, axis=-1)
        below_x = jnp.take_along_axis(x, parent, axis=-1)
        return (
            jnp.where(base, 0, below_layer + 1),
            jnp.where(base, 0, stud_x(below_x, goal_position)),
        )

    zeros = jnp.zeros_like(goal_parent)
    return jax.lax.fori_loop(0, max(size - 1, 0), one_layer, (zeros, zeros))


def brick_graph(
    features: jax.Array, use_goal: bool, studs: bool = False
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Tokens, relations and real bricks of goal-conditioned features ``[..., 6N]``.

    Returns float32 tokens ``[..., N, T]``, float32 relations ``[..., N, N, R]``
    (``R = 4`` with the goal, 2 without: the current parent both ways, then the goal
    parent both ways; with ``studs`` and the goal 6: then ``i`` covers studs of ``j``
    in the goal, both ways) and float32 ``real`` ``[..., N]`` (1 for a brick, 0 for
    padding).
    """
    table = features.reshape(*features.shape[:-1], -1, GOAL_FEATURES).astype(jnp.int32)
    connected, parent, position = table[..., 0], table[..., 1], table[..., 2]
    goal_parent, goal_position, real = table[..., 3], table[..., 4], table[..., 5]
    size = table.shape[-2]
    real_f = real.astype(jnp.float32)
    base = (jnp.arange(size) == 0).astype(jnp.float32) * real_f
    connected_f = connected.astype(jnp.float32)
    present = jnp.maximum(connected_f, base)
    columns = [connected_f[..., None], present[..., None], real_f[..., None], base[..., None]]
    columns.append(_one_hot_position(position))
    ids = jnp.arange(size)

    def points_to(parents: jax.Array) -> jax.Array:
        # [..., i, j]: j is i's parent.
        return (parents[..., :, None] == ids).astype(jnp.float32)

    current = points_to(parent)
    relations = [current, jnp.swapaxes(current, -1, -2)]
    if use_goal:
        columns.append(_one_hot_position(goal_position))
        goal = points_to(goal_parent)
        relations += [goal, jnp.swapaxes(goal, -1, -2)]
        if studs:
            layer, x = goal_geometry(goal_parent, goal_position)
            covers = overlap(layer[..., :, None], x[..., :, None], layer[..., None, :] + 1,
                             x[..., None, :]) & ~jnp.eye(size, dtype=bool)  # fmt: skip
            covers_f = covers.astype(jnp.float32)
            relations += [covers_f, jnp.swapaxes(covers_f, -1, -2)]
    pair_real = real_f[..., :, None] * real_f[..., None, :]
    tokens = jnp.concatenate(columns, axis=-1) * real_f[..., None]
    return tokens, jnp.stack(relations, axis=-1) * pair_real[..., None], real_f


def _dense(width: int, gain: float = HIDDEN_GAIN, name: str | None = None) -> nn.Dense:
    return nn.Dense(
        width,
        kernel_init=nn.initializers.orthogonal(gain),
        bias_init=nn.initializers.zeros_init(),
        name=name,
    )


class EntityEncoder(nn.Module):
    """Message passing over the brick graph: ``(tokens, relations, real) -> [..., N, D]``.

    ``hidden`` gives the width of each layer (the first embeds the tokens)."""

    hidden: tuple[int, ...]
    activation: str

    @nn.compact
    def __call__(self, tokens: jax.Array, relations: jax.Array, real: jax.Array) -> jax.Array:
        """Per-brick embeddings, zero for padding."""
        act = ACTIVATIONS[self.activation]
        keep = real[..., None]
        count = jnp.maximum(jnp.sum(real, axis=-1, keepdims=True), 1.0)[..., None]
        h = act(_dense(self.hidden[0], name="embed")(tokens)) * keep
        for i, width in enumerate(self.hidden):
            update = _dense(width, name=f"self_{i}")(h)
            for r in range(relations.shape[-1]):
                sent = _dense(width, name=f"relation_{i}_{r}")(h)
                update = update + jnp.einsum("...ij,...jd->...id", relations[..., r], sent)
            mean = jnp.sum(h, axis=-2, keepdims=True) / count
            update = update + _dense(width, name=f"context_{i}")(mean)
            new = act(update) * keep
            h = new if new.shape[-1] != h.shape[-1] else h + new
        return h


class EntityActorCritic(ActorCritic):
    """The entity actor-critic: ``features [..., 6N] -> (logits [..., L], value [...])``.

    ``num_logits`` is the head's at the size the policy was built for and is not
    read: the network takes its ``N`` from the features, so one set of weights
    serves every size. ``hidden`` are the message-passing widths; ``head`` the logit
    layout (:data:`ENTITY_HEADS`); without ``use_goal`` the goal columns are
    ignored (the disassembly learner needs no target)."""

    head: str = "autoregressive"
    use_goal: bool = True
    studs: bool = False
    """Relate bricks that cover each other's studs in the goal (:func:`brick_graph`)."""
    pair_width: int = 32
    """Width of the hidden layer of the pair (brick, target) logits."""

    along_action: ClassVar[bool] = True
    """The network can return the logits along one action's prefix (``action``)."""

    @nn.compact
    def __call__(
        self, features: jax.Array, action: jax.Array | None = None
    ) -> tuple[jax.Array, jax.Array]:
        """Pointer logits in the head's layout, and the state value.

        Given int ``action`` ``[..., 3]`` (autoregressive head only), only the logits
        along its prefix, ``[..., N + N + P]`` (``AutoregressiveHead.along``): the pair
        layers run on the ``N`` pairs of its brick instead of all ``N^2``, which is most
        of the cost of a training batch. The same weights, the same numbers."""
        if self.head not in ENTITY_HEADS:
            raise ValueError(f"the entity network has no {self.head!r} head; use one of "
                             f"{', '.join(ENTITY_HEADS)}")  # fmt: skip
        act = ACTIVATIONS[self.activation]
        tokens, relations, real = brick_graph(
            jnp.asarray(features, jnp.float32), self.use_goal, self.studs
        )
        hidden = tuple(self.hidden)

        # -- actor ---------------------------------------------------------------------------
        h = EntityEncoder(hidden, self.activation, name="actor")(tokens, relations, real)
        brick = _dense(1, POLICY_GAIN, name="brick_out")(act(_dense(hidden[-1], name="brick")(h)))
        logits = brick[..., 0]
        if action is not None and self.head != "autoregressive":
            raise ValueError("logits along an action need the autoregressive head")
        if self.head == "autoregressive":
            size = h.shape[-2]
            lead = h.shape[:-2]
            from_brick = _dense(self.pair_width, name="pair_brick")(h)
            to_target = _dense(self.pair_width, name="pair_target")(h)
            pair_relation = _dense(self.pair_width, name="pair_relation")
            target_out = _dense(1, POLICY_GAIN, name="target_out")
            position_out = _dense(NUM_POSITIONS, POLICY_GAIN, name="position_out")
            if action is None:
                pair = act(
                    from_brick[..., :, None, :] + to_target[..., None, :, :]
                    + pair_relation(relations)
                )  # fmt: skip
                target = target_out(pair)[..., 0].reshape(*lead, size * size)
                position = position_out(pair).reshape(*lead, size * size * NUM_POSITIONS)
            else:
                b = jnp.asarray(action, jnp.int32)[..., 0, None]  # [..., 1]
                w = jnp.asarray(action, jnp.int32)[..., 1, None]
                row = jnp.take_along_axis(relations, b[..., None, None], axis=-3)[..., 0, :, :]
                pair = act(
                    jnp.take_along_axis(from_brick, b[..., None], axis=-2) + to_target
                    + pair_relation(row)
                )  # fmt: skip  # [..., N, D]: the pairs (b, every target)
                target = target_out(pair)[..., 0]
                chosen = jnp.take_along_axis(pair, w[..., None], axis=-2)[..., 0, :]
                position = position_out(chosen)
            logits = jnp.concatenate([logits, target, position], axis=-1)

        # -- critic --------------------------------------------------------------------------
        # One layer: the value only weighs the reversed actions (AWR) or baselines PPO,
        # and a second encoder as deep as the actor's would double the network's cost.
        g = EntityEncoder(hidden[:1], self.activation, name="critic")(tokens, relations, real)
        count = jnp.maximum(jnp.sum(real, axis=-1, keepdims=True), 1.0)
        pooled = jnp.concatenate(
            [jnp.sum(g, axis=-2) / count, jnp.sum(g, axis=-2) * SUM_SCALE], axis=-1
        )
        value = _dense(1, VALUE_GAIN, name="value_out")(
            act(_dense(hidden[-1], name="value")(pooled))
        )
        return logits, value[..., 0]
