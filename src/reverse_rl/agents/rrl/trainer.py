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

The trainer reads the world only through its :class:`~reverse_rl.reversal.Reversal`
(both directions, the reversal and its check), so any world that provides one is
trained by the same program; the repairs and the published ablation are the brick
world's.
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
from reverse_rl.agents.policy import PolicySpec, check_fits
from reverse_rl.agents.ppo import Learner, LearnerState
from reverse_rl.agents.rollout import EpisodeWindow, Transition, reset_envs
from reverse_rl.agents.rrl.corrected import corrected_batch
from reverse_rl.agents.rrl.published import reference_batch, relabel, stored_actions
from reverse_rl.agents.trainer import LearnerInit, RunnerBase, TrainerBase
from reverse_rl.env.bank import StructureBank
from reverse_rl.env.types import EnvParams
from reverse_rl.env.wrappers import AutoReset
from reverse_rl.evaluation import EpisodeStats, bucket_metrics, eval_metrics, run_episode
from reverse_rl.reversal import Reversal, ReversedSteps, reversal_for
from reverse_rl.reversal.bricks import BrickReversal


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
    reversal: Reversal = struct.field(pytree_node=False)
    """The world's two directions and how its disassembly experience is reversed."""
    env_params: Any
    """Shared by both directions: the same structure and limits, or the same bank of
    structures (each episode's drawn at its reset, the reversal reading it back)."""

    @property
    def disassembly_env(self) -> Any:
        """The environment the disassembly learner acts in."""
        return self.reversal.disassembly

    @property
    def assembly_env(self) -> Any:
        """The assembly task the reversed experience trains (and evaluations play)."""
        return self.reversal.assembly

    def learner(self, direction: str) -> Learner:
        """The learner of ``direction``: the shared PPO config with its head."""
        return Learner.of(self.config.learner_config(direction), self.env(direction))

    def env(self, direction: str) -> Any:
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
        self, traj: Transition, runner: RRLRunner, key: jax.Array, evaluation: jax.Array,
        extra: ReversedSteps | None = None,
    ) -> tuple[Batch, jax.Array, dict[str, jax.Array]]:  # fmt: skip
        """The assembly learner's batch from a disassembly rollout ``[T, E]`` collected
        by ``runner`` (as it was before the rollout), by the configured reversal; ``key``
        draws the sides of the repairs' slips (``config.repairs``) and the published
        reversal's own actions; ``evaluation`` (the last removal of the disassembly
        policy's evaluation, see :func:`stale_augmentation`) is only used by the published
        one. Steps ``extra`` (corrected reversal only) join the batch after the reversed ones.

        Returns the flattened batch, the fraction of reversed steps that carry weight,
        and the reversal's metrics (``reversal/*``, corrected reversal only)."""
        learner = self.learner("assembly")
        params = runner.assembly.params
        if self.config.reversal == "corrected":
            repair_key = key if self.config.repairs else None
            batch, steps, fixed = corrected_batch(traj, learner, params, self.reversal,
                                                  self.env_params, repair_key, extra)  # fmt: skip
            used = jnp.mean(steps.weight)
            stats = {"reversal/kept_fraction": steps.kept_fraction}
            if self.config.repairs:
                # Of the kept placements, those whose slip lands on a slot and is repaired.
                stats["reversal/repair_fraction"] = jnp.sum(fixed) / jnp.maximum(
                    jnp.sum(steps.weight), 1.0
                )
            return batch.flatten(), used, stats
        else:
            actions, _ = stored_actions(traj, runner.channel, evaluation, self.config.side_channel)
            dis = self.learner("disassembly")
            _, last_value = forward(dis.network, runner.disassembly.params,
                                    traj.next_features[-1])  # fmt: skip
            # make_rrl_train refuses a bank and another world here
            assert isinstance(self.env_params, EnvParams)
            assert isinstance(self.reversal, BrickReversal)
            batch, weight = reference_batch(traj, actions, learner, params, self.assembly_env,
                                            self.env_params, key, last_value)  # fmt: skip
        return batch.flatten(), jnp.mean(weight), {}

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
            stored, channel = relabel(traj, runner.channel, removal, self.config.side_channel)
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


def make_rrl_train(config: RRLConfig, env: Any, env_params: Any) -> RRLTrainer:
    """Reverse RL on the disassembly task ``env`` with ``env_params`` (one task or a bank):
    call the result with a key.

    ``env`` is a disassembly environment of one of this package's worlds (its reversal is
    :func:`~reverse_rl.reversal.reversal_for`'s: the brick world's assembly learner acts in
    an environment of the same size, rules, mask and observation) or any world's
    :class:`~reverse_rl.reversal.Reversal`. The repairs and the published ablation
    (``reversal="reference"``) are the brick world's; a structure distribution needs the
    corrected reversal."""
    config.validate()
    reversal = env if isinstance(env, Reversal) else reversal_for(env)
    bricks = isinstance(reversal, BrickReversal)
    world = type(reversal.disassembly).__name__
    if not bricks and config.reversal != "corrected":
        raise ValueError(f"reversal {config.reversal!r} is the brick world's published "
                         f"ablation; a {world} needs the corrected reversal")  # fmt: skip
    if not bricks and config.repairs:
        raise ValueError(f"repairs are the brick world's (its slips and repair action); "
                         f"a {world} has none")  # fmt: skip
    for direction in DIRECTIONS:
        head = config.learner_config(direction).head
        check_fits(head, config.ppo.network, getattr(reversal, direction))
    if isinstance(env_params, StructureBank) and config.reversal != "corrected":
        raise ValueError(
            "a structure distribution needs the corrected reversal (the published one flips "
            "whole buffers across episodes of different structures)"
        )
    return RRLTrainer(config, reversal, env_params)
