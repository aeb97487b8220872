"""The gripper world's reversal: the mirrored motion, with grasp and release exchanged.

A disassembly step of the gripper world went from ``s_t`` to ``s_{t+1}`` and moved the
tip by what its augmented action says, ``(dx, dz) * max_move``; its assembly transition
goes from ``s_{t+1}`` back to ``s_t`` by the action ``(-dx, -dz, grip)``, where ``grip``
commands the fingers as they were in ``s_t`` (+1 closed, -1 open): a move keeps them, a
grasp is reversed by a release and a release by a grasp.

Not every step reverses. A brick released in the air falls, and a falling brick does not
fall upward: the grasp that would undo the release finds the brick too far below the tip.
So every reversed step is replayed by the assembly world's own rule
(:meth:`~reverse_rl.gripper.core.GripperEnv.dynamics`) from its start state and kept only
if it lands where the disassembly came from (:func:`replays`): the fingers, the held
brick, every brick's status and tray rank exactly; the tip and every brick's position
within a tolerance, since a grasp centres the tip on the brick (so the release that
undoes it leaves the tip up to ``grasp_tolerance`` from where the grasp began), a
snapped release moves the brick by up to ``snap_tolerance``, and a move and its mirror
are sums of floats.

Nor is a grasp one-to-one: every tip within ``grasp_tolerance`` of a brick's grasp
point grasps it onto that point, and the release that reverses it cannot know where it
came from. The reversed release therefore ends where the assembly world's release
leaves the tip, and the reversed approach before it starts there
(:func:`follow_releases`): the reversed data goes on from the state the assembly learner
will be in. :class:`GripperReversal` is the world's
:class:`~reverse_rl.reversal.Reversal`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from reverse_rl.gripper.core import GripperAssemblyEnv, GripperDisassemblyEnv, GripperEnv
from reverse_rl.gripper.types import GripperParams, GripperState
from reverse_rl.reversal.protocol import (
    ReversedSteps,
    Trajectory,
    reverse_episodes,
    segment_bounds,
    splice_loops,
    step_tasks,
)

__all__ = [
    "KEY_GRID",
    "GripperReversal",
    "centring_grasps",
    "close_to",
    "episode_finals",
    "follow_releases",
    "relabel",
    "replays",
    "reversed_actions",
    "start_labels",
    "state_key",
    "without_loops",
]


def reversed_actions(traj: Trajectory) -> jax.Array:
    """float32 [T, 3]: the assembly action of every disassembly step of the column
    ``traj``: its realised motion mirrored, ``(-dx, -dz)`` (``augmented_action``, per
    ``max_move``), and the fingers commanded as they were before it (+1 closed, -1 open)."""
    grip = jnp.where(traj.state.closed, 1.0, -1.0)
    return jnp.concatenate([-traj.augmented_action[:, :2], grip[:, None]], axis=1)


def close_to(state: GripperState, target: GripperState, tolerance: jax.Array) -> jax.Array:
    """bool []: ``state`` is ``target`` up to ``tolerance`` (studs and layers, along each
    axis) in the tip's and every brick's position, and exactly in the fingers, the held
    brick, every brick's status and every tray rank."""

    def near(a: jax.Array, b: jax.Array) -> jax.Array:
        return (jnp.abs(a - b) <= tolerance).all()

    exact = (state.closed == target.closed) & (state.held == target.held)
    exact &= (state.status == target.status).all() & (state.tray_rank == target.tray_rank).all()
    where = near(state.gripper, target.gripper) & near(state.x, target.x)
    return exact & where & near(state.z, target.z)


def replays(
    before: GripperState,
    action: jax.Array,
    after: GripperState,
    assembly_env: GripperEnv,
    params: GripperParams,
    tolerance: jax.Array,
) -> jax.Array:
    """bool []: ``action`` taken in ``before`` by the assembly world's rule lands within
    ``tolerance`` of ``after`` (:func:`close_to`)."""
    return close_to(assembly_env.dynamics(before, action, params), after, tolerance)


def centring_grasps(traj: Trajectory) -> jax.Array:
    """bool [T]: the disassembly steps of the column ``traj`` that closed the fingers on a
    brick and centred the tip on its grasp point (a tray grasp does not move the tip)."""
    closes = traj.effective & ~traj.state.closed & traj.next_state.closed
    return closes & (traj.state.gripper != traj.next_state.gripper).any(axis=-1)


def follow_releases(
    traj: Trajectory, action: jax.Array, max_move: jax.Array
) -> tuple[GripperState, GripperState, jax.Array]:
    """``(landed, before, action)`` of the column ``traj`` ``[T]`` with the reversed grasps
    followed: where each reversed step ends, where it starts, and its action.

    A grasp centres the tip on the brick's grasp point, up to ``grasp_tolerance`` from
    where it began; the release that reverses it leaves the tip on that point (a grip
    event does not move the tip). Taken as the disassembly's states, the reversed release
    ends where the grasp began instead, so the assembly world never shows the learner the
    state the reversed data goes on from, and the only reversed steps that start where a
    release really leaves the tip are reversed releases in place: grasps that take the
    brick out of its slot again. So a reversed grasp ends with the tip where it started
    (``landed``; the check replays it by the world's rule), and the reversed step before
    it in disassembly time, the reversed approach of the same episode, starts there
    (``before``): its action is the move from there to where the approach began, at most
    ``max_move`` (``[]`` or ``[T]``) along each axis (a longer one stops short, within the
    reversal's tolerance). ``action`` is :func:`reversed_actions`'s; every other step is as
    it was."""
    before, after = traj.next_state, traj.state
    release = centring_grasps(traj)
    tip = jnp.where(release[:, None], before.gripper, after.gripper)
    landed = dataclasses.replace(after, gripper=tip)
    # Step t + 1 a centring grasp in the same episode: step t (reversed) starts from its
    # reversed release's landing.
    ends = traj.terminated | traj.truncated
    follows = jnp.concatenate([release[1:], jnp.zeros((1,), bool)]) & ~ends
    start = jnp.where(follows[:, None], jnp.concatenate([tip[1:], tip[-1:]]), before.gripper)
    per_move = jnp.broadcast_to(max_move, follows.shape)[:, None]
    move = jnp.clip((after.gripper - start) / per_move, -1.0, 1.0)
    action = jnp.where(follows[:, None], jnp.concatenate([move, action[:, 2:]], 1), action)
    return landed, dataclasses.replace(before, gripper=start), action


KEY_GRID = 1024
"""Positions are compared for loops on a grid of ``1 / KEY_GRID`` studs: a move and its
mirror are sums of floats, and the grid absorbs their rounding."""


def state_key(state: GripperState) -> jax.Array:
    """uint32 [T]: one number per state of ``state`` ``[T]``, equal for states equal on a
    grid of ``1 / KEY_GRID`` studs in every brick's and the tip's position and exactly in
    every brick's status and tray rank, the fingers and the held brick: a 32-bit FNV-1a
    hash of them, so two different states share it by chance with odds of 2^-32."""
    fields = (state.x, state.z, state.gripper, state.status, state.tray_rank,
              state.closed[:, None], state.held[:, None])  # fmt: skip
    flat = jnp.concatenate([f.reshape(f.shape[0], -1).astype(jnp.float32) for f in fields], 1)
    grid = jnp.round(flat * KEY_GRID).astype(jnp.int32).astype(jnp.uint32)
    key = jnp.full(flat.shape[:1], 2166136261, jnp.uint32)
    for i in range(flat.shape[1]):
        key = (key ^ grid[:, i]) * jnp.uint32(16777619)
    return key


def without_loops(rev: ReversedSteps, traj: Trajectory) -> ReversedSteps:
    """``rev`` (the reversal of the column ``traj``) with every loop, from a state back to
    it later in its segment (:func:`~reverse_rl.reversal.protocol.loop_steps`), spliced
    out (:func:`~reverse_rl.reversal.protocol.splice_loops`), states told apart by
    :func:`state_key`."""
    return splice_loops(rev, traj, state_key(rev.state))


def start_labels(final: GripperState, n_bricks: jax.Array) -> jax.Array:
    """int32 [N]: the label each brick of a disassembly episode's ``final`` state takes
    so that the tray holds them as the assembly's start does (brick 1 on top: the brick
    of rank ``r`` becomes brick ``n_bricks - 1 - r``). Bricks are identical, so a
    relabelling is the same world; but the observation names every brick's own goal
    slot, and the tray hands them out in its order. Real bricks not in the tray (an
    episode the rollout cut before its end) take the labels left, in their order; the
    base and padding bricks keep theirs. Tray ranks are ``0..k-1`` (releases number
    them and grasps take the top), so every label is taken once."""
    ids = jnp.arange(final.tray_rank.shape[-1])
    real = (ids >= 1) & (ids < n_bricks)
    in_tray = real & (final.tray_rank >= 0)
    other = jnp.cumsum(real & ~in_tray)
    return jnp.where(in_tray, n_bricks - 1 - final.tray_rank, jnp.where(real, other, ids))


def relabel(state: GripperState, labels: jax.Array) -> GripperState:
    """``state`` with brick ``b`` renamed ``labels[b]`` (a permutation, :func:`start_labels`):
    the same bricks where they were, under other names."""
    old = jnp.argsort(labels)  # the brick each new label names

    def named(a: jax.Array) -> jax.Array:
        return a[old]

    held = jnp.where(state.held >= 0, labels[jnp.maximum(state.held, 0)], -1)
    return dataclasses.replace(
        state, x=named(state.x), z=named(state.z), status=named(state.status),
        tray_rank=named(state.tray_rank), held=held.astype(state.held.dtype),
    )  # fmt: skip


def episode_finals(traj: Trajectory) -> GripperState:
    """[T]: for every step of the column ``traj``, the last state of its disassembly
    episode within the column (where the assembly's reversed segment starts)."""
    _, last, _ = segment_bounds(traj.terminated | traj.truncated)
    return jax.tree.map(lambda x: x[last], traj.next_state)


@dataclasses.dataclass(frozen=True)
class GripperReversal:
    """The gripper world's :class:`~reverse_rl.reversal.Reversal` (hashable config)."""

    assembly: GripperAssemblyEnv
    """The assembly environment the reversed experience trains."""
    disassembly: GripperDisassemblyEnv
    """The disassembly environment whose rollouts are reversed."""
    tolerance: float | None = None
    """How far (studs or layers, along each axis) a replayed step may land from the
    reversed next state in the tip's and the bricks' positions and still be kept. None:
    the world's ``grasp_tolerance``; a smaller value is raised to it, since the release
    that reverses a grasp leaves the tip where the grasp centred it, up to that far from
    where the grasp began (and it exceeds ``snap_tolerance``, how far a snap moves a
    brick)."""
    follow_releases: bool = True
    """A reversed grasp (a release) ends where the assembly world's release leaves the
    tip, and the reversed step before it (the reversed approach) starts there and moves
    to where that approach began (:func:`follow_releases`). False: both keep the
    disassembly's states, so the tip after a reversed release sits up to
    ``grasp_tolerance`` from where the assembly world's release leaves it (the reversal
    that docs/results/motion.md's earlier rows were measured with)."""
    match_start: bool = True
    """Rename the identical bricks of every reversed episode so that it starts as the
    assembly starts, brick 1 on top of the tray (:func:`start_labels`): a disassembly
    leaves them in the order it took them apart, and the observation names each brick's
    goal slot, so an assembly learner that has seen only the disassembly's orders meets
    a tray it has never seen."""
    drop_loops: bool = True
    """Splice out the reversed steps that lie on a loop, from a state back to the same
    state later in their episode (:func:`without_loops`): a disassembly's grasp of a brick and
    its release in place, reversed, takes a placed brick out of its slot and puts it
    back, which costs the assembly nothing but discounting, so an advantage-weighted
    update learns it as often as the data shows it."""
    check: bool = True
    """Keep only the reversed steps that :meth:`replays` reproduces. False: every candidate
    (a step that changed the state, not from a finished assembly) carries weight 1, for a
    learner that filters the reversed steps itself without the assembly world (Reverse RL's
    learned dynamics-consistency filter, ``--rrl.prior-filter learned``)."""

    def __post_init__(self) -> None:
        if self.tolerance is not None and not self.tolerance >= 0:
            raise ValueError(f"tolerance must be a number >= 0, got {self.tolerance!r}")

    @classmethod
    def of(
        cls, env: GripperEnv, tolerance: float | None = None, **options: bool
    ) -> GripperReversal:
        """The reversal of the disassembly environment ``env``: its assembly environment
        has the same size; ``options`` are the boolean fields (``follow_releases``,
        ``match_start``, ``drop_loops``, ``check``)."""
        if not isinstance(env, GripperDisassemblyEnv):
            raise ValueError(f"Reverse RL learns from disassembly; got a {env.direction} "
                             "environment")  # fmt: skip
        return cls(GripperAssemblyEnv(max_bricks=env.max_bricks), env, tolerance, **options)

    def tolerance_in(self, params: GripperParams) -> jax.Array:
        """float32 []: the tolerance under ``params`` (never below its grasp tolerance)."""
        given = params.grasp_tolerance if self.tolerance is None else self.tolerance
        return jnp.maximum(jnp.float32(given), params.grasp_tolerance)

    def replays(self, before: Any, action: jax.Array, after: Any, params: Any) -> jax.Array:
        """:func:`replays` in this world's assembly environment, with this tolerance."""
        return replays(before, action, after, self.assembly, params, self.tolerance_in(params))

    def reverse(self, traj: Trajectory, params: Any) -> ReversedSteps:
        """Assembly experience from one column ``[T]`` of a gripper disassembly rollout.

        Every step that took effect is reversed (:func:`reversed_actions`) and replayed
        (:meth:`replays`; with :attr:`check` off, none is dropped). The assembly's task
        pays ``reward`` per goal slot filled (and takes as much per slot emptied), so a
        reversed segment pays what the assembly pays; its shaping is not added. A step whose
        start state is already assembled is left out before the check (weight 0, not
        counted by :attr:`~reverse_rl.reversal.ReversedSteps.kept_fraction`): the assembly
        episode ended there, and the steps of a disassembly before its first grasp all start
        from the built structure. Dropped steps and no-ops carry weight 0, reward 0 and
        the action 0; the step that completes the assembly terminates its segment.

        With :attr:`follow_releases`, a reversed grasp (a release) ends where the assembly
        world's release really leaves the tip, and the reversed step before it starts
        there (:func:`follow_releases`); with :attr:`match_start`, every episode's bricks
        are renamed so that it starts as the assembly starts (:func:`start_labels`; the
        check runs before, on the disassembly's own names); with :attr:`drop_loops`, the
        steps of a loop back to an earlier state of the episode are spliced out
        (:func:`without_loops`)."""
        before, after = traj.next_state, traj.state
        task, axis = step_tasks(traj, params)
        env = self.assembly
        observe = jax.vmap(env.observe, in_axes=(0, axis))
        done = jax.vmap(env.is_done_state, in_axes=(0, axis))
        candidate = traj.effective & ~done(before, task)
        action = reversed_actions(traj)
        replay = jax.vmap(self.replays, in_axes=(0, 0, 0, axis))
        landed = after
        if self.follow_releases:
            landed, before, action = follow_releases(traj, action, task.max_move)
        kept = candidate & replay(before, action, after, task) if self.check else candidate
        if self.match_start:
            labels = jax.vmap(start_labels, in_axes=(0, axis))(episode_finals(traj), task.n_bricks)
            before, landed = jax.vmap(relabel)(before, labels), jax.vmap(relabel)(landed, labels)
        # The disassembly's own features are the assembly's where the states are its own.
        moved = self.follow_releases or self.match_start
        next_features = observe(landed, task).features if moved else traj.features
        progress = jax.vmap(env.progress, in_axes=(0, axis))
        gain = (progress(landed, task) - progress(before, task)).astype(jnp.float32)
        reward = jnp.where(kept, task.reward * gain, 0.0)
        rev = reverse_episodes(
            traj,
            obs=observe(before, task),
            action=jnp.where(kept[:, None], action, 0.0),
            reward=reward,
            next_features=next_features,
            terminated=candidate & done(landed, task),
            weight=kept.astype(jnp.float32),
            effective=candidate,
            state=before,
            next_state=landed,
        )
        return without_loops(rev, traj) if self.drop_loops else rev
