"""The learners' pure pieces against plain Python: GAE, weighted statistics, and the PPO,
advantage-weighted regression and cloning losses on a batch small enough to do by hand."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reverse_rl.agents.config import PPOConfig
from reverse_rl.agents.heads import JointHead
from reverse_rl.agents.losses import (
    Batch,
    compute_gae,
    explained_variance,
    ppo_loss,
    regression_loss,
    standardize,
    weighted_mean,
)
from reverse_rl.agents.networks import ActorCritic

# --------------------------------------------------------------------------------------------
# GAE
# --------------------------------------------------------------------------------------------


def gae_loop(rewards, values, next_values, terminated, truncated, gamma, lam):  # type: ignore[no-untyped-def]
    """GAE one environment and one step at a time, in float64, as the textbook writes it."""
    steps, envs = rewards.shape
    advantages = np.zeros((steps, envs))
    for e in range(envs):
        following = 0.0
        for t in reversed(range(steps)):
            # A terminated step has no future; a truncated one bootstraps from the value of
            # its true final observation. Neither lets advantage flow in from the next episode.
            bootstrap = 0.0 if terminated[t, e] else float(next_values[t, e])
            delta = float(rewards[t, e]) + gamma * bootstrap - float(values[t, e])
            if terminated[t, e] or truncated[t, e]:
                following = 0.0
            following = delta + gamma * lam * following
            advantages[t, e] = following
    return advantages, advantages + values


@pytest.mark.parametrize(("seed", "gamma", "lam"), [(0, 0.99, 0.95), (1, 1.0, 1.0), (2, 0.9, 0.0)])
def test_compute_gae_equals_a_python_loop(seed: int, gamma: float, lam: float) -> None:
    rng = np.random.default_rng(seed)
    steps, envs = 37, 5
    rewards = rng.normal(size=(steps, envs)).astype(np.float32)
    values = rng.normal(size=(steps, envs)).astype(np.float32)
    next_values = rng.normal(size=(steps, envs)).astype(np.float32)
    terminated = rng.random((steps, envs)) < 0.15
    truncated = ~terminated & (rng.random((steps, envs)) < 0.15)

    adv, ret = compute_gae(
        jnp.asarray(rewards),
        jnp.asarray(values),
        jnp.asarray(next_values),
        jnp.asarray(terminated),
        jnp.asarray(truncated),
        gamma,
        lam,
    )
    want_adv, want_ret = gae_loop(rewards, values, next_values, terminated, truncated, gamma, lam)
    assert adv.shape == ret.shape == (steps, envs) and adv.dtype == jnp.float32
    # Equal up to float32 rounding: XLA fuses multiply-adds (one rounding where the loop
    # has two), so bitwise equality would test the compiler, not GAE.
    np.testing.assert_allclose(np.asarray(adv), want_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(ret), want_ret, rtol=1e-5, atol=1e-5)


def test_gae_by_hand_truncation_bootstraps_termination_does_not() -> None:
    # One column, two episodes: steps 0-1 end truncated, steps 2-3 end terminated.
    rewards = jnp.array([1.0, 2.0, 3.0, 4.0])
    values = jnp.array([0.5, 0.25, 1.0, 2.0])
    next_values = jnp.array([0.25, 8.0, 2.0, 16.0])
    terminated = jnp.array([False, False, False, True])
    truncated = jnp.array([False, True, False, False])
    adv, ret = compute_gae(rewards, values, next_values, terminated, truncated, 0.5, 0.5)
    d1 = 2.0 + 0.5 * 8.0 - 0.25  # bootstrapped with the true final state's value
    d0 = 1.0 + 0.5 * 0.25 - 0.5
    d3 = 4.0 - 2.0  # terminated: no future
    d2 = 3.0 + 0.5 * 2.0 - 1.0
    want = [d0 + 0.25 * d1, d1, d2 + 0.25 * d3, d3]
    np.testing.assert_allclose(adv, want, rtol=1e-6)
    np.testing.assert_allclose(ret, np.asarray(want) + np.asarray(values), rtol=1e-6)


# --------------------------------------------------------------------------------------------
# Weighted statistics
# --------------------------------------------------------------------------------------------


def test_weighted_statistics_leave_out_zero_weights() -> None:
    x = jnp.array([1.0, 2.0, 4.0, 100.0])
    w = jnp.array([1.0, 1.0, 1.0, 0.0])
    assert float(weighted_mean(x, w)) == pytest.approx(7.0 / 3.0)
    assert float(weighted_mean(x, jnp.zeros(4))) == 0.0
    std = np.std([1.0, 2.0, 4.0], ddof=1)  # unbiased, as torch's
    want = (np.asarray(x) - 7.0 / 3.0) / (std + 1e-8)
    np.testing.assert_allclose(standardize(x, w)[:3], want[:3], rtol=1e-6)


def test_explained_variance() -> None:
    targets = jnp.array([1.0, 2.0, 3.0, 6.0])
    values = jnp.array([1.5, 2.0, 2.0, 5.0])
    w = jnp.ones(4)
    want = 1.0 - np.var(np.asarray(targets - values)) / np.var(np.asarray(targets))
    assert float(explained_variance(values, targets, w)) == pytest.approx(want, rel=1e-6)
    assert np.isnan(float(explained_variance(values, jnp.ones(4), w)))


# --------------------------------------------------------------------------------------------
# Losses on a tiny batch
# --------------------------------------------------------------------------------------------

HEAD = JointHead(n_bricks=2, n_positions=1)
"""Four actions: flat index ``2 b + w``."""
NETWORK = ActorCritic(HEAD.num_logits, hidden=())
LOGITS = np.array([[0.5, -1.0, 2.0, 0.0], [1.0, 1.0, -0.5, 0.3], [0.0, 0.2, 0.4, -2.0]])
"""Per sample: the features are one-hot, so each sample's logits are one kernel row."""
VALUES = np.array([0.3, -0.2, 1.1])
MASK = np.array([[1, 1, 0, 1], [1, 1, 1, 1], [0, 1, 1, 1]], bool)
FLAT_ACTION = np.array([3, 0, 2])
"""Allowed by each sample's mask."""
CONFIG = PPOConfig(vf_coef=0.5, ent_coef=0.01, clip_eps=0.2)


def tiny_batch() -> Batch:
    return Batch(
        features=jnp.eye(3),
        mask=jnp.asarray(MASK.reshape(3, 2, 2, 1)),
        action=jnp.asarray([[i // 2, i % 2, 0] for i in FLAT_ACTION], jnp.int32),
        log_prob=jnp.array([-1.0, -0.4, -2.5]),
        value=jnp.array([0.0, 0.0, 0.0]),
        advantage=jnp.array([1.5, -0.5, 0.25]),
        target=jnp.array([1.0, 0.5, -1.0]),
        weight=jnp.array([1.0, 1.0, 0.5]),
    )


def tiny_params() -> dict[str, object]:
    out = {"kernel": jnp.asarray(LOGITS, jnp.float32), "bias": jnp.zeros(4)}
    critic = {"kernel": jnp.asarray(VALUES[:, None], jnp.float32), "bias": jnp.zeros(1)}
    return {"params": {"actor": {"out": out}, "critic": {"out": critic}}}


def by_hand() -> dict[str, np.ndarray]:
    """Log-probabilities, entropies and standardized advantages, in float64."""
    logits = np.where(MASK, LOGITS, -np.inf)
    log_p = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
    p = np.exp(log_p)
    entropy = -np.where(MASK, p * np.where(MASK, log_p, 0.0), 0.0).sum(axis=1)
    b = tiny_batch()
    w, adv = np.asarray(b.weight, np.float64), np.asarray(b.advantage, np.float64)
    mean = (w * adv).sum() / w.sum()
    std = np.sqrt((w * (adv - mean) ** 2).sum() / (w.sum() - 1.0))
    return {
        "log_prob": log_p[np.arange(3), FLAT_ACTION],
        "entropy": entropy,
        "adv": (adv - mean) / (std + 1e-8),
        "w": w,
        "old": np.asarray(b.log_prob, np.float64),
        "target": np.asarray(b.target, np.float64),
    }


def wmean(x: np.ndarray, w: np.ndarray) -> float:
    return float((w * x).sum() / w.sum())


def check(got: tuple[jax.Array, dict[str, jax.Array]], want: dict[str, float]) -> None:
    loss, metrics = got
    np.testing.assert_allclose(float(loss), want["loss"], rtol=1e-5, atol=1e-6)
    # The regression losses clip nothing and so report no clip fraction.
    assert ("losses/clip_fraction" in metrics) == ("clip_fraction" in want)
    for name in ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction"):
        if name not in want:
            continue
        np.testing.assert_allclose(
            float(metrics[f"losses/{name}"]), want[name], rtol=1e-5, atol=1e-6, err_msg=name
        )


def totals(
    policy: float, h: dict[str, np.ndarray], kl: float, clip: float | None = None
) -> dict[str, float]:
    value = wmean((h["target"] - VALUES) ** 2, h["w"])
    entropy = wmean(h["entropy"], h["w"])
    out = {
        "loss": policy + CONFIG.vf_coef * value - CONFIG.ent_coef * entropy,
        "policy_loss": policy,
        "value_loss": value,
        "entropy": entropy,
        "approx_kl": kl,
    }
    if clip is not None:
        out["clip_fraction"] = clip
    return out


def test_ppo_loss_by_hand() -> None:
    h = by_hand()
    log_ratio = h["log_prob"] - h["old"]
    ratio = np.exp(log_ratio)
    assert (np.abs(ratio - 1.0) > CONFIG.clip_eps).any()  # the clip is exercised
    clipped = np.clip(ratio, 1.0 - CONFIG.clip_eps, 1.0 + CONFIG.clip_eps)
    policy = wmean(-np.minimum(h["adv"] * ratio, h["adv"] * clipped), h["w"])
    kl = wmean((ratio - 1.0) - log_ratio, h["w"])
    clip = wmean((np.abs(ratio - 1.0) > CONFIG.clip_eps).astype(float), h["w"])
    got = ppo_loss(tiny_params(), tiny_batch(), NETWORK, HEAD, CONFIG)
    check(got, totals(policy, h, kl, clip))


@pytest.mark.parametrize(("beta", "max_weight"), [(0.5, 2.0), (1.0, 20.0)])
def test_awr_loss_by_hand(beta: float, max_weight: float) -> None:
    h = by_hand()
    coef = np.minimum(np.exp(h["adv"] / beta), max_weight)
    policy = wmean(-coef * h["log_prob"], h["w"])
    kl = wmean(h["old"] - h["log_prob"], h["w"])
    got = regression_loss(tiny_params(), tiny_batch(), NETWORK, HEAD, CONFIG, beta, max_weight)
    check(got, totals(policy, h, kl))


def test_bc_loss_by_hand() -> None:
    h = by_hand()
    policy = wmean(-h["log_prob"], h["w"])
    kl = wmean(h["old"] - h["log_prob"], h["w"])
    loss = functools.partial(regression_loss, beta=None, max_weight=20.0)
    check(loss(tiny_params(), tiny_batch(), NETWORK, HEAD, CONFIG), totals(policy, h, kl))


def test_zero_weight_samples_do_not_move_the_loss_or_its_gradient() -> None:
    batch = tiny_batch().replace(weight=jnp.array([1.0, 1.0, 0.0]))
    changed = batch.replace(
        action=batch.action.at[2].set(jnp.array([0, 1, 0])),
        advantage=batch.advantage.at[2].set(50.0),
        target=batch.target.at[2].set(-40.0),
    )
    for loss in (ppo_loss, functools.partial(regression_loss, beta=1.0, max_weight=20.0)):
        grad = jax.grad(lambda p, b, f=loss: f(p, b, NETWORK, HEAD, CONFIG)[0])
        for a, b in zip(jax.tree.leaves(grad(tiny_params(), batch)),
                        jax.tree.leaves(grad(tiny_params(), changed)), strict=True):  # fmt: skip
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)


def test_batch_flatten_is_time_major() -> None:
    t, e = 3, 2
    steps = jnp.arange(t * e, dtype=jnp.float32).reshape(t, e)
    batch = Batch(
        features=jnp.zeros((t, e, 4)), mask=jnp.ones((t, e, 4), bool),
        action=jnp.zeros((t, e, 3), jnp.int32), log_prob=steps, value=steps, advantage=steps,
        target=steps, weight=steps,
    ).flatten()  # fmt: skip
    assert batch.features.shape == (t * e, 4) and batch.action.shape == (t * e, 3)
    np.testing.assert_array_equal(batch.value, np.arange(t * e))
