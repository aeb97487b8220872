"""Actor-critic MLP: shapes, SB3-style initialization, separate actor and critic."""

from __future__ import annotations

import math
from typing import Any, cast

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reverse_rl.agents.networks import (
    POLICY_GAIN,
    ActorCritic,
    init_params,
    init_params_batched,
)

pytestmark = pytest.mark.timeout(300)

F = 12


def forward(net: ActorCritic, params: Any, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``net.apply`` with its (logits, value) result type spelled out for mypy."""
    return cast(tuple[jax.Array, jax.Array], net.apply(params, x))


def leaves_with_paths(params: object) -> list[tuple[str, np.ndarray]]:
    flat, _ = jax.tree_util.tree_flatten_with_path(params)
    return [(jax.tree_util.keystr(path), np.asarray(leaf)) for path, leaf in flat]


def singular_values(kernel: np.ndarray) -> np.ndarray:
    return np.linalg.svd(np.asarray(kernel, np.float64), compute_uv=False)


@pytest.mark.parametrize("batch_shape", [(), (5,), (2, 3)])
@pytest.mark.parametrize("num_logits", [1, 15, 132])
def test_output_shapes(batch_shape: tuple[int, ...], num_logits: int) -> None:
    net = ActorCritic(num_logits)
    params = init_params(net, jax.random.key(0), F)
    x = jax.random.normal(jax.random.key(1), (*batch_shape, F))
    logits, value = jax.jit(net.apply)(params, x)
    assert logits.shape == (*batch_shape, num_logits) and logits.dtype == jnp.float32
    assert value.shape == batch_shape and value.dtype == jnp.float32


def test_parameter_layout_is_two_separate_mlps() -> None:
    params = init_params(ActorCritic(9, hidden=(32, 16)), jax.random.key(0), F)["params"]
    assert set(params) == {"actor", "critic"}
    for name, out in (("actor", 9), ("critic", 1)):
        net = params[name]
        assert set(net) == {"hidden_0", "hidden_1", "out"}
        assert net["hidden_0"]["kernel"].shape == (F, 32)
        assert net["hidden_1"]["kernel"].shape == (32, 16)
        assert net["out"]["kernel"].shape == (16, out)


def test_actor_and_critic_share_nothing() -> None:
    net = ActorCritic(7)
    params = init_params(net, jax.random.key(0), F)
    x = jax.random.normal(jax.random.key(1), (4, F))
    g_value = jax.grad(lambda p: forward(net, p, x)[1].sum())(params)["params"]
    g_logits = jax.grad(lambda p: forward(net, p, x)[0].sum())(params)["params"]
    for _, leaf in leaves_with_paths(g_value["actor"]) + leaves_with_paths(g_logits["critic"]):
        assert (leaf == 0).all()
    assert any((leaf != 0).any() for _, leaf in leaves_with_paths(g_value["critic"]))
    assert any((leaf != 0).any() for _, leaf in leaves_with_paths(g_logits["actor"]))


def test_init_is_deterministic_per_key_and_differs_across_keys() -> None:
    net = ActorCritic(15)
    a = leaves_with_paths(init_params(net, jax.random.key(3), F))
    b = leaves_with_paths(init_params(net, jax.random.key(3), F))
    c = leaves_with_paths(init_params(net, jax.random.key(4), F))
    for (path_a, leaf_a), (path_b, leaf_b), (path_c, leaf_c) in zip(a, b, c, strict=True):
        assert path_a == path_b == path_c
        np.testing.assert_array_equal(leaf_a, leaf_b)
        if path_a.endswith("['kernel']"):
            assert not np.array_equal(leaf_a, leaf_c), path_a


def test_biases_start_at_zero() -> None:
    leaves = leaves_with_paths(init_params(ActorCritic(15), jax.random.key(0), F))
    biases = [leaf for path, leaf in leaves if path.endswith("['bias']")]
    assert len(biases) == 6
    for leaf in biases:
        assert (leaf == 0).all()


@pytest.mark.parametrize("num_logits", [15, 132])
def test_orthogonal_gains(num_logits: int) -> None:
    # Orthogonal with gain g means every singular value equals g, whether the
    # kernel is tall or wide.
    params = init_params(ActorCritic(num_logits), jax.random.key(0), F)["params"]
    for name in ("actor", "critic"):
        for layer in ("hidden_0", "hidden_1"):
            sv = singular_values(params[name][layer]["kernel"])
            np.testing.assert_allclose(sv, math.sqrt(2.0), rtol=1e-4)
    policy_out = params["actor"]["out"]["kernel"]
    np.testing.assert_allclose(singular_values(policy_out), POLICY_GAIN, rtol=1e-4)
    assert np.abs(policy_out).max() <= POLICY_GAIN
    value_out = params["critic"]["out"]["kernel"]
    np.testing.assert_allclose(np.linalg.norm(value_out), 1.0, rtol=1e-5)


def test_initial_policy_is_nearly_uniform() -> None:
    net = ActorCritic(132)
    params = init_params(net, jax.random.key(0), F)
    x = 3.0 * jax.random.normal(jax.random.key(1), (64, F))
    logits, _ = net.apply(params, x)
    # tanh features are bounded by 1, so |logit| <= 0.01 * sqrt(64) = 0.08.
    assert float(jnp.abs(logits).max()) <= POLICY_GAIN * math.sqrt(64) + 1e-6


def test_batched_init_equals_per_seed_init() -> None:
    net = ActorCritic(15, hidden=(32, 32))
    keys = jax.random.split(jax.random.key(5), 3)
    batched = init_params_batched(net, keys, F)
    singles = [init_params(net, keys[i], F) for i in range(3)]
    for i, single in enumerate(singles):
        jax.tree.map(lambda s, b, i=i: np.testing.assert_array_equal(s, b[i]), single, batched)
    leaves = leaves_with_paths(batched)
    assert all(leaf.shape[0] == 3 for _, leaf in leaves)
    # The stacked parameters work with a vmapped apply, seed by seed.
    x = jax.random.normal(jax.random.key(6), (3, 4, F))
    logits, value = jax.jit(jax.vmap(net.apply))(batched, x)
    for i, single in enumerate(singles):
        ref_logits, ref_value = forward(net, single, x[i])
        np.testing.assert_allclose(logits[i], ref_logits, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(value[i], ref_value, rtol=1e-5, atol=1e-6)


def test_batched_init_accepts_raw_keys() -> None:
    net = ActorCritic(4, hidden=(8,))
    raw = jax.random.split(jax.random.PRNGKey(0), 2)
    batched = init_params_batched(net, raw, F)
    single = init_params(net, raw[1], F)
    jax.tree.map(lambda s, b: np.testing.assert_array_equal(s, b[1]), single, batched)
    with pytest.raises(ValueError):
        init_params_batched(net, raw[:0], F)


def test_activation_choice() -> None:
    x = jax.random.normal(jax.random.key(1), (8, F))
    key = jax.random.key(0)
    tanh_net, relu_net = ActorCritic(5), ActorCritic(5, activation="relu")
    params = init_params(tanh_net, key, F)
    # Same parameters (activation does not change init), different functions.
    jax.tree.map(np.testing.assert_array_equal, params, init_params(relu_net, key, F))
    assert not np.allclose(forward(tanh_net, params, x)[1], forward(relu_net, params, x)[1])
    with pytest.raises(ValueError, match="activation"):
        init_params(ActorCritic(5, activation="gelu"), key, F)
