"""Reverse RL: an assembly policy trained from reversed disassembly experience.

PPO learns to take the structure apart. Every disassembly rollout, reversed
in time per episode, with each removal's augmented action ``(brick, parent,
position)`` as the assembly action, is assembly experience: the assembly
transition of disassembly step ``t`` goes from ``s_{t+1}`` to ``s_t``. A second
actor-critic learns from it in the same iteration (the paper's Algorithm 1).

:func:`reverse_rollout` is the corrected reversal; :func:`reverse_rollout_reference`
reproduces the published update (whole-buffer flip, stale augmentation,
log-probabilities and values borrowed from the wrong state-action pairs) so that
the two can be compared on the same code.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from reverse_rl.agents.config import PPOConfig, RRLConfig
from reverse_rl.agents.distributions import ActionHead
from reverse_rl.agents.networks import ActorCritic, PolicySpec, forward, init_params_batched
from reverse_rl.agents.ppo import (
    Batch,
    EpisodeWindow,
    Learner,
    Transition,
    collect_rollout,
    compute_gae,
    eval_metrics,
    explained_variance,
    greedy_policy,
    init_opt_state,
    make_optimizer,
    ppo_loss,
    ppo_update,
    rollout_metrics,
    standardize,
    weighted_mean,
)
from reverse_rl.agents.trainer import batch_trainer, run_batched
from reverse_rl.env import rules as R
from reverse_rl.env.assembly import AssemblyEnv
from reverse_rl.env.base import BrickEnv
from reverse_rl.env.disassembly import DisassemblyEnv
from reverse_rl.env.types import EnvParams, Observation
from reverse_rl.env.wrappers import AutoReset, AutoResetState
from reverse_rl.evaluation import EpisodeStats, evaluate, run_episode

# --------------------------------------------------------------------------------------------
# The reversal (pure, one environment column; vmap over columns)
# --------------------------------------------------------------------------------------------


@struct.dataclass
class ReversedSteps:
    """Assembly experience made from one column of a disassembly rollout; fields ``[T, ...]``.

    Within every episode segment, position ``i`` holds the assembly transition of
    disassembly step ``start + end - i``, so each segment runs forward in
    assembly time.
    """

    obs: Observation
    """The assembly observation (and assembly mask) of the state before the placement."""
    action: jax.Array
    """int32 [T, 3]: the augmented action; an allowed placeholder where ``weight`` is 0."""
    reward: jax.Array
    """float32 [T]: the assembly reward of the transition."""
    next_features: jax.Array
    """float32 [T, F]: the state the placement leads to."""
    terminated: jax.Array
    """bool [T]: the placement completes the structure."""
    cut: jax.Array
    """bool [T]: the segment ends here without completing (the rollout boundary cut the
    disassembly episode): bootstrap from ``next_features``."""
    weight: jax.Array
    """float32 [T]: 1 for a real placement, 0 for sanitized no-op steps."""
    source: jax.Array
    """int32 [T]: the disassembly step each position came from."""


def segment_permutation(done: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The within-segment time reversal of one column.

    ``done`` [T] marks the last step of each episode; the rollout's end closes
    the last segment. Returns ``(perm, starts)``: position ``i`` of the reversed
    column takes step ``perm[i]``, and ``starts[t]`` says step ``t`` opens its segment.
    """
    size = done.shape[0]
    idx = jnp.arange(size)
    starts = jnp.concatenate([jnp.ones((1,), bool), done[:-1]])
    ends = done.at[-1].set(True)
    first = jax.lax.cummax(jnp.where(starts, idx, 0))
    last = jax.lax.cummin(jnp.where(ends, idx, size - 1), reverse=True)
    return first + last - idx, starts


def first_allowed(mask: jax.Array) -> jax.Array:
    """int32 [3]: some action the mask allows (a harmless placeholder)."""
    flat = jnp.argmax(mask.reshape(-1))
    return jnp.stack(jnp.unravel_index(flat, mask.shape)).astype(jnp.int32)


def reverse_rollout(
    traj: Transition, assembly_env: AssemblyEnv, params: EnvParams
) -> ReversedSteps:
    """Assembly experience from one column ``[T]`` of a disassembly rollout.

    Each episode segment is reversed in time on its own. A removal that took
    effect becomes the placement ``s_{t+1} -> s_t`` with its augmented action;
    a step that did nothing becomes a no-op of weight 0 with a placeholder
    action (never a stale one). Reaching the complete structure terminates;
    the segment whose disassembly episode began before the rollout ends open
    (``cut``) and must be bootstrapped. Rewards follow the environment's reward
    mode: per placement, or all of it on completion. The reference rules' extra
    final disassembly step did nothing and so carries no weight.
    """
    before = jax.vmap(R.state_from_features)(traj.next_features)
    after = jax.vmap(R.state_from_features)(traj.features)
    obs = jax.vmap(assembly_env.observe, in_axes=(0, None))(before, params)
    effective = traj.effective
    completes = effective & jax.vmap(R.is_complete, in_axes=(0, None))(after, params)
    if assembly_env.mask == "none":
        # Everything is allowed. (Searching the constant all-True mask instead makes
        # XLA constant-fold an argmax over [T, N, N, P] for seconds.)
        placeholder = jnp.zeros_like(traj.augmented_action)
    else:
        placeholder = jax.vmap(first_allowed)(obs.action_mask)
    perm, starts = segment_permutation(traj.terminated | traj.truncated)
    steps = ReversedSteps(
        obs=obs,
        action=jnp.where(effective[:, None], traj.augmented_action, placeholder),
        reward=jax.vmap(R.step_reward, in_axes=(0, 0, None))(effective, completes, params),
        next_features=traj.features,
        terminated=completes,
        cut=starts & ~completes,
        weight=effective.astype(jnp.float32),
        source=jnp.arange(perm.shape[0], dtype=jnp.int32),
    )
    return jax.tree.map(lambda x: x[perm], steps)


def stale_augmentation(traj: Transition) -> jax.Array:
    """int32 [T, 3]: the published augmentation of one column.

    Branches 1 and 2 are overwritten with the removed brick's connection on a
    successful removal and otherwise keep the last removal's values."""

    def step(last: jax.Array, xs: tuple[jax.Array, ...]) -> tuple[jax.Array, jax.Array]:
        action, augmented, effective = xs
        last = jnp.where(effective, augmented[1:], last)
        return last, jnp.concatenate([action[:1], last])

    _, actions = jax.lax.scan(
        step, traj.action[0, 1:], (traj.action, traj.augmented_action, traj.effective)
    )
    return actions


def reverse_rollout_reference(
    traj: Transition, assembly_env: AssemblyEnv, params: EnvParams
) -> ReversedSteps:
    """The published reversal of one column: the whole buffer flipped at once.

    Episode boundaries are ignored (a ``done`` only stops GAE, at a flipped
    position), failed removals keep weight 1 and a stale augmented action,
    and the extra final disassembly step enters the data. The borrowed
    log-probabilities and values are added by the trainer, which owns the
    assembly network.
    """
    before = jax.vmap(R.state_from_features)(traj.next_features)
    obs = jax.vmap(assembly_env.observe, in_axes=(0, None))(before, params)
    done = traj.terminated | traj.truncated
    # SB3's GAE cuts where the *next* entry starts an episode; in the flipped buffer
    # the entry after position i is original step T-2-i, which starts an episode
    # when original step T-3-i was done.
    episode_start = jnp.concatenate([jnp.zeros((1,), bool), done[:-1]])
    flipped_start = episode_start[::-1]
    next_start = jnp.concatenate([flipped_start[1:], done[-1:]])
    steps = ReversedSteps(
        obs=obs,
        action=stale_augmentation(traj),
        reward=traj.reward,
        next_features=traj.features,
        terminated=jnp.zeros_like(done),
        cut=jnp.zeros_like(done),
        weight=jnp.ones_like(traj.reward),
        source=jnp.arange(done.shape[0], dtype=jnp.int32),
    )
    flipped = jax.tree.map(lambda x: x[::-1], steps)
    return flipped.replace(terminated=next_start)


# --------------------------------------------------------------------------------------------
# Assembly losses
# --------------------------------------------------------------------------------------------


def _value_loss(value: jax.Array, batch: Batch) -> jax.Array:
    return weighted_mean((batch.target - value) ** 2, batch.weight)


def regression_loss(
    params: Any,
    batch: Batch,
    network: ActorCritic,
    head: ActionHead,
    config: PPOConfig,
    beta: float | None,
    max_weight: float,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Weighted log-likelihood of the reversed actions, plus the value loss.

    With ``beta`` it is advantage-weighted regression: each sample weighs
    ``min(exp(A / beta), max_weight)`` on standardized advantages, always
    positive (every weighted reversed action is a correct placement); without it,
    plain behavioural cloning.
    """
    logits, value = forward(network, params, batch.features)
    log_prob = jax.vmap(head.log_prob)(logits, batch.mask, batch.action)
    entropy = jax.vmap(head.entropy)(logits, batch.mask)
    if beta is None:
        coef = jnp.ones_like(log_prob)
    else:
        adv = standardize(batch.advantage, batch.weight)
        coef = jax.lax.stop_gradient(jnp.minimum(jnp.exp(adv / beta), max_weight))
    policy_loss = weighted_mean(-coef * log_prob, batch.weight)
    value_loss = _value_loss(value, batch)
    entropy_mean = weighted_mean(entropy, batch.weight)
    loss = policy_loss + config.vf_coef * value_loss - config.ent_coef * entropy_mean
    return loss, {
        "losses/policy_loss": policy_loss,
        "losses/value_loss": value_loss,
        "losses/entropy": entropy_mean,
        "losses/approx_kl": weighted_mean(batch.log_prob - log_prob, batch.weight),
        "losses/clip_fraction": jnp.float32(0.0),
    }


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------


@struct.dataclass
class RRLRunner:
    """What an RRL run carries between updates (one seed)."""

    disassembly: Learner
    assembly: Learner
    env_state: AutoResetState
    """[E] disassembly environment states."""
    obs: Observation
    """[E] the observations the next rollout starts from."""
    window: EpisodeWindow
    """Finished disassembly training episodes."""
    key: jax.Array
    update: jax.Array
    """int32 []: updates done."""


@struct.dataclass
class RRLTrainer:
    """Reverse RL on one structure, with the trainer interface of PPO's ``Trainer``."""

    config: RRLConfig = struct.field(pytree_node=False)
    disassembly_env: DisassemblyEnv = struct.field(pytree_node=False)
    assembly_env: AssemblyEnv = struct.field(pytree_node=False)
    env_params: EnvParams
    """Shared by both directions: the same structure and limits."""

    def parts(self, direction: str) -> tuple[ActorCritic, ActionHead]:
        """Network and head of the learner for ``direction``."""
        spec = self.policy_specs()[direction]
        return spec.build()

    def policy_specs(self) -> dict[str, PolicySpec]:
        """How to rebuild each policy's network, by direction."""
        return {
            "disassembly": PolicySpec.of(self.config.learner_config("disassembly"),
                                         self.disassembly_env.max_bricks),
            "assembly": PolicySpec.of(self.config.learner_config("assembly"),
                                      self.assembly_env.max_bricks),
        }  # fmt: skip

    def init(self, key: jax.Array) -> RRLRunner:
        """Runners for a batch of seed keys ``[S]``; parameters made eagerly, outside jit."""
        keys = key[None] if key.ndim == 0 else key
        return self.init_many(batch_trainer(self, keys.shape[0]), keys)

    def init_many(self, trainers: RRLTrainer, keys: jax.Array) -> RRLRunner:
        """Runners for trainers batched ``[B]`` (see ``stack_trainers``), one key each."""
        split = jax.vmap(lambda k: jax.random.split(k, 3))(keys)
        learners = {}
        for i, direction in enumerate(("disassembly", "assembly")):
            network, _ = self.parts(direction)
            params = init_params_batched(network, split[:, i], self.assembly_env.feature_size)
            tx = make_optimizer(self.config.learner_config(direction))
            opt_state = jax.vmap(lambda p, tx=tx: init_opt_state(tx, p))(params)
            learners[direction] = Learner(params, opt_state)
        return _start_jitted(trainers, learners["disassembly"], learners["assembly"], split[:, 2])

    def _start(self, disassembly: Learner, assembly: Learner, key: jax.Array) -> RRLRunner:
        key, reset_key = jax.random.split(key)
        env = AutoReset(self.disassembly_env)
        reset_keys = jax.random.split(reset_key, self.config.ppo.num_envs)
        env_state, ts = jax.vmap(env.reset, in_axes=(0, None))(reset_keys, self.env_params)
        return RRLRunner(disassembly, assembly, env_state, ts.observation, EpisodeWindow.empty(),
                         key, jnp.int32(0))  # fmt: skip

    def _evaluate_both(self, runner: RRLRunner, key: jax.Array) -> dict[str, jax.Array]:
        metrics = {}
        for direction, env, learner in (
            ("disassembly", self.disassembly_env, runner.disassembly),
            ("assembly", self.assembly_env, runner.assembly),
        ):
            network, head = self.parts(direction)
            key, sub = jax.random.split(key)
            stats = run_episode(env, self.env_params, greedy_policy(network, head, learner.params),
                                sub)  # fmt: skip
            metrics.update(eval_metrics(stats, prefix=f"{direction}/eval"))
        return metrics

    def assembly_batch(
        self, traj: Transition, params: Any, key: jax.Array
    ) -> tuple[Batch, jax.Array]:
        """The assembly learner's batch from a disassembly rollout ``[T, E]``.

        Returns the flattened batch and the fraction of weighted samples."""
        cfg = self.config
        network, head = self.parts("assembly")
        if cfg.reversal == "corrected":
            rev = jax.vmap(reverse_rollout, in_axes=(1, None, None), out_axes=1)(
                traj, self.assembly_env, self.env_params
            )
            logits, values = forward(network, params, rev.obs.features)
            log_prob = jax.vmap(jax.vmap(head.log_prob))(logits, rev.obs.action_mask, rev.action)
            _, next_values = forward(network, params, rev.next_features)
            advantages, targets = compute_gae(
                rev.reward, values, next_values, rev.terminated, rev.cut,
                cfg.ppo.gamma, cfg.ppo.gae_lambda,
            )  # fmt: skip
        else:
            rev = jax.vmap(reverse_rollout_reference, in_axes=(1, None, None), out_axes=1)(
                traj, self.assembly_env, self.env_params
            )
            # Borrowed numbers, as published: the assembly policy is queried at s_t (the
            # disassembly observation), samples its own action there and keeps that
            # action's log-probability and the value of s_t, stored beside (s_{t+1}, a^_t).
            logits_t, values_t = forward(network, params, traj.features)
            asm_mask_t = jax.vmap(jax.vmap(self.assembly_env.observe, in_axes=(0, None)),
                                  in_axes=(0, None))(
                jax.vmap(jax.vmap(R.state_from_features))(traj.features), self.env_params
            ).action_mask  # fmt: skip
            sample_keys = jax.random.split(key, traj.reward.size)
            own = jax.vmap(head.sample)(
                sample_keys, logits_t.reshape(-1, logits_t.shape[-1]),
                asm_mask_t.reshape(-1, *asm_mask_t.shape[2:]),
            ).reshape((*traj.reward.shape, 3))  # fmt: skip
            own_log_prob = jax.vmap(jax.vmap(head.log_prob))(logits_t, asm_mask_t, own)
            log_prob = own_log_prob[::-1]
            values = values_t[::-1]
            _, last_value = forward(network, params, traj.next_features[-1])
            next_values = jnp.concatenate([values[1:], last_value[None]], axis=0)
            advantages, targets = compute_gae(
                rev.reward, values, next_values, rev.terminated, jnp.zeros_like(rev.terminated),
                cfg.ppo.gamma, cfg.ppo.gae_lambda,
            )  # fmt: skip
        batch = Batch(
            features=rev.obs.features,
            mask=jax.vmap(jax.vmap(head.compress))(rev.obs.action_mask),
            action=rev.action,
            log_prob=log_prob,
            value=values,
            advantage=advantages,
            target=targets,
            weight=rev.weight,
        )
        batch = jax.tree.map(lambda x: x.reshape((-1, *x.shape[2:])), batch)
        return batch, jnp.mean(rev.weight)

    def _assembly_loss(self) -> Any:
        cfg = self.config
        if cfg.assembly_update == "ppo":
            return ppo_loss
        beta = cfg.awr_beta if cfg.assembly_update == "awr" else None
        return functools.partial(regression_loss, beta=beta, max_weight=cfg.awr_max_weight)

    def update(self, runner: RRLRunner) -> tuple[RRLRunner, dict[str, jax.Array]]:
        """One disassembly rollout; a PPO update of disassembly; the reversal; an
        update of assembly on it (one seed)."""
        cfg = self.config
        key, rollout_key, dis_key, asm_key, rev_key, eval_key = jax.random.split(runner.key, 6)
        metrics: dict[str, jax.Array] = {
            "charts/global_step": (runner.update + 1) * cfg.ppo.batch_size,
            **self._evaluate_both(runner, eval_key),
        }

        # -- disassembly: PPO on its own rollout --------------------------------------------
        dis_cfg = cfg.learner_config("disassembly")
        dis_net, dis_head = self.parts("disassembly")
        params = runner.disassembly.params
        env_state, obs, traj = collect_rollout(
            params, runner.env_state, runner.obs, rollout_key, AutoReset(self.disassembly_env),
            self.env_params, dis_net, dis_head, cfg.ppo.num_steps,
        )  # fmt: skip
        _, next_values = forward(dis_net, params, traj.next_features)
        advantages, targets = compute_gae(
            traj.reward, traj.value, next_values, traj.terminated, traj.truncated,
            cfg.ppo.gamma, cfg.ppo.gae_lambda,
        )  # fmt: skip
        actions = traj.action
        if cfg.reversal == "reference":
            # The published code wrote the augmentation into the action array that the
            # disassembly buffer stores too.
            actions = jax.vmap(stale_augmentation, in_axes=1, out_axes=1)(traj)
        dis_batch = Batch(traj.features, traj.mask, actions, traj.log_prob,
                          traj.value, advantages, targets, jnp.ones_like(traj.reward))  # fmt: skip
        dis_batch = jax.tree.map(lambda x: x.reshape((-1, *x.shape[2:])), dis_batch)
        dis_params, dis_opt, dis_losses = ppo_update(
            params, runner.disassembly.opt_state, dis_batch, dis_key, dis_net, dis_head,
            make_optimizer(dis_cfg), dis_cfg,
        )  # fmt: skip
        window = runner.window.add(
            (traj.terminated | traj.truncated).reshape(-1),
            traj.episode_return.reshape(-1),
            traj.episode_length.reshape(-1),
        )
        metrics.update({f"disassembly/{k}": v for k, v in rollout_metrics(traj, window).items()})
        metrics.update({f"disassembly/{k}": v for k, v in dis_losses.items()})
        metrics["disassembly/losses/explained_variance"] = explained_variance(
            dis_batch.value, dis_batch.target, dis_batch.weight
        )

        # -- assembly: the same experience, reversed ----------------------------------------
        asm_cfg = cfg.learner_config("assembly")
        asm_net, asm_head = self.parts("assembly")
        asm_batch, used = self.assembly_batch(traj, runner.assembly.params, rev_key)
        asm_params, asm_opt, asm_losses = ppo_update(
            runner.assembly.params, runner.assembly.opt_state, asm_batch, asm_key, asm_net,
            asm_head, make_optimizer(asm_cfg), asm_cfg, self._assembly_loss(),
        )  # fmt: skip
        metrics.update({f"assembly/{k}": v for k, v in asm_losses.items()})
        metrics["assembly/losses/explained_variance"] = explained_variance(
            asm_batch.value, asm_batch.target, asm_batch.weight
        )
        metrics["assembly/rollout/weighted_fraction"] = used

        runner = RRLRunner(
            disassembly=Learner(dis_params, dis_opt),
            assembly=Learner(asm_params, asm_opt),
            env_state=env_state,
            obs=obs,
            window=window,
            key=key,
            update=runner.update + 1,
        )
        return runner, metrics

    def run(self, runner: RRLRunner, num_updates: int) -> tuple[RRLRunner, dict[str, jax.Array]]:
        """``num_updates`` updates by ``lax.scan`` (one seed)."""
        return jax.lax.scan(lambda r, _: self.update(r), runner, None, length=num_updates)

    def final_evaluations(self, runner: RRLRunner) -> dict[str, EpisodeStats]:
        """Deterministic final evaluation of both policies on their own tasks (one seed)."""
        out = {}
        for direction, env, learner in (
            ("disassembly", self.disassembly_env, runner.disassembly),
            ("assembly", self.assembly_env, runner.assembly),
        ):
            network, head = self.parts(direction)
            policy = greedy_policy(network, head, learner.params)
            out[direction] = evaluate(env, self.env_params, policy, runner.key,
                                      self.config.eval_episodes)  # fmt: skip
        return out

    def policies(self, runner: RRLRunner) -> dict[str, Any]:
        """Trained parameters by direction (one seed)."""
        return {"disassembly": runner.disassembly.params, "assembly": runner.assembly.params}

    def __call__(
        self, key: jax.Array
    ) -> tuple[RRLRunner, dict[str, jax.Array], dict[str, EpisodeStats]]:
        """Train from scratch: seeds ``[S]`` (or one key), everything in one jitted call."""
        runner = self.init(key)
        trainers = batch_trainer(self, runner.key.shape[0])
        return run_batched(trainers, runner, self.config.num_updates)


_start_jitted = jax.jit(
    lambda trainers, dis, asm, keys: jax.vmap(lambda t, d, a, k: t._start(d, a, k))(
        trainers, dis, asm, keys
    )
)


def make_rrl_train(config: RRLConfig, env: BrickEnv, env_params: EnvParams) -> RRLTrainer:
    """Reverse RL on the disassembly task ``env`` with ``env_params``: call the result with
    a key. The assembly learner's environment has the same size, rules and mask."""
    config.validate()
    if not isinstance(env, DisassemblyEnv):
        raise ValueError(f"Reverse RL learns from disassembly; got a {env.direction} environment")
    asm_env = AssemblyEnv(max_bricks=env.max_bricks, rules=env.rules, mask=env.mask)
    return RRLTrainer(config, env, asm_env, env_params)
