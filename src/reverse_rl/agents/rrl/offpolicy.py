"""Reverse RL with an off-policy assembly learner (``--rrl.assembly-update sac``).

The disassembly learner is PPO on its own rollouts, as in
:class:`~reverse_rl.agents.rrl.trainer.RRLTrainer`. Each rollout, reversed and checked by
the world's :class:`~reverse_rl.reversal.Reversal`, goes into a replay buffer of prior
transitions (only the steps the check keeps). The assembly learner is SAC
(:class:`~reverse_rl.agents.sac.SACTrainer`, the run's ``--sac.*`` config) acting in the
assembly world with a buffer of its own; each of its batches takes
``sac.prior_fraction`` from the reversed transitions (RLPD's symmetric sampling at 0.5).
Both buffers carry the task's reward only: the reversed steps pay what assembly pays,
and the assembly learner's own steps store ``TimeStep.task_reward`` even where the world
is shaped for the disassembly learner.

One update: the disassembly policy's greedy episode, its rollout and PPO update, the
reversal into the prior buffer, then one SAC period of the assembly learner (its greedy
episode, ``steps`` of every assembly environment with their trainings). The run's env
steps count both learners' acting.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from reverse_rl.agents.config import RRLConfig, SACConfig, assembly_sac
from reverse_rl.agents.policy import PolicySpec, check_fits
from reverse_rl.agents.ppo import Learner, LearnerState
from reverse_rl.agents.replay import ReplayBuffer, Transitions, add_where, empty
from reverse_rl.agents.rollout import EpisodeWindow, reset_envs
from reverse_rl.agents.sac import SACRunner, SACTrainer
from reverse_rl.agents.trainer import LearnerInit, RunnerBase, TrainerBase
from reverse_rl.env.wrappers import AutoReset
from reverse_rl.evaluation import EpisodeStats, eval_metrics, run_episode
from reverse_rl.reversal import Reversal, ReversedSteps, reversal_for
from reverse_rl.reversal.bricks import BrickReversal

__all__ = ["OffPolicyRRLRunner", "OffPolicyRRLTrainer", "make_offpolicy_rrl_train",
           "prior_transitions"]  # fmt: skip


def prior_transitions(steps: ReversedSteps) -> tuple[Transitions, jax.Array]:
    """The reversed steps ``[T, E]`` as replay transitions ``[T * E]`` and whether each
    is kept (weight > 0); a segment cut by the rollout boundary is a truncation."""
    flat = jax.tree.map(lambda x: x.reshape((-1, *x.shape[2:])), steps)
    data = Transitions(flat.obs.features, flat.action.astype(jnp.float32), flat.reward,
                       flat.next_features, flat.terminated, flat.cut)  # fmt: skip
    return data, flat.weight > 0


@struct.dataclass
class OffPolicyRRLRunner(RunnerBase):
    """One seed's run: the disassembly learner and its environments (the base fields),
    the assembly SAC run (its environments, learner and own buffer) and the reversed
    transitions."""

    disassembly: LearnerState
    assembly: SACRunner
    prior: ReplayBuffer
    """The reversed, kept disassembly transitions (a ring of ``sac.buffer_size``)."""


@struct.dataclass
class OffPolicyRRLTrainer(TrainerBase):
    """Reverse RL whose assembly learner is SAC over its own and the reversed transitions."""

    config: RRLConfig = struct.field(pytree_node=False)
    sac: SACConfig = struct.field(pytree_node=False)
    """The assembly learner's config, its ``eval_freq`` already per update
    (:func:`assembly_sac`)."""
    reversal: Reversal = struct.field(pytree_node=False)
    env_params: Any

    @property
    def disassembly(self) -> Learner:
        """The disassembly learner (PPO)."""
        return Learner.of(self.config.learner_config("disassembly"), self.reversal.disassembly)

    @property
    def assembly(self) -> SACTrainer:
        """The assembly learner's SAC run in the assembly world: the task's reward, one
        greedy episode per update."""
        return SACTrainer(self.sac, self.reversal.assembly, self.env_params, task_reward=True,
                          period_episodes=1)  # fmt: skip

    def learners_to_init(self) -> tuple[LearnerInit, ...]:
        """Disassembly's learner, then assembly's."""
        return (self.disassembly, self.assembly.learner)

    def start(self, learners: tuple[Any, ...], key: jax.Array) -> OffPolicyRRLRunner:
        """A seed's runner: both learners, their environments, empty buffers."""
        dis_state, sac_state = learners
        dis_key, asm_key = jax.random.split(key)
        env = AutoReset(self.reversal.disassembly)
        key, env_state, obs = reset_envs(env, self.env_params, self.config.ppo.num_envs, dis_key)
        assembly = self.assembly.start((sac_state,), asm_key)
        prior = empty(self.sac.buffer_size, jax.tree.map(lambda x: x[0], assembly.buffer.data))
        return OffPolicyRRLRunner(env_state, obs, EpisodeWindow.empty(), key, jnp.int32(0),
                                  dis_state, assembly, prior)  # fmt: skip

    def update(self, runner: OffPolicyRRLRunner) -> tuple[OffPolicyRRLRunner, dict[str, Any]]:
        """:meth:`update_at` the runner's own update count."""
        return self.update_at(runner, runner.update)

    def update_at(
        self, runner: OffPolicyRRLRunner, index: jax.Array
    ) -> tuple[OffPolicyRRLRunner, dict[str, Any]]:
        """Disassembly's evaluation, rollout and PPO update; the reversal into the prior
        buffer; one SAC period of assembly (one seed)."""
        key, eval_key, rollout_key, update_key = jax.random.split(runner.key, 4)
        learner = self.disassembly
        policy = learner.policy(runner.disassembly.params)
        stats = run_episode(self.reversal.disassembly, self.env_params, policy, eval_key)
        metrics = dict(eval_metrics(stats, prefix="disassembly/eval"))
        env = AutoReset(self.reversal.disassembly)
        dis_state, runner, traj, dis_metrics = learner.learn(
            runner.disassembly, runner, env, self.env_params, rollout_key, update_key
        )
        metrics.update({f"disassembly/{k}": v for k, v in dis_metrics.items()})

        steps = jax.vmap(self.reversal.reverse, in_axes=(1, None), out_axes=1)(
            traj, self.env_params
        )
        prior = add_where(runner.prior, *prior_transitions(steps))
        metrics["reversal/kept_fraction"] = steps.kept_fraction
        metrics["assembly/rollout/prior_size"] = prior.size

        assembly = dataclasses.replace(runner.assembly, prior=prior)
        assembly, asm_metrics = self.assembly.update_at(assembly, index)
        del asm_metrics["charts/global_step"]
        metrics.update(asm_metrics)
        per_update = self.config.ppo.batch_size + self.sac.steps_per_update
        metrics["charts/global_step"] = (index + 1) * per_update
        runner = dataclasses.replace(runner, disassembly=dis_state, key=key, prior=prior,
                                     assembly=dataclasses.replace(assembly, prior=None),
                                     update=runner.update + 1)  # fmt: skip
        return runner, metrics

    def final_evaluations(self, runner: OffPolicyRRLRunner) -> dict[str, EpisodeStats]:
        """Deterministic final evaluation of both policies on their own tasks (one seed)."""
        episodes = self.config.eval_episodes
        dis = self.disassembly.evaluate(runner.disassembly.params, self.reversal.disassembly,
                                        self.env_params, runner.key, episodes)  # fmt: skip
        asm = self.assembly.learner.evaluate(runner.assembly.learner.actor,
                                             self.reversal.assembly, self.env_params,
                                             runner.key, episodes)  # fmt: skip
        return {"disassembly": dis, "assembly": asm}

    def policies(self, runner: OffPolicyRRLRunner) -> dict[str, Any]:
        """Trained parameters by direction (one seed)."""
        return {"disassembly": runner.disassembly.params,
                "assembly": runner.assembly.learner.actor}  # fmt: skip

    def policy_specs(self) -> dict[str, PolicySpec]:
        """How to rebuild each policy, by direction."""
        return {"disassembly": self.disassembly.spec, "assembly": self.assembly.learner.spec}


def make_offpolicy_rrl_train(
    config: RRLConfig, sac: SACConfig, env: Any, env_params: Any
) -> OffPolicyRRLTrainer:
    """Reverse RL on the disassembly task ``env`` (or any world's
    :class:`~reverse_rl.reversal.Reversal`) with a SAC assembly learner of ``sac``, whose
    ``total_timesteps`` is its own acting over the run; call the result with a key."""
    config.validate()
    sac.validate()
    reversal = env if isinstance(env, Reversal) else reversal_for(env)
    if isinstance(reversal, BrickReversal):
        raise ValueError("assembly_update 'sac' acts on continuous actions (--world gripper); "
                         "the brick world's actions are discrete triples")  # fmt: skip
    if config.reversal != "corrected" or config.repairs or config.finetune:
        raise ValueError(
            "assembly_update 'sac' needs the corrected reversal, without repairs "
            "or fine-tuning (the SAC learner acts in the assembly world itself)"
        )
    check_fits(config.disassembly_head, config.ppo.network, reversal.disassembly)
    return OffPolicyRRLTrainer(config, assembly_sac(sac, config.reverse_updates), reversal,
                               env_params)  # fmt: skip
