"""The rules of the brick world as pure functions of a state.

Assembly, disassembly and the reversal of trajectories all call these, so each
rule exists once. Nothing here reads the goal except :func:`can_place` (which
is the task's success test) and :func:`is_complete`: masks are functions of the
state alone.

Rule sets:

- ``reference``: the published environment. A brick may be attached to a
  brick that is itself still loose, and bricks teleport, so only the slot
  ``(target, position)`` must be free.
- ``physical``: a brick can only be attached to a brick already in the
  structure (the base or a connected brick), and it may not overlap a brick in
  its layer.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from reverse_rl.env.types import BRICK_WIDTH, NUM_POSITIONS, STUD_OFFSET, EnvParams, State

RULE_SETS = ("reference", "physical")
MASKS = ("none", "brick", "feasible")


def real_bricks(params: EnvParams, size: int) -> jax.Array:
    """bool [N]: bricks of the structure, as opposed to padding."""
    return jnp.arange(size) < params.n_bricks


def movable_bricks(params: EnvParams, size: int) -> jax.Array:
    """bool [N]: bricks that can be placed or removed: every real brick but the base."""
    ids = jnp.arange(size)
    return (ids >= 1) & (ids < params.n_bricks)


def in_structure(state: State, params: EnvParams) -> jax.Array:
    """bool [N]: the base and every connected brick."""
    size = state.parent.shape[0]
    return ((jnp.arange(size) == 0) | state.connected) & real_bricks(params, size)


def occupied_slots(state: State) -> jax.Array:
    """bool [N, P]: whether some brick sits on ``(brick, position)``."""
    size = state.parent.shape[0]
    hit = (state.parent[:, None, None] == jnp.arange(size)[None, :, None]) & (
        state.position[:, None, None] == jnp.arange(NUM_POSITIONS)[None, None, :]
    )
    return hit.any(axis=0)


def has_children(state: State) -> jax.Array:
    """bool [N]: whether any brick is attached on top of each brick."""
    size = state.parent.shape[0]
    return (state.parent[:, None] == jnp.arange(size)[None, :]).any(axis=0)


def is_complete(state: State, params: EnvParams) -> jax.Array:
    """bool []: every brick of the target is connected (to its goal, the only way)."""
    size = state.parent.shape[0]
    return (state.connected | ~movable_bricks(params, size)).all()


def is_disassembled(state: State) -> jax.Array:
    """bool []: no brick is connected."""
    return ~state.connected.any()


def can_place(
    state: State, params: EnvParams, brick: jax.Array, target: jax.Array, position: jax.Array,
    rules: str,
) -> jax.Array:  # fmt: skip
    """bool []: placing ``brick`` on ``target`` at ``position`` succeeds.

    It must make exactly the target structure's connection of a loose brick;
    under ``physical`` rules the target must already be in the structure.
    Indices must be in range (the environments clip them first).
    """
    size = state.parent.shape[0]
    ok = (
        movable_bricks(params, size)[brick]
        & ~state.connected[brick]
        & (brick != target)
        & (params.goal_parent[brick] == target)
        & (params.goal_position[brick] == position)
    )
    if rules == "physical":
        ok &= in_structure(state, params)[target]
    return ok


def place(state: State, brick: jax.Array, target: jax.Array, position: jax.Array) -> State:
    """The state with ``brick`` attached to ``target`` at ``position``."""
    return dataclasses.replace(
        state,
        parent=state.parent.at[brick].set(target),
        position=state.position.at[brick].set(position),
    )


def can_remove(state: State, params: EnvParams, brick: jax.Array) -> jax.Array:
    """bool []: ``brick`` is connected and nothing is attached on top of it."""
    size = state.parent.shape[0]
    return (
        movable_bricks(params, size)[brick] & state.connected[brick] & ~has_children(state)[brick]
    )


def remove(state: State, brick: jax.Array) -> State:
    """The state with ``brick`` detached."""
    return dataclasses.replace(
        state,
        parent=state.parent.at[brick].set(-1),
        position=state.position.at[brick].set(-1),
    )


def placement_mask(state: State, params: EnvParams, rules: str) -> jax.Array:
    """bool [N, N, P]: every placement that is physically possible in ``state``.

    A loose brick, another brick as target, a free slot; under ``physical``
    rules also a target in the structure and no overlap with a brick already in
    the new brick's layer. Present bricks sit at their goal geometry, because
    the only placement that succeeds is the goal's.
    """
    size = state.parent.shape[0]
    brick_ok = movable_bricks(params, size) & ~state.connected
    target_ok = real_bricks(params, size)
    slot_ok = ~occupied_slots(state)
    if rules == "physical":
        present = in_structure(state, params)
        target_ok = present
        new_layer = params.goal_layer + 1  # [N] by target
        new_x = params.goal_x[:, None] + jnp.arange(NUM_POSITIONS)[None, :] - STUD_OFFSET
        clash = (
            present[None, None, :]
            & (params.goal_layer[None, None, :] == new_layer[:, None, None])
            & (jnp.abs(params.goal_x[None, None, :] - new_x[:, :, None]) < BRICK_WIDTH)
        )  # [target, position, other brick]
        slot_ok &= ~clash.any(axis=-1)
    not_self = ~jnp.eye(size, dtype=bool)
    return (
        brick_ok[:, None, None]
        & target_ok[None, :, None]
        & not_self[:, :, None]
        & slot_ok[None, :, :]
    )


def removal_mask(state: State, params: EnvParams) -> jax.Array:
    """bool [N, N, P]: removable bricks, each at its own ``(parent, position)``.

    Only the brick matters to a removal; marking its current connection makes
    the joint mask of disassembly exactly the set of augmented actions."""
    size = state.parent.shape[0]
    removable = movable_bricks(params, size) & state.connected & ~has_children(state)
    return (
        removable[:, None, None]
        & (state.parent[:, None, None] == jnp.arange(size)[None, :, None])
        & (state.position[:, None, None] == jnp.arange(NUM_POSITIONS)[None, None, :])
    )


def brick_rows(allowed: jax.Array) -> jax.Array:
    """bool [N, N, P]: a per-brick mask widened to every target and position."""
    size = allowed.shape[0]
    return jnp.broadcast_to(allowed[:, None, None], (size, size, NUM_POSITIONS))


def step_reward(effective: jax.Array, completes: jax.Array, params: EnvParams) -> jax.Array:
    """float32 []: a step's reward: per effective step, or all of it on completion."""
    full = params.reward * (params.n_bricks - 1).astype(jnp.float32)
    per_step = jnp.where(effective, params.reward, 0.0)
    return jnp.where(params.completion_reward, jnp.where(completes, full, 0.0), per_step).astype(
        jnp.float32
    )


def never_empty(mask: jax.Array) -> jax.Array:
    """The mask, or all True where it allows nothing (terminal states)."""
    return jnp.where(mask.any(), mask, True)


def features(state: State) -> jax.Array:
    """float32 [3N]: per brick ``[is_connected, connected_to, position]``, as in the reference."""
    return (
        jnp.stack([state.connected.astype(jnp.int32), state.parent, state.position], axis=1)
        .reshape(-1)
        .astype(jnp.float32)
    )


def state_from_features(feats: jax.Array) -> State:
    """The state an observation's features describe (its step count is unknown: 0)."""
    table = feats.reshape(-1, 3).astype(jnp.int32)
    return State(parent=table[:, 1], position=table[:, 2], step_count=jnp.int32(0))
