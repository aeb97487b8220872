"""The Gaussian-mixture action head: its density, draws, greedy action, entropy bound and
initial components, the options that select it, and Reverse RL with it in the gripper world."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reverse_rl import cli
from reverse_rl.agents.config import PPOConfig, RRLConfig
from reverse_rl.agents.gaussian import GaussianHead
from reverse_rl.agents.mixture import GaussianMixtureHead
from reverse_rl.agents.networks import ActorCritic, forward, init_params
from reverse_rl.agents.policy import PolicySpec
from reverse_rl.agents.ppo import Learner
from reverse_rl.agents.rrl import corrected
from reverse_rl.agents.rrl.trainer import assembly_loss
from reverse_rl.errors import UsageError
from reverse_rl.experiments.resolve import train_config
from test_reversal import gripper_rollout

NO_MASK = jnp.ones((1,), bool)


def mixture_logits(weights, means, log_std) -> jax.Array:
    """The head's flat logits from per-component ``weights [C]`` (unnormalized logits),
    ``means [C, K]`` and ``log_std [C, K]``."""
    parts = [jnp.asarray(x, jnp.float32).reshape(-1) for x in (weights, means, log_std)]
    return jnp.concatenate(parts)


# Three components in one dimension, overlapping; no offsets, so the means are as written.
HEAD_1D = GaussianMixtureHead(action_size=1, components=3, spread=0.0)
LOGITS_1D = mixture_logits([0.0, 1.0, -0.5], [[-1.0], [0.5], [2.0]], [[0.0], [-0.7], [0.4]])


def test_the_1d_density_is_the_weighted_sum_of_normals_and_integrates_to_one() -> None:
    grid = jnp.linspace(-25.0, 25.0, 50_001)
    log_p = jax.vmap(lambda x: HEAD_1D.log_prob(LOGITS_1D, NO_MASK, x[None]))(grid)
    weights = jax.nn.softmax(LOGITS_1D[:3])
    means, stds = LOGITS_1D[3:6], jnp.exp(LOGITS_1D[6:])
    expected = jnp.sum(weights * jax.scipy.stats.norm.pdf(grid[:, None], means, stds), axis=1)
    np.testing.assert_allclose(np.exp(log_p), expected, rtol=1e-4, atol=1e-7)
    assert float(jnp.trapezoid(jnp.exp(log_p), grid)) == pytest.approx(1.0, abs=1e-4)


def test_one_component_is_the_gaussian_head() -> None:
    gaussian = GaussianHead(action_size=3)
    mixture = GaussianMixtureHead(action_size=3, components=1)
    means, log_std = jnp.array([0.3, -0.5, 1.0]), jnp.array([-1.0, 0.0, 0.5])
    g_logits = jnp.concatenate([means, log_std])
    m_logits = mixture_logits([0.7], means, log_std)
    assert mixture.num_logits == 7 and mixture.free_logits == gaussian.free_logits
    for action in (jnp.zeros(3), jnp.array([0.1, 0.2, -0.3]), jnp.array([3.0, -2.0, 1.5])):
        assert float(mixture.log_prob(m_logits, NO_MASK, action)) == pytest.approx(
            float(gaussian.log_prob(g_logits, NO_MASK, action)), abs=1e-5
        )
    # One component: the bound is the exact entropy, the greedy action the mean.
    assert float(mixture.entropy(m_logits, NO_MASK)) == pytest.approx(
        float(gaussian.entropy(g_logits, NO_MASK)), abs=1e-5
    )
    np.testing.assert_array_equal(mixture.mode(m_logits, NO_MASK), means)


def draws(head: GaussianMixtureHead, logits: jax.Array, n: int = 20_000) -> np.ndarray:
    keys = jax.random.split(jax.random.key(0), n)
    return np.asarray(jax.vmap(lambda k: head.sample(k, logits, NO_MASK))(keys))


def test_draws_pick_components_by_their_weights() -> None:
    head = GaussianMixtureHead(action_size=2, components=3, spread=0.0)
    weights = np.array([0.2, 0.5, 0.3])
    means = np.array([[-10.0, 0.0], [0.0, 5.0], [10.0, -5.0]])
    logits = mixture_logits(np.log(weights), means, np.full((3, 2), -1.0))
    x = draws(head, logits)
    nearest = np.argmin(((x[:, None, :] - means[None]) ** 2).sum(-1), axis=1)
    np.testing.assert_allclose(np.bincount(nearest, minlength=3) / len(x), weights, atol=0.015)
    for c in range(3):  # each component's own mean and deviation
        np.testing.assert_allclose(x[nearest == c].mean(0), means[c], atol=0.03)
        np.testing.assert_allclose(x[nearest == c].std(0), math.exp(-1.0), rtol=0.05)


def test_the_greedy_action_is_the_heaviest_component_s_mean() -> None:
    head = GaussianMixtureHead(action_size=3, components=3)
    logits = mixture_logits([0.0, 2.0, 1.0], np.arange(9.0).reshape(3, 3), np.zeros((3, 3)))
    _, means, _ = head.split(logits)
    np.testing.assert_array_equal(head.mode(logits, NO_MASK), means[1])
    # Not the mixture's mean: that is the average the unimodal head stalls at.
    assert not np.allclose(head.mode(logits, NO_MASK), draws(head, logits).mean(0), atol=0.1)


@pytest.mark.parametrize(
    ("means", "apart"),
    [
        ([[0.0, 0.0], [0.5, -0.3], [1.0, 0.4]], False),
        ([[-20.0, 0.0], [0.0, 20.0], [20.0, 0.0]], True),
    ],
    ids=["overlapping", "apart"],
)
def test_the_entropy_bounds_the_monte_carlo_entropy(means: list, apart: bool) -> None:
    head = GaussianMixtureHead(action_size=2, components=3, spread=0.0)
    logits = mixture_logits([0.3, -0.2, 0.0], means, [[0.0, -0.5], [0.2, 0.0], [-0.3, 0.3]])
    x = draws(head, logits)
    neg_log_p = -np.asarray(jax.vmap(lambda a: head.log_prob(logits, NO_MASK, a))(x))
    estimate, error = float(neg_log_p.mean()), float(neg_log_p.std()) / math.sqrt(len(x))
    bound = float(head.entropy(logits, NO_MASK))
    weights = np.asarray(jax.nn.softmax(logits[:3]))
    assert estimate - 4 * error <= bound <= estimate - (weights * np.log(weights)).sum() + 4 * error
    if apart:  # components that do not overlap: the bound is the entropy
        assert bound == pytest.approx(estimate, abs=4 * error + 1e-3)
    # Deterministic and differentiable: the entropy bonus's gradient reaches every part.
    grad = jax.grad(lambda lg: head.entropy(lg, NO_MASK))(logits)
    assert np.all(np.isfinite(grad)) and np.any(grad[:3] != 0) and np.all(grad[9:] != 0)


def test_the_head_refuses_logits_of_another_shape_and_empty_mixtures() -> None:
    with pytest.raises(ValueError, match=r"logits of shape \(28,\)"):
        GaussianMixtureHead().log_prob(jnp.zeros(6), NO_MASK, jnp.zeros(3))
    with pytest.raises(ValueError, match="components >= 1"):
        GaussianMixtureHead(components=0)


def test_the_components_start_apart_with_free_log_deviations() -> None:
    network, head = PolicySpec("gaussian-mixture", 5, (16,), "tanh", features=12).build()
    assert isinstance(head, GaussianMixtureHead) and isinstance(network, ActorCritic)
    c, k = head.components, head.action_size
    params = init_params(network, jax.random.key(1), 12)
    np.testing.assert_array_equal(params["params"]["log_std"], np.zeros(c * k))
    logits, _ = forward(network, params, jax.random.normal(jax.random.key(2), (8, 12)))
    log_weights, means, log_std = jax.vmap(head.split)(logits)
    assert means.shape == (8, c, k)
    # In every state and dimension the components' means are apart, by about the offsets'
    # step (2 spread / (C - 1)); the weights start near uniform and the deviations at 1.
    step = 2 * head.spread / (c - 1)
    assert float(jnp.diff(means, axis=1).min()) > 0.8 * step
    np.testing.assert_allclose(jnp.exp(log_weights), 1 / c, atol=0.02)
    np.testing.assert_array_equal(log_std, 0.0)
    # The components' gradients differ, so they do not move together.
    action = jnp.array([0.8, -0.2, 0.5])

    def loss(p: dict) -> jax.Array:
        out, _ = forward(network, p, jnp.ones(12))
        return head.log_prob(out, NO_MASK, action)

    grad = jax.grad(loss)(params)["params"]["log_std"].reshape(c, k)
    assert len({tuple(np.round(np.asarray(g), 6)) for g in grad}) == c


def test_the_options_select_the_mixture_in_the_gripper_world_only() -> None:
    base = {"world": "gripper", "algo": "rrl", "structure": "5", "preset": "fast"}
    rrl = train_config({**base, "rrl.assembly_head": "gaussian-mixture"}).rrl
    assert rrl is not None
    assert (rrl.assembly_head, rrl.disassembly_head) == ("gaussian-mixture", "gaussian")
    # The PPO head chooses the assembly learner's, as the fast preset's in the brick world.
    rrl = train_config({**base, "ppo.head": "gaussian-mixture"}).rrl
    assert rrl is not None and rrl.assembly_head == "gaussian-mixture"
    ppo = train_config({"world": "gripper", "ppo.head": "gaussian-mixture"}).ppo
    assert ppo is not None and ppo.head == "gaussian-mixture"
    with pytest.raises(UsageError, match=r"^--rrl\.assembly-head: the bricks world's actions"):
        train_config({"algo": "rrl", "rrl.assembly_head": "gaussian-mixture"})


def test_advantage_weighted_regression_fits_a_scripted_reversal_with_the_mixture() -> None:
    reversal, params, traj, _ = gripper_rollout()
    steps = int(traj.reward.shape[0])
    config = PPOConfig(num_envs=1, num_steps=steps, minibatch_size=steps, update_epochs=4,
                       learning_rate=1e-3, hidden=(16,), head="gaussian-mixture")  # fmt: skip
    learner = Learner.of(config, reversal.assembly)
    state = jax.tree.map(lambda x: x[0], learner.init(jax.random.key(0)[None]))
    column = jax.tree.map(lambda x: x[:, None], traj)  # [T, E = 1]
    make_batch = jax.jit(corrected.corrected_batch, static_argnums=(1, 3))
    loss = assembly_loss(RRLConfig(ppo=config, assembly_head="gaussian-mixture"))
    update = jax.jit(lambda s, b, k: learner.update(s, b, k, loss))

    def fitted(state):  # the weighted mean log-likelihood of the reversed actions
        batch, _, _ = make_batch(column, learner, state.params, reversal, params)
        return batch.flatten(), float(jnp.sum(batch.weight * batch.log_prob) / batch.weight.sum())

    batch, before = fitted(state)
    assert float(batch.weight.sum()) > 0
    for i in range(3):
        state, metrics = update(state, batch, jax.random.key(i))
        assert all(np.isfinite(float(v)) for v in metrics.values())
        assert float(metrics["losses/policy_loss"]) != 0
        assert float(metrics["losses/entropy"]) > 0
        batch, after = fitted(state)
    assert after > before


# About 27 s (two compiled trainers and an evaluation); the AWR fit above runs by default.
@pytest.mark.slow
def test_reverse_rl_trains_and_evaluates_with_the_mixture_in_the_gripper_world(
    two_bricks: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    argv = [
        "train", "--world", "gripper", "--algo", "rrl", "--structure", str(two_bricks),
        "--preset", "fast", "--no-progress", "--seeds", "1", "--ppo.num-envs", "4",
        "--ppo.num-steps", "16", "--ppo.minibatch-size", "32", "--ppo.update-epochs", "1",
        "--total-timesteps", "128", "--max-steps", "20", "--ppo.eval-episodes", "2",
        "--ppo.hidden", "16", "--rrl.assembly-head", "gaussian-mixture",
        "--rrl.disassembly-head", "gaussian-mixture", "--out", str(run),
    ]  # fmt: skip
    assert cli.main(argv) == 0
    config = json.loads((run / "config.json").read_text())["config"]
    assert config["rrl"]["assembly_head"] == config["rrl"]["disassembly_head"] == (
        "gaussian-mixture")  # fmt: skip
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    assert len(rows) == 2
    for row in rows:
        # Explained variance is undefined (nan) where no reversed step was weighted.
        losses = {k: float(v) for k, v in row.items()
                  if "/losses/" in k and not k.endswith("explained_variance")}  # fmt: skip
        assert len(losses) >= 10 and all(np.isfinite(v) for v in losses.values()), losses
    # The disassembly learner's PPO ran on the mixture's log-probabilities and entropy.
    assert float(rows[-1]["disassembly/losses/policy_loss"]) != 0
    assert float(rows[-1]["disassembly/losses/entropy"]) > 0
    spec = json.loads((run / "models" / "last" / "assembly.json").read_text())["spec"]
    assert spec["head"] == "gaussian-mixture"
    capsys.readouterr()
    evaluate = ["evaluate", "--checkpoint", str(run), "--direction", "assembly", "--episodes", "2"]
    assert cli.main(evaluate) == 0
    assert "assembly" in capsys.readouterr().out
