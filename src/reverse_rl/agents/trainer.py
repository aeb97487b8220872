"""What every trainer offers, the running machinery they share, and running many
trainers in one compiled program.

PPO's :class:`~reverse_rl.agents.ppo.PPOTrainer` and Reverse RL's
:class:`~reverse_rl.agents.rrl.trainer.RRLTrainer` both satisfy :class:`Trainer`;
the experiment layer drives them only through it. Both get ``init``,
``init_many``, ``run`` and ``__call__`` from :class:`TrainerBase`, so how a run
is initialized, scanned and batched over seeds is written once.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Sequence
from typing import Any, Protocol, TypeVar

import jax
import jax.numpy as jnp
from flax import struct

from reverse_rl.agents.policy import PolicySpec
from reverse_rl.agents.rollout import EpisodeWindow
from reverse_rl.env.types import Observation
from reverse_rl.env.wrappers import AutoResetState
from reverse_rl.evaluation import EpisodeStats


class TrainerConfig(Protocol):
    """The part of a learner's config that the experiment layer reads."""

    @property
    def num_updates(self) -> int:
        """Rollouts (and updates) in the whole run."""
        ...

    @property
    def eval_episodes(self) -> int:
        """Deterministic episodes of each final evaluation."""
        ...


class Trainer(Protocol):
    """A training run as pure functions of a runner (the pytree it carries).

    ``update`` is one rollout and one update for one seed, and is the body of
    the training scan; its ``eval/*`` metrics evaluate the policy that
    collected its rollout (the parameters before the update), so the best
    models can be chosen by them. The traced part of a trainer (its
    environment parameters) can be batched, so trainers of one static shape
    share a compiled program (:func:`run_batched`).
    """

    @property
    def config(self) -> TrainerConfig:
        """The learner's hyper-parameters."""
        ...

    def init(self, key: jax.Array) -> Any:
        """Runners for seed keys ``[S]`` (a single key gives ``S = 1``); parameters
        are initialized one seed at a time, never vmapped."""
        ...

    def init_many(self, trainers: Any, keys: jax.Array) -> Any:
        """Runners for this trainer's kind batched ``[B]`` (:func:`stack_trainers`),
        one seed key each."""
        ...

    def update(self, runner: Any) -> tuple[Any, dict[str, jax.Array]]:
        """One rollout and one update of one seed."""
        ...

    def update_at(self, runner: Any, index: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
        """:meth:`update` of a runner at update ``index`` (int32 [], the same for every
        seed: not batched under the seed vmap)."""
        ...

    def run(self, runner: Any, num_updates: int) -> tuple[Any, dict[str, jax.Array]]:
        """``num_updates`` updates by ``lax.scan`` (one seed); metrics stacked ``[U]``."""
        ...

    def final_evaluations(self, runner: Any) -> dict[str, EpisodeStats]:
        """The final deterministic evaluation of each policy, by direction (one seed)."""
        ...

    def policies(self, runner: Any) -> dict[str, Any]:
        """The trained parameters by direction (one seed)."""
        ...

    def policy_specs(self) -> dict[str, PolicySpec]:
        """How to rebuild each policy's network, by direction."""
        ...


class LearnerInit(Protocol):
    """The part of a learner that :meth:`TrainerBase.init_many` needs."""

    def init(self, keys: jax.Array) -> Any:
        """Initial parameters and optimizer states for keys ``[S]``, made one seed at a
        time, never vmapped."""
        ...


TrainerT = TypeVar("TrainerT", bound=Trainer)


@struct.dataclass
class RunnerBase:
    """What every runner carries between updates (one seed), besides its learners:
    the environments its acting learner collects rollouts in, and the run's counters."""

    env_state: AutoResetState
    """[E] batched environment states."""
    obs: Observation
    """[E] the observations the next rollout starts from."""
    window: EpisodeWindow
    """The acting learner's finished training episodes."""
    key: jax.Array
    """The seed's key, split anew by every update."""
    update: jax.Array
    """int32 []: updates done."""


class TrainerBase(abc.ABC):
    """The running machinery of a :class:`Trainer`, written once.

    A trainer (a ``flax.struct`` dataclass whose traced fields are its
    environment parameters) supplies its ``config``, the learners whose
    parameters a run starts from (:meth:`learners_to_init`), how one seed's
    runner starts from them (:meth:`start`), and the per-seed ``update``,
    ``final_evaluations``, ``policies`` and ``policy_specs``.
    """

    config: TrainerConfig

    @abc.abstractmethod
    def learners_to_init(self) -> tuple[LearnerInit, ...]:
        """The learners whose initial states :meth:`start` receives, in the order
        their keys are split from each seed key."""

    @abc.abstractmethod
    def start(self, learners: tuple[Any, ...], key: jax.Array) -> Any:
        """One seed's runner from its initial learner states (traced and vmapped by
        :meth:`init_many`); ``key`` is the seed's key left after the learners'."""

    @abc.abstractmethod
    def update(self, runner: Any) -> tuple[Any, dict[str, jax.Array]]:
        """One rollout and one update of one seed."""

    @abc.abstractmethod
    def final_evaluations(self, runner: Any) -> dict[str, EpisodeStats]:
        """The final deterministic evaluation of each policy, by direction (one seed)."""

    @abc.abstractmethod
    def policies(self, runner: Any) -> dict[str, Any]:
        """The trained parameters by direction (one seed)."""

    @abc.abstractmethod
    def policy_specs(self) -> dict[str, PolicySpec]:
        """How to rebuild each policy's network, by direction."""

    def init(self, key: jax.Array) -> Any:
        """Runners for a batch of seed keys ``[S]`` (a single key gives ``S = 1``);
        parameters are initialized one seed at a time, never vmapped."""
        keys = key[None] if key.ndim == 0 else key
        return self.init_many(batch_trainer(self, keys.shape[0]), keys)

    def init_many(self, trainers: Any, keys: jax.Array) -> Any:
        """Runners for trainers of this kind batched ``[B]`` (see :func:`stack_trainers`),
        one seed key each.

        Each seed key is split into one key per learner (in the order of
        :meth:`learners_to_init`) and one for the runner. Parameters are made
        here, one seed at a time (``networks.init_per_seed``): a batched QR inside
        a vmapped jit deadlocked XLA's CPU pool on 2 cores. Only the environments
        start inside the jitted vmap.
        """
        parts = self.learners_to_init()
        split = jax.vmap(lambda k: jax.random.split(k, len(parts) + 1))(keys)
        learners = tuple(part.init(split[:, i]) for i, part in enumerate(parts))
        return _start_jitted(trainers, learners, split[:, len(parts)])

    def update_at(self, runner: Any, index: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
        """:meth:`update` of a runner at update ``index`` (int32 [], the same for every
        seed, so not batched under the seed vmap). The drivers call this: a trainer whose
        update depends on the update count can branch on ``index``, which stays a branch
        under the vmap, where a branch on the runner's own (batched) count runs both
        sides. Most trainers need no index."""
        del index
        return self.update(runner)

    def run(self, runner: Any, num_updates: int) -> tuple[Any, dict[str, jax.Array]]:
        """``num_updates`` updates by ``lax.scan``, each :meth:`update_at` its index (one
        seed); metrics stacked ``[U]``."""
        return jax.lax.scan(self.update_at, runner, jnp.arange(num_updates, dtype=jnp.int32))

    def __call__(self, key: jax.Array) -> tuple[Any, dict[str, jax.Array], dict[str, EpisodeStats]]:
        """Train from scratch: seeds ``[S]`` (or one key), all updates in one jitted call.

        Returns the final runners, the metrics ``[S, U]`` and the final
        evaluations by direction ``[S, eval_episodes]``.
        """
        runner = self.init(key)
        trainers = batch_trainer(self, runner.key.shape[0])
        return run_batched(trainers, runner, self.config.num_updates)


_start_jitted = jax.jit(
    lambda trainers, learners, keys: jax.vmap(lambda t, lrn, k: t.start(lrn, k))(
        trainers, learners, keys
    )
)


def trace_once(fn: Callable[..., Any], *args: Any) -> tuple[Callable[..., Any], Any]:
    """``fn`` traced once at ``args``: a function that replays that trace on arguments of
    the same structure and shapes, and the shapes of ``fn``'s result.

    For a ``lax.cond`` whose other branch needs this branch's result shapes: the branch
    replays the trace instead of tracing ``fn`` a second time, and tracing a trainer's
    update is most of the time its program takes to trace. The replay binds the same
    operations in the same order, so the program computes the same bits.
    """
    traced, shapes = jax.make_jaxpr(fn, return_shape=True)(*args)
    out_tree = jax.tree.structure(shapes)

    def replay(*again: Any) -> Any:
        out = jax.core.eval_jaxpr(traced.jaxpr, traced.consts, *jax.tree.leaves(again))
        return jax.tree.unflatten(out_tree, out)

    return replay, shapes


def batch_trainer(trainer: TrainerT, size: int) -> TrainerT:
    """``trainer`` repeated ``size`` times along a new leading axis of its traced part."""
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (size, *jnp.shape(x))), trainer)


def stack_trainers(trainers: Sequence[TrainerT]) -> TrainerT:
    """Trainers of one static configuration (different structures of one padded size,
    say) stacked along a new leading axis, for :func:`run_batched`."""
    return jax.tree.map(lambda *x: jnp.stack(x), *trainers)


def _run_and_evaluate(
    trainer: Trainer, runner: Any, num_updates: int
) -> tuple[Any, dict[str, jax.Array], dict[str, EpisodeStats]]:
    runner, metrics = trainer.run(runner, num_updates)
    return runner, metrics, trainer.final_evaluations(runner)


_run_batched = jax.jit(
    lambda trainers, runners, num_updates: jax.vmap(
        lambda t, r: _run_and_evaluate(t, r, num_updates)
    )(trainers, runners),
    static_argnums=(2,),
)


def run_batched(
    trainers: Trainer, runners: Any, num_updates: int
) -> tuple[Any, dict[str, jax.Array], dict[str, EpisodeStats]]:
    """Every run trained and evaluated in one compiled program: ``trainers`` and
    ``runners`` batched ``[B]`` alike (:func:`batch_trainer`, :func:`stack_trainers`,
    :meth:`Trainer.init_many`). Returns the final runners ``[B]``, the metrics
    ``[B, U]`` and the final evaluations by direction ``[B, episodes]``; one program is
    compiled per static configuration and ``num_updates``."""
    return _run_batched(trainers, runners, num_updates)


def compile_batched(
    trainers: Trainer, runners: Any, num_updates: int
) -> Callable[[Trainer, Any], tuple[Any, dict[str, jax.Array], dict[str, EpisodeStats]]]:
    """:func:`run_batched`'s program for the shapes of ``trainers`` and ``runners``,
    compiled ahead of time: call the result with them (or others of the same shapes).

    The same program as :func:`run_batched` runs, so the results are the same; what
    this adds is that compiling and running can be timed apart."""
    return _run_batched.lower(trainers, runners, num_updates).compile()  # type: ignore[no-any-return]
