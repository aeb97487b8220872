"""The Reversal protocol: the brick and gripper worlds' reversals, and a world of one's own
(``examples/drawer_world.py``) trained by Reverse RL through it."""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reverse_rl import gripper
from reverse_rl.agents.config import PPOConfig, RRLConfig
from reverse_rl.agents.ppo import Learner
from reverse_rl.agents.rollout import make_transition
from reverse_rl.agents.rrl import corrected, make_finetune_train, make_rrl_train
from reverse_rl.env import make
from reverse_rl.env.wrappers import AutoReset
from reverse_rl.gripper import HELD, LOOSE, TRAY
from reverse_rl.gripper.core import GripperAssemblyEnv
from reverse_rl.reversal import (
    BrickReversal,
    GripperReversal,
    Reversal,
    bricks,
    loop_steps,
    reversal_for,
)
from reverse_rl.reversal.gripper import centring_grasps, close_to, start_labels

EXAMPLE = Path(__file__).parents[1] / "examples" / "drawer_world.py"


@functools.cache
def drawer_world():
    """The example module (examples/ is not a package)."""
    spec = importlib.util.spec_from_file_location("drawer_world", EXAMPLE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up by name
    spec.loader.exec_module(module)
    return module


def stacked(rows):
    return jax.tree.map(lambda *x: jnp.stack(x), *rows)


def record(env, params, actions_of):
    """A disassembly rollout column ``[T]`` as ``collect_rollout`` stores it, of the actions
    ``actions_of(now)`` yields, one by one, given the current state ``now()``."""
    wrapped = AutoReset(env)

    @jax.jit
    def advance(state, ts, action):
        # One compiled call per step: the step and the stored transition.
        after, ts_after = wrapped.step(state, action, params)
        obs, zero = ts.observation, jnp.float32(0.0)
        row = make_transition(state.env_state, obs, obs.action_mask, action, zero, zero,
                              ts_after, params, jnp.bool_(False))  # fmt: skip
        return after, ts_after, row

    state, ts = wrapped.reset(jax.random.key(0), params)
    rows = []
    chosen = actions_of(lambda: state.env_state)  # reads the state as the loop moves it on
    for action in chosen:
        state, ts, row = advance(state, ts, action)
        rows.append(row)
    return stacked(rows)


# -- the protocol ------------------------------------------------------------------------------


def test_every_world_s_reversal_satisfies_the_protocol():
    brick_env, _ = make("disassembly", "5", mask="feasible", goal_in_obs=True)
    grip_env, _ = gripper.make("disassembly", "5")
    drawer = drawer_world().DrawerReversal()
    for env, kind in ((brick_env, BrickReversal), (grip_env, GripperReversal)):
        reversal = reversal_for(env)
        assert type(reversal) is kind and isinstance(reversal, Reversal)
        assert reversal.disassembly == env and reversal.assembly.direction == "assembly"
        assert reversal.assembly.max_bricks == env.max_bricks
        assert hash(reversal) == hash(reversal_for(env))  # trainers close over it
    assert reversal_for(brick_env).assembly.goal_in_obs and isinstance(drawer, Reversal)


def test_reversal_for_refuses_what_it_cannot_reverse_in_one_line():
    with pytest.raises(ValueError, match="learns from disassembly; got a assembly environment"):
        reversal_for(gripper.make("assembly", "5")[0])
    with pytest.raises(ValueError, match="no reversal for a OpenDrawer: pass the world's own"):
        reversal_for(drawer_world().OpenDrawer())
    with pytest.raises(ValueError, match="tolerance must be a number >= 0"):
        GripperReversal.of(gripper.make("disassembly", "5")[0], tolerance=-1.0)


def test_the_brick_world_keeps_its_old_names():
    # The brick world's reversal is reverse_rollout and replays, under their old paths too.
    assert corrected.reverse_rollout is bricks.reverse_rollout
    assert corrected.replays is bricks.replays
    env, params = make("disassembly", "5", rules="physical", mask="feasible")
    reversal = reversal_for(env)
    traj = record(env, params, lambda _: (jnp.array([b, 0, 0], jnp.int32) for b in (3, 1, 4, 0)))
    rev = jax.jit(reversal.reverse)(traj, params)
    same = jax.jit(bricks.reverse_rollout, static_argnums=1)(traj, reversal.assembly, params)
    for got, want in zip(jax.tree.leaves(rev), jax.tree.leaves(same), strict=True):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(rev.weight, [0, 1, 1, 1])  # the base's removal did nothing
    assert float(rev.kept_fraction) == 1.0
    first = jax.tree.map(lambda x: x[0], traj)
    assert bool(reversal.replays(first.next_state, first.augmented_action, first.state, params))


# -- the gripper world's reversal --------------------------------------------------------------

ORDER = (3, 4, 1, 2)
"""The 5-brick structure taken apart tops first (3 rests on 1, 4 on 2)."""
AIR_X = -3.7
"""A tip position left of the structure where a released brick falls to the table,
off whole studs (so it stays loose)."""


def scripted(params, drop=None, pause=False, offset=0.0, regrasp=False):
    """The legs of a scripted disassembly of ``ORDER``: up, across, down to the grasp point
    (``offset`` studs right of it), grasp, up, across to the tray, release. Brick ``drop``
    is released in the air on the way (it falls to the table) and grasped again; ``pause``
    waits one step (a no-op) after the first grasp; ``regrasp`` releases the first brick
    in its slot after the grasp and grasps it again."""
    p = jax.tree.map(np.asarray, params)
    top, tray = float(p.z_hi), float(p.tray_x0) + 2.0
    legs = []
    for b in ORDER:
        x, z = float(p.goal_x[b]), float(p.goal_z[b])
        legs += [("z", top), ("x", x + 2.0 + offset), ("z", z + 1.0), ("grip", 1.0)]
        if pause and b == ORDER[0]:
            legs += [("wait", 0.0)]
        if regrasp and b == ORDER[0]:
            legs += [("grip", -1.0), ("grip", 1.0)]
        legs += [("z", top)]
        if b == drop:
            legs += [("x", AIR_X), ("grip", -1.0), ("z", 1.0), ("grip", 1.0), ("z", top)]
        legs += [("x", tray), ("grip", -1.0)]
    return legs


def controller(legs, max_move):
    """A generator of actions following ``legs`` from the current state (``now()``): moves
    along one axis at a time, at full speed until the last part-step."""

    def actions(now):
        for kind, target in legs:
            grip = 1.0 if bool(now().closed) else -1.0
            if kind in ("grip", "wait"):
                yield jnp.array([0.0, 0.0, target if kind == "grip" else grip], jnp.float32)
                continue
            axis = 0 if kind == "x" else 1
            while abs(float(now().gripper[axis]) - target) > 1e-5:
                action = [0.0, 0.0, grip]
                left = target - float(now().gripper[axis])
                action[axis] = float(np.clip(left / max_move, -1.0, 1.0))
                yield jnp.array(action, jnp.float32)

    return actions


@functools.cache
def gripper_rollout(drop=None):
    """``(reversal, params, traj, rev)``: a scripted disassembly of the 5-brick structure in
    the gripper world, stepped by its core (pausing a step after the first grasp), and its
    reversal."""
    env, params = gripper.make("disassembly", "5")
    legs = scripted(params, drop, pause=True)
    traj = record(env, params, controller(legs, float(params.max_move)))
    reversal = reversal_for(env)
    return reversal, params, traj, jax.jit(reversal.reverse)(traj, params)


def test_a_clean_scripted_gripper_disassembly_is_kept_whole():
    _, _, traj, rev = gripper_rollout()
    assert traj.terminated.tolist().count(True) == 1 and bool(traj.terminated[-1])
    # The candidates: every effective step once the structure is no longer whole (the moves
    # before the first grasp start from the built structure, where an assembly has ended).
    first_grasp = int(np.flatnonzero(np.asarray(traj.next_state.held) >= 0)[0])
    effective = np.asarray(traj.effective)
    want = effective & (np.arange(effective.size) >= first_grasp)
    np.testing.assert_array_equal(np.asarray(rev.effective)[np.argsort(rev.source)], want)
    assert not effective[first_grasp + 1]  # the pause did nothing: no candidate
    np.testing.assert_array_equal(rev.weight, np.asarray(rev.effective, np.float32))
    assert float(rev.kept_fraction) == 1.0
    # One segment, run backwards: it pays what assembly pays, a click per slot filled...
    np.testing.assert_array_equal(rev.source, np.arange(effective.size)[::-1])
    assert float(rev.reward.sum()) == pytest.approx(0.1 * (len(ORDER)))
    filled = np.flatnonzero(np.asarray(rev.reward) > 0)
    assert len(filled) == len(ORDER)
    # ...and terminates where the last slot fills: the reverse of the first grasp.
    np.testing.assert_array_equal(np.flatnonzero(np.asarray(rev.terminated)), [filled[-1]])
    assert int(rev.source[filled[-1]]) == first_grasp
    # Every grasp became a release and every release a grasp; every move is mirrored.
    src = np.asarray(rev.source)[np.asarray(rev.weight) > 0]
    action = np.asarray(rev.action)[np.asarray(rev.weight) > 0]
    augmented = np.asarray(traj.augmented_action)[src]
    before = np.where(np.asarray(traj.state.closed)[src], 1.0, -1.0)
    events = augmented[:, 2] != before
    assert events.sum() == 2 * len(ORDER)  # a grasp and a release per brick
    np.testing.assert_array_equal(action[events, 2], -augmented[events, 2])
    np.testing.assert_array_equal(action[~events, 2], augmented[~events, 2])
    np.testing.assert_array_equal(action[:, :2], -augmented[:, :2])


def test_every_kept_gripper_step_replays_in_the_assembly_world():
    reversal, params, _, rev = gripper_rollout()
    kept = np.flatnonzero(np.asarray(rev.weight))
    env = reversal.assembly
    nxt, ts = jax.vmap(env.step, in_axes=(0, 0, None))(rev.state, rev.action, params)
    close = jax.vmap(close_to, in_axes=(0, 0, None))(nxt, rev.next_state,
                                                     params.grasp_tolerance)  # fmt: skip
    assert np.asarray(close)[kept].all()
    # The reversed rewards and ends are the assembly world's own...
    np.testing.assert_allclose(np.asarray(ts.extras["task_reward"])[kept],
                               np.asarray(rev.reward)[kept], atol=1e-7)  # fmt: skip
    np.testing.assert_array_equal(np.asarray(ts.terminated)[kept],
                                  np.asarray(rev.terminated)[kept])  # fmt: skip
    # ...and its observations: a disassembly observation is the assembly one of its state
    # (up to the float rounding of another compiled program).
    observed = jax.vmap(env.observe, in_axes=(0, None))(rev.next_state, params).features
    np.testing.assert_allclose(observed, rev.next_features, atol=1e-6)
    # Within the segment each step starts where the one before ended.
    for field in ("x", "z", "status", "gripper", "closed", "held"):
        np.testing.assert_array_equal(getattr(rev.next_state, field)[:-1],
                                      getattr(rev.state, field)[1:])  # fmt: skip


def test_the_reversed_disassembly_played_open_loop_builds_the_structure():
    """The kept actions, played in order from the disassembly's last state (every brick in
    the tray), assemble the structure in the assembly world."""
    reversal, params, _, rev = gripper_rollout()
    kept = np.flatnonzero(np.asarray(rev.weight))
    start = jax.tree.map(lambda x: x[0], rev.state)
    assert (np.asarray(start.status)[1:] == TRAY).all()

    def play(state, action):
        state, ts = reversal.assembly.step(state, action, params)
        return state, (ts.extras["task_reward"], ts.terminated)

    end, (reward, terminated) = jax.lax.scan(play, start, rev.action[kept])
    assert bool(terminated[-1]) and not np.asarray(terminated)[:-1].any()
    assert float(reward.sum()) == pytest.approx(0.1 * len(ORDER))
    assert bool(reversal.assembly.is_done_state(end, params))


def test_a_release_that_made_a_brick_fall_is_dropped():
    reversal, params, traj, looped = gripper_rollout(drop=ORDER[0])
    # The check alone, without dropping loops (below).
    reversal = dataclasses.replace(reversal, drop_loops=False)
    rev = jax.jit(reversal.reverse)(traj, params)
    dropped = np.flatnonzero(np.asarray(rev.effective) & (np.asarray(rev.weight) == 0))
    assert len(dropped) == 1
    t = int(rev.source[dropped[0]])
    brick = ORDER[0]
    # The step dropped is the release in the air: the brick fell to the table, loose...
    assert int(traj.state.status[t, brick]) == HELD
    assert int(traj.next_state.status[t, brick]) == LOOSE
    assert float(traj.state.z[t, brick]) - float(traj.next_state.z[t, brick]) > 3.0
    # ...so the grasp that would undo it closes on nothing: it does not fall upward.
    before = jax.tree.map(lambda x: x[t], traj.next_state)
    after = jax.tree.map(lambda x: x[t], traj.state)
    action = rev.action[dropped[0]]
    np.testing.assert_array_equal(action, [0.0, 0.0, 0.0])  # a placeholder, not the grasp
    grasp = jnp.array([0.0, 0.0, 1.0])
    assert not bool(reversal.replays(before, grasp, after, params))
    assert int(reversal.assembly.dynamics(before, grasp, params).held) == -1
    assert float(rev.reward[dropped[0]]) == 0.0
    # Every other step, the grasp of the loose brick from the table included, is kept.
    candidates = int(np.asarray(rev.effective).sum())
    assert float(rev.kept_fraction) == pytest.approx((candidates - 1) / candidates)
    # The detour is a loop: holding the brick up in the air, the release, the way down,
    # the grasp from the table and the way up end in the state they began in, so with
    # loops dropped all of it goes (the release the check dropped among them).
    kept = set(np.asarray(rev.source)[np.asarray(rev.weight) > 0].tolist())
    still = set(np.asarray(looped.source)[np.asarray(looped.weight) > 0].tolist())
    out = np.array(sorted(kept - still | {t}))
    assert still <= kept and len(out) > 2
    np.testing.assert_array_equal(np.diff(out), 1)  # one run of disassembly steps
    np.testing.assert_array_equal(sorted(np.asarray(looped.source)[spliced(looped, len(out))]),
                                  out)  # fmt: skip
    begin = jax.tree.map(lambda x: x[int(out[0])], traj.state)
    end = jax.tree.map(lambda x: x[int(out[-1])], traj.next_state)
    assert bool(close_to(begin, end, jnp.float32(1e-4)))  # up to the moves' float sums
    assert int(begin.status[brick]) == HELD
    assert float(looped.kept_fraction) == pytest.approx((candidates - len(out)) / candidates)


def test_a_reversed_release_ends_where_the_assembly_world_leaves_the_tip():
    """Grasps 0.3 studs off the grasp point centre the tip. Reversed, each release ends on
    the grasp point, as the assembly world's release leaves it, and the reversed approach
    starts there: every kept step then replays exactly. Without following the releases,
    the reversed releases end 0.3 studs off."""
    env, params = gripper.make("disassembly", "5")
    traj = record(env, params, controller(scripted(params, offset=0.3), float(params.max_move)))
    assert int(centring_grasps(traj).sum()) == len(ORDER)
    assembly = GripperAssemblyEnv(max_bricks=env.max_bricks)
    exact = jax.vmap(close_to, in_axes=(0, 0, None))

    def misses(rev):
        kept = np.asarray(rev.weight) > 0
        nxt = jax.vmap(assembly.dynamics, in_axes=(0, 0, None))(rev.state, rev.action, params)
        return int((~np.asarray(exact(nxt, rev.next_state, jnp.float32(1e-4))))[kept].sum())

    followed = jax.jit(GripperReversal.of(env).reverse)(traj, params)
    kept = int(np.asarray(followed.weight).sum())
    assert kept == int(np.asarray(followed.effective).sum())  # all kept...
    assert misses(followed) == 0  # ...and each lands where the next starts, exactly
    for field in ("x", "z", "status", "gripper", "closed", "held"):
        np.testing.assert_array_equal(getattr(followed.next_state, field)[:-1],
                                      getattr(followed.state, field)[1:])  # fmt: skip
    old = jax.jit(GripperReversal.of(env, follow_releases=False).reverse)(traj, params)
    assert int(np.asarray(old.weight).sum()) == kept  # kept within the tolerance...
    assert misses(old) == len(ORDER)  # ...but each reversed release lands elsewhere
    # The kept actions, played open loop from the disassembly's end, build the structure.
    assert builds(assembly, params, followed)


def builds(assembly, params, rev):
    """Whether ``rev``'s kept actions, played open loop by ``assembly``'s rule from its
    first state, assemble the structure."""

    def play(state, action):
        return assembly.dynamics(state, action, params), None

    start = jax.tree.map(lambda x: x[0], rev.state)
    end, _ = jax.lax.scan(play, start, rev.action[np.asarray(rev.weight) > 0])
    return bool(assembly.is_done_state(end, params))


def spliced(rev, steps):
    """The last ``steps`` positions of ``rev`` (where spliced loops go) and the chain
    before them: each step starts where the one before it ended."""
    head = len(rev.weight) - steps
    tail = np.arange(head, len(rev.weight))
    assert not np.asarray(rev.weight)[tail].any() and np.asarray(rev.cut)[tail].all()
    ends = np.asarray(rev.terminated | rev.cut)[: head - 1]
    for field in ("x", "z", "status", "gripper", "closed", "held"):
        a = np.asarray(getattr(rev.next_state, field))[: head - 1][~ends]
        b = np.asarray(getattr(rev.state, field))[1:head][~ends]
        np.testing.assert_allclose(a, b, atol=1e-4)
    return tail


def test_a_grasp_released_in_place_and_grasped_again_is_a_loop_spliced_out():
    """Released in its slot and grasped again, the first brick makes a loop: reversed, the
    release that completes the assembly, then a grasp of the placed brick, back to the
    state before. Both are spliced out, and the release before them completes the
    assembly instead; the kept actions still build the structure."""
    env, params = gripper.make("disassembly", "5")
    traj = record(env, params, controller(scripted(params, regrasp=True), float(params.max_move)))
    rev = jax.jit(GripperReversal.of(env).reverse)(traj, params)
    grips = np.flatnonzero(np.asarray(traj.state.closed != traj.next_state.closed))
    grasp, release, regrasp = grips[:3]
    np.testing.assert_array_equal(sorted(np.asarray(rev.source)[spliced(rev, 2)]),
                                  [release, regrasp])  # fmt: skip
    kept = np.asarray(rev.weight) > 0
    # The release that completes it is the first grasp's, and it pays the last slot.
    done = np.flatnonzero(np.asarray(rev.terminated))
    assert len(done) == 1 and int(rev.source[done[0]]) == grasp and kept[done[0]]
    assert float(rev.reward[kept].sum()) == pytest.approx(0.1 * len(ORDER))
    every = jax.jit(GripperReversal.of(env, drop_loops=False).reverse)(traj, params)
    assert int((np.asarray(every.weight) > 0).sum()) == int(kept.sum()) + 1
    assert builds(GripperAssemblyEnv(max_bricks=env.max_bricks), params, rev)


def test_loop_steps_drops_nested_and_chained_loops_from_the_first_visit():
    key = jnp.array([0, 1, 2, 1, 0, 3, 4, 3, 5, 5], jnp.uint32)
    same, effective = jnp.zeros(10, jnp.int32), jnp.ones(10, bool)
    np.testing.assert_array_equal(loop_steps(key, same, effective),
                                  [1, 1, 1, 1, 0, 1, 1, 0, 1, 0])  # fmt: skip
    # A state seen again in another episode is no loop, nor is a no-op alone.
    segment = jnp.array([0, 0, 0, 0, 1, 1, 1, 1, 1, 1], jnp.int32)
    np.testing.assert_array_equal(loop_steps(key, segment, effective),
                                  [0, 1, 1, 0, 0, 1, 1, 0, 1, 0])  # fmt: skip
    np.testing.assert_array_equal(loop_steps(key, segment, effective.at[8].set(False)),
                                  [0, 1, 1, 0, 0, 1, 1, 0, 0, 0])  # fmt: skip


def test_a_reversed_episode_starts_as_the_assembly_starts():
    """Taken apart tops first (3, 4, 1, 2), the tray holds brick 2 on top; renamed, the
    reversed episode starts in the assembly's own start state (brick 1 on top), up to
    the tip, and brick 2's moves are brick 1's. Without renaming it starts elsewhere."""
    reversal, params, traj, rev = gripper_rollout()
    start = jax.tree.map(lambda x: x[0], rev.state)
    assembly = reversal.assembly
    reset = assembly.initial_state(params, jax.random.key(0))
    reset = dataclasses.replace(reset, gripper=start.gripper)
    assert bool(close_to(start, reset, jnp.float32(0.0)))
    final = jax.tree.map(lambda x: x[-1], traj.next_state)
    labels = start_labels(final, params.n_bricks)
    np.testing.assert_array_equal(labels, [0, 2, 1, 4, 3])
    # The first brick placed (the last one taken apart: brick 2) is now brick 1.
    first = int(np.flatnonzero(np.asarray(rev.state.held) >= 0)[0])
    assert int(rev.state.held[first]) == 1
    plain = jax.jit(dataclasses.replace(reversal, match_start=False).reverse)(traj, params)
    assert not bool(close_to(jax.tree.map(lambda x: x[0], plain.state), reset,
                             jnp.float32(0.0)))  # fmt: skip
    np.testing.assert_array_equal(plain.weight, rev.weight)
    np.testing.assert_allclose(plain.reward, rev.reward)


def test_the_tolerance_is_never_below_the_grasp_tolerance():
    env, params = gripper.make("disassembly", "5", grasp_tolerance=0.4)
    assert float(GripperReversal.of(env).tolerance_in(params)) == pytest.approx(0.4)
    assert float(GripperReversal.of(env, 0.1).tolerance_in(params)) == pytest.approx(0.4)
    assert float(GripperReversal.of(env, 0.75).tolerance_in(params)) == 0.75


# -- Reverse RL through the protocol -----------------------------------------------------------

GAUSSIAN = PPOConfig(total_timesteps=128, num_envs=4, num_steps=16, minibatch_size=32,
                     update_epochs=1, hidden=(16,), head="gaussian", eval_episodes=2)  # fmt: skip
"""A tiny Gaussian learner for both directions."""


def gaussian_rrl(**settings):
    return RRLConfig(ppo=GAUSSIAN, disassembly_head="gaussian", assembly_head="gaussian",
                     **settings)  # fmt: skip


def test_the_assembly_batch_of_a_gripper_rollout():
    reversal, params, traj, rev = gripper_rollout(drop=ORDER[0])
    env = reversal.assembly
    learner = Learner.of(GAUSSIAN, env)
    state = learner.init(jax.random.key(0)[None])
    weights = jax.tree.map(lambda x: x[0], state.params)
    column = jax.tree.map(lambda x: x[:, None], traj)  # [T, E = 1]
    batch, steps, fixed = jax.jit(corrected.corrected_batch, static_argnums=(1, 3))(
        column, learner, weights, reversal, params
    )
    assert batch.action.shape == (traj.reward.shape[0], 1, 3) and fixed.shape == (0, 1)
    np.testing.assert_array_equal(batch.weight, steps.weight)
    assert np.isfinite(np.asarray(batch.log_prob)).all()
    assert np.isfinite(np.asarray(batch.advantage)).all()
    # The batch's reversal is the column's: the air detour is a loop, spliced out.
    assert float(steps.kept_fraction) == pytest.approx(float(rev.kept_fraction))
    assert float(steps.kept_fraction) < 0.95


def test_make_rrl_train_takes_a_gripper_disassembly_env_and_refuses_the_brick_world_s_parts():
    env, params = gripper.make("disassembly", "5")
    trainer = make_rrl_train(gaussian_rrl(), env, params)
    assert isinstance(trainer.reversal, GripperReversal)
    assert trainer.assembly_env == trainer.reversal.assembly
    assert trainer.learner("assembly").spec.feature_size == env.feature_size
    with pytest.raises(ValueError, match="reversal 'reference' is the brick world's"):
        make_rrl_train(gaussian_rrl(reversal="reference"), env, params)
    with pytest.raises(ValueError, match="repairs are the brick world's"):
        make_rrl_train(gaussian_rrl(repairs=True), env, params)
    with pytest.raises(ValueError, match="needs the gaussian head"):
        make_rrl_train(RRLConfig(ppo=GAUSSIAN), env, params)


def test_gripper_fine_tuning_acts_on_the_task_reward_alone_and_has_no_repairs():
    """Fine-tuning in the gripper world: its rollouts pay the task's reward without the
    disassembly learner's shaping, its metrics hold no brick repairs, and the brick
    world's own repairs are refused in one line. Traced, not compiled."""
    env, params = gripper.make("disassembly", "5", reach_shaping=1.0, carry_shaping=0.5)
    trainer = make_finetune_train(gaussian_rrl(finetune=64, finetune_episode_steps=0), env,
                                  params)  # fmt: skip
    assert isinstance(trainer.reversal, GripperReversal)
    training = trainer.training_params
    assert (float(training.reach_shaping), float(training.carry_shaping)) == (0.0, 0.0)
    assert (float(params.reach_shaping), float(params.carry_shaping)) == (1.0, 0.5)
    assert int(training.max_steps) == int(params.max_steps)
    runner = jax.tree.map(lambda x: x[0], trainer.init(jax.random.key(0)[None]))
    shapes = jax.eval_shape(trainer.metric_shapes, runner)
    assert {"finetune/losses/policy_loss", "assembly/eval/success_rate"} <= set(shapes)
    assert not [k for k in shapes if k.startswith("finetune/rollout/") and "repair" in k]
    assert "finetune/rollout/landed_elsewhere" not in shapes
    with pytest.raises(ValueError, match="own repairs are the brick world's"):
        make_finetune_train(gaussian_rrl(finetune=64, own_repairs=True), env, params)


@pytest.mark.slow  # about 2 minutes of CPU: the gripper world's two learners compile
def test_reverse_rl_runs_in_the_gripper_world_and_reports_its_kept_fraction():
    env, params = gripper.make("disassembly", "5", max_steps=20)
    trainer = make_rrl_train(gaussian_rrl(), env, params)
    _, metrics, finals = trainer(jax.random.key(0))
    kept = np.asarray(metrics["reversal/kept_fraction"])
    assert kept.shape == (1, 2) and ((kept >= 0) & (kept <= 1)).all()
    assert set(finals) == {"assembly", "disassembly"}


def test_reverse_rl_learns_to_shut_the_drawer_from_opening_it():
    """The example world, written against the protocol alone: Reverse RL's shutting
    policy, which never acted in the shutting world, shuts the drawer in every seed."""
    out = drawer_world().train(seeds=2)
    finals = out["finals"]
    np.testing.assert_array_equal(finals["assembly"].success, True)
    np.testing.assert_allclose(finals["assembly"].return_normalized, 1.0, rtol=1e-5)
    np.testing.assert_array_equal(out["metrics"]["reversal/kept_fraction"], 1.0)
