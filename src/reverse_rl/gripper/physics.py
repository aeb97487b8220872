"""The gripper world's rules as pure functions of one (unbatched) state.

Boxes are axis-aligned: a brick at ``(x, z)`` is ``[x, x + 4] x [z, z + 1]``; the
gripper's body is ``[gx - 0.5, gx + 0.5] x [gz, gz + 1]`` and a held brick hangs
below the tip, ``[gx - 2, gx + 2] x [gz - 1, gz]``. Only ``PLACED`` and ``LOOSE``
bricks are *solid* (obstacles, supports); a held brick moves with the gripper and a
tray brick is no box at all.

Two boxes overlap when their open intervals overlap on both axes, so touching boxes
do not; :data:`EPS` absorbs the float error of a move cut at a contact. Every
function is branch-free (both outcomes computed, one selected with ``where``) and
works on ``[N]`` vectors, so a batch of environments vectorises into a few fused
loops.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from reverse_rl.env.types import Array
from reverse_rl.gripper.types import (
    BRICK_WIDTH,
    HELD,
    LOOSE,
    PLACED,
    TRAY,
    GripperParams,
    GripperState,
)

EPS = 1e-5
"""Slack of every contact test: boxes closer than this to overlapping touch."""
BODY_HALF_WIDTH = 0.5
"""Half the width of the gripper's body, whose bottom is the tip."""
BODY_HEIGHT = 1.0
"""Height of the gripper's body above the tip."""
HALF = BRICK_WIDTH / 2
"""A brick's grasp point is its top centre: ``HALF`` studs right of its left edge."""


# -- boxes -----------------------------------------------------------------------------------


def solid(status: Array) -> Array:
    """bool: bricks that are boxes others collide with and rest on."""
    return (status == PLACED) | (status == LOOSE)


def spans_overlap(lo: Array, hi: Array, other_lo: Array, other_hi: Array) -> Array:
    """Whether the open intervals ``(lo, hi)`` and ``(other_lo, other_hi)`` share more
    than :data:`EPS`. Elementwise."""
    return (lo < other_hi - EPS) & (other_lo < hi - EPS)


def x_overlap(x: Array, other_x: Array) -> Array:
    """Whether two bricks with left edges ``x`` and ``other_x`` share studs (more than 0)."""
    return jnp.abs(x - other_x) < BRICK_WIDTH - EPS


def box_hits(x0: Array, x1: Array, z0: Array, z1: Array, state: GripperState) -> Array:
    """bool [N]: the solid bricks that the box ``[x0, x1] x [z0, z1]`` overlaps."""
    x, z = state.x, state.z
    return (
        solid(state.status)
        & spans_overlap(x0, x1, x, x + BRICK_WIDTH)
        & spans_overlap(z0, z1, z, z + 1.0)
    )


def body_box(tip: Array) -> tuple[Array, Array, Array, Array]:
    """``(x0, x1, z0, z1)`` of the gripper's body with its tip at ``tip``."""
    return (tip[0] - BODY_HALF_WIDTH, tip[0] + BODY_HALF_WIDTH, tip[1], tip[1] + BODY_HEIGHT)


def held_box(tip: Array) -> tuple[Array, Array, Array, Array]:
    """``(x0, x1, z0, z1)`` of a brick held with the tip at ``tip``."""
    return (tip[0] - HALF, tip[0] + HALF, tip[1] - 1.0, tip[1])


def first(candidates: Array) -> Array:
    """bool [N]: one-hot of the lowest index where ``candidates`` holds (all False when
    it holds nowhere), without a gather."""
    ids = jnp.arange(candidates.shape[-1])
    return ids == jnp.min(jnp.where(candidates, ids, candidates.shape[-1]))


def index_of(one_hot: Array) -> Array:
    """int32 []: the index where ``one_hot`` holds, -1 where it holds nowhere."""
    return jnp.max(jnp.where(one_hot, jnp.arange(one_hot.shape[-1]), -1)).astype(jnp.int32)


# -- the move --------------------------------------------------------------------------------


def sweep(
    lo: Array, hi: Array, d: Array, obstacle_lo: Array, obstacle_hi: Array, blocks: Array
) -> Array:
    """How far along one axis an interval ``[lo, hi]`` (moving boxes ``[M, 1]``) gets
    when it wants to move by ``d`` and the obstacles ``[obstacle_lo, obstacle_hi]``
    (``[1, N]``, those with ``blocks``: solid and overlapping it on the other axis) are
    in the way: ``d`` cut at the first contact, never past 0."""
    ahead = blocks & (obstacle_lo >= hi - EPS)
    behind = blocks & (obstacle_hi <= lo + EPS)
    forward = jnp.min(jnp.where(ahead, obstacle_lo - hi, jnp.inf))
    backward = jnp.max(jnp.where(behind, obstacle_hi - lo, -jnp.inf))
    return jnp.clip(d, jnp.minimum(backward, 0.0), jnp.maximum(forward, 0.0))


def moving_boxes(tip: Array, holding: Array) -> tuple[Array, Array, Array, Array, Array]:
    """``(x0, x1, z0, z1, active)`` of the boxes a move carries, each ``[2, 1]``: the body,
    and the held brick (``active`` only while holding)."""
    body, brick = body_box(tip), held_box(tip)
    x0, x1, z0, z1 = (jnp.stack([b, h])[:, None] for b, h in zip(body, brick, strict=True))
    active = jnp.stack([jnp.bool_(True), holding])[:, None]
    return x0, x1, z0, z1, active


def move(state: GripperState, velocity: Array, params: GripperParams) -> Array:
    """float32 [2]: the tip after moving by ``max_move * velocity`` (clipped to the
    workspace), along x first, then z, each cut at the first contact of the body or the
    held brick with a solid brick."""
    tip = state.gripper
    lo = jnp.stack([params.x_lo, jnp.float32(1.0)])
    hi = jnp.stack([params.x_hi, params.z_hi])
    wanted = jnp.clip(tip + params.max_move * velocity, lo, hi) - tip
    holding = state.held >= 0
    obstacles = solid(state.status)[None, :]
    bx0, bx1 = state.x[None, :], state.x[None, :] + BRICK_WIDTH
    bz0, bz1 = state.z[None, :], state.z[None, :] + 1.0

    x0, x1, z0, z1, active = moving_boxes(tip, holding)
    blocks = obstacles & active & spans_overlap(z0, z1, bz0, bz1)
    dx = sweep(x0, x1, wanted[0], bx0, bx1, blocks)
    tip = tip.at[0].add(dx)

    x0, x1, z0, z1, active = moving_boxes(tip, holding)
    blocks = obstacles & active & spans_overlap(x0, x1, bx0, bx1)
    dz = sweep(z0, z1, wanted[1], bz0, bz1, blocks)
    return tip.at[1].add(dz)


# -- grasp -----------------------------------------------------------------------------------


def free_tops(state: GripperState) -> Array:
    """bool [N]: solid bricks on which no solid brick rests (none whose bottom is their
    top and which shares studs with them)."""
    rests = (
        solid(state.status)[None, :]
        & (jnp.abs(state.z[None, :] - (state.z[:, None] + 1.0)) < EPS)
        & x_overlap(state.x[None, :], state.x[:, None])
    )
    return solid(state.status) & ~rests.any(axis=1)


def grasp_target(state: GripperState, params: GripperParams) -> tuple[Array, Array]:
    """``(pick, tip)``: one-hot [N] of the brick that closing fingers catch (the nearest
    loose or placed non-base brick with a free top whose grasp point is within
    ``grasp_tolerance`` of the tip; none if the body, centred on that point, would
    overlap a brick) and the tip after centring on it."""
    px, pz = state.x + HALF, state.z + 1.0
    dist2 = (px - state.gripper[0]) ** 2 + (pz - state.gripper[1]) ** 2
    not_base = jnp.arange(state.x.shape[0]) > 0
    near = free_tops(state) & not_base & (dist2 <= params.grasp_tolerance**2)
    nearest = near & (dist2 <= jnp.min(jnp.where(near, dist2, jnp.inf)))
    pick = first(nearest)
    tip = jnp.stack([jnp.sum(jnp.where(pick, px, 0.0)), jnp.sum(jnp.where(pick, pz, 0.0))])
    clear = ~box_hits(*body_box(tip), state).any()
    return pick & clear, tip


def tray_target(state: GripperState, params: GripperParams) -> Array:
    """bool [N]: one-hot of the brick a closing gripper takes from the tray (the last one
    in, when the tip is in the tray zone and the brick, hung below the tip, overlaps no
    brick); all False otherwise."""
    in_tray = state.status == TRAY
    top = jnp.max(jnp.where(in_tray, state.tray_rank, -1))
    zone = state.gripper[0] >= params.tray_x0
    clear = ~box_hits(*held_box(state.gripper), state).any()
    return in_tray & (state.tray_rank == top) & zone & clear


# -- release ---------------------------------------------------------------------------------


def tray_top(state: GripperState) -> Array:
    """int32 []: the highest tray rank, -1 for an empty tray."""
    return jnp.max(jnp.where(state.status == TRAY, state.tray_rank, -1))


def supported(state: GripperState, x: Array, z: Array) -> Array:
    """bool []: a brick at whole studs ``(x, z)`` covers studs of a placed brick in layer
    ``z - 1`` (the table, layer 0, holds nothing but the base)."""
    below = (state.status == PLACED) & (jnp.abs(state.z - (z - 1.0)) < EPS)
    return (below & x_overlap(state.x, x)).any()


def snap_slot(state: GripperState, x: Array, z: Array, params: GripperParams) -> tuple:
    """``(snaps, xs, zs)``: whether a brick released at ``(x, z)`` snaps onto whole studs,
    and where: the nearest whole stud and layer, at most ``snap_tolerance`` away in x and
    at most that far below (a brick drops onto studs, never rises), in layer 1 or above,
    free of solid bricks and :func:`supported`."""
    xs, zs = jnp.round(x), jnp.round(z)
    near = (jnp.abs(x - xs) <= params.snap_tolerance + EPS) & (z - zs >= -EPS)
    near &= z - zs <= params.snap_tolerance + EPS
    free = ~box_hits(xs, xs + BRICK_WIDTH, zs, zs + 1.0, state).any()
    return near & (zs >= 1.0) & free & supported(state, xs, zs), xs, zs


def landing(state: GripperState, x: Array, z: Array) -> Array:
    """float32 []: where a brick dropped at ``(x, z)`` comes to rest, falling straight
    down: the highest top of a solid brick sharing studs with it and not above it, or the
    table (0)."""
    tops = state.z + 1.0
    under = solid(state.status) & x_overlap(state.x, x) & (tops <= z + EPS)
    return jnp.maximum(jnp.max(jnp.where(under, tops, 0.0)), 0.0)


def release(state: GripperState, params: GripperParams) -> tuple[Array, Array, Array, Array]:
    """``(x, z, status, rank)`` of the held brick once the fingers open: into the tray
    (rank last + 1) when the tip is in the tray zone, else snapped onto studs
    (:func:`snap_slot`), else fallen (:func:`landing`) and loose. Meaningless when
    nothing is held."""
    tip = state.gripper
    x, z = tip[0] - HALF, tip[1] - 1.0
    to_tray = tip[0] >= params.tray_x0
    snaps, xs, zs = snap_slot(state, x, z, params)
    fall_z = landing(state, x, z)
    new_x = jnp.where(to_tray, params.tray_x0, jnp.where(snaps, xs, x))
    new_z = jnp.where(to_tray, 0.0, jnp.where(snaps, zs, fall_z))
    status = jnp.where(to_tray, TRAY, jnp.where(snaps, PLACED, LOOSE))
    rank = jnp.where(to_tray, tray_top(state) + 1, -1)
    return new_x, new_z, status, rank


# -- the whole rule --------------------------------------------------------------------------


def sanitize(action: Array, closed: Array) -> tuple[Array, Array]:
    """``(velocity [2], command [])``: the action clipped to ``[-1, 1]``; a non-finite
    action is no motion and keeps the fingers as they are."""
    action = jnp.asarray(action, dtype=jnp.float32)
    finite = jnp.isfinite(action).all()
    velocity = jnp.where(finite, jnp.clip(action[:2], -1.0, 1.0), 0.0)
    command = jnp.where(finite, action[2] > 0, closed)
    return velocity, command


def dynamics(state: GripperState, action: Array, params: GripperParams) -> GripperState:
    """The state after ``action = (vx, vz, grip)``: a grip event when the command
    (``grip > 0``: closed) differs from the fingers (grasp, tray grasp, release), else a
    move (:func:`move`). Both are computed and one is selected, without branches; the
    step count is left as it is."""
    velocity, command = sanitize(action, state.closed)
    event = command != state.closed
    closing, opening = event & command, event & ~command
    holding = state.held >= 0
    ids = jnp.arange(state.x.shape[0])
    held = ids == state.held

    pick, centred = grasp_target(state, params)
    caught = pick.any()
    from_tray = tray_target(state, params) & ~caught
    grabbed = closing & (pick | from_tray)
    released = opening & held & holding
    rel_x, rel_z, rel_status, rel_rank = release(state, params)

    moved = move(state, velocity, params)
    tip = jnp.where(event, jnp.where(closing & caught, centred, state.gripper), moved)
    status = jnp.where(grabbed, HELD, jnp.where(released, rel_status, state.status))
    now_held = status == HELD
    x = jnp.where(now_held, tip[0] - HALF, jnp.where(released, rel_x, state.x))
    z = jnp.where(now_held, tip[1] - 1.0, jnp.where(released, rel_z, state.z))
    rank = jnp.where(grabbed, -1, jnp.where(released, rel_rank, state.tray_rank))
    return dataclasses.replace(
        state,
        x=x,
        z=z,
        status=status.astype(jnp.int32),
        tray_rank=rank.astype(jnp.int32),
        gripper=tip,
        closed=command,
        held=index_of(now_held),
    )


# -- counts ----------------------------------------------------------------------------------


def filled_slots(state: GripperState, params: GripperParams) -> Array:
    """bool [N]: valid goal slots that a placed brick (any: bricks are identical) fills,
    at exactly the slot's studs and layer."""
    at = (
        (state.status[None, :] == PLACED)
        & (jnp.abs(state.x[None, :] - params.goal_x[:, None]) < EPS)
        & (jnp.abs(state.z[None, :] - params.goal_z[:, None]) < EPS)
    )
    return params.goal_valid & at.any(axis=1)


def in_tray(state: GripperState) -> Array:
    """int32 []: bricks in the tray."""
    return (state.status == TRAY).sum().astype(jnp.int32)
