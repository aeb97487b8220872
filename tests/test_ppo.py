"""PPO's learner and trainer: the update on its own rollout, and (slow) that the fast preset
learns. The pure pieces (GAE, the loss) are tested in test_losses.py."""

from __future__ import annotations

import csv
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reverse_rl.agents.config import PPOConfig
from reverse_rl.agents.ppo import Learner, make_train
from reverse_rl.env import make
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
        assert metrics[name].shape == (2, 2), name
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


@pytest.mark.slow
def test_fast_preset_solves_five_brick_assembly_in_every_seed(tmp_path: Path) -> None:
    cfg = runs.TrainConfig(structure="5", preset="fast", seeds=8, out=str(tmp_path / "run"))
    assert runs.train(cfg) == 0
    with (tmp_path / "run" / "evaluation.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8
    assert all(float(r["return_normalized"]) == 1.0 for r in rows), rows
    assert all(float(r["episode_length"]) == 4.0 for r in rows), rows
