"""The Gaussian action head, its network, and PPO with it in the gripper world end to end."""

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
from reverse_rl.agents.gaussian import LOG_STD_RANGE, GaussianHead
from reverse_rl.agents.networks import ActorCritic, forward, init_params
from reverse_rl.agents.policy import PolicySpec

HEAD = GaussianHead(action_size=3)
LOGITS = jnp.array([0.3, -0.5, 1.0, -1.0, 0.0, 0.5])  # means, then log-deviations
NO_MASK = jnp.ones((1,), bool)


def test_log_prob_is_the_diagonal_normal_density() -> None:
    action = jnp.array([0.1, 0.2, -0.3])
    mean, log_std = LOGITS[:3], LOGITS[3:]
    expected = jax.scipy.stats.norm.logpdf(action, mean, jnp.exp(log_std)).sum()
    assert float(HEAD.log_prob(LOGITS, NO_MASK, action)) == pytest.approx(float(expected), 1e-5)


def test_entropy_is_the_closed_form() -> None:
    expected = sum(0.5 * math.log(2 * math.pi * math.e) + s for s in (-1.0, 0.0, 0.5))
    assert float(HEAD.entropy(LOGITS, NO_MASK)) == pytest.approx(expected, 1e-5)


def test_samples_have_the_head_s_mean_and_deviation_and_the_mode_is_the_mean() -> None:
    keys = jax.random.split(jax.random.key(0), 20_000)
    draws = np.asarray(jax.vmap(lambda k: HEAD.sample(k, LOGITS, NO_MASK))(keys))
    np.testing.assert_allclose(draws.mean(0), LOGITS[:3], atol=0.03)
    np.testing.assert_allclose(draws.std(0), np.exp(LOGITS[3:]), rtol=0.03)
    np.testing.assert_array_equal(HEAD.mode(LOGITS, NO_MASK), LOGITS[:3])


def test_log_std_is_bounded_so_stored_actions_keep_finite_log_probs() -> None:
    wild = jnp.array([0.0, 0.0, 0.0, -50.0, 50.0, 0.0])
    low, high = LOG_STD_RANGE
    expected = sum(0.5 * math.log(2 * math.pi * math.e) + s for s in (low, high, 0.0))
    assert float(HEAD.entropy(wild, NO_MASK)) == pytest.approx(expected, 1e-5)
    assert np.isfinite(float(HEAD.log_prob(wild, NO_MASK, jnp.array([5.0, 5.0, 5.0]))))


def test_head_refuses_logits_of_another_shape() -> None:
    with pytest.raises(ValueError, match=r"logits of shape \(6,\)"):
        HEAD.log_prob(jnp.zeros(4), NO_MASK, jnp.zeros(3))


def test_the_log_std_is_one_free_parameter_per_dimension_starting_at_zero() -> None:
    network, head = PolicySpec("gaussian", 5, (16,), "tanh", features=12, action_size=3).build()
    assert isinstance(head, GaussianHead) and isinstance(network, ActorCritic)
    params = init_params(network, jax.random.key(1), 12)
    np.testing.assert_array_equal(params["params"]["log_std"], np.zeros(3))
    features = jax.random.normal(jax.random.key(2), (4, 12))
    logits, _ = forward(network, params, features)
    assert logits.shape == (4, 6)
    # The deviations are the same in every state; the means are not.
    np.testing.assert_array_equal(logits[:, 3:], np.zeros((4, 3)))
    assert float(jnp.std(logits[:, 0])) > 0

    def loss(p: dict) -> jax.Array:
        out, _ = forward(network, p, features)
        return jax.vmap(lambda lg: head.log_prob(lg, NO_MASK, jnp.ones(3)))(out).sum()

    grad = jax.grad(loss)(params)["params"]["log_std"]
    assert np.all(np.asarray(grad) != 0)


def test_a_brick_network_has_no_free_parameter() -> None:
    network, _ = PolicySpec("joint", 3, (8,), "tanh").build()
    assert "log_std" not in init_params(network, jax.random.key(0), 9)["params"]


TINY = [
    "--no-progress", "--seeds", "1", "--ppo.num-envs", "4", "--ppo.num-steps", "16",
    "--ppo.minibatch-size", "32", "--ppo.update-epochs", "1", "--total-timesteps", "128",
    "--max-steps", "20", "--ppo.eval-episodes", "2",
]  # fmt: skip


def test_ppo_trains_in_the_gripper_world_and_its_policy_is_evaluated(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Two bricks (one to move): the world compiles several times faster than the 5 preset.
    structure = tmp_path / "two.json"
    structure.write_text(json.dumps({"name": "2 bricks", "goal": [None, [0, 3]]}))
    run = tmp_path / "run"
    argv = ["train", "--world", "gripper", "--structure", str(structure), "--preset", "fast",
            *TINY]  # fmt: skip
    assert cli.main([*argv, "--out", str(run)]) == 0
    config = json.loads((run / "config.json").read_text())["config"]
    assert config["world"]["kind"] == "gripper" and config["world"]["rules"] == "physical"
    assert config["ppo"]["head"] == "gaussian"
    rows = list(csv.DictReader((run / "evaluation.csv").open()))
    assert [r["evaluated_on"] for r in rows] == ["assembly"] and rows[0]["episodes"] == "2"
    spec = json.loads((run / "models" / "last" / "assembly.json").read_text())["spec"]
    assert spec["head"] == "gaussian" and spec["action_size"] == 3 and spec["features"] > 0
    capsys.readouterr()
    assert cli.main(["evaluate", "--checkpoint", str(run), "--episodes", "2"]) == 0
    assert "assembly" in capsys.readouterr().out
    assert cli.main(["evaluate", "--checkpoint", str(run), "--world", "bricks"]) == 2
    assert "trained in the gripper world" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("options", "words"),
    [
        (["--world", "gripper", "--head", "joint"], "--ppo.head: the gripper world's actions"),
        (["--world", "gripper", "--rules", "reference"], "--rules: the gripper world has physical"),
        (["--world", "gripper", "--slip", "0.2"], "--slip: the gripper world has no slips"),
        (["--world", "gripper", "--reach-shaping", "-1"], "--reach-shaping: must be a weight"),
        (["--head", "gaussian"], "--ppo.head: the bricks world's actions need a head over"),
        (["--carry-shaping", "1"], "--carry-shaping: a shaping term of the gripper world"),
        (["--world", "marbles"], "--world"),
    ],
)
def test_world_options_that_cannot_work_are_one_line(
    options: list[str], words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    assert cli.main(["train", "--no-progress", "--out", str(run), *options]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err
    assert not run.exists()
