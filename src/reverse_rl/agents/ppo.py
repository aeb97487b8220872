"""Masked PPO whose whole training run is one jitted function.

The learner behaves like Stable-Baselines3's PPO when configured like it (the
``paper`` preset): the same networks and initialization, Adam with eps 1e-5,
global gradient-norm clipping, per-minibatch advantage normalization, shuffled
minibatches over every epoch, and truncated episodes bootstrapped with the
value of their true final observation (with ``timeouts="terminal"``, the
published runs' behaviour, a time limit is a termination instead).

Layout, top to bottom: the update (:func:`update_learner`, the one update of
every learner, PPO's and both of Reverse RL's); a :class:`Learner` (network,
head and optimizer, with their initial state, and PPO's step on its own
rollout); the :class:`PPOTrainer`; ``make_train``, which builds one whose
``__call__(key)`` runs a whole training, vmapped over seeds when given several
keys. Rollouts are :mod:`~reverse_rl.agents.rollout`'s, the losses
:mod:`~reverse_rl.agents.losses`'.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import optax
from flax import struct
from jax.flatten_util import ravel_pytree

from reverse_rl.agents.config import PPOConfig
from reverse_rl.agents.heads import ActionHead
from reverse_rl.agents.losses import Batch, LossFn, compute_gae, explained_variance, ppo_loss
from reverse_rl.agents.networks import ActorCritic, forward, init_params_batched
from reverse_rl.agents.policy import PolicySpec, check_fits, world_shape
from reverse_rl.agents.rollout import (
    EpisodeWindow,
    Transition,
    collect_rollout,
    greedy_policy,
    reset_envs,
    rollout_metrics,
)
from reverse_rl.agents.trainer import LearnerInit, RunnerBase, TrainerBase
from reverse_rl.env.bank import Tasks
from reverse_rl.env.base import BrickEnv
from reverse_rl.env.wrappers import AutoReset
from reverse_rl.evaluation import (
    EpisodeStats,
    Policy,
    bucket_metrics,
    eval_metrics,
    evaluate,
    run_episode,
)

__all__ = [
    "Learner",
    "LearnerState",
    "PPOConfig",
    "PPOTrainer",
    "Runner",
    "greedy_policy",
    "init_opt_state",
    "make_optimizer",
    "make_train",
    "update_learner",
]

# --------------------------------------------------------------------------------------------
# The update
# --------------------------------------------------------------------------------------------


def make_optimizer(config: PPOConfig) -> optax.GradientTransformation:
    """Global-norm clipping then Adam, as SB3 does (clip before the step)."""
    lr: Any = config.learning_rate
    if config.anneal_lr:
        steps = config.num_updates * config.update_epochs * config.num_minibatches
        lr = optax.linear_schedule(config.learning_rate, 0.0, steps)
    return optax.chain(
        optax.clip_by_global_norm(config.max_grad_norm),
        optax.adam(lr, eps=config.adam_eps),
    )


def init_opt_state(tx: optax.GradientTransformation, params: Any) -> Any:
    """The optimizer state of one learner: over its parameters raveled into one
    vector, the form :func:`update_learner` steps."""
    return tx.init(ravel_pytree(params)[0])


@struct.dataclass
class LearnerState:
    """What a learner carries between updates."""

    params: Any
    """The actor-critic's variables (``network.apply``'s)."""
    opt_state: Any
    """The optimizer's state over the parameters raveled into one vector."""


def update_learner(
    learner: LearnerState,
    batch: Batch,
    key: jax.Array,
    network: ActorCritic,
    head: ActionHead,
    tx: optax.GradientTransformation,
    config: PPOConfig,
    loss_fn: LossFn = ppo_loss,
) -> tuple[LearnerState, dict[str, jax.Array]]:
    """``update_epochs`` shuffled passes of minibatch steps of ``loss_fn`` over ``batch``.

    ``batch`` is flat ``[B]`` and ``config.minibatch_size`` must divide ``B``.
    Returns the new state and the losses averaged over every minibatch step,
    with the gradient norm before clipping and the explained variance of the
    batch's values (``losses/grad_norm``, ``losses/explained_variance``).
    """
    size = batch.action.shape[0]
    # The optimizer works on one flat vector: a handful of fused ops per step
    # instead of a dozen per parameter tensor (see init_opt_state).
    flat, unravel = ravel_pytree(learner.params)
    grad_fn = jax.value_and_grad(
        lambda f, mb: loss_fn(unravel(f), mb, network, head, config), has_aux=True
    )

    def minibatch_step(carry: tuple[Any, Any], mb: Batch) -> tuple[tuple[Any, Any], Any]:
        flat, opt_state = carry
        (_, metrics), grads = grad_fn(flat, mb)
        updates, opt_state = tx.update(grads, opt_state, flat)
        metrics["losses/grad_norm"] = optax.tree.norm(grads)
        return (flat + updates, opt_state), metrics

    def epoch(carry: tuple[Any, Any], epoch_key: jax.Array) -> tuple[tuple[Any, Any], Any]:
        order = jax.random.permutation(epoch_key, size)
        shuffled = jax.tree.map(
            lambda x: x[order].reshape((config.num_minibatches, -1, *x.shape[1:])), batch
        )
        return jax.lax.scan(minibatch_step, carry, shuffled)

    keys = jax.random.split(key, config.update_epochs)
    (flat, opt_state), metrics = jax.lax.scan(epoch, (flat, learner.opt_state), keys)
    losses = jax.tree.map(jnp.mean, metrics)
    losses["losses/explained_variance"] = explained_variance(batch.value, batch.target,
                                                             batch.weight)  # fmt: skip
    return LearnerState(unravel(flat), opt_state), losses


# --------------------------------------------------------------------------------------------
# A learner
# --------------------------------------------------------------------------------------------

RunnerT = TypeVar("RunnerT", bound=RunnerBase)


@dataclasses.dataclass(frozen=True)
class Learner:
    """An actor-critic, its action head and its optimizer, as ``config`` makes them for
    ``max_bricks`` bricks; static (hashable), its state is a :class:`LearnerState`."""

    config: PPOConfig
    max_bricks: int
    """``N``: fixes the head's size and the network's input (``3 N`` features)."""
    features: int | None = None
    """The observation's length where the world fixes it; None in the brick world
    (:func:`~reverse_rl.agents.policy.world_shape`)."""
    action_size: int = 3
    """The action's length (the Gaussian head's dimensions)."""

    @classmethod
    def of(cls, config: PPOConfig, env: Any) -> Learner:
        """The learner of ``config`` for the environment ``env`` (any world)."""
        return cls(config, env.max_bricks, *world_shape(env))

    @property
    def spec(self) -> PolicySpec:
        """How to rebuild the policy."""
        return PolicySpec.of(self.config, self.max_bricks, self.features, self.action_size)

    @property
    def head(self) -> ActionHead:
        """The action head."""
        return self.spec.build()[1]

    @property
    def network(self) -> ActorCritic:
        """The actor-critic."""
        return self.spec.build()[0]

    @property
    def optimizer(self) -> optax.GradientTransformation:
        """Clipping and Adam."""
        return make_optimizer(self.config)

    def init(self, keys: jax.Array) -> LearnerState:
        """Initial states for keys ``[S]``, stacked ``[S]``: parameters made one seed at
        a time (:func:`init_params_batched`, never vmapped)."""
        params = init_params_batched(self.network, keys, self.spec.feature_size)
        opt_state = jax.vmap(lambda p: init_opt_state(self.optimizer, p))(params)
        return LearnerState(params, opt_state)

    def policy(self, params: Any) -> Policy:
        """The greedy policy of ``params``."""
        return greedy_policy(self.network, self.head, params)

    def evaluate(
        self, params: Any, env: BrickEnv, env_params: Tasks, key: jax.Array, episodes: int
    ) -> EpisodeStats:
        """``episodes`` deterministic episodes of the greedy policy on ``env``."""
        return evaluate(env, env_params, self.policy(params), key, episodes)

    def own_batch(self, params: Any, traj: Transition) -> Batch:
        """The flat PPO batch of a rollout ``[T, E]`` this learner collected with
        ``params``: GAE with the value of each step's true next state, every sample of
        weight 1.

        A step cut by the time limit bootstraps (``timeouts="bootstrap"``) or ends its
        episode like a termination (``"terminal"``)."""
        cfg = self.config
        _, next_values = forward(self.network, params, traj.next_features)
        terminated = traj.terminated
        if cfg.timeouts == "terminal":
            terminated = terminated | traj.truncated
        advantages, targets = compute_gae(
            traj.reward, traj.value, next_values, terminated, traj.truncated,
            cfg.gamma, cfg.gae_lambda,
        )  # fmt: skip
        batch = Batch(
            features=traj.features,
            mask=traj.mask,
            action=traj.action,
            log_prob=traj.log_prob,
            value=traj.value,
            advantage=advantages,
            target=targets,
            weight=jnp.ones_like(traj.reward),
        )
        return batch.flatten()

    def update(
        self, state: LearnerState, batch: Batch, key: jax.Array, loss_fn: LossFn = ppo_loss
    ) -> tuple[LearnerState, dict[str, jax.Array]]:
        """:func:`update_learner` with this learner's network, head and optimizer."""
        return update_learner(state, batch, key, self.network, self.head, self.optimizer,
                              self.config, loss_fn)  # fmt: skip

    def collect(
        self, state: LearnerState, runner: RunnerT, env: AutoReset, env_params: Tasks,
        key: jax.Array,
    ) -> tuple[RunnerT, Transition]:  # fmt: skip
        """``num_steps`` steps of every environment of ``runner`` with the sampling policy
        of ``state``. Returns ``runner`` with its environments after the rollout and its
        window holding the rollout's episodes (its learners, key and counter untouched),
        and the rollout ``[T, E]``."""
        cfg = self.config
        env_state, obs, traj = collect_rollout(
            state.params, runner.env_state, runner.obs, key, env, env_params,
            self.network, self.head, cfg.num_steps, cfg.eval_on_train_env,
            runner.update * cfg.num_steps,
        )  # fmt: skip
        window = runner.window.add_rollout(traj)
        return dataclasses.replace(runner, env_state=env_state, obs=obs, window=window), traj

    def learn_from(
        self, state: LearnerState, traj: Transition, window: EpisodeWindow, key: jax.Array
    ) -> tuple[LearnerState, dict[str, jax.Array]]:
        """One PPO update on a rollout ``[T, E]`` collected with the parameters of
        ``state``. Returns the new state, and the ``rollout/*`` (of ``traj``, with the
        episode ``window`` that holds it) and ``losses/*`` metrics."""
        state, losses = self.update(state, self.own_batch(state.params, traj), key)
        return state, {**rollout_metrics(traj, window), **losses}

    def learn(
        self,
        state: LearnerState,
        runner: RunnerT,
        env: AutoReset,
        env_params: Tasks,
        rollout_key: jax.Array,
        update_key: jax.Array,
    ) -> tuple[LearnerState, RunnerT, Transition, dict[str, jax.Array]]:
        """PPO's step on its own rollout: :meth:`collect`, then :meth:`learn_from`.

        Returns the new state, ``runner`` after the rollout, the rollout ``[T, E]`` and
        the ``rollout/*`` and ``losses/*`` metrics."""
        runner, traj = self.collect(state, runner, env, env_params, rollout_key)
        state, metrics = self.learn_from(state, traj, runner.window, update_key)
        return state, runner, traj, metrics


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------


@struct.dataclass
class Runner(RunnerBase):
    """Everything a PPO run carries from one update to the next (one seed): its
    learner, and the environments it collects rollouts in."""

    learner: LearnerState


@struct.dataclass
class PPOTrainer(TrainerBase):
    """A PPO run on one task, as pure functions of a :class:`Runner`.

    ``init`` builds per-seed runners (parameters initialized one seed at a time,
    never vmapped); ``update`` is one rollout plus one PPO update and is the
    body of the training scan; ``__call__(key)`` runs everything jitted.
    """

    config: PPOConfig = struct.field(pytree_node=False)
    env: BrickEnv = struct.field(pytree_node=False)
    env_params: Tasks
    """Traced: trainers of one shape share a compiled program and can be vmapped. A
    bank makes every episode start on a structure drawn from it."""

    @property
    def learner(self) -> Learner:
        """The network, head and optimizer."""
        return Learner.of(self.config, self.env)

    def learners_to_init(self) -> tuple[LearnerInit, ...]:
        """The one learner."""
        return (self.learner,)

    def start(self, learners: tuple[Any, ...], key: jax.Array) -> Runner:
        """A seed's runner: its learner and ``num_envs`` fresh environments."""
        (learner,) = learners
        env = AutoReset(self.env)
        key, env_state, obs = reset_envs(env, self.env_params, self.config.num_envs, key)
        return Runner(env_state, obs, EpisodeWindow.empty(), key, jnp.int32(0), learner)

    def update(self, runner: Runner) -> tuple[Runner, dict[str, jax.Array]]:
        """One rollout with the current policy, then one PPO update (one seed)."""
        key, rollout_key, update_key, eval_key = jax.random.split(runner.key, 4)
        learner = self.learner
        # The policy that collects this rollout is the one an evaluation at any
        # step inside it would see, so evaluating it here gives the curve on
        # SB3's every-K-steps grid exactly.
        policy = learner.policy(runner.learner.params)
        stats = run_episode(self.env, self.env_params, policy, eval_key)
        # By size, where the structures are drawn (a key of its own: one task's runs keep
        # theirs).
        sizes = bucket_metrics(self.env, self.env_params, policy, jax.random.fold_in(eval_key, 1))
        state, runner, _, metrics = learner.learn(
            runner.learner, runner, AutoReset(self.env), self.env_params, rollout_key, update_key
        )
        # Every metric of a policy carries its direction, as Reverse RL's two do: one name
        # for a policy's evaluation (``assembly/eval/...``) whatever the learner.
        prefix = f"{self.env.direction}/"
        metrics = {
            "charts/global_step": (runner.update + 1) * self.config.batch_size,
            **{prefix + k: v for k, v in {**metrics, **eval_metrics(stats), **sizes}.items()},
        }
        return dataclasses.replace(
            runner, learner=state, key=key, update=runner.update + 1
        ), metrics

    def final_evaluations(self, runner: Runner) -> dict[str, EpisodeStats]:
        """``eval_episodes`` deterministic episodes of the final policy on its own task
        (one seed), by direction."""
        stats = self.learner.evaluate(runner.learner.params, self.env, self.env_params,
                                      runner.key, self.config.eval_episodes)  # fmt: skip
        return {self.env.direction: stats}

    def policies(self, runner: Runner) -> dict[str, Any]:
        """The trained policy parameters by direction (one seed)."""
        return {self.env.direction: runner.learner.params}

    def policy_specs(self) -> dict[str, PolicySpec]:
        """How to rebuild each policy's network, by direction."""
        return {self.env.direction: self.learner.spec}


def make_train(config: PPOConfig, env: BrickEnv, env_params: Tasks) -> PPOTrainer:
    """The training run for ``config`` on ``env``: call the result with a key."""
    config.validate()
    check_fits(config.head, config.network, env)
    return PPOTrainer(config, env, env_params)
