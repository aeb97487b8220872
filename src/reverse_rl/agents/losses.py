"""The learners' pure pieces: advantages, batches and losses.

Everything here is a module-level function of arrays (and of a network and a
head, which are static), so each can be tested on its own and every learner
calls the same one: :func:`compute_gae` for advantages, :func:`ppo_loss` for
PPO on its own rollout (and Reverse RL's ``ppo`` assembly update), and
:func:`regression_loss` for the advantage-weighted regression and cloning
updates of Reverse RL's assembly learner. Every loss is sample-weighted: a
weight of 0 removes a sample from every term.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import jax
import jax.numpy as jnp
from flax import struct

from reverse_rl.agents.config import PPOConfig
from reverse_rl.agents.heads import ActionHead, AutoregressiveHead
from reverse_rl.agents.networks import ActorCritic, forward

# --------------------------------------------------------------------------------------------
# Advantages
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


# --------------------------------------------------------------------------------------------
# Batches and weighted statistics
# --------------------------------------------------------------------------------------------


@struct.dataclass
class Batch:
    """Experience for one update; every field has leading shape ``[B]``."""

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

    def flatten(self) -> Batch:
        """Time and environment axes ``[T, E, ...]`` merged into one ``[T * E, ...]``
        (time-major, as a rollout is stored)."""
        return jax.tree.map(lambda x: x.reshape((-1, *x.shape[2:])), self)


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


def explained_variance(values: jax.Array, targets: jax.Array, weight: jax.Array) -> jax.Array:
    """``1 - Var[target - value] / Var[target]`` over weighted samples (SB3's diagnostic);
    NaN where the targets do not vary."""

    def var(x: jax.Array) -> jax.Array:
        return weighted_mean((x - weighted_mean(x, weight)) ** 2, weight)

    target_var = var(targets)
    return jnp.where(target_var > 0, 1.0 - var(targets - values) / target_var, jnp.nan)


# --------------------------------------------------------------------------------------------
# Losses
# --------------------------------------------------------------------------------------------

LossFn = Callable[
    [Any, Batch, ActorCritic, ActionHead, PPOConfig], tuple[jax.Array, dict[str, jax.Array]]
]
"""``loss(params, minibatch, network, head, config) -> (loss, metrics)``; the metrics
are the ``losses/*`` names of :func:`ppo_loss`."""


def action_terms(
    network: ActorCritic, head: ActionHead, params: Any, features: jax.Array,
    mask: jax.Array, action: jax.Array, exact_entropy: bool = True,
) -> tuple[jax.Array, jax.Array, jax.Array]:  # fmt: skip
    """``(log_prob, entropy, value)`` ``[B]`` of ``action`` ``[B, 3]`` in states
    ``features`` ``[B, F]`` with masks ``[B, ...]`` (the joint mask or the head's compact one).

    Where the entropy only needs reporting (not ``exact_entropy``) and the network can
    give the logits along an action's prefix (the entity network with the
    autoregressive head), only those are computed: the log-probabilities are the same
    numbers, and the entropy is the prefix entropy of
    :meth:`~reverse_rl.agents.heads.AutoregressiveHead.along`.
    """
    if not exact_entropy and network.along_action and type(head) is AutoregressiveHead:
        out = network.apply(params, features, action)
        logits, value = cast(tuple[jax.Array, jax.Array], out)
        log_prob, entropy = jax.vmap(head.along)(logits, mask, action)
        return log_prob, entropy, value
    logits, value = forward(network, params, features)
    log_prob = jax.vmap(head.log_prob)(logits, mask, action)
    entropy = jax.vmap(head.entropy)(logits, mask)
    return log_prob, entropy, value


def _evaluate(
    params: Any, batch: Batch, network: ActorCritic, head: ActionHead, config: PPOConfig
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(log_prob, entropy, value)`` [B] of the batch's actions under ``params``, with
    the stored masks; the entropy is exact where the loss has a bonus for it."""
    return action_terms(network, head, params, batch.features, batch.mask, batch.action,
                        exact_entropy=bool(config.ent_coef))  # fmt: skip


def _total(
    policy_loss: jax.Array,
    value_loss: jax.Array,
    entropy: jax.Array,
    approx_kl: jax.Array,
    config: PPOConfig,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """The weighted sum of the three terms, and the metrics every loss reports."""
    loss = policy_loss + config.vf_coef * value_loss
    # Without a bonus the entropy is only reported: leaving it out of the loss spares
    # the gradient its backward pass (a zero times it added nothing to any gradient).
    if config.ent_coef:
        loss = loss - config.ent_coef * entropy
    return loss, {
        "losses/policy_loss": policy_loss,
        "losses/value_loss": value_loss,
        "losses/entropy": entropy,
        "losses/approx_kl": approx_kl,
    }


def ppo_loss(
    params: Any, batch: Batch, network: ActorCritic, head: ActionHead, config: PPOConfig
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """The clipped-surrogate loss of SB3's PPO on one minibatch, sample-weighted.

    Advantages are standardized within the minibatch when
    ``config.normalize_advantages``; the value loss is the squared error to the
    targets, unclipped (SB3's default); ``approx_kl`` is SB3's
    ``mean((ratio - 1) - log ratio)``.
    """
    log_prob, entropy, value = _evaluate(params, batch, network, head, config)
    w = batch.weight
    adv = standardize(batch.advantage, w) if config.normalize_advantages else batch.advantage
    log_ratio = log_prob - batch.log_prob
    ratio = jnp.exp(log_ratio)
    clipped = jnp.clip(ratio, 1.0 - config.clip_eps, 1.0 + config.clip_eps)
    policy_loss = weighted_mean(-jnp.minimum(adv * ratio, adv * clipped), w)
    value_loss = weighted_mean((batch.target - value) ** 2, w)
    entropy_mean = weighted_mean(entropy, w)
    approx_kl = weighted_mean((ratio - 1.0) - log_ratio, w)
    loss, metrics = _total(policy_loss, value_loss, entropy_mean, approx_kl, config)
    clipping = (jnp.abs(ratio - 1.0) > config.clip_eps).astype(jnp.float32)
    metrics["losses/clip_fraction"] = weighted_mean(clipping, w)
    return loss, metrics


def regression_loss(
    params: Any,
    batch: Batch,
    network: ActorCritic,
    head: ActionHead,
    config: PPOConfig,
    beta: float | None,
    max_weight: float,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Weighted log-likelihood of the batch's actions, plus the value loss.

    With ``beta`` it is advantage-weighted regression: each sample weighs
    ``min(exp(A / beta), max_weight)`` on advantages standardized over the
    minibatch, always positive (every weighted reversed action is a correct
    placement) and held constant under the gradient; with ``beta=None``, plain
    behavioural cloning (every coefficient 1). ``approx_kl`` is
    ``mean(old log_prob - new log_prob)``; nothing is clipped, so there is no
    ``clip_fraction``. Bind ``beta`` and ``max_weight`` (``functools.partial``)
    to get a :data:`LossFn`.
    """
    log_prob, entropy, value = _evaluate(params, batch, network, head, config)
    if beta is None:
        coef = jnp.ones_like(log_prob)
    else:
        adv = standardize(batch.advantage, batch.weight)
        coef = jax.lax.stop_gradient(jnp.minimum(jnp.exp(adv / beta), max_weight))
    policy_loss = weighted_mean(-coef * log_prob, batch.weight)
    value_loss = weighted_mean((batch.target - value) ** 2, batch.weight)
    entropy_mean = weighted_mean(entropy, batch.weight)
    return _total(
        policy_loss,
        value_loss,
        entropy_mean,
        approx_kl=weighted_mean(batch.log_prob - log_prob, batch.weight),
        config=config,
    )
