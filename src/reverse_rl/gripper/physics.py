"""The gripper world's rules as pure functions of one (unbatched) state.

Boxes are axis-aligned: a brick at ``(x, z)`` is ``[x, x + 4] x [z, z + 1]``; the
gripper's body is ``[gx - 0.5, gx + 0.5] x [gz, gz + 1]`` and a held brick hangs
below the tip, ``[gx - 2, gx + 2] x [gz - 1, gz]``. Only ``PLACED`` and ``LOOSE``
bricks are *solid* (obstacles, supports); a held brick moves with the gripper and a
tray brick is no box at all.

Two boxes overlap when their open intervals overlap on both axes, so touching boxes
do not; :data:`EPS` absorbs the float error of a move cut at a contact.

Every function is branch-free (both outcomes computed, one selected with ``where``)
and works brick by brick on :class:`Bricks`, the state's arrays unrolled into one
scalar per brick: vmapped, each becomes one ``[B]`` vector, and every rule a chain of
elementwise operations on them. Written over ``[N]`` arrays instead, each rule
reduces over bricks and broadcasts the result back to bricks; XLA on CPU fuses such
chains by recomputing the reduced values for every brick, which made one step about
ten times slower.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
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

Box = tuple[Array, Array, Array, Array]
"""``(x0, x1, z0, z1)``: an axis-aligned box."""


# -- one scalar per brick --------------------------------------------------------------------


def fold(op: Callable[[Array, Array], Array], values: Sequence[Array]) -> Array:
    """``values`` (one per brick) combined with ``op``."""
    return functools.reduce(op, values)


def any_of(values: Sequence[Array]) -> Array:
    """Whether any of ``values`` holds."""
    return fold(jnp.logical_or, values)


def min_of(values: Sequence[Array]) -> Array:
    """The least of ``values``."""
    return fold(jnp.minimum, values)


def max_of(values: Sequence[Array]) -> Array:
    """The greatest of ``values``."""
    return fold(jnp.maximum, values)


def once(state: GripperState, *values: Array) -> tuple[Array, ...]:
    """``values`` unchanged, each computed once per environment.

    XLA on CPU fuses a chain of cheap operations into every consumer, so a per-environment
    value (where the tip goes, which brick is caught) that feeds all ``N`` bricks of the
    next state is computed ``N`` times per output array, which made a step about ten
    times slower. A division is not cheap to XLA, so it is not fused into several
    consumers; dividing exactly by one (a runtime one, from the state, which XLA cannot
    fold away) makes each value a buffer computed once."""
    one = (state.step_count >= 0).astype(jnp.int32)
    out = []
    for value in values:
        value = jnp.asarray(value)
        if jnp.issubdtype(value.dtype, jnp.floating):
            out.append(value / one.astype(value.dtype))
        else:
            out.append(jax.lax.div(value.astype(jnp.int32), one).astype(value.dtype))
    return tuple(out)


class Bricks(NamedTuple):
    """The bricks of a state, one scalar per brick in each field (see the module's
    docstring for why)."""

    x: tuple[Array, ...]
    """Left edges."""
    z: tuple[Array, ...]
    """Bottoms."""
    status: tuple[Array, ...]
    """Statuses."""
    rank: tuple[Array, ...]
    """Tray ranks."""

    @property
    def solid(self) -> tuple[Array, ...]:
        """Whether each brick is a box others collide with and rest on."""
        return tuple(solid(s) for s in self.status)


def unroll(array: Array) -> tuple[Array, ...]:
    """The entries of a ``[N]`` array, one scalar each."""
    return tuple(array[i] for i in range(array.shape[0]))


def bricks_of(state: GripperState) -> Bricks:
    """The state's bricks, unrolled."""
    return Bricks(unroll(state.x), unroll(state.z), unroll(state.status), unroll(state.tray_rank))


# -- boxes -----------------------------------------------------------------------------------


def solid(status: Array) -> Array:
    """bool: bricks that are boxes others collide with and rest on. Elementwise."""
    return (status == PLACED) | (status == LOOSE)


def spans_overlap(lo: Array, hi: Array, other_lo: Array, other_hi: Array) -> Array:
    """Whether the open intervals ``(lo, hi)`` and ``(other_lo, other_hi)`` share more
    than :data:`EPS`. Elementwise."""
    return (lo < other_hi - EPS) & (other_lo < hi - EPS)


def x_overlap(x: Array, other_x: Array) -> Array:
    """Whether two bricks with left edges ``x`` and ``other_x`` share studs (more than 0).
    Elementwise."""
    return jnp.abs(x - other_x) < BRICK_WIDTH - EPS


def same_level(z: Array, other_z: Array) -> Array:
    """Whether two heights are equal (up to :data:`EPS`). Elementwise."""
    return jnp.abs(z - other_z) < EPS


def body_box(gx: Array, gz: Array) -> Box:
    """The gripper's body with its tip at ``(gx, gz)``."""
    return gx - BODY_HALF_WIDTH, gx + BODY_HALF_WIDTH, gz, gz + BODY_HEIGHT


def held_box(gx: Array, gz: Array) -> Box:
    """A brick held with the tip at ``(gx, gz)``."""
    return gx - HALF, gx + HALF, gz - 1.0, gz


def brick_box(x: Array, z: Array) -> Box:
    """A brick with its left edge at ``x`` and its bottom at ``z``."""
    return x, x + BRICK_WIDTH, z, z + 1.0


def boxes_overlap(box: Box, other: Box) -> Array:
    """Whether two boxes share more than a boundary."""
    return spans_overlap(box[0], box[1], other[0], other[1]) & spans_overlap(
        box[2], box[3], other[2], other[3]
    )


def box_hits(box: Box, bricks: Bricks) -> Array:
    """bool []: whether ``box`` overlaps a solid brick."""
    return any_of([
        s & boxes_overlap(box, brick_box(x, z))
        for x, z, s in zip(bricks.x, bricks.z, bricks.solid, strict=True)
    ])  # fmt: skip


# -- the move --------------------------------------------------------------------------------


def cut(wanted: Array, ahead: list[Array], behind: list[Array]) -> Array:
    """``wanted`` (a move along one axis) cut at the nearest contact: ``ahead`` and
    ``behind`` are the free distances forward (``inf``: nothing in the way) and backward
    (``-inf``) to each brick."""
    return jnp.clip(wanted, jnp.minimum(max_of(behind), 0.0), jnp.maximum(min_of(ahead), 0.0))


def along_x(bricks: Bricks, gx: Array, gz: Array, holding: Array, wanted: Array) -> Array:
    """How far of ``wanted`` the tip at ``(gx, gz)`` moves along x before the body or the
    held brick touches a solid brick. Over a brick beside the held brick's layer the
    moving stack is as wide as that brick (it is the wider box), beside the body's as wide
    as the body."""
    ahead, behind = [], []
    for x, z, s in zip(bricks.x, bricks.z, bricks.solid, strict=True):
        body = s & spans_overlap(gz, gz + BODY_HEIGHT, z, z + 1.0)
        held = s & holding & spans_overlap(gz - 1.0, gz, z, z + 1.0)
        half = jnp.where(held, HALF, BODY_HALF_WIDTH)
        right, left = gx + half, gx - half
        ahead.append(jnp.where((body | held) & (x >= right - EPS), x - right, jnp.inf))
        end = x + BRICK_WIDTH
        behind.append(jnp.where((body | held) & (end <= left + EPS), end - left, -jnp.inf))
    return cut(wanted, ahead, behind)


def along_z(bricks: Bricks, gx: Array, gz: Array, holding: Array, wanted: Array) -> Array:
    """How far of ``wanted`` the tip at ``(gx, gz)`` moves along z before the body or the
    held brick touches a solid brick. Over a brick under the body the moving stack's top
    is the body's, else the held brick's (the tip); its bottom is the held brick's under
    that brick's studs, else the body's."""
    ahead, behind = [], []
    for x, z, s in zip(bricks.x, bricks.z, bricks.solid, strict=True):
        end = x + BRICK_WIDTH
        body = s & spans_overlap(gx - BODY_HALF_WIDTH, gx + BODY_HALF_WIDTH, x, end)
        held = s & holding & spans_overlap(gx - HALF, gx + HALF, x, end)
        top = jnp.where(body, gz + BODY_HEIGHT, gz)
        bottom = jnp.where(held, gz - 1.0, gz)
        ahead.append(jnp.where((body | held) & (z >= top - EPS), z - top, jnp.inf))
        behind.append(
            jnp.where((body | held) & (z + 1.0 <= bottom + EPS), z + 1.0 - bottom, -jnp.inf)
        )
    return cut(wanted, ahead, behind)


def move(
    bricks: Bricks, state: GripperState, vx: Array, vz: Array, params: GripperParams
) -> tuple[Array, Array]:
    """``(gx, gz)``: the tip after moving by ``max_move * (vx, vz)`` (clipped to the
    workspace), along x first, then z, each cut at the first contact of the body or the
    held brick with a solid brick."""
    gx, gz = state.gripper[0], state.gripper[1]
    holding = state.held >= 0
    want_x = jnp.clip(gx + params.max_move * vx, params.x_lo, params.x_hi) - gx
    want_z = jnp.clip(gz + params.max_move * vz, 1.0, params.z_hi) - gz
    (gx,) = once(state, gx + along_x(bricks, gx, gz, holding, want_x))
    (gz,) = once(state, gz + along_z(bricks, gx, gz, holding, want_z))
    return gx, gz


# -- grasp -----------------------------------------------------------------------------------


def free_tops(state: GripperState) -> Array:
    """bool [N]: solid bricks on which no solid brick rests (none whose bottom is their top
    and which shares studs with them). One brick at a time against all: ``N`` vector
    operations, where pairs of scalars would make a program ``N`` times longer."""
    solid_ = solid(state.status)
    top = state.z + 1.0
    rests = jnp.zeros_like(solid_)
    for j in range(state.x.shape[0]):
        rests |= solid_[j] & same_level(state.z[j], top) & x_overlap(state.x[j], state.x)
    (free,) = once(state, solid_ & ~rests)
    return free


def grasp_point(bricks: Bricks, index: Array) -> tuple[Array, Array]:
    """``(x, z)``: the grasp point, the top centre, of brick ``index`` (0 for none)."""
    px, pz = jnp.float32(0.0), jnp.float32(0.0)
    for i, (x, z) in enumerate(zip(bricks.x, bricks.z, strict=True)):
        px = jnp.where(index == i, x + HALF, px)
        pz = jnp.where(index == i, z + 1.0, pz)
    return px, pz


def grasp_target(bricks: Bricks, state: GripperState, params: GripperParams) -> Array:
    """int32 []: the brick that closing fingers catch, -1 for none: the nearest (the
    lowest index among equals) loose or placed non-base brick with a free top whose grasp
    point (:func:`grasp_point`) is within ``grasp_tolerance`` of the tip; none if the
    body, centred on that point, would overlap a brick."""
    gx, gz = state.gripper[0], state.gripper[1]
    free = unroll(free_tops(state))
    best, index = jnp.float32(params.grasp_tolerance**2), jnp.int32(-1)
    for i in range(1, len(bricks.x)):
        dist2 = (bricks.x[i] + HALF - gx) ** 2 + (bricks.z[i] + 1.0 - gz) ** 2
        nearer = free[i] & ((dist2 < best) | ((index < 0) & (dist2 <= best)))
        best = jnp.where(nearer, dist2, best)
        index = jnp.where(nearer, i, index)
    return jnp.where(box_hits(body_box(*grasp_point(bricks, index)), bricks), -1, index)


def tray_top(bricks: Bricks) -> Array:
    """int32 []: the highest tray rank, -1 for an empty tray."""
    return max_of(
        [jnp.where(s == TRAY, r, -1) for s, r in zip(bricks.status, bricks.rank, strict=True)]
    )


def tray_target(bricks: Bricks, state: GripperState, params: GripperParams) -> Array:
    """int32 []: the brick a closing gripper takes from the tray, -1 for none: the last one
    in, when the tip is in the tray zone and the brick, hung below the tip, overlaps no
    brick."""
    gx, gz = state.gripper[0], state.gripper[1]
    top = tray_top(bricks)
    index = jnp.int32(-1)
    for i, (s, r) in enumerate(zip(bricks.status, bricks.rank, strict=True)):
        index = jnp.where((s == TRAY) & (r == top), i, index)
    reachable = (gx >= params.tray_x0) & ~box_hits(held_box(gx, gz), bricks)
    return jnp.where(reachable, index, -1)


# -- release ---------------------------------------------------------------------------------


def supported(bricks: Bricks, x: Array, z: Array) -> Array:
    """bool []: a brick at whole studs ``(x, z)`` covers studs of a placed brick in layer
    ``z - 1`` (the table, layer 0, holds nothing but the base)."""
    return any_of([
        (s == PLACED) & same_level(bz, z - 1.0) & x_overlap(bx, x)
        for bx, bz, s in zip(bricks.x, bricks.z, bricks.status, strict=True)
    ])  # fmt: skip


def snap_slot(
    bricks: Bricks, x: Array, z: Array, params: GripperParams
) -> tuple[Array, Array, Array]:
    """``(snaps, xs, zs)``: whether a brick released at ``(x, z)`` snaps onto whole studs,
    and where: the nearest whole stud and layer, at most ``snap_tolerance`` away in x and
    at most that far below (a brick drops onto studs, never rises), in layer 1 or above,
    free of solid bricks and :func:`supported`."""
    xs, zs = jnp.round(x), jnp.round(z)
    near = (jnp.abs(x - xs) <= params.snap_tolerance + EPS) & (z - zs >= -EPS)
    near &= z - zs <= params.snap_tolerance + EPS
    free = ~box_hits(brick_box(xs, zs), bricks)
    return near & (zs >= 1.0) & free & supported(bricks, xs, zs), xs, zs


def landing(bricks: Bricks, x: Array, z: Array) -> Array:
    """float32 []: where a brick dropped at ``(x, z)`` comes to rest, falling straight
    down: the highest top of a solid brick sharing studs with it and not above it, or the
    table (0)."""
    tops = [bz + 1.0 for bz in bricks.z]
    return max_of([
        jnp.where(s & x_overlap(bx, x) & (top <= z + EPS), top, 0.0)
        for bx, top, s in zip(bricks.x, tops, bricks.solid, strict=True)
    ])  # fmt: skip


def release(
    bricks: Bricks, state: GripperState, params: GripperParams
) -> tuple[Array, Array, Array, Array]:
    """``(x, z, status, rank)`` of the held brick once the fingers open: into the tray
    (rank last + 1) when the tip is in the tray zone, else snapped onto studs
    (:func:`snap_slot`), else fallen (:func:`landing`) and loose. Meaningless when
    nothing is held."""
    gx, gz = state.gripper[0], state.gripper[1]
    x, z = gx - HALF, gz - 1.0
    to_tray = gx >= params.tray_x0
    snaps, xs, zs = snap_slot(bricks, x, z, params)
    snaps, fall_z = once(state, snaps, landing(bricks, x, z))
    new_x = jnp.where(to_tray, params.tray_x0, jnp.where(snaps, xs, x))
    new_z = jnp.where(to_tray, 0.0, jnp.where(snaps, zs, fall_z))
    status = jnp.where(to_tray, TRAY, jnp.where(snaps, PLACED, LOOSE))
    rank = jnp.where(to_tray, tray_top(bricks) + 1, -1)
    return new_x, new_z, status, rank


# -- the whole rule --------------------------------------------------------------------------


def sanitize(action: Array, closed: Array) -> tuple[Array, Array, Array]:
    """``(vx, vz, command)``: the action clipped to ``[-1, 1]``; a non-finite action is no
    motion and keeps the fingers as they are."""
    action = jnp.asarray(action, dtype=jnp.float32)
    finite = fold(jnp.logical_and, [jnp.isfinite(a) for a in unroll(action)])
    vx = jnp.where(finite, jnp.clip(action[0], -1.0, 1.0), 0.0)
    vz = jnp.where(finite, jnp.clip(action[1], -1.0, 1.0), 0.0)
    return vx, vz, jnp.where(finite, action[2] > 0, closed)


def dynamics(state: GripperState, action: Array, params: GripperParams) -> GripperState:
    """The state after ``action = (vx, vz, grip)``: a grip event when the command
    (``grip > 0``: closed) differs from the fingers (grasp, tray grasp, release), else a
    move (:func:`move`). Both are computed and one is selected, without branches; the
    step count is left as it is."""
    bricks = bricks_of(state)
    vx, vz, command = sanitize(action, state.closed)
    event = command != state.closed
    closing, opening = event & command, event & ~command

    # Each of these feeds every brick of the next state: computed once, not per brick.
    caught, from_tray = once(
        state, grasp_target(bricks, state, params), tray_target(bricks, state, params)
    )
    grasp_x, grasp_z = grasp_point(bricks, caught)
    grabbed = jnp.where(closing, jnp.where(caught >= 0, caught, from_tray), -1)
    released = jnp.where(opening, state.held, -1)
    rel_x, rel_z, rel_status, rel_rank = release(bricks, state, params)
    move_x, move_z = move(bricks, state, vx, vz, params)
    centre = closing & (caught >= 0)
    gx = jnp.where(centre, grasp_x, jnp.where(event, state.gripper[0], move_x))
    gz = jnp.where(centre, grasp_z, jnp.where(event, state.gripper[1], move_z))
    held = jnp.where(grabbed >= 0, grabbed, jnp.where(opening, -1, state.held))

    xs, zs, statuses, ranks = [], [], [], []
    for i, (x, z, s, r) in enumerate(zip(*bricks, strict=True)):
        now_held, let_go = held == i, released == i
        xs.append(jnp.where(now_held, gx - HALF, jnp.where(let_go, rel_x, x)))
        zs.append(jnp.where(now_held, gz - 1.0, jnp.where(let_go, rel_z, z)))
        statuses.append(jnp.where(now_held, HELD, jnp.where(let_go, rel_status, s)))
        ranks.append(jnp.where(now_held, -1, jnp.where(let_go, rel_rank, r)))
    # The next state is read brick by brick by the reward and the observation: once more,
    # computed once rather than inside each of those reads.
    x, z, status, rank, tip = once(
        state, jnp.stack(xs), jnp.stack(zs), jnp.stack(statuses), jnp.stack(ranks),
        jnp.stack([gx, gz]),
    )  # fmt: skip
    return dataclasses.replace(
        state,
        x=x,
        z=z,
        status=status.astype(jnp.int32),
        tray_rank=rank.astype(jnp.int32),
        gripper=tip,
        closed=command,
        held=held.astype(jnp.int32),
    )


# -- counts ----------------------------------------------------------------------------------


def filled_slots(state: GripperState, params: GripperParams) -> Array:
    """bool [N]: valid goal slots that a placed brick (any: bricks are identical) fills,
    at exactly the slot's studs and layer (one brick at a time against all slots)."""
    placed = state.status == PLACED
    filled = jnp.zeros_like(params.goal_valid)
    for i in range(state.x.shape[0]):
        at = same_level(state.x[i], params.goal_x) & same_level(state.z[i], params.goal_z)
        filled |= placed[i] & at
    (filled,) = once(state, params.goal_valid & filled)
    return filled


def in_tray(state: GripperState) -> Array:
    """int32 []: bricks in the tray."""
    (count,) = once(
        state, fold(jnp.add, [(s == TRAY).astype(jnp.int32) for s in unroll(state.status)])
    )
    return count
