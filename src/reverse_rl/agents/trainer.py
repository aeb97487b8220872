"""What every trainer offers, and running many trainers in one compiled program.

PPO's :class:`~reverse_rl.agents.ppo.PPOTrainer` and Reverse RL's
:class:`~reverse_rl.agents.reverse.RRLTrainer` both satisfy :class:`Trainer`;
the experiment layer drives them only through it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import jax
import jax.numpy as jnp

from reverse_rl.agents.networks import PolicySpec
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
        are initialized eagerly, outside any vmapped jit."""
        ...

    def update(self, runner: Any) -> tuple[Any, dict[str, jax.Array]]:
        """One rollout and one update of one seed."""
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


def batch_trainer(trainer: Any, size: int) -> Any:
    """``trainer`` repeated ``size`` times along a new leading axis of its traced part."""
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (size, *jnp.shape(x))), trainer)


def stack_trainers(trainers: Sequence[Any]) -> Any:
    """Trainers of one static configuration (different structures of one padded size,
    say) stacked along a new leading axis, for :func:`run_batched`."""
    return jax.tree.map(lambda *x: jnp.stack(x), *trainers)


def _run_and_evaluate(trainer: Any, runner: Any, num_updates: int) -> tuple[Any, Any, Any]:
    runner, metrics = trainer.run(runner, num_updates)
    return runner, metrics, trainer.final_evaluations(runner)


run_batched = jax.jit(
    lambda trainers, runners, num_updates: jax.vmap(
        lambda t, r: _run_and_evaluate(t, r, num_updates)
    )(trainers, runners),
    static_argnums=(2,),
)
"""``run_batched(trainers [B], runners [B], num_updates)``: every run trained and
evaluated in one compiled program; metrics ``[B, U]``, evaluations ``[B, episodes]``."""
