"""Reverse RL's trainer: an assembly policy trained from reversed disassembly experience.

PPO learns to take the structure apart; a second actor-critic learns assembly from the
same rollouts, reversed, in the same iteration (the paper's Algorithm 1). The trainer is
composed of PPO's parts: the disassembly learner is PPO's
:meth:`~reverse_rl.agents.ppo.Learner.learn` on its own rollout (for the published
ablation, its rollout and update with the actions relabelled between them, as
:func:`~reverse_rl.agents.rrl.published.relabel` says); the assembly learner is
the same :func:`~reverse_rl.agents.ppo.update_learner` on the reversed batch
(:mod:`~reverse_rl.agents.rrl.corrected`, or the published ablation of
:mod:`~reverse_rl.agents.rrl.published`), with the loss ``assembly_update`` names.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
from flax import struct

from reverse_rl.agents.config import RRLConfig
from reverse_rl.agents.losses import Batch, LossFn, ppo_loss, regression_loss
from reverse_rl.agents.networks import forward
from reverse_rl.agents.policy import PolicySpec
from reverse_rl.agents.ppo import Learner, LearnerState
from reverse_rl.agents.rollout import EpisodeWindow, Transition, reset_envs
from reverse_rl.agents.rrl.corrected import corrected_batch, kept_fraction
from reverse_rl.agents.rrl.published import reference_batch, relabel, stored_actions
from reverse_rl.agents.trainer import LearnerInit, RunnerBase, TrainerBase
from reverse_rl.env.assembly import AssemblyEnv
from reverse_rl.env.bank import StructureBank, Tasks
from reverse_rl.env.base import BrickEnv
from reverse_rl.env.disassembly import DisassemblyEnv
from reverse_rl.env.types import EnvParams
from reverse_rl.env.wrappers import AutoReset
from reverse_rl.evaluation import EpisodeStats, bucket_metrics, eval_metrics, run_episode


def assembly_loss(config: RRLConfig) -> LossFn:
    """The assembly learner's loss: PPO's clipped surrogate, or the regression loss as
    advantage-weighted regression (``awr``) or cloning (``bc``)."""
    if config.assembly_update == "ppo":
        return ppo_loss
    beta = config.awr_beta if config.assembly_update == "awr" else None
    return functools.partial(regression_loss, beta=beta, max_weight=config.awr_max_weight)


DIRECTIONS = ("disassembly", "assembly")
"""Reverse RL's two learners, in the order their keys are split."""


@struct.dataclass
class RRLRunner(RunnerBase):
    """What an RRL run carries between updates (one seed): both learners, and the
    disassembly environments (the disassembly learner acts, the assembly one only learns)."""

    disassembly: LearnerState
    assembly: LearnerState
    channel: jax.Array
    """int32 [E, 2]: the published side channel's last ``(parent, position)`` per
    environment, which the ``reference`` reversal writes into the stored actions
    (zeros at the start, as the reference's; unused by the corrected reversal)."""


RRLRunnerT = TypeVar("RRLRunnerT", bound=RRLRunner)


@struct.dataclass
class RRLTrainer(TrainerBase):
    """Reverse RL on one structure: two of PPO's learners, one learning disassembly on
    its own rollouts and one learning assembly from them, reversed."""

    config: RRLConfig = struct.field(pytree_node=False)
    disassembly_env: DisassemblyEnv = struct.field(pytree_node=False)
    assembly_env: AssemblyEnv = struct.field(pytree_node=False)
    env_params: Tasks
    """Shared by both directions: the same structure and limits, or the same bank of
    structures (each episode's drawn at its reset, the reversal reading it back)."""

    def learner(self, direction: str) -> Learner:
        """The learner of ``direction``: the shared PPO config with its head."""
        return Learner(self.config.learner_config(direction), self.env(direction).max_bricks)

    def env(self, direction: str) -> BrickEnv:
        """The task of ``direction``."""
        return self.disassembly_env if direction == "disassembly" else self.assembly_env

    def learners_to_init(self) -> tuple[LearnerInit, ...]:
        """Disassembly's learner, then assembly's."""
        return tuple(self.learner(d) for d in DIRECTIONS)

    def start(self, learners: tuple[Any, ...], key: jax.Array) -> RRLRunner:
        """A seed's runner: both learners and ``num_envs`` fresh disassembly environments."""
        disassembly, assembly = learners
        env = AutoReset(self.disassembly_env)
        key, env_state, obs = reset_envs(env, self.env_params, self.config.ppo.num_envs, key)
        channel = jnp.zeros((self.config.ppo.num_envs, 2), jnp.int32)
        return RRLRunner(env_state, obs, EpisodeWindow.empty(), key, jnp.int32(0), disassembly,
                         assembly, channel)  # fmt: skip

    def policy_specs(self) -> dict[str, PolicySpec]:
        """How to rebuild each policy's network, by direction."""
        return {d: self.learner(d).spec for d in DIRECTIONS}

    def states(self, runner: RRLRunner) -> dict[str, LearnerState]:
        """Both learners' states by direction (one seed)."""
        return {"disassembly": runner.disassembly, "assembly": runner.assembly}

    def policies(self, runner: RRLRunner) -> dict[str, Any]:
        """Trained parameters by direction (one seed)."""
        return {d: state.params for d, state in self.states(runner).items()}

    def assembly_batch(
        self, traj: Transition, runner: RRLRunner, key: jax.Array, evaluation: jax.Array
    ) -> tuple[Batch, jax.Array, dict[str, jax.Array]]:
        """The assembly learner's batch from a disassembly rollout ``[T, E]`` collected
        by ``runner`` (as it was before the rollout), by the configured reversal; ``key``
        draws the sides of the repairs' slips (``config.repairs``) and the published
        reversal's own actions; ``evaluation`` (the last removal of the disassembly
        policy's evaluation, see :func:`stale_augmentation`) is only used by the published
        one.

        Returns the flattened batch, the fraction of reversed steps that carry weight,
        and the reversal's metrics (``reversal/*``, corrected reversal only)."""
        learner = self.learner("assembly")
        params = runner.assembly.params
        if self.config.reversal == "corrected":
            repair_key = key if self.config.repairs else None
            batch, weight, fixed = corrected_batch(traj, learner, params, self.assembly_env,
                                                   self.env_params, repair_key)  # fmt: skip
            used = jnp.mean(weight)
            stats = {"reversal/kept_fraction": kept_fraction(traj, used)}
            if self.config.repairs:
                # Of the kept placements, those whose slip lands on a slot and is repaired.
                stats["reversal/repair_fraction"] = jnp.sum(fixed) / jnp.maximum(
                    jnp.sum(weight), 1.0
                )
            return batch.flatten(), used, stats
        else:
            actions, _ = stored_actions(traj, runner.channel, evaluation, self.every_step)
            dis = self.learner("disassembly")
            _, last_value = forward(dis.network, runner.disassembly.params,
                                    traj.next_features[-1])  # fmt: skip
            assert isinstance(self.env_params, EnvParams)  # make_rrl_train refuses a bank
            batch, weight = reference_batch(traj, actions, learner, params, self.assembly_env,
                                            self.env_params, key, last_value)  # fmt: skip
        return batch.flatten(), jnp.mean(weight), {}

    @property
    def every_step(self) -> bool:
        """Whether the published side channel is sent on every step (``side_channel``)."""
        return self.config.side_channel == "every_step"

    def update(self, runner: RRLRunner) -> tuple[RRLRunner, dict[str, jax.Array]]:
        """One disassembly rollout; a PPO update of disassembly; the reversal; an
        update of assembly on it (one seed)."""
        runner, metrics, _ = self.reverse_step(runner)
        return runner, metrics

    def reverse_step(
        self, runner: RRLRunnerT
    ) -> tuple[RRLRunnerT, dict[str, jax.Array], Transition]:
        """:meth:`update`, also returning the disassembly rollout ``[T, E]`` it reversed."""
        cfg = self.config
        key, rollout_key, dis_key, asm_key, rev_key, eval_key = jax.random.split(runner.key, 6)
        metrics: dict[str, jax.Array] = {
            "charts/global_step": (runner.update + 1) * cfg.ppo.batch_size,
        }
        # Both policies as this update finds them, as PPOTrainer.update evaluates its own.
        evaluation = {}
        for direction, state in self.states(runner).items():
            eval_key, sub = jax.random.split(eval_key)
            policy = self.learner(direction).policy(state.params)
            stats = run_episode(self.env(direction), self.env_params, policy, sub)
            metrics.update(eval_metrics(stats, prefix=f"{direction}/eval"))
            if direction == "assembly":  # by size, where the structures are drawn
                eval_key, sub = jax.random.split(eval_key)
                metrics.update(bucket_metrics(self.env(direction), self.env_params, policy, sub,
                                              prefix=f"{direction}/eval"))  # fmt: skip
            evaluation[direction] = stats.last_effect
        removal = evaluation["disassembly"]

        # -- disassembly: PPO on its own rollout --------------------------------------------
        before = runner
        learner, env = self.learner("disassembly"), AutoReset(self.disassembly_env)
        if cfg.reversal == "reference":
            # The published update learned disassembly from the actions it stored, not the
            # sampled ones: PPO's rollout and update with the relabelling between them.
            runner, traj = learner.collect(runner.disassembly, runner, env, self.env_params,
                                           rollout_key)  # fmt: skip
            stored, channel = relabel(traj, runner.channel, removal, self.every_step)
            disassembly, dis_metrics = learner.learn_from(runner.disassembly, stored,
                                                          runner.window, dis_key)  # fmt: skip
            runner = dataclasses.replace(runner, channel=channel)
        else:
            disassembly, runner, traj, dis_metrics = learner.learn(
                runner.disassembly, runner, env, self.env_params, rollout_key, dis_key
            )
        metrics.update({f"disassembly/{k}": v for k, v in dis_metrics.items()})

        # -- assembly: the same update on the same experience, reversed ---------------------
        asm_batch, used, reversal = self.assembly_batch(traj, before, rev_key, removal)
        assembly, asm_losses = self.learner("assembly").update(
            runner.assembly, asm_batch, asm_key, assembly_loss(cfg)
        )
        metrics.update({f"assembly/{k}": v for k, v in asm_losses.items()})
        metrics["assembly/rollout/weighted_fraction"] = used
        metrics.update(reversal)

        runner = dataclasses.replace(runner, disassembly=disassembly, assembly=assembly,
                                     key=key, update=runner.update + 1)  # fmt: skip
        return runner, metrics, traj

    def final_evaluations(self, runner: RRLRunner) -> dict[str, EpisodeStats]:
        """Deterministic final evaluation of both policies on their own tasks (one seed)."""
        return {
            d: self.learner(d).evaluate(state.params, self.env(d), self.env_params, runner.key,
                                        self.config.eval_episodes)
            for d, state in self.states(runner).items()
        }  # fmt: skip


def make_rrl_train(config: RRLConfig, env: BrickEnv, env_params: Tasks) -> RRLTrainer:
    """Reverse RL on the disassembly task ``env`` with ``env_params`` (one task or a bank):
    call the result with a key. The assembly learner's environment has the same size,
    rules, mask and observation."""
    config.validate()
    if not isinstance(env, DisassemblyEnv):
        raise ValueError(f"Reverse RL learns from disassembly; got a {env.direction} environment")
    if config.ppo.network != "mlp" and not env.goal_in_obs:
        raise ValueError(f"the {config.ppo.network} network reads the goal: the environment "
                         "needs goal_in_obs")  # fmt: skip
    if isinstance(env_params, StructureBank) and config.reversal != "corrected":
        raise ValueError(
            "a structure distribution needs the corrected reversal (the published one flips "
            "whole buffers across episodes of different structures)"
        )
    asm_env = AssemblyEnv(max_bricks=env.max_bricks, rules=env.rules, mask=env.mask,
                          goal_in_obs=env.goal_in_obs)  # fmt: skip
    return RRLTrainer(config, env, asm_env, env_params)
