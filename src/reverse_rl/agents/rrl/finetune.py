"""Forward fine-tuning: Reverse RL, then the assembly learner acting in the assembly world.

A reversed disassembly is a perfect demonstration only where the world is exactly
reversible. Where placements can slip, the assembly policy meets states no reversed
disassembly contains (a brick one position off) and actions none of them needs (taking a
brick off again). Fine-tuning lets it learn those from its own experience.

The run has two phases of updates, each of one rollout of ``ppo.batch_size``
environment steps, so ``charts/global_step`` counts the steps of both worlds:

1. ``reverse_updates``: Reverse RL's own update (:meth:`RRLTrainer.reverse_step`);
2. ``finetune_updates``: the assembly learner collects a rollout in the assembly world
   (its training episodes cut at ``finetune_episode_steps``) and takes PPO's step on it
   (:meth:`~reverse_rl.agents.ppo.Learner.learn`); with
   ``finetune_reversed`` it then takes one more update on the last disassembly rollout,
   reversed again under its current critic, with the reversed update's loss (the
   reversed data as an auxiliary loss), and with ``own_repairs`` that update also learns
   the repair of every own placement that did not land as the rules without effects say
   (:func:`~reverse_rl.agents.rrl.corrected.observed_repairs`: what the learner saw
   happen, never the effect model). The disassembly learner rests.

Every update reports the same metrics (what a phase does not measure is NaN), so the
two phases share one scan: :meth:`FinetuneTrainer.run` scans each phase on its own
(one compiled body each); :meth:`FinetuneTrainer.update_at`, which the drivers call,
chooses the phase by the update count they pass, the same for every seed.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from reverse_rl.agents.rollout import EpisodeWindow, Transition, collect_rollout, reset_envs
from reverse_rl.agents.rrl.corrected import observed_repairs
from reverse_rl.agents.rrl.trainer import RRLRunner, RRLTrainer, assembly_loss, make_rrl_train
from reverse_rl.agents.trainer import RunnerBase, trace_once
from reverse_rl.env import rules as R
from reverse_rl.env.bank import StructureBank
from reverse_rl.env.types import EnvParams
from reverse_rl.env.wrappers import AutoReset
from reverse_rl.evaluation import eval_metrics, run_episode
from reverse_rl.reversal.bricks import BrickReversal

PREFIX = "finetune"
"""Metric prefix of the assembly learner's own rollouts and PPO losses."""


def repair_metrics(
    own: Transition, landed_elsewhere: jax.Array, params: EnvParams
) -> dict[str, jax.Array]:  # fmt: skip
    """What the assembly learner's own rollout ``[T, E]`` shows of slips and repairs, as
    fractions of its effective steps: placements that landed elsewhere
    (``landed_elsewhere``: :func:`~reverse_rl.agents.rrl.corrected.observed_repairs`'s
    weights), repairs ``(b, b, 0)`` it took of a brick off its goal, and repairs of a brick
    at its goal (progress undone)."""
    effective = jnp.maximum(jnp.sum(own.effective), 1)
    brick, target, position = own.action[..., 0], own.action[..., 1], own.action[..., 2]
    repair = R.is_repair(brick, target, position) & own.effective
    at_goal = jax.vmap(jax.vmap(lambda s, b: R.at_goal(s, params)[b]))(own.state, brick)
    return {
        f"{PREFIX}/rollout/landed_elsewhere": jnp.sum(landed_elsewhere) / effective,
        f"{PREFIX}/rollout/repairs_taken": jnp.sum(repair & ~at_goal) / effective,
        f"{PREFIX}/rollout/goal_bricks_taken_off": jnp.sum(repair & at_goal) / effective,
    }


@struct.dataclass
class FinetuneRunner(RRLRunner):
    """An RRL runner with the assembly learner's own environments and the last
    disassembly rollout (one seed)."""

    acting: RunnerBase
    """The assembly environments the learner fine-tunes in, with their episode window
    and update count (its ``key`` is unused: the run's key is split instead)."""
    last: Transition
    """[T, E]: the last disassembly rollout, reversed again for the auxiliary update."""


@struct.dataclass
class FinetuneTrainer(RRLTrainer):
    """Reverse RL followed by forward fine-tuning of its assembly learner (see the module)."""

    def start(self, learners: tuple[Any, ...], key: jax.Array) -> FinetuneRunner:
        """The RRL runner, ``num_envs`` fresh assembly environments and an empty rollout."""
        rrl = super().start(learners, key)
        key, env_state, obs = reset_envs(AutoReset(self.assembly_env), self.env_params,
                                         self.config.ppo.num_envs, rrl.key)  # fmt: skip
        acting = RunnerBase(env_state, obs, EpisodeWindow.empty(), key, jnp.int32(0))
        shapes = jax.eval_shape(self._rollout, rrl)
        last = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
        fields = {f.name: getattr(rrl, f.name) for f in dataclasses.fields(rrl)}
        return FinetuneRunner(**{**fields, "key": key}, acting=acting, last=last)

    def _rollout(self, runner: RRLRunner) -> Transition:
        # Only its shape is used (eval_shape): a disassembly rollout as reverse_step keeps.
        learner = self.learner("disassembly")
        return collect_rollout(
            runner.disassembly.params, runner.env_state, runner.obs, runner.key,
            AutoReset(self.disassembly_env), self.env_params, learner.network, learner.head,
            self.config.ppo.num_steps,
        )[2]  # fmt: skip

    @property
    def training_params(self) -> Any:
        """The assembly world of the fine-tuning rollouts: the task's reward without the
        shaping the disassembly learner may be given (the assembly environment's
        ``unshaped``, where it has one: Reverse RL's assembly learner is told only the
        task), with episodes cut at
        ``finetune_episode_steps`` where that is shorter than the world's own limit."""
        if isinstance(self.env_params, StructureBank):
            # Fine-tuning acts in one structure's world; a bank is refused by the config.
            raise TypeError("fine-tuning needs one structure's params, not a structure bank")
        # A world that shapes its reward says how to pay the task's alone (``unshaped``).
        unshaped = getattr(self.assembly_env, "unshaped", None)
        params = self.env_params if unshaped is None else unshaped(self.env_params)
        limit = self.config.finetune_episode_steps
        if not limit:
            return params
        return dataclasses.replace(params, max_steps=jnp.minimum(params.max_steps, limit))

    # -- the two phases ----------------------------------------------------------------------

    def reverse_phase(self, runner: FinetuneRunner) -> tuple[FinetuneRunner, dict[str, Any]]:
        """Reverse RL's update, keeping its rollout (one seed)."""
        runner, metrics, traj = self.reverse_step(runner)
        metrics["charts/finetuning"] = jnp.float32(0.0)
        return dataclasses.replace(runner, last=traj), metrics

    def finetune_phase(self, runner: FinetuneRunner) -> tuple[FinetuneRunner, dict[str, Any]]:
        """The assembly learner's evaluation, a rollout of its own in the assembly world, PPO's
        update on it and, with ``finetune_reversed``, the auxiliary reversed update."""
        cfg = self.config
        key, eval_key, rollout_key, ppo_key, rev_key, aux_key = jax.random.split(runner.key, 6)
        learner = self.learner("assembly")
        stats = run_episode(self.assembly_env, self.env_params,
                            learner.policy(runner.assembly.params), eval_key)  # fmt: skip
        metrics: dict[str, Any] = {
            "charts/global_step": (runner.update + 1) * cfg.ppo.batch_size,
            "charts/finetuning": jnp.float32(1.0),
            **eval_metrics(stats, prefix="assembly/eval"),
        }
        assembly, acting, mine, own = learner.learn(
            runner.assembly, runner.acting, AutoReset(self.assembly_env), self.training_params,
            rollout_key, ppo_key,
        )  # fmt: skip
        metrics.update({f"{PREFIX}/{k}": v for k, v in own.items()})
        repairs = None
        if isinstance(self.reversal, BrickReversal):  # a placement and its repair action
            repairs = jax.vmap(observed_repairs, in_axes=(1, None, None), out_axes=1)(
                mine, self.assembly_env, self.training_params
            )
            metrics.update(repair_metrics(mine, repairs.weight, self.training_params))
        if cfg.finetune_reversed:
            view = dataclasses.replace(runner, assembly=assembly)
            batch, used, _ = self.assembly_batch(runner.last, view, rev_key,
                                                 jnp.zeros(3, jnp.int32),
                                                 repairs if cfg.own_repairs else None)  # fmt: skip
            assembly, aux = learner.update(assembly, batch, aux_key, assembly_loss(cfg))
            metrics.update({f"assembly/{k}": v for k, v in aux.items()})
            metrics["assembly/rollout/weighted_fraction"] = used
        acting = dataclasses.replace(acting, update=acting.update + 1)
        runner = dataclasses.replace(runner, assembly=assembly, acting=acting, key=key,
                                     update=runner.update + 1)  # fmt: skip
        return runner, metrics

    # -- every update, in either phase -------------------------------------------------------

    def traced_phases(self, runner: FinetuneRunner) -> tuple[Any, Any, dict[str, Any]]:
        """Each phase traced once (:func:`~reverse_rl.agents.trainer.trace_once`): the
        reversed phase's and fine-tuning's replays, and every metric either phase reports,
        with its shape (one seed)."""
        reverse, (_, reverse_metrics) = trace_once(self.reverse_phase, runner)
        finetune, (_, finetune_metrics) = trace_once(self.finetune_phase, runner)
        return reverse, finetune, {**reverse_metrics, **finetune_metrics}

    def metric_shapes(self, runner: FinetuneRunner) -> dict[str, Any]:
        """Every metric either phase reports, with its shape (one seed)."""
        return self.traced_phases(runner)[2]

    def _complete(self, metrics: dict[str, Any], shapes: dict[str, Any]) -> dict[str, Any]:
        # A metric the phase does not measure is NaN (a count stays a count: -1).
        def missing(s: Any) -> jax.Array:
            fill = jnp.nan if jnp.issubdtype(s.dtype, jnp.floating) else -1
            return jnp.full(s.shape, fill, s.dtype)

        return {k: metrics[k] if k in metrics else missing(s) for k, s in shapes.items()}

    def _phase(self, step: Any, runner: FinetuneRunner, shapes: dict[str, Any]) -> Any:
        runner, metrics = step(runner)
        return runner, self._complete(metrics, shapes)

    def update(self, runner: Any) -> tuple[Any, dict[str, jax.Array]]:
        """One update of the phase that ``runner.update`` is in (one seed). Under a vmap
        over seeds the count is batched and the ``cond`` runs both phases: the drivers
        call :meth:`update_at`."""
        return self.update_at(runner, runner.update)

    def update_at(self, runner: Any, index: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
        """One update of the phase that update ``index`` is in (one seed): with ``index``
        the same for every seed, only that phase runs."""
        reverse, finetune, shapes = self.traced_phases(runner)
        return jax.lax.cond(  # type: ignore[no-any-return]
            index < self.config.reverse_updates,
            lambda r: self._phase(reverse, r, shapes),
            lambda r: self._phase(finetune, r, shapes),
            runner,
        )

    def run(self, runner: Any, num_updates: int) -> tuple[Any, dict[str, jax.Array]]:
        """``num_updates`` updates from the start, each phase scanned on its own: under a
        vmap over seeds a ``cond`` on the (batched) update count would run both phases."""
        reverse, finetune, shapes = self.traced_phases(runner)
        first = min(num_updates, self.config.reverse_updates)
        parts = []
        for step, length in ((reverse, first), (finetune, num_updates - first)):
            if length:

                def body(r: Any, _: Any, s: Any = step) -> Any:
                    return self._phase(s, r, shapes)

                runner, metrics = jax.lax.scan(body, runner, None, length)
                parts.append(metrics)
        return runner, jax.tree.map(lambda *m: jnp.concatenate(m), *parts)


def make_finetune_train(config: Any, env: Any, env_params: Any) -> FinetuneTrainer:
    """Reverse RL with forward fine-tuning (``config.finetune > 0``) on the disassembly task
    ``env`` (an environment or a world's :class:`~reverse_rl.reversal.Reversal`); built as
    :func:`~reverse_rl.agents.rrl.trainer.make_rrl_train` builds RRL's."""
    rrl = make_rrl_train(config, env, env_params)
    if config.own_repairs and not isinstance(rrl.reversal, BrickReversal):
        world = type(rrl.reversal.disassembly).__name__
        raise ValueError(f"own repairs are the brick world's (its repair action); a {world} "
                         "has none")  # fmt: skip
    fields = {f.name: getattr(rrl, f.name) for f in dataclasses.fields(rrl)}
    return FinetuneTrainer(**fields)
