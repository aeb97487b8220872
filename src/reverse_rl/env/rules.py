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

The non-reversible effects (``EnvParams.slip`` and ``drag``) are rules of their own,
built on these: :mod:`reverse_rl.env.effects`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from reverse_rl.env.types import NUM_POSITIONS, Array, EnvParams, State
from reverse_rl.geometry import overlap, stud_x
from reverse_rl.rulesets import PHYSICAL, REFERENCE, RULE_SETS, RuleSet, rule_set

__all__ = [
    "GOAL_FEATURES", "MASKS", "PHYSICAL", "REFERENCE", "RULE_SETS", "RuleSet",
    "array_namespace",
    "at_goal", "brick_rows", "brick_x", "can_place", "can_remove", "carried", "carries",
    "features", "goal_features", "has_children", "in_structure", "is_complete",
    "is_disassembled", "is_repair", "movable", "movable_bricks", "never_empty",
    "occupied_slots", "place", "placement_mask", "real_bricks", "removal_mask", "remove",
    "remove_all", "repair_action", "repeat",
    "resting", "rule_set", "slot_free", "state_from_features", "step_reward", "when"
]  # fmt: skip

MASKS = ("none", "brick", "feasible")

KEY_SHAPE = (2,)
"""Shape of ``State.key``: the data of one of JAX's default (threefry) keys."""


def array_namespace(array: Any) -> Any:
    """The array module of ``array``: numpy for numpy arrays (the face's host
    path), ``jax.numpy`` for everything else (JAX arrays and tracers)."""
    return np if isinstance(array, np.ndarray) else jnp


def repeat(times: int, body: Any, init: Any) -> Any:
    """``body`` applied ``times`` times to ``init``: a Python loop on the host, a
    ``lax.fori_loop`` in the core (one small loop in the program, not ``times``
    copies of its body)."""
    if isinstance(init, np.ndarray):
        for _ in range(times):
            init = body(init)
        return init
    return jax.lax.fori_loop(0, times, lambda _, value: body(value), init)


def when(condition: Any, then: Any, otherwise: Any) -> Any:
    """``then()`` where ``condition`` (a bool []) holds, else ``otherwise()``: a Python
    branch on the host, ``lax.cond`` in the core, which stays a branch (computing one
    side only) under ``vmap`` as long as ``condition`` is not batched, as with
    parameters shared by every environment."""
    if isinstance(condition, (bool, np.bool_, np.ndarray)):
        return then() if bool(condition) else otherwise()
    return jax.lax.cond(condition, then, otherwise)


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


def at_goal(state: State, params: EnvParams) -> Array:
    """bool [N]: each brick is connected exactly as in the target (never the base or
    padding). Without slips every connected brick is."""
    return (
        state.connected
        & (state.parent == params.goal_parent)
        & (state.position == params.goal_position)
    )


def is_complete(state: State, params: EnvParams) -> Array:
    """bool []: every brick of the target is connected at its goal connection."""
    size = state.parent.shape[0]
    return (at_goal(state, params) | ~movable_bricks(params, size)).all()


def is_disassembled(state: State) -> Array:
    """bool []: no brick is connected."""
    return ~state.connected.any()


# -- where bricks are ------------------------------------------------------------------------


def brick_x(state: State, params: EnvParams) -> Array:
    """int32 [N]: left edge, in studs, of each brick as it sits: its goal's, shifted by
    how far it and every brick below it on its chain of parents slipped.

    A brick is only ever attached to its goal parent (placements and slips keep
    the target), so its layer is its goal's and only positions can differ.
    Without slips this is ``params.goal_x``. Meaningful for bricks in the
    structure; under ``reference`` rules a brick on a loose brick gets its
    goal's edge shifted likewise.
    """
    xp = array_namespace(state.parent)
    size = state.parent.shape[0]

    def slipped() -> Array:
        error = xp.where(state.connected, state.position - params.goal_position, 0)
        below = xp.maximum(state.parent, 0)  # the base (and loose bricks) add nothing
        # A chain of parents holds at most N - 1 bricks above the base: N - 2 passes
        # carry every error to the top.
        shift = repeat(
            max(size - 2, 0),
            lambda shift: error + xp.where(state.connected, shift[below], 0),
            error.astype(xp.int32),
        )
        return (params.goal_x + shift).astype(xp.int32)

    # Only slips move a brick off its goal's geometry.
    return when(params.slip > 0, slipped, lambda: params.goal_x.astype(xp.int32))


def resting(state: State, params: EnvParams, rules: RuleSet) -> Array:
    """bool [N, N]: ``[i, j]`` when brick ``i`` rests on brick ``j``.

    With ``rules.held_by_studs``: both are in the structure and ``i`` covers
    studs of ``j`` from the layer above. Otherwise: ``j`` is ``i``'s parent.
    A child always covers studs of its parent (positions shift by at most 3 of
    its 4 studs), so the first relation contains the second.
    """
    xp = array_namespace(state.parent)
    size = state.parent.shape[0]
    if not rules.held_by_studs:
        return state.parent[:, None] == xp.arange(size)[None, :]
    present = in_structure(state, params)
    x = brick_x(state, params)
    layer = params.goal_layer
    return (
        present[:, None]
        & present[None, :]
        & overlap(layer[:, None], x[:, None], layer[None, :] + 1, x[None, :])
    )


def carried(state: State, params: EnvParams, rules: RuleSet) -> Array:
    """bool [N]: some brick rests on each brick (:func:`resting`)."""
    if not rules.held_by_studs:
        return has_children(state)
    return resting(state, params, rules).any(axis=0)


def _in_the_way(state: State, params: EnvParams, layer: Array, x: Array, rules: RuleSet) -> Array:
    """bool [...]: whether a brick at ``(layer, x)`` (arrays, broadcast) would share
    studs with a brick in the structure in its own layer (``rules.forbid_overlaps``)
    or would have to slide in under one in the layer above (``rules.held_by_studs``)."""
    bx = brick_x(state, params)
    layer, x = layer[..., None], x[..., None]
    blocked: Any = False
    if rules.forbid_overlaps:
        blocked = overlap(layer, x, params.goal_layer, bx)
    if rules.held_by_studs:
        blocked = blocked | overlap(layer + 1, x, params.goal_layer, bx)
    return (blocked & in_structure(state, params)).any(axis=-1)


def slot_free(
    state: State, params: EnvParams, target: Array, position: Array, rules: RuleSet
) -> Array:
    """bool [...]: a brick could go onto ``target`` at ``position`` (arrays of indices,
    broadcast; ``position`` out of 0..P-1 is never free).

    No brick sits on that slot and the target is a brick of the structure; with
    ``rules.placement_needs_support`` the target is in the structure, and the
    new brick's footprint must not be in the way of any brick
    (:func:`_in_the_way`). The one test of a slot, for placements, slips and
    the feasible mask alike.
    """
    xp = array_namespace(state.parent)
    size = state.parent.shape[0]
    in_range = (position >= 0) & (position < NUM_POSITIONS)
    target = xp.asarray(target)
    position = xp.clip(position, 0, NUM_POSITIONS - 1)
    on_slot = (state.parent == target[..., None]) & (state.position == position[..., None])
    taken = on_slot.any(axis=-1)
    ok = in_range & ~taken
    if rules.placement_needs_support:
        ok = ok & in_structure(state, params)[target]
    else:
        ok = ok & real_bricks(params, size)[target]
    if rules.forbid_overlaps or rules.held_by_studs:
        new_x = stud_x(brick_x(state, params)[target], position)
        ok = ok & ~_in_the_way(state, params, params.goal_layer[target] + 1, new_x, rules)
    return ok


def repair_action(brick: Array) -> Array:
    """int32 [..., 3]: the assembly's repair ``(b, b, 0)`` of ``brick``: take it off again.
    A brick is never its own target, so no placement reads so."""
    xp = array_namespace(brick)
    return xp.stack([brick, brick, xp.zeros_like(brick)], axis=-1).astype(xp.int32)


def is_repair(brick: Array, target: Array, position: Array) -> Array:
    """bool [...]: the assembly action ``(brick, target, position)`` is a repair
    (:func:`repair_action`)."""
    return (brick == target) & (position == 0)


def can_place(
    state: State, params: EnvParams, brick: Array, target: Array, position: Array, rules: RuleSet
) -> Array:
    """bool []: placing ``brick`` on ``target`` at ``position`` succeeds (before any slip).

    It must make exactly the target structure's connection of a loose brick,
    into a free slot (:func:`slot_free`: with ``rules.placement_needs_support``
    the target must already be in the structure, and under ``physical`` rules
    nothing may be in the way of the brick). Indices must be in range (the
    environments clip them first); arrays of indices give the answer for each,
    broadcast.
    """
    return (
        movable(brick, params)
        & ~state.connected[brick]
        & (brick != target)
        & (params.goal_parent[brick] == target)
        & (params.goal_position[brick] == position)
        & slot_free(state, params, target, position, rules)
    )


def place(state: State, brick: Array, target: Array, position: Array) -> State:
    """The state with ``brick`` attached to ``target`` at ``position``."""
    return dataclasses.replace(
        state,
        parent=_set(state.parent, brick, target),
        position=_set(state.position, brick, position),
    )


def can_remove(state: State, params: EnvParams, brick: Array, rules: RuleSet = REFERENCE) -> Array:
    """bool []: ``brick`` is connected and nothing rests on it (:func:`carried`: its
    children, or under ``rules.held_by_studs`` any brick over its footprint); for
    each brick, given an array of them."""
    if not rules.held_by_studs:
        return movable(brick, params) & state.connected[brick] & ~carries(state, brick)
    return movable(brick, params) & state.connected[brick] & ~carried(state, params, rules)[brick]


def remove(state: State, brick: Array) -> State:
    """The state with ``brick`` detached."""
    return dataclasses.replace(
        state, parent=_set(state.parent, brick, -1), position=_set(state.position, brick, -1)
    )


def remove_all(state: State, bricks: Array) -> State:
    """The state with every brick of ``bricks`` (bool [N]) detached."""
    xp = array_namespace(state.parent)
    return dataclasses.replace(
        state,
        parent=xp.where(bricks, -1, state.parent).astype(state.parent.dtype),
        position=xp.where(bricks, -1, state.position).astype(state.position.dtype),
    )


def placement_mask(state: State, params: EnvParams, rules: RuleSet) -> Array:
    """bool [N, N, P]: every placement that is physically possible in ``state``, and
    in a world with slips the repair of every brick that can come off.

    A loose brick, another brick as target, a free slot; with
    ``rules.placement_needs_support`` also a target in the structure, with
    ``rules.forbid_overlaps`` no overlap with a brick already in the new
    brick's layer, and with ``rules.held_by_studs`` no brick above the new
    brick's footprint (:func:`slot_free` is the same test for one slot).
    Present bricks sit where they are (:func:`brick_x`): at their goal's
    geometry unless they or a brick below them slipped. With ``params.slip >
    0``, ``(b, b, 0)`` is allowed for every ``b`` that
    :func:`~reverse_rl.env.effects.can_repair` allows.
    """
    xp = array_namespace(state.parent)
    size = state.parent.shape[0]
    brick_ok = movable_bricks(params, size) & ~state.connected
    target_ok = real_bricks(params, size)
    slot_ok = ~occupied_slots(state)
    present = in_structure(state, params)
    if rules.placement_needs_support:
        target_ok = present
    if rules.forbid_overlaps or rules.held_by_studs:
        new_layer = params.goal_layer + 1  # [N] by target
        new_x = stud_x(brick_x(state, params)[:, None], xp.arange(NUM_POSITIONS)[None, :])
        slot_ok &= ~_in_the_way(state, params, new_layer[:, None], new_x, rules)
    not_self = ~xp.eye(size, dtype=bool)
    mask = (
        brick_ok[:, None, None]
        & target_ok[None, :, None]
        & not_self[:, :, None]
        & slot_ok[None, :, :]
    )

    def with_repairs() -> Array:
        repairable = can_remove(state, params, xp.arange(size), rules)
        first = xp.arange(NUM_POSITIONS) == 0
        return mask | (repairable[:, None, None] & ~not_self[:, :, None] & first[None, None, :])

    return when(params.slip > 0, with_repairs, lambda: mask)


def removal_mask(state: State, params: EnvParams, rules: RuleSet = REFERENCE) -> Array:
    """bool [N, N, P]: removable bricks, each at its own ``(parent, position)``.

    Removable: connected with nothing resting on it (:func:`can_remove`), or,
    in a world with drag, with bricks resting on it
    (:func:`~reverse_rl.env.effects.can_drag`). Only
    the brick matters to a removal; marking its current connection makes the
    joint mask of disassembly exactly the set of augmented actions."""
    xp = array_namespace(state.parent)
    size = state.parent.shape[0]
    ids = xp.arange(size)
    removable = movable_bricks(params, size) & state.connected
    removable &= ~carried(state, params, rules) | (params.drag > 0)
    return (
        removable[:, None, None]
        & (state.parent[:, None, None] == ids[None, :, None])
        & (state.position[:, None, None] == xp.arange(NUM_POSITIONS)[None, None, :])
    )


def brick_rows(allowed: Array) -> Array:
    """bool [N, N, P]: a per-brick mask widened to every target and position."""
    size = allowed.shape[0]
    return array_namespace(allowed).broadcast_to(
        allowed[:, None, None], (size, size, NUM_POSITIONS)
    )


def step_reward(
    effective: Array, completes: Array, params: EnvParams, gain: Array | None = None
) -> Array:
    """float32 []: a step's reward: per effective step, or all of it on completion.

    ``gain`` (int32 []) counts the goal connections the step made, net: 1 for a
    correct placement or a removal (the default), the number of bricks a dragged
    removal took off, 0 for a slipped placement or the repair of a wrongly placed
    brick, -1 for taking a correctly placed brick off again; a normalized return
    stays at most 1. Zero for a step without effect, in either mode."""
    xp = array_namespace(params.goal_parent)
    full = params.reward * (params.n_bricks - 1).astype(xp.float32)
    if gain is None:
        per_step = xp.where(effective, params.reward, 0.0)
    else:
        per_step = xp.where(effective, params.reward * xp.asarray(gain).astype(xp.float32), 0.0)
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


GOAL_FEATURES = 6
"""Numbers per brick of the goal-conditioned observation (:func:`goal_features`)."""


def goal_features(state: State, params: EnvParams) -> Array:
    """float32 [6N]: per brick ``[is_connected, connected_to, position, goal_parent,
    goal_position, is_real]``: the reference's three numbers, the brick's connection in
    the target (-1 for the base and padding) and 1 for a brick of the structure, 0 for
    padding. The goal is read only into the observation, never into a mask."""
    xp = array_namespace(state.parent)
    size = state.parent.shape[0]
    table = xp.stack(
        [
            state.connected.astype(xp.int32),
            state.parent,
            state.position,
            params.goal_parent,
            params.goal_position,
            real_bricks(params, size).astype(xp.int32),
        ],
        axis=1,
    )
    return table.reshape(-1).astype(xp.float32)


def state_from_features(feats: Array, key: Array | None = None) -> State:
    """The state an observation's features describe (its step count is unknown: 0;
    its ``key`` is ``key``, or zeros)."""
    table = feats.reshape(-1, 3).astype(jnp.int32)
    if key is None:
        key = jnp.zeros(KEY_SHAPE, dtype=jnp.uint32)
    return State(parent=table[:, 1], position=table[:, 2], step_count=jnp.int32(0), key=key)
