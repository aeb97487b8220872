"""Forward fine-tuning of Reverse RL's assembly learner."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

from reverse_rl.agents.config import PPOConfig, RRLConfig
from reverse_rl.agents.rrl.finetune import FinetuneTrainer, make_finetune_train
from reverse_rl.env import make

TINY = PPOConfig(num_envs=2, num_steps=16, minibatch_size=32, update_epochs=1,
                 total_timesteps=32, head="joint", learning_rate=1e-3)  # fmt: skip


def trainer_for(ppo: PPOConfig, finetune: int, **rrl: object) -> FinetuneTrainer:
    config = RRLConfig(ppo=ppo, assembly_head="joint", disassembly_head="brick",
                       finetune=finetune, **rrl)  # type: ignore[arg-type]  # fmt: skip
    env, params = make("disassembly", "5", rules="physical", mask="feasible")
    return make_finetune_train(config, env, params)


def test_fine_tuning_updates_are_whole_rollouts_counted_in_the_budget():
    config = RRLConfig(ppo=TINY, finetune=33)
    assert (config.reverse_updates, config.finetune_updates, config.num_updates) == (1, 2, 3)
    assert RRLConfig(ppo=TINY).num_updates == 1
    with pytest.raises(ValueError, match="finetune"):
        RRLConfig(ppo=TINY, finetune=-1).validate()
    with pytest.raises(ValueError, match="corrected"):
        RRLConfig(ppo=TINY, finetune=64, reversal="reference").validate()
    # A run's updates (its progress line's total, its step limit) are the learner's.
    from reverse_rl.experiments.resolve import train_config

    run = train_config({"algo": "rrl", "structure": "5", "rrl.finetune": 10_000})
    assert run.rrl is not None and run.ppo is not None
    learner = RRLConfig(ppo=run.ppo, finetune=run.rrl.finetune)
    assert run.num_updates == learner.num_updates > learner.reverse_updates


@pytest.mark.slow
def test_chunked_updates_equal_the_phased_scan():
    """``update`` (what ``rrl train`` chunks call) and ``run`` (one scan per phase, what
    ``rrl reproduce`` calls) train the same run."""
    trainer = trainer_for(TINY, finetune=32)
    keys = jax.random.split(jax.random.key(3), 2)
    start = trainer.init(keys)
    phased, metrics = jax.jit(jax.vmap(lambda r: trainer.run(r, 2)))(start)

    def chunk(r):
        return jax.lax.scan(lambda c, _: trainer.update(c), r, None, 2)

    chunked, chunked_metrics = jax.jit(jax.vmap(chunk))(start)
    np.testing.assert_array_equal(metrics["charts/global_step"],
                                  chunked_metrics["charts/global_step"])  # fmt: skip
    for a, b in zip(jax.tree.leaves(phased.assembly.params),
                    jax.tree.leaves(chunked.assembly.params), strict=True):  # fmt: skip
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_a_short_fine_tuning_run_learns_assembly_and_counts_its_steps():
    """Reverse RL from a single short disassembly rollout, then PPO in the assembly world:
    every step of both worlds is counted, the disassembly learner rests, the assembly
    learner's own rollouts succeed more often as it fine-tunes, and its greedy policy
    builds the structure."""
    ppo = dataclasses.replace(TINY, num_envs=8, num_steps=32, minibatch_size=128,
                              update_epochs=4, total_timesteps=256)  # fmt: skip
    trainer = trainer_for(ppo, finetune=256 * 12)
    runner, metrics, finals = trainer(jax.random.split(jax.random.key(1), 2))
    # One reversed update, then twelve of fine-tuning, each a rollout of 8 x 32 steps.
    np.testing.assert_array_equal(metrics["charts/global_step"],
                                  [256 * np.arange(1, 14)] * 2)  # fmt: skip
    np.testing.assert_array_equal(metrics["charts/finetuning"], [[0] + [1] * 12] * 2)
    np.testing.assert_array_equal(runner.acting.update, [12, 12])
    assert np.isnan(metrics["finetune/losses/policy_loss"][:, 0]).all()
    assert np.isfinite(metrics["finetune/losses/policy_loss"][:, 1:]).all()
    assert np.isnan(metrics["disassembly/losses/policy_loss"][:, 1:]).all()
    np.testing.assert_array_equal(metrics["reversal/kept_fraction"][:, 0], 1.0)
    success = np.asarray(metrics["finetune/rollout/success_rate"])
    assert np.nanmean(success[:, -3:]) > np.nanmean(success[:, 1:4]), success
    np.testing.assert_array_equal(finals["assembly"].success, True)
