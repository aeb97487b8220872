"""The reversal of disassembly rollouts into assembly experience."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from reverse_rl.agents.rollout import make_transition
from reverse_rl.agents.rrl.corrected import (
    kept_fraction,
    repair_rollout,
    replays,
    reverse_rollout,
    segment_permutation,
)
from reverse_rl.agents.rrl.published import reverse_rollout_reference, stale_augmentation
from reverse_rl.agents.rrl.trainer import make_rrl_train
from reverse_rl.env import AssemblyEnv, AutoReset, effects, make
from reverse_rl.env import rules as R
from reverse_rl.structures import load, random_structure

# Brick 3 sits on 1 and brick 4 on 2 in the 5-brick preset.
FIVE = load("5")


# The reversal's pieces compiled once per environment (environments are hashable config):
# run eagerly, their vmaps dispatch op by op for a minute and more.
reverse_jit = jax.jit(reverse_rollout, static_argnums=1)
repair_jit = jax.jit(repair_rollout, static_argnums=2)
replays_jit = jax.jit(replays, static_argnums=3)


@functools.cache
def jitted_step(env):
    """One compiled step per environment (environments are hashable config)."""
    return jax.jit(env.step)


def scripted_rollout(env, params, bricks, skip=0, branches=(0, 0)):
    """A disassembly rollout column ``[T]`` of scripted bricks (target and position
    ``branches``), as ``collect_rollout`` stores it; the first ``skip`` steps are played
    but not kept (so the kept column can start in the middle of an episode)."""
    wrapped = AutoReset(env)
    state, ts = wrapped.reset(jax.random.key(0), params)
    step = jitted_step(wrapped)
    rows = []
    for brick in bricks:
        obs, before = ts.observation, state.env_state
        action = jnp.array([brick, *branches], jnp.int32)
        state, ts = step(state, action, params)
        zero = jnp.float32(0.0)
        rows.append(make_transition(before, obs, obs.action_mask, action, zero, zero, ts, params,
                                    jnp.bool_(False)))  # fmt: skip
    return jax.tree.map(lambda *x: jnp.stack(x), *rows[skip:])


def assembly_env_for(env):
    return AssemblyEnv(max_bricks=env.max_bricks, rules=env.rules, mask=env.mask)


def test_segment_permutation_reverses_each_episode_alone():
    done = jnp.array([False, False, True, False, True, False, False])
    perm, starts = segment_permutation(done)
    np.testing.assert_array_equal(perm, [2, 1, 0, 4, 3, 6, 5])
    np.testing.assert_array_equal(starts, [True, False, False, True, False, True, False])


@pytest.mark.parametrize("mask", ["none", "feasible"])
def test_hand_built_reference_rollout(mask):
    env, params = make("disassembly", FIVE, rules="reference", mask=mask)
    # Episode 1: a failed removal (1 carries 3), four removals, the extra final step.
    # Episode 2: a removal, a failed one, a removal; the rollout ends mid-episode.
    traj = scripted_rollout(env, params, [1, 3, 4, 1, 2, 0, 4, 1, 3])
    assert traj.terminated.tolist() == [False] * 5 + [True] + [False] * 3
    rev = reverse_jit(traj, assembly_env_for(env), params)

    np.testing.assert_array_equal(rev.source, [5, 4, 3, 2, 1, 0, 8, 7, 6])
    np.testing.assert_array_equal(rev.weight, [0, 1, 1, 1, 1, 0, 1, 0, 1])
    np.testing.assert_array_equal(rev.action[1:5], [[2, 0, 6], [1, 0, 2], [4, 2, 5], [3, 1, 3]])
    np.testing.assert_array_equal(rev.action[np.array([6, 8])], [[3, 1, 3], [4, 2, 5]])
    np.testing.assert_allclose(rev.reward, 0.1 * np.asarray(rev.weight), rtol=1e-6)
    # Placing 3 completes episode 1; placing 4 completes episode 2.
    np.testing.assert_array_equal(rev.terminated, [0, 0, 0, 0, 1, 0, 0, 0, 1])
    # Each reversed segment's last position closes it: the trailing no-op at the full
    # structure of episode 1 (weight 0) and nothing in episode 2, which terminated.
    np.testing.assert_array_equal(rev.cut, [0, 0, 0, 0, 0, 1, 0, 0, 0])
    # The extra step at the empty structure is a no-op that must not carry a bogus
    # action into the data: it holds an allowed placeholder and no weight.
    assert bool(rev.obs.action_mask[0][tuple(np.asarray(rev.action[0]))])


def test_segment_cut_by_the_rollout_start_is_bootstrapped():
    env, params = make("disassembly", FIVE, rules="physical")
    # Keep only the steps after the first removal: the column opens mid-episode.
    traj = scripted_rollout(env, params, [3, 4, 1, 2, 4, 2], skip=1)
    assert traj.terminated.tolist() == [False, False, True, False, False]
    rev = reverse_jit(traj, assembly_env_for(env), params)
    np.testing.assert_array_equal(rev.source, [2, 1, 0, 4, 3])
    # The first segment's assembly never reaches the full structure (brick 3 was
    # removed before the rollout began): open end, bootstrap from its last state.
    np.testing.assert_array_equal(rev.terminated, [0, 0, 0, 0, 1])
    np.testing.assert_array_equal(rev.cut, [0, 0, 1, 0, 0])
    # Physical rules: no extra step, so every step of episode 1 is a placement.
    np.testing.assert_array_equal(rev.weight, [1, 1, 1, 1, 1])


def dragged(traj, t):
    """The column with steps ``t`` and ``t + 1`` merged into one that starts where step
    ``t`` starts and ends where step ``t + 1`` ends: a removal that freed two bricks at
    once, with the second removal's augmented action (what drag makes of a removal)."""

    def merge(x):
        return jnp.concatenate([x[:t], x[t + 1 : t + 2], x[t + 2 :]])

    merged = jax.tree.map(merge, traj)
    start = jax.tree.map(lambda x: x[t], traj)
    return merged.replace(
        state=jax.tree.map(lambda m, s: m.at[t].set(s), merged.state, start.state),
        features=merged.features.at[t].set(start.features),
    )


def test_reversal_drops_exactly_the_steps_that_do_not_replay():
    env, params = make("disassembly", FIVE, rules="physical", mask="feasible")
    asm_env = assembly_env_for(env)
    # Removing 3, then 1 (which carried 3), then 4 and 2: every step replays.
    exact = scripted_rollout(env, params, [3, 1, 4, 2])
    rev = reverse_jit(exact, asm_env, params)
    np.testing.assert_array_equal(rev.weight, [1, 1, 1, 1])
    assert float(kept_fraction(exact, jnp.mean(rev.weight))) == 1.0
    # The same episode with 1 dragged off together with 3 on top of it, then 4 and 2.
    traj = dragged(exact, 0)
    assert traj.effective.tolist() == [True, True, True]
    assert (np.asarray(traj.state.parent[0]) >= 0).sum() == 4  # full, then two bricks fewer
    assert (np.asarray(traj.next_state.parent[0]) >= 0).sum() == 2
    rev = reverse_jit(traj, asm_env, params)
    np.testing.assert_array_equal(rev.source, [2, 1, 0])
    # Placing 1 back does not put 3 back: that step alone is dropped, with no reward
    # and an allowed placeholder; the segment still ends at the full structure.
    np.testing.assert_array_equal(rev.weight, [1, 1, 0])
    np.testing.assert_allclose(rev.reward, [0.1, 0.1, 0.0], atol=1e-6)
    np.testing.assert_array_equal(rev.terminated, [0, 0, 1])
    np.testing.assert_array_equal(rev.cut, [0, 0, 0])
    assert bool(rev.obs.action_mask[2][tuple(np.asarray(rev.action[2]))])
    np.testing.assert_allclose(float(kept_fraction(traj, jnp.mean(rev.weight))), 2 / 3, rtol=1e-6)
    # The check itself, step by step.
    start = jax.tree.map(lambda x: x[0], traj)
    assert not bool(replays_jit(start.next_state, start.augmented_action, start.state, asm_env,
                            params))  # fmt: skip
    one = jax.tree.map(lambda x: x[1], exact)
    assert bool(replays_jit(one.next_state, one.augmented_action, one.state, asm_env, params))


@pytest.mark.parametrize("slip", [0.0, 0.2])
def test_repairs_are_the_reversed_placements_slipped_and_taken_off_again(slip):
    env, params = make("disassembly", FIVE, rules="physical", mask="feasible", slip=slip)
    asm_env = assembly_env_for(env)
    # Episode 1 whole (3, 1, 4, 2), then 3 of episode 2; the rollout ends mid-episode.
    traj = scripted_rollout(env, params, [3, 1, 4, 2, 3])
    rev = reverse_jit(traj, asm_env, params)
    fix = repair_jit(traj, rev, asm_env, params, jax.random.key(1))
    np.testing.assert_array_equal(fix.source, rev.source)
    if slip == 0:
        # No slips, no repair action: nothing to learn, every step weighs 0.
        assert not np.asarray(fix.weight).any()
        return
    step = jitted_step(asm_env)
    for i in range(rev.weight.shape[0]):
        brick, target, position = np.asarray(rev.action[i])
        slipped = jax.tree.map(lambda x, i=i: x[i], fix.state)
        before = jax.tree.map(lambda x, i=i: x[i], rev.state)
        if not float(rev.weight[i]):
            assert not float(fix.weight[i])
            continue
        # The brick sits one position off, on its goal's target, never at its goal...
        assert int(slipped.parent[brick]) == target
        assert abs(int(slipped.position[brick]) - position) == 1
        assert not bool(R.at_goal(slipped, params)[brick])
        others = np.arange(params.goal_parent.shape[0]) != brick
        np.testing.assert_array_equal(slipped.parent[others], before.parent[others])
        # ...where a slip can land it: the placement from ``before`` with the slip drawn.
        lands, where = effects.slip_outcome(before, params, target, position,
                                      jnp.array([0.0, 0.0]), asm_env.rules)  # fmt: skip
        assert bool(lands) and {int(where)} <= {position - 1, position + 1}
        # Its repair is allowed, takes it off for no reward and leads back to ``before``.
        assert float(fix.weight[i]) == 1.0
        np.testing.assert_array_equal(fix.action[i], [brick, brick, 0])
        assert bool(fix.obs.action_mask[i][brick, brick, 0])
        _, ts = step(slipped, fix.action[i], params)
        np.testing.assert_array_equal(ts.observation.features, fix.next_features[i])
        assert float(ts.reward) == float(fix.reward[i]) == 0.0
        # A one-step segment, bootstrapped from the state before the placement.
        assert bool(fix.cut[i]) and not bool(fix.terminated[i])


def test_completion_reward_stays_at_the_completion_of_the_assembly():
    env, params = make("disassembly", FIVE, rules="reference", reward_mode="completion")
    traj = scripted_rollout(env, params, [3, 4, 1, 2, 0])
    # The disassembly's reward comes with its last removal...
    np.testing.assert_allclose(traj.reward, [0, 0, 0, 0.4, 0], atol=1e-6)
    rev = reverse_jit(traj, assembly_env_for(env), params)
    # ...and the assembly's with the placement that completes the structure.
    np.testing.assert_array_equal(rev.source, [4, 3, 2, 1, 0])
    np.testing.assert_allclose(rev.reward, [0, 0, 0, 0, 0.4], atol=1e-6)
    np.testing.assert_array_equal(rev.terminated, [0, 0, 0, 0, 1])


def test_reference_reversal_flips_the_whole_buffer_with_stale_actions():
    env, params = make("disassembly", FIVE, rules="reference")
    traj = scripted_rollout(env, params, [3, 1, 4, 0, 1, 2, 0, 4])
    none = jnp.full((3,), -1, jnp.int32)
    stale, channel = stale_augmentation(traj, jnp.zeros(2, jnp.int32), none)
    # 1 after 3 succeeds; 0 (the base) fails and keeps 4's values.
    np.testing.assert_array_equal(stale[:4], [[3, 1, 3], [1, 0, 2], [4, 2, 5], [0, 2, 5]])
    np.testing.assert_array_equal(channel, stale[-1, 1:])
    rev = reverse_rollout_reference(traj, stale, assembly_env_for(env), params,
                                    env.initial_state(params))  # fmt: skip
    np.testing.assert_array_equal(rev.source, np.arange(8)[::-1])
    np.testing.assert_array_equal(rev.weight, np.ones(8))
    np.testing.assert_array_equal(rev.action, np.asarray(stale)[::-1])
    # GAE cuts flipped position i at original step T-1-i's done (the rollout's last done
    # at the last position), as the published second buffer's episode starts make it.
    done = np.asarray(traj.terminated | traj.truncated)
    np.testing.assert_array_equal(rev.terminated, np.r_[done[::-1][:-1], done[-1:]])
    # A done step stored the next episode's first observation (the built structure).
    last = int(np.flatnonzero(done)[0])
    np.testing.assert_array_equal(rev.state.parent[7 - last], params.goal_parent)


def test_stale_augmentation_starts_from_the_channel_and_follows_evaluations():
    env, params = make("disassembly", FIVE, rules="reference")
    traj = scripted_rollout(env, params, [0, 3, 0, 0])  # fail, remove 3, fail, fail
    traj = traj.replace(restarted=jnp.array([False, True, False, False]))
    evaluation = jnp.array([4, 2, 5], jnp.int32)
    stale, channel = stale_augmentation(traj, jnp.array([6, 6], jnp.int32), evaluation)
    # Before any removal the channel's first value; 3's removal; then what the
    # evaluation after step 1 left.
    np.testing.assert_array_equal(stale[:, 1:], [[6, 6], [1, 3], [2, 5], [2, 5]])
    np.testing.assert_array_equal(channel, [2, 5])
    # An evaluation that removed nothing leaves the channel alone.
    stale, _ = stale_augmentation(traj, jnp.array([6, 6], jnp.int32), jnp.full((3,), -1))
    np.testing.assert_array_equal(stale[:, 1:], [[6, 6], [1, 3], [1, 3], [1, 3]])
    # A channel that hears every step: failed removals keep their own sampled branches.
    sent, _ = stale_augmentation(traj, jnp.array([6, 6], jnp.int32), evaluation, "every_step")
    want = np.asarray(traj.action).copy()
    want[1] = [3, 1, 3]
    np.testing.assert_array_equal(sent, want)


def test_every_step_reset_stores_the_10_brick_published_pattern():
    # The 10-brick published buffers (benchmarks/published_buffers.py): a removal stores its
    # goal (parent, position), a failed removal its sampled branches, and the failed step
    # that ends an episode (0, 0).
    env, params = make("disassembly", load("10"), rules="reference")
    # 1 fails (3 sits on it), nine removals, the extra final step, then 9 and 1 (a failure).
    bricks = [1, 9, 7, 4, 2, 8, 6, 5, 3, 1, 0, 9, 1]
    traj = scripted_rollout(env, params, bricks, branches=(5, 4))
    done = np.asarray(traj.terminated | traj.truncated)
    np.testing.assert_array_equal(np.flatnonzero(done), [10])
    goal = dict(enumerate(np.stack([params.goal_parent, params.goal_position], 1).tolist()))
    ok = np.asarray(traj.effective)
    want = [[b, *goal[b]] if ok[t] else [b, 5, 4] for t, b in enumerate(bricks)]
    want[10] = [0, 0, 0]
    none = jnp.full((3,), -1, jnp.int32)
    start = jnp.array([6, 6], jnp.int32)
    stored, channel = stale_augmentation(traj, start, none, "every_step_reset")
    np.testing.assert_array_equal(stored, want)
    # Plain every_step keeps the sampled branches at the episode's end too.
    sampled, _ = stale_augmentation(traj, start, none, "every_step")
    differs = np.any(np.asarray(sampled) != np.asarray(stored), axis=1)
    np.testing.assert_array_equal(np.flatnonzero(differs), [10])
    np.testing.assert_array_equal(np.asarray(sampled)[10], [0, 5, 4])
    # An evaluation's episodes end in resets too: the channel it leaves is (0, 0).
    evaluation = jnp.array([4, 2, 5], jnp.int32)
    np.testing.assert_array_equal(channel, [5, 4])
    last = traj.replace(restarted=jnp.zeros_like(done).at[-1].set(True))
    _, after = stale_augmentation(last, start, evaluation, "every_step_reset")
    np.testing.assert_array_equal(after, [0, 0])


PADDED = 7
"""Random structures are padded to one size so that their programs compile once."""


def random_column(structure, rules, seed, length):
    env, params = make("disassembly", structure, rules=rules, max_bricks=PADDED)
    rng = np.random.default_rng(seed)
    bricks = rng.integers(0, structure.n_bricks, size=length).tolist()
    return env, params, scripted_rollout(env, params, bricks)


# Each example compiles its own shapes: six of them cover both rule sets and several sizes.
@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(2, 7),
    seed=st.integers(0, 10_000),
    rules=st.sampled_from(["reference", "physical"]),
)
def test_weighted_reversed_transitions_replay_in_the_assembly_env(n, seed, rules):
    structure = random_structure(n, seed)
    _, params, traj = random_column(structure, rules, seed, length=24)
    asm_env = AssemblyEnv(max_bricks=PADDED, rules=rules, mask="feasible")
    rev = reverse_jit(traj, asm_env, params)
    weighted = np.flatnonzero(np.asarray(rev.weight))
    effective = np.flatnonzero(np.asarray(traj.effective))
    # Exactly the effective disassembly steps, with their two states swapped.
    assert sorted(np.asarray(rev.source)[weighted].tolist()) == effective.tolist()
    src = np.asarray(rev.source)
    # The reversal's states are the rollout's own, swapped, and its features theirs.
    np.testing.assert_array_equal(rev.state.parent, traj.next_state.parent[src])
    np.testing.assert_array_equal(rev.next_state.parent, traj.state.parent[src])
    np.testing.assert_array_equal(jax.vmap(R.features)(rev.state), rev.obs.features)
    np.testing.assert_array_equal(rev.obs.features[weighted], traj.next_features[src[weighted]])
    np.testing.assert_array_equal(rev.next_features[weighted], traj.features[src[weighted]])
    step = jitted_step(asm_env)
    for i in weighted:
        start = jax.tree.map(lambda x, i=i: x[i], rev.state)
        allowed = rev.obs.action_mask[i][tuple(np.asarray(rev.action[i]))]
        assert bool(allowed), "the assembly's feasible mask forbids the reversed action"
        _, ts = step(start, rev.action[i], params)
        np.testing.assert_array_equal(ts.observation.features, rev.next_features[i])
        assert float(ts.reward) == pytest.approx(float(rev.reward[i]))
        assert bool(ts.terminated) == bool(rev.terminated[i])
        assert bool(ts.extras["effective"])
    # Every segment ends closed: terminated or cut at its last position.
    done = np.asarray(traj.terminated | traj.truncated)
    _, starts = segment_permutation(jnp.asarray(done))
    ends_at = np.flatnonzero(np.asarray(starts))  # reversed segments end where steps started
    last_positions = [int(np.flatnonzero(src == t)[0]) for t in ends_at]
    closed = np.asarray(rev.terminated | rev.cut)
    assert closed[last_positions].all()


def test_reversal_is_vmappable_over_columns():
    env, params = make("disassembly", FIVE)
    a = scripted_rollout(env, params, [3, 4, 1, 2, 0, 4])
    b = scripted_rollout(env, params, [4, 3, 2, 1, 0, 0])
    both = jax.tree.map(lambda x, y: jnp.stack([x, y], axis=1), a, b)
    rev = jax.jit(jax.vmap(reverse_rollout, in_axes=(1, None, None), out_axes=1),
                  static_argnums=1)(both, assembly_env_for(env), params)  # fmt: skip
    single = reverse_jit(b, assembly_env_for(env), params)
    np.testing.assert_array_equal(rev.action[:, 1], single.action)
    np.testing.assert_array_equal(rev.weight[:, 1], single.weight)


@pytest.mark.slow
def test_rrl_learns_5_brick_assembly_from_disassembly():
    """The paper's budget (50k steps, SB3 defaults, no mask): the assembly policy, which
    never acted in the assembly environment, completes the assembly."""
    from reverse_rl.agents.config import RRLConfig
    from reverse_rl.agents.rrl.trainer import make_rrl_train
    from reverse_rl.env import make

    trainer = make_rrl_train(RRLConfig(), *make("disassembly", "5"))
    _, metrics, finals = trainer(jax.random.split(jax.random.key(1), 2))
    assembly = finals["assembly"]
    assert bool(assembly.success.all()), assembly.return_normalized
    np.testing.assert_array_equal(assembly.length, 4)  # N - 1 placements, no wasted step
    assert metrics["assembly/eval/return_normalized"].shape == (2, trainer.config.num_updates)


def test_corrected_rrl_fast_preset_builds_five_bricks_in_every_seed():
    """The default suite's learning test: corrected RRL with the fast preset (masked,
    AWR, joint head, its 10k-step budget) builds the 5-brick structure in every seed,
    from disassembly experience alone. Four seeds: the first four of the eight that all
    built it when written (each seed's run depends on its key alone), at half the
    eight's running time."""
    from reverse_rl.agents.config import RRLConfig
    from reverse_rl.env import from_world
    from reverse_rl.experiments.presets import FAST
    from reverse_rl.world import World

    world = World(structure="5").resolved(FAST.rules, FAST.mask)  # type: ignore[arg-type]
    ppo = FAST.ppo_config(world, "rrl")
    config = RRLConfig.of(FAST.rrl_settings("corrected", ppo), ppo)
    env, params = from_world("disassembly", world, max_bricks=FAST.pad(5))
    assert (env.max_bricks, env.mask) == (10, "feasible")
    trainer = make_rrl_train(config, env, params)
    _, _, finals = trainer(jax.random.split(jax.random.key(0), 8)[:4])
    assembly = finals["assembly"]
    np.testing.assert_array_equal(assembly.success, True)
    np.testing.assert_array_equal(assembly.length, 4)


@pytest.mark.slow  # about 70 s of CPU under load: over the default suite's budget
def test_fast_preset_builds_a_30_brick_structure_with_the_brick_conditioned_head(tmp_path):
    """Above 25 bricks the fast preset's assembly head is the brick-conditioned chain and
    its budget grows with the size (30k steps here); corrected RRL builds a random 30-brick
    structure with it (one seed, to stay short; 2 of 2 seeds passed when written)."""
    from reverse_rl.agents.config import RRLConfig
    from reverse_rl.env import from_world
    from reverse_rl.experiments.presets import FAST
    from reverse_rl.structures import save
    from reverse_rl.world import World

    path = tmp_path / "random-30.json"
    save(random_structure(30, seed=1), path)
    world = World(structure=str(path)).resolved(FAST.rules, FAST.mask)  # type: ignore[arg-type]
    ppo = FAST.ppo_config(world, "rrl")
    assert ppo.total_timesteps == 30_000
    config = RRLConfig.of(FAST.rrl_settings("corrected", ppo), ppo)
    assert config.assembly_head == "brick-conditioned"
    env, params = from_world("disassembly", world)
    trainer = make_rrl_train(config, env, params)
    _, _, finals = trainer(jax.random.split(jax.random.key(0), 2)[:1])
    np.testing.assert_array_equal(finals["assembly"].success, True)
    np.testing.assert_array_equal(finals["assembly"].length, 29)


@pytest.mark.slow  # about 20 s; the head's masks and sampling are tested in test_distributions
def test_brick_conditioned_head_learns_ten_bricks_in_the_default_budget():
    """The default suite's learning test of the brick-conditioned head: corrected RRL with
    the fast preset and its 10k budget, the head swapped in, builds the 10-brick preset."""
    from reverse_rl.agents.config import RRLConfig
    from reverse_rl.env import from_world
    from reverse_rl.experiments.presets import FAST
    from reverse_rl.world import World

    world = World(structure="10").resolved(FAST.rules, FAST.mask)  # type: ignore[arg-type]
    ppo = FAST.ppo_config(world, "rrl")
    settings = dataclasses.replace(FAST.rrl_settings("corrected", ppo),
                                   assembly_head="brick-conditioned")  # fmt: skip
    config = RRLConfig.of(settings, ppo)
    env, params = from_world("disassembly", world)
    trainer = make_rrl_train(config, env, params)
    _, _, finals = trainer(jax.random.split(jax.random.key(0), 2))
    np.testing.assert_array_equal(finals["assembly"].success, True)
    np.testing.assert_array_equal(finals["assembly"].length, 9)


@pytest.mark.slow  # corrected RRL's learning test is above; the repairs' reversal is tested above
def test_with_repairs_reverse_rl_builds_through_slips():
    """Five bricks under physical rules where a fifth of the correct placements slip: the
    fast preset's Reverse RL (entity network, repairs), which never acted in the assembly
    world, builds the structure in every evaluation episode, repairing as it goes."""
    from reverse_rl.experiments import driver
    from reverse_rl.experiments.factory import build_trainer
    from reverse_rl.experiments.resolve import train_config

    cfg = train_config({"structure": "5", "algo": "rrl", "preset": "fast", "rules": "physical",
                        "slip": 0.2, "seeds": 1})  # fmt: skip
    trainer = build_trainer(cfg)
    assert trainer.config.repairs and trainer.config.ppo.network == "entity"
    batched, runner = driver.start_runs([trainer], cfg.seed_values)
    _, metrics, finals = driver.run_to_end(batched, runner, int(trainer.config.num_updates))
    assert float(np.nanmean(metrics["reversal/repair_fraction"])) > 0.5
    stats = finals["assembly"]
    assert stats.success.shape == (1, 20) and bool(stats.success.all())
    # Some episodes needed a repair: longer than the four placements of a clean build.
    assert float(stats.length.max()) > 4
