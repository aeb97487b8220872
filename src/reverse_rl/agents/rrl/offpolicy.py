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

TR-DRL's two additions are options: ``--rrl.prior-filter learned`` replaces the reversal's
check by a forward model trained, as TR-DRL's on both tasks, on the assembly learner's own
transitions and on the disassembly learner's, forward (:func:`forward_transitions`), which
decides which reversed steps enter the prior buffer
(:mod:`reverse_rl.agents.rrl.consistency`; the model trains before it judges, each
update); ``--rrl.potential-shaping W`` regresses a
potential to the progress along the reversed successes among the kept steps and shapes
every SAC batch with it (:mod:`reverse_rl.agents.rrl.potential`; the potential trains
after the prior buffer takes the update's steps, before the SAC period).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from reverse_rl.agents.config import RRLConfig, SACConfig, assembly_sac
from reverse_rl.agents.policy import PolicySpec, check_fits, world_shape
from reverse_rl.agents.ppo import Learner, LearnerState
from reverse_rl.agents.replay import ReplayBuffer, Transitions, add_where, empty, sample_mixed
from reverse_rl.agents.rollout import EpisodeWindow, reset_envs
from reverse_rl.agents.rrl.consistency import ForwardModel, feature_range
from reverse_rl.agents.rrl.fit import FitState, Regressor
from reverse_rl.agents.rrl.potential import PotentialShaping, success_states
from reverse_rl.agents.sac import SACRunner, SACTrainer
from reverse_rl.agents.trainer import LearnerInit, RunnerBase, TrainerBase
from reverse_rl.env.wrappers import AutoReset
from reverse_rl.evaluation import EpisodeStats, eval_metrics, run_episode
from reverse_rl.reversal import Reversal, ReversedSteps, fraction_kept, reversal_for
from reverse_rl.reversal.bricks import BrickReversal

__all__ = [
    "OffPolicyRRLRunner",
    "OffPolicyRRLTrainer",
    "forward_transitions",
    "make_offpolicy_rrl_train",
    "prior_transitions",
]  # fmt: skip


def prior_transitions(steps: ReversedSteps) -> tuple[Transitions, jax.Array]:
    """The reversed steps ``[T, E]`` as replay transitions ``[T * E]`` and whether each
    is kept (weight > 0); a segment cut by the rollout boundary is a truncation."""
    flat = jax.tree.map(lambda x: x.reshape((-1, *x.shape[2:])), steps)
    data = Transitions(flat.obs.features, flat.action.astype(jnp.float32), flat.reward,
                       flat.next_features, flat.terminated, flat.cut)  # fmt: skip
    return data, flat.weight > 0


def forward_transitions(steps: ReversedSteps, traj: Any) -> Transitions:
    """The disassembly steps behind the reversed steps ``[T, E]``, forward, in the
    assembly learner's features, as transitions ``[T * E]``: from a reversed step's next
    features, by the disassembly step's realised action (its ``augmented_action``: the
    motion per ``max_move`` and the fingers after it, the reversed action's terms), to its
    features. Both worlds move by one rule, so these are the learned filter's model data
    beside the assembly learner's own; where the reversal moved a reversed grasp's start
    (releases followed) the pair is that start, not the disassembly step's own state."""
    columns = jnp.arange(steps.source.shape[1])[None, :]
    action = traj.augmented_action[steps.source, columns]  # [T, E, K]
    flat = jax.tree.map(lambda x: x.reshape((-1, *x.shape[2:])), steps)
    none = jnp.zeros_like(flat.terminated)
    return Transitions(flat.next_features, action.reshape((-1, action.shape[-1])),
                       jnp.zeros_like(flat.reward), flat.obs.features, none, none)  # fmt: skip


@struct.dataclass
class OffPolicyRRLRunner(RunnerBase):
    """One seed's run: the disassembly learner and its environments (the base fields),
    the assembly SAC run (its environments, learner and own buffer) and the reversed
    transitions."""

    disassembly: LearnerState
    assembly: SACRunner
    prior: ReplayBuffer
    """The reversed, kept disassembly transitions (a ring of ``sac.buffer_size``)."""
    potential: FitState | None = None
    """The shaping potential (``potential_shaping`` > 0), else None."""
    successes: ReplayBuffer | None = None
    """The potential's data: states of reversed successes and their progress targets (a
    ring of ``potential_buffer``; ``potential_shaping`` > 0), else None."""
    model: FitState | None = None
    """The forward model of the learned filter (``prior_filter`` ``learned``), else None."""
    forward: ReplayBuffer | None = None
    """The model's data beside the assembly learner's own buffer: the disassembly
    learner's candidate steps, forward (:func:`forward_transitions`; a ring of
    ``sac.buffer_size``; ``prior_filter`` ``learned``), else None."""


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
        greedy episode per update, its batches shaped where ``potential_shaping`` > 0."""
        return SACTrainer(self.sac, self.reversal.assembly, self.env_params, task_reward=True,
                          period_episodes=1, relabel=self.shaping)  # fmt: skip

    @property
    def shaping(self) -> PotentialShaping | None:
        """The potential's shaping of the assembly learner's batches; None without."""
        if self.config.potential_shaping <= 0:
            return None
        features, _ = world_shape(self.reversal.assembly)
        assert features is not None  # make_offpolicy_rrl_train refuses the brick world
        potential = Regressor(features, 1, tuple(self.sac.hidden), self.sac.learning_rate,
                              squash=True)  # fmt: skip
        return PotentialShaping(potential, self.config.potential_shaping, self.sac.gamma)

    @property
    def model(self) -> ForwardModel | None:
        """The learned filter's forward model; None under the reversal's check."""
        if self.config.prior_filter != "learned":
            return None
        features, action_size = world_shape(self.reversal.assembly)
        assert features is not None
        return ForwardModel.of(features, action_size, tuple(self.sac.hidden),
                               self.sac.learning_rate)  # fmt: skip

    def learners_to_init(self) -> tuple[LearnerInit, ...]:
        """Disassembly's learner, then assembly's, then the potential and the forward
        model where they are on (so a run without them splits its keys as before)."""
        extra = (self.shaping.regressor if self.shaping else None, self.model)
        return (self.disassembly, self.assembly.learner, *(e for e in extra if e is not None))

    def start(self, learners: tuple[Any, ...], key: jax.Array) -> OffPolicyRRLRunner:
        """A seed's runner: both learners, their environments, empty buffers."""
        dis_state, sac_state, *extra = learners
        potential = extra.pop(0) if self.shaping else None
        model = extra.pop(0) if self.model else None
        dis_key, asm_key = jax.random.split(key)
        env = AutoReset(self.reversal.disassembly)
        key, env_state, obs = reset_envs(env, self.env_params, self.config.ppo.num_envs, dis_key)
        assembly = self.assembly.start((sac_state,), asm_key)
        example = jax.tree.map(lambda x: x[0], assembly.buffer.data)
        prior = empty(self.sac.buffer_size, example)
        successes = None
        if potential is not None:  # a state and its target: the other fields are empty
            none = jnp.zeros((0,), jnp.float32)
            successes = empty(
                self.config.potential_buffer,
                dataclasses.replace(example, actions=none, next_observations=none),
            )
        forward = None if model is None else empty(self.sac.buffer_size, example)
        return OffPolicyRRLRunner(env_state, obs, EpisodeWindow.empty(), key, jnp.int32(0),
                                  dis_state, assembly, prior, potential, successes,
                                  model, forward)  # fmt: skip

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
        # Keys of the TR-DRL pieces apart from the four above, so a run without them is
        # the same run as before they existed.
        model_key, potential_key, shaping_key = jax.random.split(jax.random.fold_in(key, 1), 3)
        runner, keep = self._filtered(runner, steps, traj, model_key, metrics)
        prior = add_where(runner.prior, *keep)
        metrics["reversal/kept_fraction"] = steps.kept_fraction
        metrics["assembly/rollout/prior_size"] = prior.size
        runner = self._potential_fitted(runner, steps, keep[1], potential_key, metrics)

        relabel = None if runner.potential is None else self._relabel_params(runner)
        assembly = dataclasses.replace(runner.assembly, prior=prior, relabel_params=relabel)
        assembly, asm_metrics = self.assembly.update_at(assembly, index)
        del asm_metrics["charts/global_step"]
        metrics.update(asm_metrics)
        shaping = self.shaping
        if shaping is not None and relabel is not None:  # one batch as the learner draws them
            batch = sample_mixed(assembly.buffer, prior, shaping_key, self.sac.batch_size,
                                 self.sac.prior_fraction)  # fmt: skip
            metrics["assembly/potential/shaping_mean"] = jnp.mean(shaping.bonus(relabel, batch))
        per_update = self.config.ppo.batch_size + self.sac.steps_per_update
        metrics["charts/global_step"] = (index + 1) * per_update
        assembly = dataclasses.replace(assembly, prior=None, relabel_params=None)
        runner = dataclasses.replace(runner, disassembly=dis_state, key=key, prior=prior,
                                     assembly=assembly, update=runner.update + 1)  # fmt: skip
        return runner, metrics

    def _filtered(
        self, runner: OffPolicyRRLRunner, steps: ReversedSteps, traj: Any, key: jax.Array,
        metrics: dict[str, Any],
    ) -> tuple[OffPolicyRRLRunner, tuple[Transitions, jax.Array]]:  # fmt: skip
        """The reversed steps as transitions and which the prior buffer takes: the check's
        (weight > 0), or, with the learned filter, those its forward model finds consistent,
        the model first trained on the learner's own buffer and the disassembly rollout
        ``traj``'s candidate steps forward (added to :attr:`OffPolicyRRLRunner.forward`)."""
        data, keep = prior_transitions(steps)
        model = self.model
        if model is None or runner.model is None or runner.forward is None:
            return runner, (data, keep)
        own = runner.assembly.buffer
        forward = add_where(runner.forward, forward_transitions(steps, traj), keep)
        state, loss = model.fit(runner.model, (own, forward), key, self.config.model_steps,
                                self.sac.batch_size)  # fmt: skip
        judged = model.keep(state.params, data, keep, feature_range(own, forward),
                            self.config.filter_threshold)  # fmt: skip
        metrics["reversal/filter_kept_fraction"] = fraction_kept(keep, jnp.mean(judged))
        metrics["reversal/model_loss"] = loss
        return dataclasses.replace(runner, model=state, forward=forward), (data, judged)

    def _potential_fitted(
        self, runner: OffPolicyRRLRunner, steps: ReversedSteps, keep: jax.Array,
        key: jax.Array, metrics: dict[str, Any],
    ) -> OffPolicyRRLRunner:  # fmt: skip
        """The runner with the reversed successes among the kept steps (``keep [T * E]``)
        in the potential's ring and ``potential_steps`` of its regression on the ring (none
        while it is empty: the loss is then NaN)."""
        shaping = self.shaping
        if shaping is None or runner.potential is None or runner.successes is None:
            return runner
        entries, success = success_states(steps, keep.reshape(steps.terminated.shape))
        successes = add_where(runner.successes, entries, success)
        draw = shaping.fit_draw(successes, self.sac.batch_size)
        fitted, loss = shaping.regressor.fit(runner.potential, draw, key,
                                             self.config.potential_steps)  # fmt: skip
        ready = successes.size > 0
        potential = jax.tree.map(lambda n, o: jnp.where(ready, n, o), fitted, runner.potential)
        metrics["assembly/potential/loss"] = jnp.where(ready, loss, jnp.nan)
        metrics["assembly/potential/size"] = successes.size
        return dataclasses.replace(runner, potential=potential, successes=successes)

    def _relabel_params(self, runner: OffPolicyRRLRunner) -> tuple[Any, jax.Array]:
        """What the shaping reads: the potential's parameters and whether it has data."""
        assert runner.potential is not None and runner.successes is not None
        return runner.potential.params, runner.successes.size > 0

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
    if config.prior_filter == "learned":
        if "check" not in getattr(reversal, "__dataclass_fields__", {}):
            raise ValueError(f"prior_filter 'learned' needs a reversal whose check can be "
                             f"skipped (the gripper world's); {type(reversal).__name__} "
                             f"has none")  # fmt: skip
        reversal = dataclasses.replace(reversal, check=False)  # type: ignore[type-var]
    check_fits(config.disassembly_head, config.ppo.network, reversal.disassembly)
    return OffPolicyRRLTrainer(config, assembly_sac(sac, config.reverse_updates), reversal,
                               env_params)  # fmt: skip
