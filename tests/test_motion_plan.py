"""The inverted plan through a world's reversal (reverse_rl.studies.motion_plan), on the
scripted clean disassembly of the 5-brick gripper world of test_reversal."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reverse_rl import gripper
from reverse_rl.studies.motion_plan import evaluate_plan, greedy_steps, invert, replay_plan
from test_reversal import gripper_rollout


@functools.cache
def outcomes():
    """``(params, plan, from_end, from_resets, empty)``: the scripted disassembly's plan,
    its replay from where the disassembly ended (the same tip start), its replays from 4
    assembly resets, and the replay of the same plan marked not found; one compiled call."""
    reversal, params, traj, _ = gripper_rollout()
    start = jax.tree.map(lambda x: x[-1], traj.next_state).replace(step_count=jnp.int32(0))

    @jax.jit
    def run(traj, params, start, key):
        plan = invert(reversal, traj, params, jnp.bool_(True))
        empty = invert(reversal, traj, params, jnp.bool_(False))
        env = reversal.assembly
        from_end, nothing = (replay_plan(env, params, p, start) for p in (plan, empty))
        return plan, from_end, evaluate_plan(env, params, plan, key, 4), nothing

    return params, *run(traj, params, start, jax.random.key(3))


def test_a_scripted_disassembly_inverted_builds_the_structure_from_the_same_tip_start():
    _, plan, from_end, _, _ = outcomes()
    assert bool(plan.found)
    valid = np.asarray(plan.valid)
    count = int(valid.sum())
    # The kept steps packed at the front, then padding of zeros.
    assert count > 0 and valid[:count].all() and not valid[count:].any()
    assert not np.asarray(plan.action)[count:].any()
    # From where the disassembly ended (every brick in the tray, the tip where it let the
    # last one go), played open-loop, the plan builds the structure with its last action.
    assert bool(from_end.success)
    assert float(from_end.return_normalized) == pytest.approx(1.0)
    assert int(from_end.length) == count


def test_a_plan_not_found_plays_nothing():
    _, _, _, _, empty = outcomes()
    assert not bool(empty.success) and int(empty.length) == 0
    assert float(empty.return_normalized) == 0.0


def test_replays_from_assembly_resets_are_scored_on_the_task_alone():
    """From resets the tip starts elsewhere in the tray zone: the plan is played the same
    (every action once), whatever it builds."""
    _, plan, _, from_resets, _ = outcomes()
    assert from_resets.success.shape == (4,)
    np.testing.assert_array_equal(from_resets.length, int(np.asarray(plan.valid).sum()))
    ret = np.asarray(from_resets.return_normalized)
    assert ((ret >= -1.0) & (ret <= 1.0)).all()
    np.testing.assert_array_equal(np.asarray(from_resets.success), np.isclose(ret, 1.0))


def test_a_greedy_episode_is_frozen_after_its_end():
    env, params = gripper.make("disassembly", "5", max_steps=6)

    def still(key, obs):  # opens the open fingers in place: never takes effect
        return jnp.array([0.0, 0.0, -1.0], jnp.float32)

    steps, success = jax.jit(greedy_steps, static_argnums=(0, 2, 4))(
        env, params, still, jax.random.key(0), 9
    )
    assert not bool(success)
    np.testing.assert_array_equal(steps.truncated, np.arange(9) == 5)
    assert not np.asarray(steps.effective).any() and not np.asarray(steps.terminated).any()


@pytest.mark.slow  # a brick-world program compiles: 45 s on the loaded 2-core machine
def test_the_derived_plan_of_the_brick_world_is_still_its_own_planner_s():
    """``plan`` dispatches on the world: a brick-world program's plan is the brick
    world's (placements: int32 effects), evaluated on the run's episodes per seed."""
    from reverse_rl.experiments import driver
    from reverse_rl.experiments.factory import build_trainer
    from reverse_rl.experiments.resolve import study_config
    from reverse_rl.studies.derived import DERIVED
    from reverse_rl.studies.job import smoke

    config = smoke(study_config("5", "rrl", "fast", (100, 200), rules="physical"))
    batched, runner = driver.start_runs([build_trainer(config)], (100, 200))
    found, stats = DERIVED["plan"](batched, runner, (100, 200), 1)
    assert found["plan/found"].shape == (2, 1)
    assert config.ppo is not None and stats.success.shape == (2, config.ppo.eval_episodes)
    assert np.asarray(stats.last_effect).dtype == np.int32
