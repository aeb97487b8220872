"""TR-DRL-style options of Reverse RL's SAC assembly learner: the potential's progress
targets and shaping (``--rrl.potential-shaping``), the learned dynamics-consistency
filter (``--rrl.prior-filter learned``), their config and one short run."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reverse_rl import cli, gripper
from reverse_rl.agents.config import PPOConfig, RRLConfig, SACConfig
from reverse_rl.agents.replay import Transitions, add, add_where, empty
from reverse_rl.agents.rrl.consistency import ForwardModel, consistent, feature_range
from reverse_rl.agents.rrl.fit import Regressor
from reverse_rl.agents.rrl.offpolicy import forward_transitions, make_offpolicy_rrl_train
from reverse_rl.agents.rrl.potential import PotentialShaping, progress_targets, shaping
from test_reversal import drawer_world, gripper_rollout

TWO_BRICKS = np.array([[-1, -1], [0, 3]])
"""The gripper world's smallest structure: one brick on the base."""


def test_progress_targets_climb_to_one_along_each_reversed_success():
    # Two runs: kept steps 0, 1, 3 end in a termination (step 2 dropped), a success of three
    # kept steps; steps 4..5 end cut (the rollout's boundary), no success.
    keep = jnp.array([True, True, False, True, True, True])
    terminated = jnp.array([False, False, False, True, False, False])
    cut = jnp.array([False, False, False, False, False, True])
    targets, success = progress_targets(keep, terminated, cut)
    np.testing.assert_allclose(targets, [1 / 3, 2 / 3, 0, 1, 0, 0], rtol=1e-6)
    assert success.tolist() == [True, True, False, True, False, False]
    # A run whose last kept step does not terminate is no success, even where a later
    # dropped step of it does.
    targets, success = progress_targets(jnp.array([True, True, False]),
                                        jnp.array([False, False, True]),
                                        jnp.zeros(3, bool))  # fmt: skip
    assert not success.any() and not targets.any()


def test_shaping_is_potential_based_and_zero_potential_after_a_termination():
    phi, next_phi = jnp.array([0.2, 0.5, 0.9]), jnp.array([0.5, 0.9, 1.0])
    terminated = jnp.array([False, False, True])
    np.testing.assert_allclose(shaping(phi, next_phi, terminated, 0.9),
                               [0.9 * 0.5 - 0.2, 0.9 * 0.9 - 0.5, -0.9], rtol=1e-6)  # fmt: skip
    # Along an episode the discounted shaping telescopes to minus the start's potential.
    gammas = 0.9 ** jnp.arange(3)
    total = jnp.sum(gammas * shaping(phi, next_phi, terminated, 0.9))
    assert float(total) == pytest.approx(-0.2, abs=1e-6)
    # The batch hook adds weight * shaping to the rewards, and nothing before any data.
    potential = Regressor(2, 1, (8,), 1e-3, squash=True)
    shaper = PotentialShaping(potential, weight=2.0, gamma=0.9)
    state = potential.init(jax.random.split(jax.random.key(0), 1))
    params = jax.tree.map(lambda x: x[0], state.params)
    obs = jnp.array([[0.0, 1.0], [1.0, 0.0]])
    batch = Transitions(obs, jnp.zeros((2, 1)), jnp.array([0.1, 0.0]), obs[::-1],
                        jnp.array([False, True]), jnp.zeros(2, bool))  # fmt: skip
    phis = shaper.phi(params, obs)
    assert ((phis > 0) & (phis < 1)).all()
    shaped = shaper((params, jnp.bool_(True)), batch)
    want = batch.rewards + 2.0 * shaping(phis, phis[::-1], batch.terminated, 0.9)
    np.testing.assert_allclose(shaped.rewards, want, rtol=1e-5)
    np.testing.assert_array_equal(shaper((params, jnp.bool_(False)), batch).rewards,
                                  batch.rewards)  # fmt: skip


def test_the_filter_drops_the_transition_its_model_cannot_explain():
    # A world where the action moves the first feature by itself; the second never varies.
    spread = jnp.array([2.0, 0.0])
    obs = jnp.zeros((3, 2))
    predicted = jnp.array([[0.5, 0.0], [0.5, 0.0], [0.5, 0.0]])
    observed = jnp.array([[0.51, 0.0], [0.9, 0.0], [0.5, 7.0]])
    # 0.005 of the range: kept; 0.2: dropped; the never-varying feature does not count.
    assert consistent(predicted, observed, spread, 0.01).tolist() == [True, False, True]
    # A model whose own data never varied keeps nothing.
    assert not consistent(predicted, observed, jnp.zeros(2), 0.01).any()
    # The range is read from the filled slots only.
    example = Transitions(obs[0], jnp.zeros(1), jnp.float32(0), obs[0], jnp.bool_(False),
                          jnp.bool_(False))  # fmt: skip
    buffer = add(empty(8, example), dataclasses.replace(
        Transitions(obs, jnp.zeros((3, 1)), jnp.zeros(3), obs, jnp.zeros(3, bool),
                    jnp.zeros(3, bool)),
        observations=jnp.array([[-1.0, 3.0], [1.0, 3.0], [0.0, 3.0]])))  # fmt: skip
    np.testing.assert_allclose(feature_range(buffer), [2.0, 0.0])
    np.testing.assert_allclose(feature_range(empty(8, example)), [0.0, 0.0])


def test_the_forward_model_learns_a_linear_world_and_then_judges_it():
    model = ForwardModel.of(2, 1, (32,), 1e-2)
    state = jax.tree.map(lambda x: x[0], model.init(jax.random.split(jax.random.key(1), 1)))
    key = jax.random.key(2)
    obs = jax.random.uniform(key, (256, 2), minval=-1, maxval=1)
    act = jax.random.uniform(jax.random.fold_in(key, 1), (256, 1), minval=-1, maxval=1)
    nxt = obs.at[:, 0].add(0.5 * act[:, 0])
    example = Transitions(obs[0], act[0], jnp.float32(0), obs[0], jnp.bool_(False),
                          jnp.bool_(False))  # fmt: skip
    flags = jnp.zeros(256, bool)
    steps = Transitions(obs, act, jnp.zeros(256), nxt, flags, flags)
    # The world's steps split between the learner's own (actions below 0) and the other
    # task's (above): the model learns the world from both.
    below = act[:, 0] < 0
    own, other = (add_where(empty(256, example), steps, side) for side in (below, ~below))
    fit = jax.jit(model.fit, static_argnums=(3, 4))
    state, first = model.fit(state, (own, other), jax.random.key(3), 1, 64)
    state, last = fit(state, (own, other), jax.random.key(4), 600, 64)
    assert float(last) < 0.05 * float(first), (first, last)
    # The world's own steps are kept; the same steps with the action's sign flipped are not.
    true = Transitions(obs[:8], act[:8], jnp.zeros(8), nxt[:8], flags[:8], flags[:8])
    wrong = dataclasses.replace(true, actions=-act[:8] + jnp.sign(-act[:8]) * 0.5)
    spread = feature_range(own, other)
    np.testing.assert_allclose(spread, feature_range(add(empty(256, example), steps)))
    assert model.keep(state.params, true, ~flags[:8], spread, 0.05).mean() >= 0.75
    assert not model.keep(state.params, wrong, ~flags[:8], spread, 0.05).any()
    # With one side empty every draw comes from the other: it still learns the world.
    alone = jax.tree.map(lambda x: x[0], model.init(jax.random.split(jax.random.key(5), 1)))
    for data in ((add(empty(256, example), steps), empty(256, example)),
                 (empty(256, example), add(empty(256, example), steps))):  # fmt: skip
        _, first = model.fit(alone, data, jax.random.key(3), 1, 64)
        _, last = fit(alone, data, jax.random.key(4), 600, 64)
        assert float(last) < 0.05 * float(first), (first, last)


def test_the_disassembly_steps_go_forward_into_the_models_data():
    _, _, traj, rev = gripper_rollout()
    # Two columns [T, E = 2], the second's actions doubled to tell the columns apart.
    column = dataclasses.replace(traj, augmented_action=2 * traj.augmented_action)
    trajs = jax.tree.map(lambda a, b: jnp.stack([a, b], axis=1), traj, column)
    steps = jax.tree.map(lambda a: jnp.stack([a, a], axis=1), rev)
    data = forward_transitions(steps, trajs)
    source = np.asarray(rev.source)
    action = np.asarray(data.actions).reshape(source.size, 2, -1)
    np.testing.assert_array_equal(action[:, 0], np.asarray(traj.augmented_action)[source])
    np.testing.assert_array_equal(action[:, 1], 2 * np.asarray(traj.augmented_action)[source])
    # Each reversed step's pair, the other way round.
    obs = np.asarray(data.observations).reshape(source.size, 2, -1)[:, 0]
    nxt = np.asarray(data.next_observations).reshape(source.size, 2, -1)[:, 0]
    np.testing.assert_array_equal(obs, np.asarray(rev.next_features))
    np.testing.assert_array_equal(nxt, np.asarray(rev.obs.features))
    # A kept carry (the fingers unchanged) moves forward by the reversed move's opposite.
    kept = np.asarray(rev.weight) > 0
    carry = kept & (np.asarray(rev.action)[:, 2] == action[:, 0, 2])
    assert carry.sum() > 10
    np.testing.assert_allclose(action[carry, 0, :2], -np.asarray(rev.action)[carry, :2],
                               atol=1e-6)  # fmt: skip


def test_the_potential_regression_fits_a_simple_target():
    potential = Regressor(1, 1, (32, 32), 1e-2, squash=True)
    state = jax.tree.map(lambda x: x[0], potential.init(jax.random.split(jax.random.key(0), 1)))
    x = jnp.linspace(0, 1, 64)[:, None]
    y = 0.1 + 0.8 * x  # progress along a line

    def draw(key: jax.Array) -> tuple[jax.Array, jax.Array]:
        return x, y

    fit = jax.jit(potential.fit, static_argnums=(1, 3))
    state, first = fit(state, draw, jax.random.key(1), 1)
    state, _ = fit(state, draw, jax.random.key(2), 400)
    state, last = fit(state, draw, jax.random.key(3), 1)
    assert float(last) < 1e-3 < float(first)
    np.testing.assert_allclose(potential.predict(state.params, x), y, atol=0.05)


def test_the_options_validate_and_need_the_sac_assembly_learner():
    ppo = PPOConfig(total_timesteps=1024, num_envs=4, num_steps=32)
    sac = RRLConfig(ppo=ppo, assembly_update="sac")
    for bad, message in (
        ({"potential_shaping": -1.0}, "potential_shaping must be 0"),
        ({"prior_filter": "world"}, "prior_filter must be one of check, learned"),
        ({"filter_threshold": 0.0}, "filter_threshold must be a positive"),
        ({"potential_steps": 0}, "potential_steps must be at least 1"),
        ({"potential_shaping": 1.0, "potential_buffer": 64}, "potential_buffer 64 must hold"),
        ({"potential_shaping": 1.0, "assembly_update": "awr"}, "needs assembly_update 'sac'"),
        ({"prior_filter": "learned", "assembly_update": "bc"}, "needs assembly_update 'sac'"),
    ):
        with pytest.raises(ValueError, match=message):
            dataclasses.replace(sac, **bad).validate()
    # The drawer world's reversal has no check to skip: the learned filter is refused.
    learned = dataclasses.replace(sac, prior_filter="learned")
    with pytest.raises(ValueError, match="prior_filter 'learned' needs a reversal"):
        make_offpolicy_rrl_train(
            learned,
            SACConfig(total_timesteps=64, num_envs=2),
            drawer_world().DrawerReversal(),
            drawer_world().make_params(),
        )


def test_the_cli_reaches_the_options():
    from reverse_rl.agents.rrl.offpolicy import OffPolicyRRLTrainer
    from reverse_rl.errors import UsageError
    from reverse_rl.experiments import resolve
    from reverse_rl.experiments.factory import build_trainer
    from reverse_rl.experiments.resolve import train_config

    values = {"world": "gripper", "algo": "rrl", "structure": "5", "rrl.assembly_update": "sac",
              "rrl.potential_shaping": 1.0, "rrl.prior_filter": "learned"}  # fmt: skip
    cfg = train_config(values)
    assert cfg.rrl is not None and cfg.rrl.potential_shaping == 1.0
    argv = ["--world", "gripper", "--algo", "rrl", "--structure", "5",
            "--rrl.assembly-update", "sac", "--rrl.potential-shaping", "1",
            "--rrl.prior-filter", "learned"]  # fmt: skip
    _, parsed = cli.parse(["train", *argv])
    given = resolve.given_paths(resolve.expand_aliases(argv))
    assert train_config({path: resolve.value_at(parsed, path) for path in given}) == cfg
    trainer = build_trainer(cfg)
    assert isinstance(trainer, OffPolicyRRLTrainer) and not trainer.reversal.check
    with pytest.raises(UsageError, match=r"--rrl.potential-shaping: potential_shaping shapes"):
        train_config({**values, "rrl.assembly_update": "awr", "rrl.prior_filter": "check"})


@pytest.mark.slow  # 34 to 43 s of the default suite, nearly all compiling the gripper program;
# the options' pieces are tested above and Reverse RL's SAC learner learns in
# tests/test_offpolicy_rrl.py
def test_a_short_gripper_run_with_both_options_reports_them():
    """Two seeds, four updates in the one-brick gripper world, both options on. A wide
    grasp tolerance lets the untrained disassembly learner take the brick off, and a
    forward model trained on four short periods of the learner's own acting and the
    disassembly learner's steps vouches only for errors within three times a feature's
    own range (measured: 3% to 10% of the reversed steps at the first update, 75% to 79%
    at the last)."""
    ppo = PPOConfig(total_timesteps=4 * 8 * 16, num_envs=8, num_steps=16, minibatch_size=64,
                    update_epochs=1, hidden=(16,), head="gaussian", eval_episodes=1)  # fmt: skip
    rrl = RRLConfig(ppo=ppo, disassembly_head="gaussian", assembly_head="gaussian",
                    assembly_update="sac", potential_shaping=1.0, prior_filter="learned",
                    potential_steps=20, potential_buffer=1024, model_steps=50,
                    filter_threshold=3.0)  # fmt: skip
    sac = SACConfig(total_timesteps=4 * 2 * 16, num_envs=2, buffer_size=1024, learning_starts=0,
                    batch_size=32, hidden=(16,), learning_rate=1e-3, ent_coef="auto_0.01",
                    eval_episodes=1)  # fmt: skip
    env, params = gripper.make("disassembly", TWO_BRICKS, max_steps=12, grasp_tolerance=8.0)
    trainer = make_offpolicy_rrl_train(rrl, sac, env, params)
    assert not trainer.reversal.check  # every reversed step is a candidate of the model
    runner, metrics, _ = trainer(jax.random.split(jax.random.key(0), 2))
    m = {k: np.asarray(v) for k, v in metrics.items()}
    for name in (
        "reversal/filter_kept_fraction",
        "reversal/model_loss",
        "assembly/potential/shaping_mean",
        "assembly/potential/size",
    ):
        assert m[name].shape == (2, 4) and np.isfinite(m[name]).all(), name
    kept = m["reversal/filter_kept_fraction"]
    # It keeps some from the first update on: before the learner's first own step the model
    # has learned from the disassembly learner's steps, forward.
    assert ((kept > 0) & (kept <= 1)).all(), kept
    assert (m["assembly/rollout/prior_size"][:, 0] > 0).all()
    # The potential's ring fills with the reversed successes among the kept steps; its loss
    # is NaN before it has any and falls as it learns them; no shaping before data.
    size = m["assembly/potential/size"]
    assert (np.diff(size, axis=1) >= 0).all() and (size[:, -1] > 0).all()
    assert runner.successes.size.tolist() == size[:, -1].tolist()
    loss = m["assembly/potential/loss"]
    assert np.isfinite(loss[size > 0]).all() and np.isnan(loss[size == 0]).all()
    for seed in range(2):
        seen = loss[seed][size[seed] > 0]
        assert seen[-1] < seen[0], loss
    assert (m["assembly/potential/shaping_mean"][size == 0] == 0).all()
    assert (m["reversal/model_loss"][:, -1] < m["reversal/model_loss"][:, 1]).all()
