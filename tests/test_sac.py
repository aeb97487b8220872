"""SAC: the update's pieces, the squashed head against numbers, the trainer's schedule,
Pendulum against Gymnasium's and SAC learning it, and ``rrl train --algo sac``."""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reverse_rl import cli, gripper
from reverse_rl.agents.config import SACConfig, parse_ent_coef
from reverse_rl.agents.policy import PolicySpec
from reverse_rl.agents.replay import Transitions
from reverse_rl.agents.sac import (
    SACLearner,
    actor_loss,
    critic_loss,
    ent_coef_loss,
    make_sac_train,
    polyak,
    soft_target,
    target_entropy,
)
from reverse_rl.agents.squashed import TanhGaussianHead, tanh_log_det
from reverse_rl.env import make as make_bricks
from reverse_rl.experiments import checkpoint, limits, runs
from reverse_rl.experiments.resolve import train_config

ROOT = Path(__file__).resolve().parents[1]
TWO_BRICKS = np.array([[-1, -1], [0, 3]])
"""The gripper world's smallest structure: one brick on the base."""


@pytest.fixture(scope="module")
def pendulum():
    spec = importlib.util.spec_from_file_location("sac_pendulum", ROOT / "benchmarks" /
                                                  "sac_pendulum.py")  # fmt: skip
    module = importlib.util.module_from_spec(spec)
    sys.modules["sac_pendulum"] = module
    spec.loader.exec_module(module)
    yield module
    sys.modules.pop("sac_pendulum", None)


# --------------------------------------------------------------------------------------------
# The update's pieces
# --------------------------------------------------------------------------------------------


def test_the_target_entropy_is_minus_the_action_dimensions_unless_given() -> None:
    assert target_entropy(SACConfig(), 3) == -3.0
    assert target_entropy(SACConfig(), 1) == -1.0
    assert target_entropy(SACConfig(target_entropy=-0.5), 3) == -0.5


def test_polyak_moves_the_target_tau_of_the_way() -> None:
    target = {"w": jnp.array([0.0, 10.0]), "b": jnp.array(4.0)}
    online = {"w": jnp.array([1.0, 0.0]), "b": jnp.array(0.0)}
    out = polyak(target, online, 0.005)
    np.testing.assert_allclose(out["w"], [0.005, 9.95], rtol=1e-6)
    np.testing.assert_allclose(out["b"], 3.98, rtol=1e-6)
    np.testing.assert_array_equal(polyak(target, online, 1.0)["w"], online["w"])


def test_the_soft_target_takes_the_smaller_twin_and_bootstraps_all_but_terminations() -> None:
    rewards = jnp.array([1.0, 1.0, 0.5])
    terminated = jnp.array([False, True, False])
    next_q = jnp.array([[2.0, 2.0, -1.0], [3.0, 1.0, -4.0]])  # the twins disagree
    next_log_prob = jnp.array([-1.0, 0.0, 2.0])
    got = soft_target(rewards, terminated, next_q, next_log_prob, jnp.float32(0.5), 0.9)
    want = [1.0 + 0.9 * (2.0 + 0.5), 1.0, 0.5 + 0.9 * (-4.0 - 1.0)]
    np.testing.assert_allclose(got, want, rtol=1e-6)
    assert jax.grad(lambda q: soft_target(rewards, terminated, q, next_log_prob, 0.5, 0.9).sum()
                    )(next_q).sum() == 0  # fmt: skip  # a target, never a gradient


def test_the_losses_are_sb3_s() -> None:
    q = jnp.array([[1.0, 2.0], [3.0, 0.0]])
    target = jnp.array([1.0, 1.0])
    assert float(critic_loss(q, target)) == pytest.approx(0.5 * (0.5 + 2.5))
    log_prob = jnp.array([-1.0, 1.0])
    # The actor maximizes the smaller twin: min over critics is [1, 0].
    assert float(actor_loss(log_prob, q, jnp.float32(0.2))) == pytest.approx(
        np.mean([0.2 * -1 - 1.0, 0.2 * 1 - 0.0])
    )


def test_the_temperature_grows_below_the_target_entropy_and_shrinks_above() -> None:
    grad = jax.grad(ent_coef_loss)
    # Entropy -log_prob = -2 < target -1: the gradient is negative, so a step raises alpha.
    assert float(grad(jnp.float32(0.0), jnp.array([2.0, 2.0]), -1.0)) < 0
    assert float(grad(jnp.float32(0.0), jnp.array([-2.0, -2.0]), -1.0)) > 0


def test_the_ent_coef_forms() -> None:
    assert parse_ent_coef("auto") == (True, 1.0)
    assert parse_ent_coef("auto_0.1") == (True, 0.1)
    assert parse_ent_coef("0.2") == (False, 0.2)
    for bad in ("automatic", "auto_", "-1", "nan", "0"):
        with pytest.raises(ValueError, match="ent_coef"):
            parse_ent_coef(bad)


# --------------------------------------------------------------------------------------------
# The squashed head
# --------------------------------------------------------------------------------------------

HEAD = TanhGaussianHead(action_size=1)


def test_the_squashing_correction_is_the_log_of_tanh_s_slope() -> None:
    u = np.linspace(-8.0, 8.0, 41)
    h = 1e-5  # the slope by central differences, in float64 (float32 loses it near +-1)
    slope = (np.tanh(u + h) - np.tanh(u - h)) / (2 * h)
    got = jax.vmap(lambda x: tanh_log_det(x[None]))(jnp.asarray(u, jnp.float32))
    np.testing.assert_allclose(got, np.log(slope), atol=1e-4)
    assert np.isfinite(float(tanh_log_det(jnp.array([40.0, -40.0]))))  # tanh rounds to 1 there


@pytest.mark.parametrize("logits", [(0.0, 0.0), (0.7, -0.5), (-1.5, 0.3)])
def test_the_squashed_density_integrates_to_one_and_matches_a_numeric_change_of_variables(
    logits: tuple[float, float],
) -> None:
    logits_ = jnp.array(logits)
    a = np.linspace(-1 + 1e-7, 1 - 1e-7, 400_001)
    density = np.exp(np.asarray(jax.vmap(lambda x: HEAD.log_prob(logits_, None, x[None]))(a)))
    assert np.trapezoid(density, a) == pytest.approx(1.0, abs=2e-3)
    # The density of a = tanh(u), u ~ N(mean, std): p_u(atanh a) / |d tanh / du|, the slope
    # taken by finite differences.
    mean, std = logits[0], math.exp(logits[1])
    for x in (-0.9, -0.3, 0.0, 0.5, 0.95):
        u, h = math.atanh(x), 1e-4
        slope = (math.tanh(u + h) - math.tanh(u - h)) / (2 * h)
        numeric = -0.5 * ((u - mean) / std) ** 2 - math.log(std * math.sqrt(2 * math.pi))
        numeric -= math.log(slope)
        assert float(HEAD.log_prob(logits_, None, jnp.array([x]))) == pytest.approx(
            numeric, abs=1e-4
        )


def test_a_draw_s_log_prob_is_that_of_the_action_and_the_mode_is_tanh_of_the_mean() -> None:
    head = TanhGaussianHead(action_size=3)
    logits = jnp.array([0.3, -1.0, 2.0, -0.5, 0.0, -2.0])
    keys = jax.random.split(jax.random.key(0), 200)
    actions, log_probs = jax.vmap(lambda k: head.sample_and_log_prob(k, logits))(keys)
    assert float(jnp.abs(actions).max()) < 1.0
    again = jax.vmap(lambda a: head.log_prob(logits, None, a))(actions)
    np.testing.assert_allclose(log_probs, again, atol=2e-3, rtol=1e-4)
    np.testing.assert_allclose(head.mode(logits, None), np.tanh([0.3, -1.0, 2.0]), rtol=1e-6)
    # The Gaussian's entropy bounds the squashed one: -E[log p] of the draws is below it.
    assert float(-log_probs.mean()) < float(head.entropy(logits, None))


def test_the_policy_spec_rebuilds_the_actor_and_its_head() -> None:
    spec = PolicySpec("tanh-gaussian", 2, (16, 16), "relu", features=26, action_size=3)
    network, head = spec.build()
    assert isinstance(head, TanhGaussianHead) and head.num_logits == 6
    params = network.init(jax.random.key(0), jnp.zeros(26))
    logits, value = network.apply(params, jnp.ones((4, 26)))
    assert logits.shape == (4, 6) and value.shape == (4,)
    with pytest.raises(ValueError, match="mlp network"):
        PolicySpec("tanh-gaussian", 2, (16,), "relu", network="entity").build()


# --------------------------------------------------------------------------------------------
# The learner and the trainer
# --------------------------------------------------------------------------------------------

TINY = SACConfig(total_timesteps=48, num_envs=2, eval_freq=8, learning_starts=20, batch_size=8,
                 hidden=(8,), buffer_size=40, eval_episodes=2)  # fmt: skip


def test_a_gradient_step_moves_every_network_and_the_temperature() -> None:
    learner = SACLearner(TINY, features=5, action_size=2)
    state = jax.tree.map(lambda x: x[0], learner.init(jax.random.split(jax.random.key(0), 1)))
    key = jax.random.key(1)
    batch = Transitions(jax.random.normal(key, (8, 5)), jnp.tanh(jax.random.normal(key, (8, 2))),
                        jnp.ones(8), jax.random.normal(key, (8, 5)) + 1, jnp.zeros(8, bool),
                        jnp.zeros(8, bool))  # fmt: skip
    new, metrics = jax.jit(learner.gradient_step)(state, batch, jax.random.key(2))
    for name in ("actor", "critic", "target"):
        before, after = jax.tree.leaves(getattr(state, name)), jax.tree.leaves(getattr(new, name))
        assert all(bool(jnp.any(a != b)) for a, b in zip(before, after, strict=True)), name
    # The twins start apart and the target starts as the critics, then trails them by tau.
    twins = jax.tree.leaves(state.critic)[0]
    assert not np.array_equal(twins[0], twins[1])
    trailing = polyak(state.critic, new.critic, TINY.tau)
    for got, want in zip(jax.tree.leaves(new.target), jax.tree.leaves(trailing), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-6)
    assert float(metrics["losses/ent_coef"]) == 1.0 and float(new.log_ent_coef) != 0.0
    assert int(new.steps) == 1
    fixed = SACLearner(SACConfig(ent_coef="0.2", hidden=(8,), batch_size=8), 5, 2)
    fixed_state = jax.tree.map(lambda x: x[0], fixed.init(jax.random.split(key, 1)))
    after, _ = jax.jit(fixed.gradient_step)(fixed_state, batch, key)
    assert float(jnp.exp(after.log_ent_coef)) == pytest.approx(0.2)


def test_the_trainer_acts_randomly_then_trains_every_step_and_reports_per_seed(pendulum) -> None:
    env, params = pendulum.Pendulum(), pendulum.pendulum_params()
    trainer = make_sac_train(TINY, env, params)
    runner, metrics, finals = trainer(jax.random.split(jax.random.key(0), 2))
    assert TINY.num_updates == 3
    assert metrics["charts/global_step"].tolist() == [[16, 32, 48]] * 2
    # Steps of 2 environments: training starts after the step that passes 20 (the 11th),
    # one gradient step per step after it: 6 by step 16, 14 by 24 (SB3's schedule).
    assert metrics["charts/gradient_steps"].tolist() == [[0, 6, 14]] * 2
    assert float(metrics["swingup/losses/critic_loss"][0, 0]) == 0.0  # none taken yet
    assert np.all(np.asarray(metrics["swingup/losses/critic_loss"][:, 1:]) > 0)
    assert int(runner.buffer.size[0]) == 40 and int(runner.buffer.position[0]) == 8
    for name in ("eval/return_normalized", "eval/success_rate", "rollout/ep_return_mean",
                 "losses/actor_loss", "losses/ent_coef"):  # fmt: skip
        assert metrics[f"swingup/{name}"].shape == (2, 3), name
    assert finals["swingup"].length.shape == (2, TINY.eval_episodes)
    spec = trainer.policy_specs()["swingup"]
    assert spec.head == "tanh-gaussian" and (spec.features, spec.action_size) == (3, 1)
    # The seeds differ, and each one's buffer holds its own transitions.
    obs = np.asarray(runner.buffer.data.observations)
    assert not np.array_equal(obs[0], obs[1])


def test_the_brick_world_is_refused() -> None:
    env, params = make_bricks("assembly", "5")
    with pytest.raises(ValueError, match="continuous actions"):
        make_sac_train(TINY, env, params)


def test_the_memory_bound_counts_the_replay_buffer_and_the_gripper_observation() -> None:
    assert gripper.feature_size(5) == limits.GRIPPER_FEATURES[0] + 5 * limits.GRIPPER_FEATURES[1]
    cfg = train_config({"world": "gripper", "algo": "sac", "seeds": 1,
                        "sac.buffer_size": 1000})  # fmt: skip
    bigger = train_config({"world": "gripper", "algo": "sac", "seeds": 1,
                           "sac.buffer_size": 2000})  # fmt: skip
    per_transition = 4 * (2 * gripper.feature_size(5) + 3 + 1) + 2
    assert limits.bytes_per_seed(bigger) - limits.bytes_per_seed(cfg) == 1000 * per_transition


# --------------------------------------------------------------------------------------------
# Pendulum, and SAC learning it
# --------------------------------------------------------------------------------------------


def test_the_jax_pendulum_steps_as_gymnasium_s(pendulum) -> None:
    gym = pytest.importorskip("gymnasium")
    env = gym.make("Pendulum-v1")
    env.reset(seed=3)
    world, params = pendulum.Pendulum(), pendulum.pendulum_params()
    step = jax.jit(world.step)
    rng = np.random.default_rng(0)
    for t in range(200):
        theta, theta_dot = env.unwrapped.state
        action = rng.uniform(-1.3, 1.3, size=1).astype(np.float32)  # beyond the box too
        obs, reward, terminated, truncated, _ = env.step(2.0 * np.clip(action, -1, 1))
        state = pendulum.PendulumState(jnp.float32(theta), jnp.float32(theta_dot), jnp.int32(t))
        _, ts = step(state, jnp.asarray(action), params)
        np.testing.assert_allclose(ts.observation.features, obs, atol=1e-5)
        assert float(ts.reward) == pytest.approx(reward, rel=1e-5, abs=1e-5)
        assert not bool(ts.terminated) and not terminated
        assert bool(ts.truncated) == truncated == (t == 199)
    starts = jax.vmap(lambda k: world.start(params, k))(jax.random.split(jax.random.key(0), 2000))
    assert float(jnp.abs(starts.theta).max()) <= math.pi and float(starts.theta.std()) > 1.5
    assert float(jnp.abs(starts.theta_dot).max()) <= 1.0


LEARNING_STEPS = 6000


def test_sac_learns_to_swing_the_pendulum_up(pendulum) -> None:
    # Networks of 64 x 64 and batches of 128, so that it runs in seconds here. Random
    # actions score about -1200 on Pendulum, a pendulum swung up and held about -150; at
    # these steps 5 of 6 seeds (100 to 600) held it, the sixth halved its cost.
    cfg = pendulum.sac_config(LEARNING_STEPS, hidden=(64, 64), batch_size=128)
    trainer = make_sac_train(cfg, pendulum.Pendulum(), pendulum.pendulum_params())
    _, metrics, finals = trainer(jnp.stack([jax.random.key(100), jax.random.key(200)]))
    first = np.asarray(metrics["swingup/eval/return_normalized"][:, 0])  # the initial policies
    final = np.asarray(finals["swingup"].return_normalized).mean(axis=1)
    assert (first < -900).all(), first
    assert (final - first > 300).all() and final.max() > -400, (first, final)


REACH_STEPS = 8000


@pytest.mark.slow  # about 90 s on a shared 2-core CPU: the gripper world's steps and compile
def test_sac_learns_to_reach_the_brick_in_the_gripper_world() -> None:
    # The smallest structure, taken apart, with the world's reach shaping (the tip's
    # distance to the brick it can grasp): the greedy policy learns to bring the tip there
    # (at 6k steps one of two seeds did). The tasks themselves (the brick into the tray,
    # onto its slot) were not learned in 30k to 40k steps (docs/sac.md).
    from reverse_rl.gripper import physics, potentials

    env, params = gripper.make("disassembly", TWO_BRICKS, reach_shaping=1.0)
    cfg = SACConfig(total_timesteps=REACH_STEPS, eval_freq=REACH_STEPS, hidden=(64, 64),
                    batch_size=64, learning_rate=1e-3, learning_starts=500,
                    buffer_size=REACH_STEPS, eval_episodes=2)  # fmt: skip
    trainer = make_sac_train(cfg, env, params)
    keys = jax.random.key(100)[None]
    trained, _, _ = trainer(keys)
    learner = trainer.learner

    def distance(actor: dict, key: jax.Array) -> jax.Array:
        """The tip's distance to the grasp point after 40 greedy steps from a start."""
        policy = learner.policy(actor)
        state, ts = env.reset(key, params)

        def step(carry: tuple, _: None) -> tuple:
            state, obs = carry
            state, ts = env.step(state, policy(key, obs), params)
            return (state, ts.observation), None

        (state, _), _ = jax.lax.scan(step, (state, ts.observation), None, length=40)
        return potentials.grasp_distance(state, physics.solid(state.status))

    starts = jax.random.split(jax.random.key(7), 32)
    measure = jax.jit(jax.vmap(distance, in_axes=(None, 0)))
    before = np.asarray(measure(jax.tree.map(lambda x: x[0], learner.init(keys).actor), starts))
    after = np.asarray(measure(jax.tree.map(lambda x: x[0], trained.learner.actor), starts))
    assert np.median(before) > 2.0, before
    assert np.median(after) < 1.0 and np.mean(after < 1.0) > 0.7, after


# --------------------------------------------------------------------------------------------
# rrl train --algo sac
# --------------------------------------------------------------------------------------------

TINY_RUN = ["--no-progress", "--seeds", "2", "--total-timesteps", "32", "--sac.eval-freq", "8",
            "--sac.learning-starts", "10", "--sac.batch-size", "8", "--sac.hidden", "8",
            "--sac.eval-episodes", "2", "--max-steps", "12", "--checkpoint-every", "2"]  # fmt: skip


def test_rrl_train_algo_sac_runs_saves_and_its_policy_is_evaluated(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    structure = tmp_path / "two.json"
    structure.write_text(json.dumps({"name": "2 bricks", "goal": [None, [0, 3]]}))
    run = tmp_path / "run"
    argv = ["train", "--world", "gripper", "--algo", "sac", "--structure", str(structure)]
    assert cli.main([*argv, *TINY_RUN, "--out", str(run)]) == 0
    config = json.loads((run / "config.json").read_text())["config"]
    assert config["algo"] == "sac" and config["ppo"] is None and config["rrl"] is None
    assert config["sac"]["total_timesteps"] == 32 and config["sac"]["gamma"] == 0.99
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    assert [r["update"] for r in rows] == ["1", "1", "2", "2", "3", "3", "4", "4"]
    assert {"assembly/eval/return_normalized", "assembly/losses/critic_loss"} <= set(rows[0])
    evaluation = list(csv.DictReader((run / "evaluation.csv").open()))
    assert [r["evaluated_on"] for r in evaluation] == ["assembly", "assembly"]
    spec, params, _ = checkpoint.load_policy(run / "models" / "last" / "assembly.msgpack")
    assert spec.head == "tanh-gaussian" and jax.tree.leaves(params)[0].shape[0] == 2
    cfg = runs.resolve(train_config({"out": str(run), "resume": True}))
    runner, _, done = runs.load_checkpoint(cfg, runs.build_trainer(cfg))
    assert done == 4 and runner.buffer.size.tolist() == [32, 32]  # the buffer is checkpointed
    capsys.readouterr()
    assert cli.main(["evaluate", "--checkpoint", str(run), "--episodes", "2"]) == 0
    assert "assembly" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("options", "words"),
    [
        (["--algo", "sac"], "--algo sac: SAC acts on continuous actions (--world gripper)"),
        (["--world", "gripper", "--algo", "sac", "--ppo.gamma", "0.9"],
         "--ppo.gamma: an option of PPO; not with --algo sac"),
        (["--world", "gripper", "--algo", "sac", "--head", "gaussian"], "--ppo.head: an option"),
        (["--world", "gripper", "--sac.tau", "0.5"], "--sac.tau: an option of SAC; needs --algo"),
        (["--world", "gripper", "--algo", "sac", "--sac.tau", "0"], "--sac.tau: tau must be in"),
        (["--world", "gripper", "--algo", "sac", "--sac.ent-coef", "hot"], "--sac.ent-coef: "),
        (["--world", "gripper", "--algo", "sac", "--sac.num-envs", "4", "--sac.buffer-size",
          "2"], "--sac.buffer-size: buffer_size 2 must hold"),
    ],
)  # fmt: skip
def test_sac_options_that_cannot_work_are_one_line(
    options: list[str], words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    code = cli.main(["train", "--no-progress", "--out", str(run), *options])
    lines = capsys.readouterr().err.strip().splitlines()
    assert (code, len(lines), run.exists()) == (2, 1, False), lines
    assert words in lines[0]


def test_a_sweep_spec_resolves_sac_cells(tmp_path: Path) -> None:
    from reverse_rl.studies import sweep

    path = tmp_path / "spec.toml"
    path.write_text('algo = "sac"\nkind = "gripper"\nseeds = 1\n[sac]\nbatch_size = 64\n'
                    '[grid]\n"sac.tau" = [0.005, 0.02]\n')  # fmt: skip
    spec = sweep.load_spec(path)
    assert [c.config.sac.tau for c in spec.cells if c.config.sac] == [0.005, 0.02]
    assert all(c.config.sac and c.config.sac.batch_size == 64 for c in spec.cells)
    assert all(c.config.ppo is None and c.config.world.kind == "gripper" for c in spec.cells)
