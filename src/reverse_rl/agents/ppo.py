"""Masked PPO whose whole training run is one jitted function.

The learner behaves like Stable-Baselines3's PPO when configured like it (the
``paper`` preset): the same networks and initialization, Adam with eps 1e-5,
global gradient-norm clipping, per-minibatch advantage normalization, shuffled
minibatches over every epoch, and truncated episodes bootstrapped with the
value of their true final observation.

Layout, top to bottom: the config; the pure pieces (GAE, the loss, one update
over a batch of experience); rollouts; the training loop. ``make_train`` builds
a :class:`PPOTrainer` whose ``__call__(key)`` runs a whole training, vmapped over
seeds when given several keys.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct
from jax.flatten_util import ravel_pytree

from reverse_rl.agents.config import PPOConfig
from reverse_rl.agents.distributions import ActionHead, make_head
from reverse_rl.agents.networks import ActorCritic, PolicySpec, forward, init_params_batched
from reverse_rl.agents.trainer import batch_trainer, run_batched
from reverse_rl.env.base import BrickEnv
from reverse_rl.env.types import EnvParams, Observation, TimeStep
from reverse_rl.env.wrappers import AutoReset, AutoResetState
from reverse_rl.evaluation import EpisodeStats, evaluate, normalized, run_episode

# --------------------------------------------------------------------------------------------
# Pure pieces
# --------------------------------------------------------------------------------------------


def compute_gae(
    rewards: jax.Array,
    values: jax.Array,
    next_values: jax.Array,
    terminated: jax.Array,
    truncated: jax.Array,
    gamma: float,
    gae_lambda: float,
) -> tuple[jax.Array, jax.Array]:
    """Generalized advantage estimates and value targets, by a reverse ``lax.scan``.

    All inputs are ``[T, ...]`` in time order. ``next_values[t]`` is the value of
    the state step ``t`` really led to (for an episode's last step, its true
    final observation, not the next episode's first). A terminated step does
    not bootstrap; a truncated one does; neither passes advantage back across
    the episode boundary. Returns ``(advantages, returns)``, both ``[T, ...]``.
    """
    terminated = terminated.astype(values.dtype)
    cut = (terminated.astype(bool) | truncated.astype(bool)).astype(values.dtype)

    def backwards(next_adv: jax.Array, xs: tuple[jax.Array, ...]) -> tuple[jax.Array, jax.Array]:
        reward, value, next_value, term, end = xs
        delta = reward + gamma * next_value * (1.0 - term) - value
        adv = delta + gamma * gae_lambda * (1.0 - end) * next_adv
        return adv, adv

    _, advantages = jax.lax.scan(
        backwards,
        jnp.zeros_like(values[0]),
        (rewards, values, next_values, terminated, cut),
        reverse=True,
    )
    return advantages, advantages + values


@struct.dataclass
class Batch:
    """Experience for one PPO update; every field has leading shape ``[B]``."""

    features: jax.Array
    """float32 [B, F]: observations."""
    mask: jax.Array
    """bool [B, ...]: their action masks, joint or compressed for the head."""
    action: jax.Array
    """int32 [B, 3]: actions taken."""
    log_prob: jax.Array
    """float32 [B]: log-probability of the action under the policy that collected it."""
    value: jax.Array
    """float32 [B]: value estimate at collection time."""
    advantage: jax.Array
    """float32 [B]: GAE advantage."""
    target: jax.Array
    """float32 [B]: value target (advantage + value)."""
    weight: jax.Array
    """float32 [B]: sample weight; 0 removes a sample from every loss term."""


def weighted_mean(x: jax.Array, weight: jax.Array) -> jax.Array:
    """Mean of ``x`` under non-negative weights; 0 where every weight is 0."""
    return jnp.sum(weight * x) / jnp.maximum(jnp.sum(weight), 1e-8)


def standardize(x: jax.Array, weight: jax.Array) -> jax.Array:
    """``(x - mean) / (std + 1e-8)`` over the weighted samples, with the unbiased
    standard deviation that SB3 (through torch) uses."""
    mean = weighted_mean(x, weight)
    count = jnp.sum(weight)
    var = jnp.sum(weight * (x - mean) ** 2) / jnp.maximum(count - 1.0, 1.0)
    return (x - mean) / (jnp.sqrt(var) + 1e-8)


def ppo_loss(
    params: Any, batch: Batch, network: ActorCritic, head: ActionHead, config: PPOConfig
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """The clipped-surrogate loss of SB3's PPO on one minibatch, sample-weighted."""
    logits, value = forward(network, params, batch.features)
    log_prob = jax.vmap(head.log_prob)(logits, batch.mask, batch.action)
    entropy = jax.vmap(head.entropy)(logits, batch.mask)
    w = batch.weight
    adv = standardize(batch.advantage, w) if config.normalize_advantages else batch.advantage
    log_ratio = log_prob - batch.log_prob
    ratio = jnp.exp(log_ratio)
    clipped = jnp.clip(ratio, 1.0 - config.clip_eps, 1.0 + config.clip_eps)
    policy_loss = weighted_mean(-jnp.minimum(adv * ratio, adv * clipped), w)
    value_loss = weighted_mean((batch.target - value) ** 2, w)
    entropy_mean = weighted_mean(entropy, w)
    loss = policy_loss + config.vf_coef * value_loss - config.ent_coef * entropy_mean
    return loss, {
        "losses/policy_loss": policy_loss,
        "losses/value_loss": value_loss,
        "losses/entropy": entropy_mean,
        "losses/approx_kl": weighted_mean((ratio - 1.0) - log_ratio, w),
        "losses/clip_fraction": weighted_mean(
            (jnp.abs(ratio - 1.0) > config.clip_eps).astype(jnp.float32), w
        ),
    }


LossFn = Callable[
    [Any, Batch, ActorCritic, ActionHead, PPOConfig], tuple[jax.Array, dict[str, jax.Array]]
]
"""``loss(params, minibatch, network, head, config) -> (loss, metrics)``."""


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


def ppo_update(
    params: Any,
    opt_state: Any,
    batch: Batch,
    key: jax.Array,
    network: ActorCritic,
    head: ActionHead,
    tx: optax.GradientTransformation,
    config: PPOConfig,
    loss_fn: LossFn | None = None,
) -> tuple[Any, Any, dict[str, jax.Array]]:
    """``update_epochs`` shuffled passes of minibatch steps over ``batch``.

    ``loss_fn`` (default :func:`ppo_loss`) has the signature of ``ppo_loss``.
    Returns the new parameters and optimizer state, and the losses averaged
    over every minibatch step (plus the gradient norm before clipping).
    """
    size = batch.action.shape[0]
    loss = ppo_loss if loss_fn is None else loss_fn
    # The optimizer works on one flat vector: a handful of fused ops per step
    # instead of a dozen per parameter tensor (see init_opt_state).
    flat, unravel = ravel_pytree(params)
    grad_fn = jax.value_and_grad(
        lambda f, mb: loss(unravel(f), mb, network, head, config), has_aux=True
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
    (flat, opt_state), metrics = jax.lax.scan(epoch, (flat, opt_state), keys)
    return unravel(flat), opt_state, jax.tree.map(jnp.mean, metrics)


def init_opt_state(tx: optax.GradientTransformation, params: Any) -> Any:
    """The optimizer state of one learner: over its parameters raveled into one
    vector, the form :func:`ppo_update` steps."""
    return tx.init(ravel_pytree(params)[0])


def explained_variance(values: jax.Array, targets: jax.Array, weight: jax.Array) -> jax.Array:
    """``1 - Var[target - value] / Var[target]`` over weighted samples (SB3's diagnostic)."""

    def var(x: jax.Array) -> jax.Array:
        return weighted_mean((x - weighted_mean(x, weight)) ** 2, weight)

    target_var = var(targets)
    return jnp.where(target_var > 0, 1.0 - var(targets - values) / target_var, jnp.nan)


# --------------------------------------------------------------------------------------------
# Rollouts
# --------------------------------------------------------------------------------------------


@struct.dataclass
class Transition:
    """One rollout step of every environment; fields have leading shape ``[E]``
    (``[T, E]`` once stacked by the rollout scan)."""

    features: jax.Array
    """float32 [E, F]: the observation the action was chosen at."""
    mask: jax.Array
    """bool [E, ...]: its action mask, compressed for the acting head (``head.compress``)."""
    action: jax.Array
    """int32 [E, 3]"""
    log_prob: jax.Array
    """float32 [E]"""
    value: jax.Array
    """float32 [E]"""
    reward: jax.Array
    """float32 [E]"""
    terminated: jax.Array
    """bool [E]"""
    truncated: jax.Array
    """bool [E]"""
    next_features: jax.Array
    """float32 [E, F]: the observation the step really led to (also at episode ends)."""
    effective: jax.Array
    """bool [E]: the action changed the structure."""
    augmented_action: jax.Array
    """int32 [E, 3]: the connection made or removed; -1 where nothing happened."""
    episode_return: jax.Array
    """float32 [E]: a finished episode's normalized return on its last step, else 0."""
    episode_length: jax.Array
    """int32 [E]: a finished episode's length on its last step, else 0."""


WINDOW = 100
"""Episodes in the rolling window of rollout statistics, as SB3's ``ep_info_buffer``."""


@struct.dataclass
class EpisodeWindow:
    """The last :data:`WINDOW` finished episodes of training, for rollout metrics."""

    returns: jax.Array
    """float32 [WINDOW]: normalized returns."""
    lengths: jax.Array
    """float32 [WINDOW]"""
    count: jax.Array
    """int32 []: episodes finished so far (the ring buffer's write position)."""

    @classmethod
    def empty(cls) -> EpisodeWindow:
        """No episode yet."""
        return cls(jnp.zeros(WINDOW), jnp.zeros(WINDOW), jnp.int32(0))

    def add(self, done: jax.Array, returns: jax.Array, lengths: jax.Array) -> EpisodeWindow:
        """Append the episodes that ended (``done`` [K], in time order)."""
        rank = jnp.cumsum(done) - 1
        # Only the newest WINDOW episodes are written, so no two writes share a slot
        # (XLA leaves the winner of colliding scatter writes unspecified).
        newest = rank >= jnp.sum(done) - WINDOW
        slot = jnp.where(done & newest, (self.count + rank) % WINDOW, WINDOW)  # WINDOW: dropped
        return EpisodeWindow(
            returns=self.returns.at[slot].set(returns, mode="drop"),
            lengths=self.lengths.at[slot].set(lengths.astype(jnp.float32), mode="drop"),
            count=self.count + jnp.sum(done).astype(jnp.int32),
        )

    def means(self) -> tuple[jax.Array, jax.Array]:
        """Mean normalized return and length over the window (NaN before any episode)."""
        filled = jnp.arange(WINDOW) < self.count
        n = jnp.sum(filled)
        safe = jnp.maximum(n, 1)
        ret = jnp.where(n > 0, jnp.sum(jnp.where(filled, self.returns, 0.0)) / safe, jnp.nan)
        length = jnp.where(n > 0, jnp.sum(jnp.where(filled, self.lengths, 0.0)) / safe, jnp.nan)
        return ret, length


@struct.dataclass
class Learner:
    """Parameters and optimizer state of one actor-critic."""

    params: Any
    opt_state: Any


@struct.dataclass
class Runner:
    """Everything a PPO run carries from one update to the next (one seed)."""

    learner: Learner
    env_state: AutoResetState
    """[E] batched environment states."""
    obs: Observation
    """[E] the observations the next rollout starts from."""
    window: EpisodeWindow
    key: jax.Array
    update: jax.Array
    """int32 []: updates done."""


def make_transition(
    obs: Observation,
    mask: jax.Array,
    action: jax.Array,
    log_prob: jax.Array,
    value: jax.Array,
    ts: TimeStep,
    env_params: EnvParams,
) -> Transition:
    """The stored step: the observation acted on, with ``mask`` (as the head reads it),
    and what the auto-reset environment's timestep ``ts`` says the action did."""
    return Transition(
        features=obs.features,
        mask=mask,
        action=action,
        log_prob=log_prob,
        value=value,
        reward=ts.reward,
        terminated=ts.terminated,
        truncated=ts.truncated,
        next_features=ts.extras["final_observation"].features,
        effective=ts.extras["effective"],
        augmented_action=ts.extras["augmented_action"],
        episode_return=jnp.where(ts.done, normalized(ts.extras["episode_return"], env_params), 0.0),
        episode_length=ts.extras["episode_length"],
    )


def collect_rollout(
    params: Any,
    env_state: AutoResetState,
    obs: Observation,
    key: jax.Array,
    env: AutoReset,
    env_params: EnvParams,
    network: ActorCritic,
    head: ActionHead,
    num_steps: int,
) -> tuple[AutoResetState, Observation, Transition]:
    """``num_steps`` steps of every environment with the sampling policy."""
    step_env = jax.vmap(env.step, in_axes=(0, 0, None))

    def one_step(carry: tuple[Any, ...], step_key: jax.Array) -> tuple[tuple[Any, ...], Transition]:
        env_state, obs = carry
        logits, value = forward(network, params, obs.features)
        keys = jax.random.split(step_key, obs.features.shape[0])
        action = jax.vmap(head.sample)(keys, logits, obs.action_mask)
        log_prob = jax.vmap(head.log_prob)(logits, obs.action_mask, action)
        env_state, ts = step_env(env_state, action, env_params)
        mask = jax.vmap(head.compress)(obs.action_mask)
        transition = make_transition(obs, mask, action, log_prob, value, ts, env_params)
        return (env_state, ts.observation), transition

    (env_state, obs), traj = jax.lax.scan(
        one_step, (env_state, obs), jax.random.split(key, num_steps)
    )
    return env_state, obs, traj


def greedy_policy(
    network: ActorCritic, head: ActionHead, params: Any
) -> Callable[[jax.Array, Observation], jax.Array]:
    """The deterministic policy: the mode of the masked action distribution."""

    def act(key: jax.Array, obs: Observation) -> jax.Array:
        del key
        logits, _ = forward(network, params, obs.features)
        return head.mode(logits, obs.action_mask)

    return act


def rollout_metrics(traj: Transition, window: EpisodeWindow) -> dict[str, jax.Array]:
    """Rollout statistics: the SB3-style window means and this rollout's episodes."""
    done = traj.terminated | traj.truncated
    ret, length = window.means()
    return {
        "rollout/ep_return_mean": ret,
        "rollout/ep_length_mean": length,
        "rollout/episodes": jnp.sum(done).astype(jnp.float32),
        "rollout/success_rate": weighted_mean(
            traj.terminated.astype(jnp.float32), done.astype(jnp.float32)
        ),
    }


def eval_metrics(stats: EpisodeStats, prefix: str = "eval") -> dict[str, jax.Array]:
    """Metric names of an evaluation."""
    return {
        f"{prefix}/return_normalized": jnp.mean(stats.return_normalized),
        f"{prefix}/episode_length": jnp.mean(stats.length.astype(jnp.float32)),
        f"{prefix}/success_rate": jnp.mean(stats.success.astype(jnp.float32)),
    }


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------


@struct.dataclass
class PPOTrainer:
    """A PPO run on one task, as pure functions of a :class:`Runner`.

    ``init`` builds per-seed runners (parameters initialized eagerly, outside
    any vmapped jit); ``update`` is one rollout plus one PPO update and is the
    body of the training scan; ``__call__(key)`` runs everything jitted.
    """

    config: PPOConfig = struct.field(pytree_node=False)
    env: BrickEnv = struct.field(pytree_node=False)
    env_params: EnvParams
    """Traced: trainers of one shape share a compiled program and can be vmapped."""

    @property
    def head(self) -> ActionHead:
        """The action head of the policy."""
        return make_head(self.config.head, self.env.max_bricks)

    @property
    def network(self) -> ActorCritic:
        """The actor-critic."""
        return ActorCritic(self.head.num_logits, tuple(self.config.hidden), self.config.activation)

    @property
    def optimizer(self) -> optax.GradientTransformation:
        """Clipping and Adam."""
        return make_optimizer(self.config)

    def init_learners(self, keys: jax.Array) -> Learner:
        """Initial parameters and optimizer states for a batch of keys ``[S]``."""
        params = init_params_batched(self.network, keys, self.env.feature_size)
        opt_state = jax.vmap(lambda p: init_opt_state(self.optimizer, p))(params)
        return Learner(params, opt_state)

    def init(self, key: jax.Array) -> Runner:
        """Runners for a batch of seed keys ``[S]`` (a single key gives ``S = 1``)."""
        keys = key[None] if key.ndim == 0 else key
        return self.init_many(batch_trainer(self, keys.shape[0]), keys)

    def init_many(self, trainers: PPOTrainer, keys: jax.Array) -> Runner:
        """Runners for trainers batched ``[B]`` (see :func:`stack_trainers`), one key each."""
        pairs = jax.vmap(jax.random.split)(keys)
        learners = self.init_learners(pairs[:, 0])
        return _start_jitted(trainers, learners, pairs[:, 1])

    def _start(self, learner: Learner, key: jax.Array) -> Runner:
        key, reset_key = jax.random.split(key)
        reset_keys = jax.random.split(reset_key, self.config.num_envs)
        env = AutoReset(self.env)
        env_state, ts = jax.vmap(env.reset, in_axes=(0, None))(reset_keys, self.env_params)
        return Runner(learner, env_state, ts.observation, EpisodeWindow.empty(), key,
                      jnp.int32(0))  # fmt: skip

    def update(self, runner: Runner) -> tuple[Runner, dict[str, jax.Array]]:
        """One rollout with the current policy, then one PPO update (one seed)."""
        cfg, network, head = self.config, self.network, self.head
        key, rollout_key, update_key, eval_key = jax.random.split(runner.key, 4)
        params = runner.learner.params

        # The policy that collects this rollout is the one an evaluation at any
        # step inside it would see, so evaluating it here gives the curve on
        # SB3's every-K-steps grid exactly.
        stats = run_episode(self.env, self.env_params, greedy_policy(network, head, params),
                            eval_key)  # fmt: skip

        env_state, obs, traj = collect_rollout(
            params, runner.env_state, runner.obs, rollout_key, AutoReset(self.env),
            self.env_params, network, head, cfg.num_steps,
        )  # fmt: skip
        _, next_values = forward(network, params, traj.next_features)
        advantages, targets = compute_gae(
            traj.reward, traj.value, next_values, traj.terminated, traj.truncated,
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
        batch = jax.tree.map(lambda x: x.reshape((-1, *x.shape[2:])), batch)
        new_params, opt_state, losses = ppo_update(
            params, runner.learner.opt_state, batch, update_key, network, head,
            self.optimizer, cfg,
        )  # fmt: skip

        window = runner.window.add(
            (traj.terminated | traj.truncated).reshape(-1),
            traj.episode_return.reshape(-1),
            traj.episode_length.reshape(-1),
        )
        metrics = {
            "charts/global_step": (runner.update + 1) * cfg.batch_size,
            **rollout_metrics(traj, window),
            **losses,
            "losses/explained_variance": explained_variance(
                batch.value, batch.target, batch.weight
            ),
            **eval_metrics(stats),
        }
        runner = Runner(Learner(new_params, opt_state), env_state, obs, window, key,
                        runner.update + 1)  # fmt: skip
        return runner, metrics

    def run(self, runner: Runner, num_updates: int) -> tuple[Runner, dict[str, jax.Array]]:
        """``num_updates`` updates by ``lax.scan`` (one seed); metrics stacked ``[U]``."""
        return jax.lax.scan(lambda r, _: self.update(r), runner, None, length=num_updates)

    def final_evaluation(self, runner: Runner) -> EpisodeStats:
        """``eval_episodes`` deterministic episodes of the final policy (one seed)."""
        policy = greedy_policy(self.network, self.head, runner.learner.params)
        return evaluate(self.env, self.env_params, policy, runner.key, self.config.eval_episodes)

    def final_evaluations(self, runner: Runner) -> dict[str, EpisodeStats]:
        """The final evaluation by direction (one seed): PPO evaluates its own task."""
        return {self.env.direction: self.final_evaluation(runner)}

    def policies(self, runner: Runner) -> dict[str, Any]:
        """The trained policy parameters by direction (one seed)."""
        return {self.env.direction: runner.learner.params}

    def policy_specs(self) -> dict[str, PolicySpec]:
        """How to rebuild each policy's network, by direction."""
        return {self.env.direction: PolicySpec.of(self.config, self.env.max_bricks)}

    def __call__(
        self, key: jax.Array
    ) -> tuple[Runner, dict[str, jax.Array], dict[str, EpisodeStats]]:
        """Train from scratch: seeds ``[S]`` (or one key), all updates in one jitted call.

        Returns the final runners, the metrics ``[S, U]`` and the final
        evaluations by direction ``[S, eval_episodes]``.
        """
        runner = self.init(key)
        trainers = batch_trainer(self, runner.key.shape[0])
        return run_batched(trainers, runner, self.config.num_updates)


_start_jitted = jax.jit(
    lambda trainers, learners, keys: jax.vmap(lambda t, lrn, k: t._start(lrn, k))(
        trainers, learners, keys
    )
)


def make_train(config: PPOConfig, env: BrickEnv, env_params: EnvParams) -> PPOTrainer:
    """The training run for ``config`` on ``env``: call the result with a key."""
    config.validate()
    return PPOTrainer(config, env, env_params)
