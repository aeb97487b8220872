"""PPO's learner and trainer: the update on its own rollout, and (slow) that the fast preset
learns. The pure pieces (GAE, the loss) are tested in test_losses.py."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reverse_rl.agents.config import PPOConfig, RRLConfig
from reverse_rl.agents.networks import forward
from reverse_rl.agents.ppo import Learner, make_train
from reverse_rl.agents.rrl.trainer import make_rrl_train
from reverse_rl.env import AutoReset, make
from reverse_rl.experiments import runs

TINY = PPOConfig(total_timesteps=64, num_envs=2, num_steps=16, minibatch_size=8, update_epochs=2,
                 hidden=(8,))  # fmt: skip


def test_trainer_runs_and_reports_every_metric_per_seed() -> None:
    env, params = make("assembly", "5", max_steps=6)
    trainer = make_train(TINY, env, params)
    runner, metrics, finals = trainer(jax.random.split(jax.random.key(0), 2))
    assert int(runner.update[0]) == TINY.num_updates == 2
    assert metrics["charts/global_step"].tolist() == [[32, 64], [32, 64]]
    for name in ("rollout/ep_return_mean", "losses/approx_kl", "losses/explained_variance",
                 "losses/grad_norm", "eval/return_normalized"):  # fmt: skip
        # Every metric of the policy carries its direction, as Reverse RL's do.
        assert metrics[f"assembly/{name}"].shape == (2, 2), name
        assert name not in metrics
    assert finals["assembly"].length.shape == (2, TINY.eval_episodes)
    assert set(trainer.policy_specs()) == {"assembly"}


def test_learner_init_is_per_seed_and_its_update_moves_the_parameters() -> None:
    env, params = make("assembly", "5", max_steps=6)
    trainer = make_train(TINY, env, params)
    runner = trainer.init(jax.random.split(jax.random.key(1), 2))
    leaves = jax.tree.leaves(runner.learner.params)
    assert all(leaf.shape[0] == 2 for leaf in leaves)
    assert not np.array_equal(leaves[-1][0], leaves[-1][1])  # seeds differ
    one = jax.tree.map(lambda x: x[0], runner)
    new, _ = jax.jit(trainer.update)(one)
    moved = jax.tree.map(lambda a, b: bool(jnp.any(a != b)), one.learner.params,
                         new.learner.params)  # fmt: skip
    assert all(jax.tree.leaves(moved))
    assert isinstance(trainer.learner, Learner)


@pytest.mark.parametrize("direction", ["assembly", "disassembly"])
def test_terminal_timeouts_drop_only_the_bootstrap_of_truncated_steps(direction: str) -> None:
    env, params = make(direction, "5", max_steps=3)  # no mask: most episodes time out
    learner = Learner(TINY, env.max_bricks)
    trainer = make_train(TINY, env, params)
    runner = jax.tree.map(lambda x: x[0], trainer.init(jax.random.key(2)))
    _, after, traj, _ = learner.learn(
        runner.learner, runner, AutoReset(env), params, jax.random.key(3), jax.random.key(4)
    )
    assert int(after.window.count) == int(np.sum(traj.terminated | traj.truncated))
    assert after.learner is runner.learner and after.key is runner.key  # left to the trainer
    p = runner.learner.params
    boot = learner.own_batch(p, traj)
    term = Learner(dataclasses.replace(TINY, timeouts="terminal"), env.max_bricks).own_batch(
        p, traj
    )
    truncated = np.asarray(traj.truncated).reshape(-1)
    assert truncated.any()
    _, next_values = forward(learner.network, p, traj.next_features)
    # At a truncated step the two differ by exactly the discounted bootstrap ...
    np.testing.assert_allclose(
        (boot.advantage - term.advantage)[truncated],
        TINY.gamma * np.asarray(next_values).reshape(-1)[truncated], rtol=1e-5, atol=1e-6,
    )  # fmt: skip
    # ... and where no episode in the column is truncated, they agree exactly.
    untouched = ~np.asarray(traj.truncated).any(axis=0)
    same = np.broadcast_to(untouched, traj.truncated.shape).reshape(-1)
    np.testing.assert_array_equal(boot.advantage[same], term.advantage[same])


def test_timeouts_is_validated_and_reaches_both_rrl_learners() -> None:
    with pytest.raises(ValueError, match="timeouts must be one of bootstrap, terminal"):
        dataclasses.replace(TINY, timeouts="ignore").validate()
    rrl = make_rrl_train(RRLConfig(ppo=dataclasses.replace(TINY, timeouts="terminal")),
                         *make("disassembly", "5"))  # fmt: skip
    assert {rrl.learner(d).config.timeouts for d in ("disassembly", "assembly")} == {"terminal"}


@pytest.mark.slow
def test_fast_preset_solves_five_brick_assembly_in_every_seed(tmp_path: Path) -> None:
    from reverse_rl.experiments.resolve import train_config

    cfg = train_config(
        {"structure": "5", "preset": "fast", "seeds": 8, "out": str(tmp_path / "run")}
    )
    assert runs.train(cfg) == 0
    with (tmp_path / "run" / "evaluation.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8
    assert all(float(r["return_normalized"]) == 1.0 for r in rows), rows
    assert all(float(r["episode_length"]) == 4.0 for r in rows), rows
