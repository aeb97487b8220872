"""Reverse RL with a SAC assembly learner (``--rrl.assembly-update sac``): the reversed
transitions go into a prior buffer beside the learner's own, and it learns from both."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from reverse_rl.agents.config import PPOConfig, RRLConfig, SACConfig, assembly_sac
from reverse_rl.agents.rrl.offpolicy import make_offpolicy_rrl_train
from reverse_rl.env import from_world as brick_env
from reverse_rl.world import World
from test_reversal import drawer_world

PPO = PPOConfig(total_timesteps=8192, num_envs=16, num_steps=32, minibatch_size=128,
                update_epochs=4, hidden=(32, 32), head="gaussian", eval_episodes=2)  # fmt: skip
RRL = RRLConfig(ppo=PPO, disassembly_head="gaussian", assembly_head="gaussian",
                assembly_update="sac")  # fmt: skip
SAC = SACConfig(total_timesteps=512, num_envs=2, buffer_size=8192, learning_starts=0,
                batch_size=64, gradient_steps=4, hidden=(32, 32), learning_rate=1e-3,
                ent_coef="auto_0.01", eval_episodes=2)  # fmt: skip
"""A click pays 0.1: at SB3's starting temperature of 1 the entropy term would swamp it."""


def test_the_own_budget_is_spread_over_the_updates():
    per_update = assembly_sac(SAC, PPO.num_updates)
    assert PPO.num_updates == 16 and per_update.eval_freq == 16  # 512 / (16 * 2)
    assert per_update.steps_per_update * PPO.num_updates == SAC.total_timesteps


def test_sac_reverse_rl_learns_to_shut_the_drawer_from_opening_it():
    """The drawer world (examples/): the SAC learner's batches are half reversed openings,
    half its own shutting attempts. Its greedy policy shuts the drawer in both seeds at
    some update (measured: from the second on, once the opening learner opens it); it
    does not always keep it (one seed of two fell back to two clicks of three after 14
    updates of 32), so the test asks for the shutting, not for the last evaluation."""
    trainer = make_offpolicy_rrl_train(RRL, SAC, drawer_world().DrawerReversal(),
                                       drawer_world().make_params())  # fmt: skip
    _, metrics, _ = trainer(jax.random.split(jax.random.key(0), 2))
    shut = np.asarray(metrics["assembly/eval/return_normalized"])
    assert shut[:, 0].max() < 1.0 and (shut.max(axis=1) == pytest.approx(1.0)), shut
    np.testing.assert_array_equal(metrics["reversal/kept_fraction"], 1.0)
    # The prior buffer fills with the kept reversed steps; the env steps count both learners.
    prior = np.asarray(metrics["assembly/rollout/prior_size"])
    assert (np.diff(prior, axis=1) >= 0).all() and prior[:, -1].min() > 0
    steps = np.asarray(metrics["charts/global_step"])[0]
    assert steps[-1] == 16 * (PPO.batch_size + 32)
    assert np.asarray(metrics["charts/gradient_steps"])[:, -1].tolist() == [16 * 16 * 4] * 2


def test_sac_reverse_rl_refuses_the_brick_world_and_the_brick_world_s_parts():
    env, params = brick_env("disassembly", World(structure="5"))
    with pytest.raises(ValueError, match="continuous actions"):
        make_offpolicy_rrl_train(RRL, SAC, env, params)
    for bad in ({"repairs": True}, {"finetune": 1000}):
        config = RRLConfig(**{**RRL.__dict__, **bad})
        with pytest.raises(ValueError, match="corrected reversal, without repairs"):
            make_offpolicy_rrl_train(config, SAC, drawer_world().DrawerReversal(),
                                     drawer_world().make_params())  # fmt: skip


def test_the_cli_config_of_sac_reverse_rl():
    from reverse_rl.agents.rrl.offpolicy import OffPolicyRRLTrainer
    from reverse_rl.errors import UsageError
    from reverse_rl.experiments.factory import build_trainer
    from reverse_rl.experiments.resolve import train_config

    values = {"world": "gripper", "algo": "rrl", "structure": "5",
              "rrl.assembly_update": "sac", "sac.learning_rate": 1e-3}  # fmt: skip
    cfg = train_config(values)
    assert cfg.sac is not None and cfg.sac.learning_rate == 1e-3 and cfg.ppo is not None
    own = assembly_sac(cfg.sac, cfg.ppo.num_updates).steps_per_update
    assert cfg.steps_per_update == cfg.ppo.batch_size + own
    trainer = build_trainer(cfg)
    assert isinstance(trainer, OffPolicyRRLTrainer)
    # The run's updates are PPO's (progress lines, step limits), one SAC period in each.
    from reverse_rl.experiments.limits import _steps_per_seed

    assert cfg.num_updates == cfg.ppo.num_updates == int(trainer.config.num_updates)
    assert _steps_per_seed(cfg) == cfg.num_updates * (cfg.ppo.batch_size + own)
    refused = [
        ({**values, "world": "bricks"}, "--rrl.assembly-update sac: SAC acts on continuous"),
        ({**values, "rrl.assembly_update": "awr"}, "--sac.learning-rate: an option of SAC"),
        ({**values, "sac.prior_fraction": 1.5}, "prior_fraction must be in"),
    ]
    for given, message in refused:
        with pytest.raises(UsageError, match=message):
            train_config(given)
