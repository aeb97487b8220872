"""The rules of the brick world as pure functions of a state.

Assembly, disassembly, the reversal of trajectories and the Gymnasium face all
call these, so each rule exists once. Nothing here reads the goal except
:func:`can_place` (which is the task's success test) and :func:`is_complete`:
masks are functions of the state alone.

Each function is written once for two kinds of arrays: the functional core
calls them with JAX arrays (traced under ``jit`` and ``vmap``), the Gymnasium
face with numpy arrays of one unbatched episode on the host, where a jitted
call would cost more than the rule itself. The kind is read off the arrays
(:func:`array_namespace`); positions become studs in :mod:`reverse_rl.geometry`.

What differs between rule sets is a field of :class:`RuleSet` (defined in
:mod:`reverse_rl.rulesets`, re-exported here): ``REFERENCE`` is the published
environment, ``PHYSICAL`` the same world with supports, solid bricks and a
recorded terminal state.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp
import numpy as np

from reverse_rl.env.types import NUM_POSITIONS, Array, EnvParams, State
from reverse_rl.geometry import overlap, stud_x
from reverse_rl.rulesets import PHYSICAL, REFERENCE, RULE_SETS, RuleSet, rule_set

__all__ = [
    "MASKS", "PHYSICAL", "REFERENCE", "RULE_SETS", "RuleSet", "array_namespace", "brick_rows",
    "can_place", "can_remove", "carries", "features", "has_children", "in_structure", "is_complete",
    "is_disassembled", "movable", "movable_bricks", "never_empty", "occupied_slots", "place",
    "placement_mask", "real_bricks", "removal_mask", "remove", "rule_set",
    "state_from_features", "step_reward",
]  # fmt: skip

MASKS = ("none", "brick", "feasible")


def array_namespace(array: Any) -> Any:
    """The array module of ``array``: numpy for numpy arrays (the face's host
    path), ``jax.numpy`` for everything else (JAX arrays and tracers)."""
    return np if isinstance(array, np.ndarray) else jnp


def _set(array: Any, index: Any, value: Any) -> Any:
    """``array`` with ``array[index] = value``, without changing ``array``."""
    if isinstance(array, np.ndarray):
        out = array.copy()
        out[index] = value
        return out
    return array.at[index].set(value)


def real_bricks(params: EnvParams, size: int) -> Array:
    """bool [N]: bricks of the structure, as opposed to padding."""
    return array_namespace(params.goal_parent).arange(size) < params.n_bricks


def movable(bricks: Array, params: EnvParams) -> Array:
    """bool [...]: whether each of ``bricks`` (an id or an array of ids) can be placed
    or removed: every real brick but the base."""
    return (bricks >= 1) & (bricks < params.n_bricks)


def movable_bricks(params: EnvParams, size: int) -> Array:
    """bool [N]: :func:`movable` for every brick."""
    return movable(array_namespace(params.goal_parent).arange(size), params)


def in_structure(state: State, params: EnvParams) -> Array:
    """bool [N]: the base and every connected brick."""
    size = state.parent.shape[0]
    ids = array_namespace(state.parent).arange(size)
    return ((ids == 0) | state.connected) & real_bricks(params, size)


def occupied_slots(state: State) -> Array:
    """bool [N, P]: whether some brick sits on ``(brick, position)``."""
    xp = array_namespace(state.parent)
    size = state.parent.shape[0]
    hit = (state.parent[:, None, None] == xp.arange(size)[None, :, None]) & (
        state.position[:, None, None] == xp.arange(NUM_POSITIONS)[None, None, :]
    )
    return hit.any(axis=0)


def carries(state: State, bricks: Array) -> Array:
    """bool [...]: whether any brick is attached on top of each of ``bricks`` (an id
    or an array of ids)."""
    xp = array_namespace(state.parent)
    return (state.parent == xp.asarray(bricks)[..., None]).any(axis=-1)


def has_children(state: State) -> Array:
    """bool [N]: :func:`carries` for every brick."""
    return carries(state, array_namespace(state.parent).arange(state.parent.shape[0]))


def is_complete(state: State, params: EnvParams) -> Array:
    """bool []: every brick of the target is connected (to its goal, the only way)."""
    size = state.parent.shape[0]
    return (state.connected | ~movable_bricks(params, size)).all()


def is_disassembled(state: State) -> Array:
    """bool []: no brick is connected."""
    return ~state.connected.any()


def can_place(
    state: State, params: EnvParams, brick: Array, target: Array, position: Array, rules: RuleSet
) -> Array:
    """bool []: placing ``brick`` on ``target`` at ``position`` succeeds.

    It must make exactly the target structure's connection of a loose brick;
    with ``rules.placement_needs_support`` the target must already be in the
    structure. Indices must be in range (the environments clip them first);
    arrays of indices give the answer for each, broadcast.
    """
    ok = (
        movable(brick, params)
        & ~state.connected[brick]
        & (brick != target)
        & (params.goal_parent[brick] == target)
        & (params.goal_position[brick] == position)
    )
    if rules.placement_needs_support:
        ok &= in_structure(state, params)[target]
    return ok


def place(state: State, brick: Array, target: Array, position: Array) -> State:
    """The state with ``brick`` attached to ``target`` at ``position``."""
    return dataclasses.replace(
        state,
        parent=_set(state.parent, brick, target),
        position=_set(state.position, brick, position),
    )


def can_remove(state: State, params: EnvParams, brick: Array) -> Array:
    """bool []: ``brick`` is connected and nothing is attached on top of it (for each
    brick, given an array of them)."""
    return movable(brick, params) & state.connected[brick] & ~carries(state, brick)


def remove(state: State, brick: Array) -> State:
    """The state with ``brick`` detached."""
    return dataclasses.replace(
        state, parent=_set(state.parent, brick, -1), position=_set(state.position, brick, -1)
    )


def placement_mask(state: State, params: EnvParams, rules: RuleSet) -> Array:
    """bool [N, N, P]: every placement that is physically possible in ``state``.

    A loose brick, another brick as target, a free slot; with
    ``rules.placement_needs_support`` also a target in the structure, and with
    ``rules.forbid_overlaps`` no overlap with a brick already in the new
    brick's layer. Present bricks sit at their goal geometry, because the only
    placement that succeeds is the goal's.
    """
    xp = array_namespace(state.parent)
    size = state.parent.shape[0]
    brick_ok = movable_bricks(params, size) & ~state.connected
    target_ok = real_bricks(params, size)
    slot_ok = ~occupied_slots(state)
    present = in_structure(state, params)
    if rules.placement_needs_support:
        target_ok = present
    if rules.forbid_overlaps:
        new_layer = params.goal_layer + 1  # [N] by target
        new_x = stud_x(params.goal_x[:, None], xp.arange(NUM_POSITIONS)[None, :])
        # [target, position, other brick]
        clash = present[None, None, :] & overlap(
            new_layer[:, None, None], new_x[:, :, None],
            params.goal_layer[None, None, :], params.goal_x[None, None, :],
        )  # fmt: skip
        slot_ok &= ~clash.any(axis=-1)
    not_self = ~xp.eye(size, dtype=bool)
    return (
        brick_ok[:, None, None]
        & target_ok[None, :, None]
        & not_self[:, :, None]
        & slot_ok[None, :, :]
    )


def removal_mask(state: State, params: EnvParams) -> Array:
    """bool [N, N, P]: removable bricks, each at its own ``(parent, position)``.

    Only the brick matters to a removal; marking its current connection makes
    the joint mask of disassembly exactly the set of augmented actions."""
    xp = array_namespace(state.parent)
    size = state.parent.shape[0]
    removable = movable_bricks(params, size) & state.connected & ~has_children(state)
    return (
        removable[:, None, None]
        & (state.parent[:, None, None] == xp.arange(size)[None, :, None])
        & (state.position[:, None, None] == xp.arange(NUM_POSITIONS)[None, None, :])
    )


def brick_rows(allowed: Array) -> Array:
    """bool [N, N, P]: a per-brick mask widened to every target and position."""
    size = allowed.shape[0]
    return array_namespace(allowed).broadcast_to(
        allowed[:, None, None], (size, size, NUM_POSITIONS)
    )


def step_reward(effective: Array, completes: Array, params: EnvParams) -> Array:
    """float32 []: a step's reward: per effective step, or all of it on completion.

    Zero for a step without effect, in either mode."""
    xp = array_namespace(params.goal_parent)
    full = params.reward * (params.n_bricks - 1).astype(xp.float32)
    per_step = xp.where(effective, params.reward, 0.0)
    return xp.where(params.completion_reward, xp.where(completes, full, 0.0), per_step).astype(
        xp.float32
    )


def never_empty(mask: Array) -> Array:
    """The mask, or all True where it allows nothing (terminal states)."""
    return array_namespace(mask).where(mask.any(), mask, True)


def features(state: State) -> Array:
    """float32 [3N]: per brick ``[is_connected, connected_to, position]``, as in the reference."""
    xp = array_namespace(state.parent)
    return (
        xp.stack([state.connected.astype(xp.int32), state.parent, state.position], axis=1)
        .reshape(-1)
        .astype(xp.float32)
    )


def state_from_features(feats: Array) -> State:
    """The state an observation's features describe (its step count is unknown: 0)."""
    table = feats.reshape(-1, 3).astype(jnp.int32)
    return State(parent=table[:, 1], position=table[:, 2], step_count=jnp.int32(0))
