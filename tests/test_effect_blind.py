"""Reverse RL told nothing about the world's effects: repairs from what its own placements did."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reverse_rl.agents.rollout import make_transition
from reverse_rl.agents.rrl.corrected import observed_repairs, slipped_repair
from reverse_rl.env import AutoReset, effects, make
from reverse_rl.env import rules as R
from reverse_rl.structures import load

# Bricks 1 and 2 sit on the base, 3 on 1 and 4 on 2.
FIVE = load("5")


# Compiled once per environment: eagerly, the vmapped checks run op by op for a minute.
repairs_of = jax.jit(observed_repairs, static_argnums=1)


def goal_action(params, brick):
    return jnp.array([brick, params.goal_parent[brick], params.goal_position[brick]], jnp.int32)


def own_rollout(slip):
    """The assembly learner's own rollout column ``[4]`` as ``collect_rollout`` stores it:
    bricks 1 to 4 placed at their goals in a world that slips with chance ``slip``."""
    env, params = make("assembly", FIVE, rules="physical", mask="feasible", slip=slip)
    wrapped = AutoReset(env)
    state, ts = wrapped.reset(jax.random.key(0), params)
    step = jax.jit(wrapped.step)
    rows = []
    for brick in (1, 2, 3, 4):
        obs, before = ts.observation, state.env_state
        action = goal_action(params, brick)
        state, ts = step(state, action, params)
        zero = jnp.float32(0.0)
        rows.append(make_transition(before, obs, obs.action_mask, action, zero, zero, ts, params,
                                    jnp.bool_(False)))  # fmt: skip
    return env, params, jax.tree.map(lambda *x: jnp.stack(x), *rows)


def slipped_at(traj, i, env, params):
    """``traj`` with step ``i``'s placement landed one position off, as a slip lands it."""
    before = jax.tree.map(lambda x: x[i], traj.state)
    slip = jax.jit(slipped_repair, static_argnums=3)
    landed, _, ok = slip(before, traj.action[i], jnp.bool_(True), env, params, jnp.float32(0.0))
    assert bool(ok)
    next_state = jax.tree.map(lambda all_, one: all_.at[i].set(one), traj.next_state, landed)
    return traj.replace(next_state=next_state)


# A world whose placements slip so rarely that these never do, but where the repair exists.
RARELY = 1e-6


def test_observed_repairs_take_off_only_the_placements_that_landed_elsewhere():
    env, params, traj = own_rollout(slip=RARELY)
    clean = repairs_of(traj, env, params)
    # Every placement landed at its goal: nothing to repair.
    assert bool(traj.effective.all())
    assert not np.asarray(clean.weight).any()

    slipped = slipped_at(traj, 2, env, params)
    fix = repairs_of(slipped, env, params)
    np.testing.assert_array_equal(fix.weight, [0, 0, 1, 0])
    np.testing.assert_array_equal(fix.action[2], [3, 3, 0])
    assert bool(fix.obs.action_mask[2][3, 3, 0])
    # The repair goes from where the brick landed back to the state before the placement,
    # for no reward, one step bootstrapped from there.
    landed = jax.tree.map(lambda x: x[2], slipped.next_state)
    np.testing.assert_array_equal(jax.tree.map(lambda x: x[2], fix.state).parent, landed.parent)
    assert not bool(R.at_goal(landed, params)[3])
    np.testing.assert_array_equal(fix.next_features[2], traj.features[2])
    assert float(fix.reward[2]) == 0.0
    assert bool(fix.cut[2]) and not bool(fix.terminated[2])


def test_the_world_s_own_slips_are_repaired():
    # Under this key brick 1 slips to position 3 at once, and brick 2 then cannot go to 6.
    env, params, traj = own_rollout(slip=0.2)
    placed = jax.vmap(lambda s, b: R.at_goal(s, params)[b])(traj.next_state, traj.action[:, 0])
    np.testing.assert_array_equal(traj.effective, [1, 0, 1, 0])
    np.testing.assert_array_equal(placed, [0, 0, 1, 0])
    fix = repairs_of(traj, env, params)
    np.testing.assert_array_equal(fix.weight, [1, 0, 0, 0])
    np.testing.assert_array_equal(fix.action[0], [1, 1, 0])


def test_a_repair_the_learner_took_itself_is_no_slip():
    env, params, traj = own_rollout(slip=RARELY)
    slipped = slipped_at(traj, 2, env, params)
    # The next step takes the slipped brick off again: the rules say where that leads.
    after_repair = jax.tree.map(lambda x: x[2], traj.state)
    repair = jnp.array([3, 3, 0], jnp.int32)
    state = jax.tree.map(lambda all_, one: all_.at[3].set(one), slipped.state,
                         jax.tree.map(lambda x: x[2], slipped.next_state))  # fmt: skip
    next_state = jax.tree.map(lambda all_, one: all_.at[3].set(one), slipped.next_state,
                              after_repair)  # fmt: skip
    taken = slipped.replace(state=state, next_state=next_state,
                            action=slipped.action.at[3].set(repair))  # fmt: skip
    fix = repairs_of(taken, env, params)
    np.testing.assert_array_equal(fix.weight, [0, 0, 1, 0])


def _refuse(name):
    def refused(*args, **kwargs):
        raise AssertionError(f"the effect-blind learner read the effect model: {name}")

    return refused


EFFECT_MODEL = ("slip_outcome", "sub_assembly", "can_drag")


@pytest.fixture(scope="module")
def effect_blind_trainer():
    """The done-command's learner on five bricks, its first runner and one own rollout."""
    from reverse_rl.experiments import driver
    from reverse_rl.experiments.factory import build_trainer
    from reverse_rl.experiments.resolve import given_paths, train_config

    argv = ["--algo", "rrl", "--structure", "5", "--rules", "physical", "--slip", "0.2",
            "--no-repairs", "--preset", "fast", "--seeds", "1"]  # fmt: skip
    assert "rrl.repairs" in given_paths(argv)
    # The small exact world's network: what is read on the way does not depend on it.
    cfg = train_config({"structure": "5", "algo": "rrl", "rules": "physical", "slip": 0.2,
                        "rrl.repairs": False, "preset": "fast", "seeds": 1,
                        "ppo.network": "mlp", "rrl.assembly_head": "joint"})  # fmt: skip
    trainer = build_trainer(cfg)
    _, runner = driver.start_runs([trainer], cfg.seed_values)
    runner = jax.tree.map(lambda x: x[0], runner)
    learner = trainer.learner("assembly")
    mine = learner.collect(runner.assembly, runner.acting, AutoReset(trainer.assembly_env),
                           trainer.training_params, jax.random.key(3))[1]  # fmt: skip
    return trainer, runner, mine


def test_no_repairs_with_slips_is_the_effect_blind_learner(effect_blind_trainer):
    trainer, _, _ = effect_blind_trainer
    cfg = trainer.config
    assert not cfg.repairs and cfg.own_repairs and cfg.finetune > 0 and cfg.finetune_reversed


def test_the_effect_blind_data_path_never_reads_the_effect_model(effect_blind_trainer, monkeypatch):
    trainer, runner, mine = effect_blind_trainer
    for name in EFFECT_MODEL:
        monkeypatch.setattr(effects, name, _refuse(name))

    def data_path(runner, mine, key):
        repairs = jax.vmap(observed_repairs, in_axes=(1, None, None), out_axes=1)(
            mine, trainer.assembly_env, trainer.training_params
        )
        return trainer.assembly_batch(runner.last, runner, key, jnp.zeros(3, jnp.int32), repairs)

    # Traced whole: any call of the effect model on the way would raise here.
    batch, used, _ = jax.jit(data_path)(runner, mine, jax.random.key(0))
    # The reversed steps, then one repair candidate per own step.
    assert batch.action.shape[0] == runner.last.reward.size + mine.reward.size
    assert 0.0 <= float(used) <= 1.0
    # The check can fail: the repairs made from the effect model read it.
    told = dataclasses.replace(trainer, config=dataclasses.replace(trainer.config, repairs=True))
    with pytest.raises(AssertionError, match="slip_outcome"):
        jax.eval_shape(lambda r: told.assembly_batch(r.last, r, jax.random.key(0),
                                                     jnp.zeros(3, jnp.int32)), runner)  # fmt: skip


def test_the_checked_reversal_under_drag_never_reads_the_effect_model(monkeypatch):
    """Drag is an effect of disassembly: the disassembly world drags, and the reversal of
    its rollouts, checking each step by the rules without effects, drops what dragged."""
    from reverse_rl.experiments import driver
    from reverse_rl.experiments.factory import build_trainer
    from reverse_rl.experiments.resolve import train_config

    cfg = train_config({"structure": "5", "algo": "rrl", "rules": "physical", "drag": 0.5,
                        "rrl.repairs": False, "preset": "fast", "seeds": 1})  # fmt: skip
    trainer = build_trainer(cfg)
    assert not trainer.config.repairs and not trainer.config.own_repairs
    _, runner = driver.start_runs([trainer], cfg.seed_values)
    runner = jax.tree.map(lambda x: x[0], runner)
    learner = trainer.learner("disassembly")
    traj = learner.collect(runner.disassembly, runner, AutoReset(trainer.disassembly_env),
                           trainer.env_params, jax.random.key(3))[1]  # fmt: skip
    for name in EFFECT_MODEL:
        monkeypatch.setattr(effects, name, _refuse(name))
    _, used, stats = jax.jit(trainer.assembly_batch)(traj, runner, jax.random.key(0),
                                                         jnp.zeros(3, jnp.int32))  # fmt: skip
    assert 0.0 < float(used) <= 1.0 and 0.0 < float(stats["reversal/kept_fraction"]) <= 1.0
    # The check can fail: the disassembly world's own step reads the drag model.
    with pytest.raises(AssertionError, match=r"can_drag|sub_assembly"):
        jax.eval_shape(lambda r: learner.collect(r.disassembly, r, AutoReset(
            trainer.disassembly_env), trainer.env_params, jax.random.key(4)), runner)  # fmt: skip


def test_which_runs_get_the_effect_blind_learner():
    from reverse_rl.experiments.resolve import UsageError, train_config

    base = {"structure": "10", "algo": "rrl", "rules": "physical", "slip": 0.2, "preset": "fast"}

    def rrl(**values):
        r = train_config({**base, **values}).rrl
        return r.repairs, r.own_repairs, r.finetune

    # Slips and nothing said: the repairs made from the effect model, no fine-tuning.
    assert rrl() == (True, False, 0)
    # Slips with --no-repairs: the effect-blind learner, its fine-tuning options laid over it.
    assert rrl(**{"rrl.repairs": False}) == (False, True, 20_000)
    assert rrl(**{"rrl.repairs": False, "rrl.finetune": 5000}) == (False, True, 5000)
    assert rrl(**{"rrl.repairs": False, "rrl.finetune": 0}) == (False, False, 0)
    assert rrl(**{"rrl.repairs": False, "rrl.own_repairs": False}) == (False, False, 20_000)
    # Nothing slips: nothing to be told.
    assert rrl(slip=0.0, **{"rrl.repairs": False}) == (False, False, 0)
    with pytest.raises(UsageError, match=r"--rrl.own-repairs: .* needs finetune > 0"):
        train_config({**base, "rrl.finetune": 0, "rrl.own_repairs": True})
