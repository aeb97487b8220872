"""The gripper world's shaping potentials: minus the work left, leg by leg.

A task is a sequence of legs: reach a brick, carry it where it goes, once per brick. Each
of the two terms counts its own legs, every leg not yet begun as ``bound`` (the longest a
leg can be in the workspace) and the leg under way as its distance, at most ``bound``:

    Phi_term = -(bound * legs left) + (bound - min(distance, bound)) if a leg is under way

so finishing a leg never lowers ``Phi`` (a grasp ends a reach, a release where the brick
belongs ends a carry), dropping a brick elsewhere lowers it by what the carry had gained,
and the finished task has ``Phi = 0``: the shaping of a whole episode sums to
``-Phi(start)`` whatever happened in between, and never pays for stopping short. The
first potentials of this world (a distance while empty, another while holding) jumped at
every grasp and release, so taking a brick cost more shaping than the task paid for it.
"""

from __future__ import annotations

import jax.numpy as jnp

from reverse_rl.env.types import Array
from reverse_rl.gripper import physics
from reverse_rl.gripper import types as T
from reverse_rl.gripper.types import GripperParams, GripperState


def leg_bound(params: GripperParams) -> Array:
    """float32 []: the workspace's width plus its height, at least any leg's length."""
    return (params.x_hi - params.x_lo) + (params.z_hi - 1.0)


def ladder(legs_left: Array, under_way: Array, distance: Array, bound: Array) -> Array:
    """float32 []: ``-bound * legs_left``, plus ``bound - min(distance, bound)`` while a
    leg (one of ``legs_left``) is under way."""
    done = bound - jnp.minimum(distance, bound)
    return -bound * legs_left.astype(jnp.float32) + jnp.where(under_way, done, 0.0)


def nearest(distance: Array) -> Array:
    """float32 []: the least of the ``[N]`` distances (``inf`` where none is finite)."""
    return physics.min_of(physics.unroll(distance))


def grasp_distance(state: GripperState, candidate: Array) -> Array:
    """float32 []: from the tip to the nearest grasp point of a ``candidate`` brick with a
    free top (``inf`` when there is none)."""
    ready = candidate & physics.free_tops(state) & (jnp.arange(state.x.shape[0]) > 0)
    gx, gz = state.gripper[0], state.gripper[1]
    return nearest(jnp.where(ready, jnp.hypot(state.x + physics.HALF - gx, state.z + 1.0 - gz),
                             jnp.inf))  # fmt: skip


def to_tray(state: GripperState, params: GripperParams) -> Array:
    """float32 []: from the tip to the middle of the tray zone, along x. Its edge would do
    for the rule, but a distance that ends at the edge leaves no pull to cross it, and
    policies learned to stop just short."""
    return jnp.abs((params.tray_x0 + params.x_hi) / 2 - state.gripper[0])


def held_position(state: GripperState) -> tuple[Array, Array]:
    """``(x, z)`` of a brick held by the gripper as it is now."""
    return state.gripper[0] - physics.HALF, state.gripper[1] - 1.0


def combine(reach: Array, carry: Array, params: GripperParams) -> Array:
    """float32 []: the weighted sum of the two terms, over ``SCALE``."""
    total = params.reach_shaping * reach + params.carry_shaping * carry
    return (total / T.SCALE).astype(jnp.float32)


def disassembly(state: GripperState, params: GripperParams) -> Array:
    """float32 []: ``Phi`` of taking apart. Reach: to the nearest solid brick with a free
    top. Carry: the held brick's bottom up to the highest solid top, plus the tip across
    to the middle of the tray zone (:func:`to_tray`)."""
    bound = leg_bound(params)
    holding = state.held >= 0
    left = params.n_bricks - 1 - physics.in_tray(state)
    to_grasp = left - holding.astype(jnp.int32)
    solid = physics.solid(state.status)
    reach = ladder(to_grasp, ~holding & (to_grasp > 0), grasp_distance(state, solid), bound)
    tops = physics.max_of(physics.unroll(jnp.where(solid, state.z + 1.0, 0.0)))
    bz = held_position(state)[1]
    lift = jnp.maximum(tops - bz, 0.0) + to_tray(state, params)
    return combine(reach, ladder(left, holding, lift, bound), params)


def at_goal(state: GripperState, params: GripperParams) -> Array:
    """bool [N]: placed bricks that fill a goal slot."""
    hit = jnp.zeros(state.x.shape, dtype=bool)
    for j in range(params.goal_x.shape[0]):
        same = physics.same_level(state.x, params.goal_x[j])
        hit |= params.goal_valid[j] & same & physics.same_level(state.z, params.goal_z[j])
    return hit & (state.status == T.PLACED)


def assembly(state: GripperState, params: GripperParams) -> Array:
    """float32 []: ``Phi`` of building. Reach: to the middle of the tray zone while the tray
    holds a brick, or to the nearest stray brick (loose, or placed off the goal) with a free top.
    Carry: from the held brick to the nearest open goal slot that a brick can rest in now
    (any open one when none can)."""
    bound = leg_bound(params)
    holding = state.held >= 0
    filled = physics.filled_slots(state, params)
    left = physics.fold(jnp.add, physics.unroll((params.goal_valid & ~filled).astype(jnp.int32)))
    to_fetch = left - holding.astype(jnp.int32)
    tray = jnp.where(physics.in_tray(state) > 0, to_tray(state, params), jnp.inf)
    stray = physics.solid(state.status) & ~at_goal(state, params)
    fetch = jnp.minimum(tray, grasp_distance(state, stray))
    reach = ladder(to_fetch, ~holding & (to_fetch > 0), fetch, bound)
    bricks = physics.bricks_of(state)
    open_slot = params.goal_valid & ~filled
    ready = jnp.stack([
        physics.supported(bricks, params.goal_x[j], params.goal_z[j])
        for j in range(params.goal_x.shape[0])
    ]) & open_slot  # fmt: skip
    target = jnp.where(jnp.any(ready), ready, open_slot)
    bx, bz = held_position(state)
    gap = jnp.where(target, jnp.hypot(params.goal_x - bx, params.goal_z - bz), jnp.inf)
    return combine(reach, ladder(left, holding, nearest(gap), bound), params)
