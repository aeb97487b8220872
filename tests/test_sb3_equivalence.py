"""One PPO update of ours equals one of Stable-Baselines3's, number for number.

Both learners start from the same weights (SB3's initial ``MlpPolicy`` copied
into our actor-critic), take one update (one epoch, one minibatch holding the
whole batch) on the same fixed batch, and are compared on the losses SB3 logs,
on the clipped gradients and on the updated weights, to 1e-5.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

th = pytest.importorskip("torch")
sb3 = pytest.importorskip("stable_baselines3")

from reverse_rl.agents.config import PPOConfig  # noqa: E402
from reverse_rl.agents.heads import make_head  # noqa: E402
from reverse_rl.agents.losses import Batch, ppo_loss  # noqa: E402
from reverse_rl.agents.networks import ActorCritic  # noqa: E402
from reverse_rl.agents.ppo import LearnerState, init_opt_state, make_optimizer, update_learner  # noqa: E402

BRICKS = 5
SAMPLES = 64
CONFIG = PPOConfig(num_steps=SAMPLES, minibatch_size=SAMPLES, update_epochs=1, ent_coef=0.01)
"""SB3's defaults, but one minibatch of the whole batch, one epoch, and an entropy bonus
so that its gradient is compared too."""

LAYERS = {
    # ours: (network, layer) -> SB3 module path
    ("actor", "hidden_0"): "mlp_extractor.policy_net.0",
    ("actor", "hidden_1"): "mlp_extractor.policy_net.2",
    ("actor", "out"): "action_net",
    ("critic", "hidden_0"): "mlp_extractor.value_net.0",
    ("critic", "hidden_1"): "mlp_extractor.value_net.2",
    ("critic", "out"): "value_net",
}


def module(policy, path: str):
    for part in path.split("."):
        policy = policy[int(part)] if part.isdigit() else getattr(policy, part)
    return policy


def our_params(policy, attr: str = "data") -> dict:
    """SB3's weights (or gradients, with ``attr="grad"``) in our parameter layout."""
    params: dict = {"actor": {}, "critic": {}}
    for (net, layer), path in LAYERS.items():
        linear = module(policy, path)
        weight = getattr(linear.weight, attr).detach().numpy()
        bias = getattr(linear.bias, attr).detach().numpy()
        params[net][layer] = {"kernel": jnp.asarray(weight.T), "bias": jnp.asarray(bias)}
    return {"params": params}


def fixed_batch(model) -> dict[str, np.ndarray]:
    """Observations from real random-action episodes, other fields drawn at random, old
    log-probabilities near the current ones so that some ratios are clipped."""
    rng = np.random.default_rng(0)
    env = model.get_env()
    obs = [env.reset()[0]]
    for _ in range(SAMPLES - 1):
        step = env.step(rng.integers(0, [BRICKS, BRICKS, 7], size=(1, 3)))
        obs.append(step[0][0])
    obs = np.asarray(obs, dtype=np.float32)
    actions = rng.integers(0, [BRICKS, BRICKS, 7], size=(SAMPLES, 3))
    with th.no_grad():
        _, log_prob, _ = model.policy.evaluate_actions(th.as_tensor(obs), th.as_tensor(actions))
    return {
        "obs": obs,
        "actions": actions.astype(np.int64),
        "log_probs": log_prob.numpy() + rng.normal(0, 0.3, SAMPLES).astype(np.float32),
        "values": rng.normal(0, 0.1, SAMPLES).astype(np.float32),
        "advantages": rng.normal(0, 1, SAMPLES).astype(np.float32),
        "returns": rng.normal(0.2, 0.1, SAMPLES).astype(np.float32),
    }


def sb3_update(model, data: dict[str, np.ndarray]) -> dict[str, float]:
    """SB3's own ``PPO.train`` on ``data``: returns what it logged."""
    from stable_baselines3.common.logger import configure

    buffer = model.rollout_buffer
    buffer.reset()
    buffer.observations[:] = data["obs"][:, None]
    buffer.actions[:] = data["actions"][:, None]
    for name in ("log_probs", "values", "advantages", "returns"):
        getattr(buffer, name)[:] = data[name][:, None]
    buffer.full = True
    model.set_logger(configure(None, []))
    model.train()
    return dict(model.logger.name_to_value)


@pytest.fixture(scope="module")
def both():
    import gymnasium as gym

    import reverse_rl  # noqa: F401  (registers the ids)

    th.manual_seed(0)
    env = gym.make("reverse_rl/BrickAssembly-v0", structure=str(BRICKS))
    model = sb3.PPO("MlpPolicy", env, n_steps=SAMPLES, batch_size=SAMPLES, n_epochs=1,
                    ent_coef=CONFIG.ent_coef, seed=0, device="cpu")  # fmt: skip
    initial = our_params(model.policy)
    data = fixed_batch(model)
    logged = sb3_update(model, data)
    return model, initial, data, logged


def our_batch(data: dict[str, np.ndarray]) -> Batch:
    head = make_head("factorized", BRICKS)
    mask = head.compress(jnp.ones((BRICKS, BRICKS, 7), bool))
    return Batch(
        features=jnp.asarray(data["obs"]),
        mask=jnp.broadcast_to(mask, (SAMPLES, *mask.shape)),
        action=jnp.asarray(data["actions"], jnp.int32),
        log_prob=jnp.asarray(data["log_probs"]),
        value=jnp.asarray(data["values"]),
        advantage=jnp.asarray(data["advantages"]),
        target=jnp.asarray(data["returns"]),
        weight=jnp.ones(SAMPLES),
    )


def parts():
    head = make_head("factorized", BRICKS)
    return ActorCritic(head.num_logits, CONFIG.hidden, CONFIG.activation), head


def assert_trees_close(ours, theirs) -> None:
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(ours), jax.tree.leaves(theirs),
                            strict=True):  # fmt: skip
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-5,
                                   err_msg=jax.tree_util.keystr(path))  # fmt: skip


def test_losses_equal_sb3(both) -> None:
    _, initial, data, logged = both
    network, head = parts()
    _, metrics = ppo_loss(initial, our_batch(data), network, head, CONFIG)
    for ours, theirs, sign in (
        ("losses/policy_loss", "train/policy_gradient_loss", 1.0),
        ("losses/value_loss", "train/value_loss", 1.0),
        ("losses/entropy", "train/entropy_loss", -1.0),
        ("losses/approx_kl", "train/approx_kl", 1.0),
        ("losses/clip_fraction", "train/clip_fraction", 1.0),
    ):
        np.testing.assert_allclose(float(metrics[ours]), sign * logged[theirs], rtol=1e-5,
                                   atol=1e-6, err_msg=ours)  # fmt: skip
    assert 0.0 < logged["train/clip_fraction"] < 1.0  # the batch exercises the clip


def test_gradients_equal_sb3(both) -> None:
    model, initial, data, _ = both
    network, head = parts()
    grads = jax.grad(lambda p: ppo_loss(p, our_batch(data), network, head, CONFIG)[0])(initial)
    norm = float(jnp.sqrt(sum(jnp.sum(g**2) for g in jax.tree.leaves(grads))))
    assert norm > CONFIG.max_grad_norm  # so the clipping is compared too
    # SB3 leaves the last minibatch's gradients on the parameters, clipped in place.
    clipped = jax.tree.map(lambda g: g * CONFIG.max_grad_norm / norm, grads)
    assert_trees_close(clipped, our_params(model.policy, "grad"))


def test_updated_weights_equal_sb3(both) -> None:
    model, initial, data, _ = both
    network, head = parts()
    tx = make_optimizer(CONFIG)
    start = LearnerState(initial, init_opt_state(tx, initial))
    state, _ = update_learner(start, our_batch(data), jax.random.key(0), network, head, tx,
                              CONFIG)  # fmt: skip
    params = state.params
    assert_trees_close(params, our_params(model.policy))
    assert not np.allclose(params["params"]["actor"]["out"]["kernel"],
                           initial["params"]["actor"]["out"]["kernel"])  # fmt: skip
