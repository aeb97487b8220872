"""Soft actor-critic (SAC), off-policy, whose whole training run is one jitted function.

The learner does what Stable-Baselines3's SAC does when configured like it (the
defaults of :class:`~reverse_rl.agents.config.SACConfig`): a tanh-squashed Gaussian actor
(:mod:`reverse_rl.agents.squashed`), twin Q critics and their Polyak-averaged targets, a
learned temperature steering the policy's entropy to ``-dim(A)``, one Adam optimizer
each; uniformly random actions for the first ``learning_starts`` steps; ``gradient_steps``
gradient steps after every ``train_freq`` steps of the environments, each on a batch drawn
uniformly from the replay buffer (:mod:`reverse_rl.agents.replay`). A step cut by the
time limit is bootstrapped from its true final observation; only a termination is not.

One gradient step, in SB3's order: the target ``r + gamma (1 - terminated) (min_i
Q'_i(s', a') - alpha log pi(a' | s'))`` with ``a'`` drawn from the current actor; the
critics' step on it; the actor's step against the updated critics; the temperature's
step on the actor's log-probabilities; the targets' Polyak update. Every value of alpha in
a step is the one from before its own update.

Layout, top to bottom: the update's pure pieces; a :class:`SACLearner` (networks, head,
optimizer, their initial state and the gradient step); the :class:`SACTrainer`, whose
update (the body of the training scan) is one evaluation period of ``eval_freq`` steps of
every environment with their trainings; :func:`make_sac_train`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any, cast

import jax
import jax.numpy as jnp
import optax
from flax import struct

from reverse_rl.agents.config import SACConfig
from reverse_rl.agents.networks import forward, init_params_batched, init_per_seed
from reverse_rl.agents.policy import PolicySpec, world_shape
from reverse_rl.agents.replay import ReplayBuffer, Transitions, add, empty, sample, sample_mixed
from reverse_rl.agents.rollout import EpisodeWindow, episode_metrics, greedy_policy, reset_envs
from reverse_rl.agents.squashed import SquashedActor, TanhGaussianHead, TwinQ
from reverse_rl.agents.trainer import LearnerInit, RunnerBase, TrainerBase
from reverse_rl.env.base import BrickEnv
from reverse_rl.env.wrappers import AutoReset
from reverse_rl.evaluation import EpisodeStats, Policy, eval_metrics, evaluate, normalized

__all__ = [
    "SACConfig",
    "SACLearner",
    "SACRunner",
    "SACState",
    "SACTrainer",
    "actor_loss",
    "critic_loss",
    "ent_coef_loss",
    "make_sac_train",
    "polyak",
    "soft_target",
    "target_entropy",
]

# --------------------------------------------------------------------------------------------
# The update's pieces
# --------------------------------------------------------------------------------------------


def target_entropy(config: SACConfig, action_size: int) -> float:
    """The entropy a learned temperature steers to: the config's, else ``-dim(A)``."""
    return float(-action_size if config.target_entropy is None else config.target_entropy)


def polyak(target: Any, online: Any, tau: float) -> Any:
    """``tau * online + (1 - tau) * target``, leaf by leaf."""
    return jax.tree.map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)


def soft_target(
    rewards: jax.Array, terminated: jax.Array, next_q: jax.Array, next_log_prob: jax.Array,
    ent_coef: jax.Array, gamma: float,
) -> jax.Array:  # fmt: skip
    """The critics' target ``[B]``: ``r + gamma (1 - terminated) (min_i next_q_i - alpha
    next_log_prob)``, from the target critics' values ``next_q [2, B]`` of an action drawn
    at the next observation and that action's log-probability; never a gradient."""
    soft_value = jnp.min(next_q, axis=0) - ent_coef * next_log_prob
    target = rewards + gamma * (1.0 - terminated.astype(rewards.dtype)) * soft_value
    return jax.lax.stop_gradient(target)


def critic_loss(q: jax.Array, target: jax.Array) -> jax.Array:
    """``0.5 * sum_i mean((q_i - target)^2)`` over the critics ``q [2, B]`` (SB3's)."""
    return 0.5 * jnp.sum(jnp.mean(jnp.square(q - target), axis=-1))


def actor_loss(log_prob: jax.Array, q: jax.Array, ent_coef: jax.Array) -> jax.Array:
    """``mean(alpha log pi(a | s) - min_i Q_i(s, a))`` for actions drawn by the actor."""
    return jnp.mean(ent_coef * log_prob - jnp.min(q, axis=0))


def ent_coef_loss(log_ent_coef: jax.Array, log_prob: jax.Array, entropy: float) -> jax.Array:
    """``-mean(log alpha * (log pi + target entropy))``: alpha grows while the policy's
    entropy ``-log pi`` is below the target and shrinks while above (log-probabilities
    held fixed)."""
    return -jnp.mean(log_ent_coef * jax.lax.stop_gradient(log_prob + entropy))


# --------------------------------------------------------------------------------------------
# A learner
# --------------------------------------------------------------------------------------------


@struct.dataclass
class SACState:
    """What a SAC learner carries between gradient steps (one seed)."""

    actor: Any
    """The actor's variables (the saved policy)."""
    critic: Any
    """The twin critics' variables (stacked ``[2]`` inside)."""
    target: Any
    """The target critics' variables: a Polyak average of ``critic``."""
    log_ent_coef: jax.Array
    """float32 []: log of the temperature alpha (fixed unless it is learned)."""
    actor_opt: Any
    """The actor's Adam state."""
    critic_opt: Any
    """The critics' Adam state."""
    ent_opt: Any
    """The temperature's Adam state."""
    steps: jax.Array
    """int32 []: gradient steps taken."""


@dataclasses.dataclass(frozen=True)
class SACLearner:
    """SAC's actor, twin critics and optimizer as ``config`` makes them for a world of
    ``features``-long observations and ``action_size``-long actions; static (hashable),
    its state is a :class:`SACState`."""

    config: SACConfig
    features: int
    """The observation's length."""
    action_size: int
    """The action's length (a point of ``[-1, 1]^K``)."""
    max_bricks: int = 0
    """The world's bricks, recorded in the policy's spec."""

    @classmethod
    def of(cls, config: SACConfig, env: Any) -> SACLearner:
        """The learner of ``config`` for ``env``, a world with continuous actions."""
        features, action_size = world_shape(env)
        assert features is not None  # make_sac_train refuses the brick world
        return cls(config, features, action_size, int(getattr(env, "max_bricks", 0)))

    @property
    def spec(self) -> PolicySpec:
        """How to rebuild the policy (the actor): the ``tanh-gaussian`` head."""
        return PolicySpec("tanh-gaussian", self.max_bricks, tuple(self.config.hidden), "relu",
                          features=self.features, action_size=self.action_size)  # fmt: skip

    @property
    def actor(self) -> SquashedActor:
        """The actor network."""
        network = self.spec.build()[0]
        assert isinstance(network, SquashedActor)
        return network

    @property
    def head(self) -> TanhGaussianHead:
        """The squashed Gaussian head."""
        return TanhGaussianHead(action_size=self.action_size)

    @property
    def critic(self) -> TwinQ:
        """The twin critics (the targets have the same network)."""
        return TwinQ(tuple(self.config.hidden))

    @property
    def optimizer(self) -> optax.GradientTransformation:
        """Adam with PyTorch's defaults besides the step size, as SB3's (no clipping)."""
        return optax.adam(self.config.learning_rate)

    def init(self, keys: jax.Array) -> SACState:
        """Initial states for keys ``[S]``, stacked ``[S]``: parameters made one seed at a
        time (:func:`init_per_seed`, never vmapped); the targets start as the critics."""
        split = jax.vmap(jax.random.split)(keys)
        actor = init_params_batched(self.actor, split[:, 0], self.features)
        critic = init_per_seed(self.critic, split[:, 1], (self.features,), (self.action_size,))
        tx = self.optimizer
        log_ent = jnp.full(len(keys), math.log(self.config.initial_ent_coef), jnp.float32)
        return SACState(
            actor=actor, critic=critic, target=critic, log_ent_coef=log_ent,
            actor_opt=jax.vmap(tx.init)(actor), critic_opt=jax.vmap(tx.init)(critic),
            ent_opt=jax.vmap(tx.init)(log_ent), steps=jnp.zeros(len(keys), jnp.int32),
        )  # fmt: skip

    def policy(self, actor: Any) -> Policy:
        """The greedy policy of the actor's parameters: ``tanh`` of the mean."""
        return greedy_policy(self.actor, self.head, actor)

    def evaluate(
        self, actor: Any, env: Any, env_params: Any, key: jax.Array, episodes: int
    ) -> EpisodeStats:
        """``episodes`` deterministic episodes of the greedy policy on ``env``."""
        return evaluate(env, env_params, self.policy(actor), key, episodes)

    def q(self, critic: Any, features: jax.Array, action: jax.Array) -> jax.Array:
        """The twin critics' values ``[2, B]`` of actions ``[B, K]`` at ``features [B, F]``."""
        return cast(jax.Array, self.critic.apply(critic, features, action))

    def act(self, state: SACState, features: jax.Array, key: jax.Array) -> jax.Array:
        """Actions ``[E, K]`` drawn by the actor at observations ``[E, F]``."""
        logits, _ = forward(self.actor, state.actor, features)
        return self.head.sample_and_log_prob(key, logits)[0]

    def gradient_step(
        self, state: SACState, batch: Transitions, key: jax.Array
    ) -> tuple[SACState, dict[str, jax.Array]]:
        """One gradient step of the critics, the actor and the temperature on ``batch``
        (``[B]``), then the targets' update; returns the losses and the temperature."""
        cfg, actor, head, tx = self.config, self.actor, self.head, self.optimizer
        next_key, pi_key = jax.random.split(key)
        ent_coef = jnp.exp(state.log_ent_coef)

        next_logits, _ = forward(actor, state.actor, batch.next_observations)
        next_action, next_log_prob = head.sample_and_log_prob(next_key, next_logits)
        next_q = self.q(state.target, batch.next_observations, next_action)
        target = soft_target(batch.rewards, batch.terminated, next_q, next_log_prob, ent_coef,
                             cfg.gamma)  # fmt: skip

        def q_loss(params: Any) -> jax.Array:
            return critic_loss(self.q(params, batch.observations, batch.actions), target)

        value_loss, grads = jax.value_and_grad(q_loss)(state.critic)
        updates, critic_opt = tx.update(grads, state.critic_opt, state.critic)
        critic_params = optax.apply_updates(state.critic, updates)

        def pi_loss(params: Any) -> tuple[jax.Array, jax.Array]:
            logits, _ = forward(actor, params, batch.observations)
            action, log_prob = head.sample_and_log_prob(pi_key, logits)
            q = self.q(critic_params, batch.observations, action)
            return actor_loss(log_prob, q, ent_coef), log_prob

        (policy_loss, log_prob), grads = jax.value_and_grad(pi_loss, has_aux=True)(state.actor)
        updates, actor_opt = tx.update(grads, state.actor_opt, state.actor)
        actor_params = optax.apply_updates(state.actor, updates)

        log_ent, ent_opt = state.log_ent_coef, state.ent_opt
        alpha_loss = jnp.float32(0.0)
        if cfg.learns_ent_coef:
            entropy = target_entropy(cfg, self.action_size)
            alpha_loss, grad = jax.value_and_grad(ent_coef_loss)(log_ent, log_prob, entropy)
            updates, ent_opt = tx.update(grad, ent_opt, log_ent)
            log_ent = optax.apply_updates(log_ent, updates)

        new_target = polyak(state.target, critic_params, cfg.tau)
        if cfg.target_update_interval > 1:
            due = state.steps % cfg.target_update_interval == 0
            new_target = jax.tree.map(lambda n, o: jnp.where(due, n, o), new_target, state.target)
        new = SACState(actor_params, critic_params, new_target, log_ent, actor_opt, critic_opt,
                       ent_opt, state.steps + 1)  # fmt: skip
        return new, {
            "losses/critic_loss": value_loss,
            "losses/actor_loss": policy_loss,
            "losses/ent_coef": ent_coef,
            "losses/ent_coef_loss": alpha_loss,
        }

    def train(
        self, state: SACState, draw: Callable[[jax.Array], Transitions], key: jax.Array
    ) -> tuple[SACState, dict[str, jax.Array]]:
        """One training: ``steps_per_training`` gradient steps, each on its own batch
        ``draw(key)`` (:func:`~reverse_rl.agents.replay.sample` of the learner's buffer, or
        :func:`~reverse_rl.agents.replay.sample_mixed` of it and a buffer of prior
        transitions); returns the losses summed over them."""

        def one(state: SACState, step_key: jax.Array) -> tuple[SACState, dict[str, jax.Array]]:
            batch_key, step_key = jax.random.split(step_key)
            return self.gradient_step(state, draw(batch_key), step_key)

        keys = jax.random.split(key, self.config.steps_per_training)
        state, losses = jax.lax.scan(one, state, keys)
        return state, jax.tree.map(lambda x: jnp.sum(x, axis=0), losses)


LOSSES = ("losses/critic_loss", "losses/actor_loss", "losses/ent_coef", "losses/ent_coef_loss")
"""The metrics of a gradient step, averaged over an update's steps (0 where it took none)."""


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------


@struct.dataclass
class SACRunner(RunnerBase):
    """Everything a SAC run carries from one update to the next (one seed): its learner,
    its replay buffer, and the environments it acts in."""

    learner: SACState
    buffer: ReplayBuffer
    prior: ReplayBuffer | None = None
    """Transitions the learner did not collect (Reverse RL's reversed disassemblies), of
    which every batch takes ``prior_fraction`` (:func:`~reverse_rl.agents.replay.sample_mixed`);
    None: batches come from ``buffer`` alone."""
    relabel_params: Any = None
    """What the trainer's ``relabel`` reads (Reverse RL's learned potential); None without."""


@struct.dataclass
class SACTrainer(TrainerBase):
    """A SAC run on one task, as pure functions of a :class:`SACRunner`.

    An update is one evaluation period: the greedy policy is evaluated, then every
    environment takes ``eval_freq`` steps, each stored in the buffer and followed, where
    due, by a training. Whether a step acts randomly or trains depends on the run's step
    count only, which :meth:`update_at` derives from the update's index: a real branch
    under the seed vmap, not both sides computed.
    """

    config: SACConfig = struct.field(pytree_node=False)
    env: Any = struct.field(pytree_node=False)
    env_params: Any
    """Traced: trainers of one shape share a compiled program and can be vmapped."""
    task_reward: bool = struct.field(pytree_node=False, default=False)
    """Store the task's reward (``TimeStep.task_reward``) rather than the world's (shaping
    included): Reverse RL's assembly learner sees what its reversed transitions carry."""
    period_episodes: int | None = struct.field(pytree_node=False, default=None)
    """Greedy episodes of each update's evaluation (``config.eval_episodes`` when None)."""
    relabel: Callable[[Any, Transitions], Transitions] | None = struct.field(
        pytree_node=False, default=None
    )
    """Applied to every batch as it is drawn, with the runner's ``relabel_params``: Reverse
    RL's TR-DRL-style shaping of the rewards (:mod:`reverse_rl.agents.rrl.potential`);
    None: batches as stored."""

    @property
    def learner(self) -> SACLearner:
        """The networks, head and optimizer."""
        return SACLearner.of(self.config, self.env)

    def learners_to_init(self) -> tuple[LearnerInit, ...]:
        """The one learner."""
        return (self.learner,)

    def start(self, learners: tuple[Any, ...], key: jax.Array) -> SACRunner:
        """A seed's runner: its learner, ``num_envs`` fresh environments and an empty
        buffer."""
        (learner,) = learners
        cfg, env = self.config, AutoReset(self.env)
        key, env_state, obs = reset_envs(env, self.env_params, cfg.num_envs, key)
        features = obs.features[0]
        example = Transitions(features, jnp.zeros((self.learner.action_size,)), jnp.float32(0.0),
                              features, jnp.bool_(False), jnp.bool_(False))  # fmt: skip
        buffer = empty(cfg.buffer_size, example)
        return SACRunner(env_state, obs, EpisodeWindow.empty(), key, jnp.int32(0), learner,
                         buffer)  # fmt: skip

    def update(self, runner: SACRunner) -> tuple[SACRunner, dict[str, jax.Array]]:
        """:meth:`update_at` the runner's own update count."""
        return self.update_at(runner, runner.update)

    def update_at(
        self, runner: SACRunner, index: jax.Array
    ) -> tuple[SACRunner, dict[str, jax.Array]]:
        """Update ``index``: the greedy evaluation of the current actor, then ``eval_freq``
        steps of every environment with their trainings (one seed)."""
        cfg, learner = self.config, self.learner
        key, eval_key, steps_key = jax.random.split(runner.key, 3)
        episodes = cfg.eval_episodes if self.period_episodes is None else self.period_episodes
        stats = learner.evaluate(runner.learner.actor, self.env, self.env_params, eval_key,
                                 episodes)  # fmt: skip
        step_env = jax.vmap(AutoReset(self.env).step, in_axes=(0, 0, None))
        envs, size = cfg.num_envs, learner.action_size

        def one_step(carry: tuple[Any, ...], xs: tuple[jax.Array, ...]) -> tuple[Any, Any]:
            env_state, obs, window, state, buffer, sums = carry
            t, step_key = xs
            act_key, random_key, train_key = jax.random.split(step_key, 3)
            random = jax.random.uniform(random_key, (envs, size), minval=-1.0, maxval=1.0)
            action = jnp.where(t * envs < cfg.learning_starts, random,
                               learner.act(state, obs.features, act_key))  # fmt: skip
            env_state, ts = step_env(env_state, action, self.env_params)
            reward = ts.task_reward if self.task_reward else ts.reward
            buffer = add(buffer, Transitions(
                obs.features, action, reward, ts.extras["final_observation"].features,
                ts.terminated, ts.truncated,
            ))  # fmt: skip
            returns = normalized(ts.extras["episode_return"], self.env_params)
            window = window.add(ts.done, jnp.where(ts.done, returns, 0.0),
                                ts.extras["episode_length"])  # fmt: skip
            due = ((t + 1) * envs > cfg.learning_starts) & ((t + 1) % cfg.train_freq == 0)

            def trained(state: SACState, sums: dict[str, jax.Array]) -> tuple[Any, Any]:
                draw: Callable[[jax.Array], Transitions] = functools.partial(
                    sample, buffer, n=cfg.batch_size
                )
                if runner.prior is not None:
                    draw = functools.partial(sample_mixed, buffer, runner.prior,
                                             n=cfg.batch_size,
                                             prior_fraction=cfg.prior_fraction)  # fmt: skip
                if self.relabel is not None:
                    draw = _relabelled(draw, self.relabel, runner.relabel_params)
                state, losses = learner.train(state, draw, train_key)
                return state, jax.tree.map(jnp.add, sums, losses)

            state, sums = jax.lax.cond(due, trained, lambda s, m: (s, m), state, sums)
            carry = (env_state, ts.observation, window, state, buffer, sums)
            return carry, (ts.terminated, ts.truncated)

        zeros = {name: jnp.float32(0.0) for name in LOSSES}
        start = (runner.env_state, runner.obs, runner.window, runner.learner, runner.buffer, zeros)
        steps = index * cfg.eval_freq + jnp.arange(cfg.eval_freq, dtype=jnp.int32)
        (env_state, obs, window, state, buffer, sums), (terminated, truncated) = jax.lax.scan(
            one_step, start, (steps, jax.random.split(steps_key, cfg.eval_freq))
        )
        taken = (state.steps - runner.learner.steps).astype(jnp.float32)
        losses = {name: value / jnp.maximum(taken, 1.0) for name, value in sums.items()}
        prefix = f"{self.env.direction}/"
        per_policy = {**episode_metrics(terminated, truncated, window), **losses,
                      **eval_metrics(stats)}  # fmt: skip
        metrics = {
            "charts/global_step": (index + 1) * cfg.steps_per_update,
            "charts/gradient_steps": state.steps,
            **{prefix + k: v for k, v in per_policy.items()},
        }
        runner = dataclasses.replace(
            runner, env_state=env_state, obs=obs, window=window, key=key,
            update=runner.update + 1, learner=state, buffer=buffer,
        )  # fmt: skip
        return runner, metrics

    def final_evaluations(self, runner: SACRunner) -> dict[str, EpisodeStats]:
        """``eval_episodes`` deterministic episodes of the final policy on its own task
        (one seed), by direction."""
        stats = self.learner.evaluate(runner.learner.actor, self.env, self.env_params,
                                      runner.key, self.config.eval_episodes)  # fmt: skip
        return {self.env.direction: stats}

    def policies(self, runner: SACRunner) -> dict[str, Any]:
        """The trained actor by direction (one seed)."""
        return {self.env.direction: runner.learner.actor}

    def policy_specs(self) -> dict[str, PolicySpec]:
        """How to rebuild the actor, by direction."""
        return {self.env.direction: self.learner.spec}


def _relabelled(
    draw: Callable[[jax.Array], Transitions], relabel: Callable[[Any, Transitions], Transitions],
    params: Any,
) -> Callable[[jax.Array], Transitions]:  # fmt: skip
    """``draw`` with ``relabel(params, batch)`` applied to each batch it draws."""
    return lambda key: relabel(params, draw(key))


def make_sac_train(config: SACConfig, env: Any, env_params: Any) -> SACTrainer:
    """The SAC training run for ``config`` on ``env``, a world whose actions are points of
    ``[-1, 1]^K``: call the result with a key (or keys ``[S]``, one per seed)."""
    config.validate()
    if isinstance(env, BrickEnv):
        raise ValueError("SAC acts in a world with continuous actions (--world gripper); the "
                         "bricks world's actions are discrete triples")  # fmt: skip
    return SACTrainer(config, env, env_params)
