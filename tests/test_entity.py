"""The entity policy: equivariance, padding invariance, exact masks at every size, and
goal-conditioned Reverse RL that learns on a structure distribution."""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reverse_rl.agents.config import PPOConfig, RRLConfig
from reverse_rl.agents.entity import brick_graph, goal_geometry
from reverse_rl.agents.networks import forward, init_params
from reverse_rl.agents.policy import PolicySpec
from reverse_rl.env import make, make_env
from reverse_rl.env.bank import StructureBank, make_bank
from reverse_rl.env.types import NUM_POSITIONS, State
from reverse_rl.env.wrappers import AutoReset
from reverse_rl.geometry import tree_geometry
from reverse_rl.structures import Structure, random_structure

pytestmark = pytest.mark.timeout(300)

P = NUM_POSITIONS


def spec(n: int, network: str = "entity", head: str = "autoregressive") -> PolicySpec:
    return PolicySpec(head, n, (16, 16), "tanh", network)


def partial_state(structure: Structure, size: int, placed: int) -> State:
    """The first ``placed`` bricks of ``structure``'s assembly order at their goal."""
    order = structure.assembly_order()[:placed]
    parent = np.full(size, -1, np.int32)
    position = np.full(size, -1, np.int32)
    for b in order:
        parent[b], position[b] = structure.parent[b], structure.position[b]
    return State(jnp.asarray(parent), jnp.asarray(position), jnp.int32(0))


def observation(structure: Structure, size: int, state: State) -> Any:
    env, params = make("assembly", structure, mask="feasible", max_bricks=size, goal_in_obs=True)
    return env.observe(state, params)


def renumbered(structure: Structure, perm: np.ndarray) -> Structure:
    """Brick ``i`` becomes brick ``perm[i]`` (``perm[0] == 0``: the base stays 0)."""
    n = structure.n_bricks
    parent, position = [-1] * n, [-1] * n
    for i in range(1, n):
        parent[perm[i]] = int(perm[structure.parent[i]])
        position[perm[i]] = structure.position[i]
    return Structure(tuple(parent), tuple(position))


def tables(logits: jax.Array, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    out = np.asarray(logits)
    return out[:n], out[n : n + n * n].reshape(n, n), out[n + n * n :].reshape(n, n, P)


def test_features_carry_goal_and_padding() -> None:
    structure = random_structure(6, 3)
    state = partial_state(structure, 9, 3)
    obs = observation(structure, 9, state)
    table = np.asarray(obs.features).reshape(9, 6)
    np.testing.assert_array_equal(table[:6, 3], structure.parent)
    np.testing.assert_array_equal(table[:6, 4], structure.position)
    np.testing.assert_array_equal(table[:, 5], [1] * 6 + [0] * 3)
    np.testing.assert_array_equal(table[:, 1], np.asarray(state.parent))
    # The default observation is untouched: the reference's three numbers per brick.
    env, params = make("assembly", structure, mask="feasible", max_bricks=9)
    assert env.observe(state, params).features.shape == (27,)


@pytest.mark.parametrize("network", ["entity", "entity-studs"])
def test_renumbering_the_bricks_permutes_the_logits(network: str) -> None:
    n, seed = 9, 0
    structure = random_structure(n, seed)
    perm = np.concatenate([[0], 1 + np.random.default_rng(seed).permutation(n - 1)])
    other = renumbered(structure, perm)
    net, _ = spec(n, network).build()
    params = init_params(net, jax.random.key(seed), spec(n).feature_size)
    # Scale the output layers up so that the logits differ visibly between bricks.
    params = jax.tree_util.tree_map_with_path(
        lambda p, x: x * 50 if "_out" in jax.tree_util.keystr(p) else x, params
    )
    state = partial_state(structure, n, 4)
    moved = State(
        jnp.zeros(n, jnp.int32).at[perm].set(jnp.where(state.parent >= 0, perm[state.parent], -1)),
        jnp.zeros(n, jnp.int32).at[perm].set(state.position),
        jnp.int32(0),
    )
    apply = jax.jit(net.apply)
    logits_a, value_a = apply(params, observation(structure, n, state).features)
    logits_b, value_b = apply(params, observation(other, n, moved).features)
    (ba, ta, pa), (bb, tb, pb) = tables(logits_a, n), tables(logits_b, n)
    assert np.std(ba) > 1e-3  # the test can fail: the logits are not all alike
    np.testing.assert_allclose(bb[perm], ba, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(tb[np.ix_(perm, perm)], ta, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(pb[np.ix_(perm, perm)], pa, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(value_b, value_a, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("network", ["entity", "entity-studs", "entity-state"])
def test_padding_changes_nothing(network: str) -> None:
    n, padded = 7, 13
    structure = random_structure(n, 5)
    net, _ = spec(n, network).build()
    params = init_params(net, jax.random.key(2), spec(n).feature_size)
    params = jax.tree_util.tree_map_with_path(
        lambda p, x: x * 50 if "_out" in jax.tree_util.keystr(p) else x, params
    )
    small = partial_state(structure, n, 3)
    large = partial_state(structure, padded, 3)
    apply = jax.jit(net.apply)
    logits_a, value_a = apply(params, observation(structure, n, small).features)
    logits_b, value_b = apply(params, observation(structure, padded, large).features)
    (ba, ta, pa), (bb, tb, pb) = tables(logits_a, n), tables(logits_b, padded)
    np.testing.assert_allclose(bb[:n], ba, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(tb[:n, :n], ta, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(pb[:n, :n], pa, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(value_b, value_a, rtol=1e-5, atol=1e-5)


def test_goal_geometry_and_stud_relations_follow_the_structure() -> None:
    structures = [random_structure(n, seed=n) for n in (2, 12, 12, 40)]
    size = 40
    parent = np.full((len(structures), size), -1)
    position = np.full((len(structures), size), -1)
    for k, s in enumerate(structures):
        parent[k, : s.n_bricks], position[k, : s.n_bricks] = s.parent, s.position
    layer, x = goal_geometry(jnp.asarray(parent), jnp.asarray(position))  # batched
    for k, s in enumerate(structures):
        want_layer, want_x = tree_geometry(s.parent, s.position)
        np.testing.assert_array_equal(np.asarray(layer[k, : s.n_bricks]), want_layer)
        np.testing.assert_array_equal(np.asarray(x[k, : s.n_bricks]), want_x)
    # The stud relations: i covers j when it overlaps j from the layer above; every child
    # covers its parent, and some bricks cover bricks that are not their parent.
    s = structures[-1]
    state = partial_state(s, size, 0)
    feats = observation(s, size, state).features
    _, rel, _ = brick_graph(feats, use_goal=True, studs=True)
    covers = np.asarray(rel[..., 4]) > 0
    np.testing.assert_array_equal(covers.T, np.asarray(rel[..., 5]) > 0)
    goal_layer, goal_x = tree_geometry(s.parent, s.position)
    for i in range(1, s.n_bricks):
        assert covers[i, s.parent[i]]
        for j in range(s.n_bricks):
            overlaps = goal_layer[i] == goal_layer[j] + 1 and abs(goal_x[i] - goal_x[j]) < 4
            assert covers[i, j] == overlaps
    assert (covers & ~(np.asarray(rel[..., 2]) > 0)).any(), "no stud relation beyond the tree"
    assert rel.shape[-1] == 6 and brick_graph(feats, use_goal=True)[1].shape[-1] == 4


@pytest.mark.parametrize("network", ["entity", "entity-studs"])
def test_logits_along_an_action_give_its_log_probability(network: str) -> None:
    from reverse_rl.agents.losses import action_terms

    n = 11
    structure = random_structure(n, 4)
    policy = spec(n, network)
    net, head = policy.build()
    params = init_params(net, jax.random.key(3), policy.feature_size)
    params = jax.tree.map(lambda x: x * 3, params)  # far from uniform
    env, task = make("assembly", structure, mask="feasible", goal_in_obs=True)
    obs = [env.observe(partial_state(structure, n, k), task) for k in (0, 3, 7)]
    features = jnp.stack([o.features for o in obs])
    masks = jnp.stack([o.action_mask for o in obs])
    keys = jax.random.split(jax.random.key(1), 3 * 16).reshape(3, 16)
    logits, _ = jax.jit(lambda p, f: forward(net, p, f))(params, features)
    sample = jax.jit(jax.vmap(jax.vmap(head.sample, in_axes=(0, None, None))))
    sampled = sample(keys, logits, masks)
    actions = jnp.swapaxes(sampled, 0, 1)  # [16, 3 states, 3]
    tiled = (jnp.broadcast_to(features, (16, *features.shape)),
             jnp.broadcast_to(masks, (16, *masks.shape)))  # fmt: skip

    # Compiled: run eagerly, the vmapped chain of pointer heads dispatches op by op.
    @functools.partial(jax.jit, static_argnums=0)
    def terms(exact: bool) -> tuple[jax.Array, ...]:
        return jax.vmap(lambda f, m, a: action_terms(net, head, params, f, m, a, exact))(
            *tiled, actions
        )

    fast, full = terms(False), terms(True)
    assert fast[0].shape == (16, 3) and float(jnp.std(full[0])) > 1e-3
    np.testing.assert_allclose(fast[0], full[0], rtol=1e-5, atol=1e-5)  # log-probabilities
    np.testing.assert_allclose(fast[2], full[2], rtol=1e-6, atol=1e-6)  # values
    # The prefix entropy is its own number (one row, not the chain's expectation).
    assert np.all(np.asarray(fast[1]) > 0)
    # A masked action keeps a floor, as the full table's.
    bad = jnp.array([[0, 0, 0]] * 3)
    floor = jax.jit(
        lambda exact: action_terms(net, head, params, features, masks, bad, exact)[0],
        static_argnums=0,
    )
    np.testing.assert_allclose(floor(False), floor(True))


@pytest.mark.parametrize("n", [2, 7, 40])
def test_masks_are_exact_at_every_size(n: int) -> None:
    structure = random_structure(n, n)
    policy = spec(n)
    net, head = policy.build()
    params = init_params(net, jax.random.key(n), policy.feature_size)
    params = jax.tree.map(lambda x: x * 3, params)  # far from uniform

    @jax.jit
    def probe(features: jax.Array, mask: jax.Array) -> tuple[jax.Array, jax.Array]:
        logits, _ = forward(net, params, features)
        keys = jax.random.split(jax.random.key(0), 256)
        actions = jax.vmap(head.sample, in_axes=(0, None, None))(keys, logits, mask)
        # Every triple's probability: the chained factors must be one distribution over
        # exactly the allowed triples.
        grid = jnp.stack(jnp.unravel_index(jnp.arange(mask.size), mask.shape), axis=1)
        log_p = jax.vmap(head.log_prob, in_axes=(None, None, 0))(logits, mask, grid)
        return actions, jnp.exp(log_p).reshape(mask.shape)

    for rules in ("reference", "physical"):
        env, env_params = make("assembly", structure, rules=rules, mask="feasible",
                               goal_in_obs=True)  # fmt: skip
        obs = env.observe(partial_state(structure, n, max(1, n // 2)), env_params)
        actions, prob = probe(obs.features, obs.action_mask)
        mask = np.asarray(obs.action_mask)
        assert mask[tuple(np.asarray(actions).T)].all()
        prob = np.asarray(prob, np.float64)
        assert prob[~mask].max(initial=0.0) == 0.0
        np.testing.assert_allclose(prob[mask].sum(), 1.0, rtol=1e-4)


def test_bank_draws_a_structure_at_every_reset() -> None:
    structures = [random_structure(n, 10 + n) for n in (4, 5, 6)]
    bank = make_bank(structures)
    assert isinstance(bank, StructureBank) and bank.size == 3
    env = AutoReset(make_env("disassembly", 6, mask="feasible", goal_in_obs=True))
    keys = jax.random.split(jax.random.key(0), 32)
    states, ts = jax.vmap(env.reset, in_axes=(0, None))(keys, bank)
    sizes = np.asarray(states.params.n_bricks)
    assert set(sizes.tolist()) == {4, 5, 6}
    # Each environment's observation is of its own structure, padding marked.
    real = np.asarray(ts.observation.features).reshape(32, 6, 6)[:, :, 5]
    np.testing.assert_array_equal(real.sum(axis=1), sizes)

    def play(state: Any, _: Any) -> tuple[Any, Any]:
        mask = state_mask(state)
        action = jnp.stack(jnp.unravel_index(jnp.argmax(mask.reshape(-1)), mask.shape))
        return env.step(state, action, bank)

    def state_mask(state: Any) -> jax.Array:
        return env.observe(state.env_state, state.params).action_mask

    @jax.jit
    def run(state: Any) -> Any:
        return jax.lax.scan(lambda s, x: play(s, x), state, None, length=40)

    _, steps = jax.vmap(run)(states)
    done = np.asarray(steps.terminated)
    ended = np.asarray(steps.extras["env_params"].n_bricks)[done]
    # Every episode of 40 steps of removals ends; episodes of every size occurred.
    assert done.sum() > 32 and set(ended.tolist()) == {4, 5, 6}


def _learns_a_distribution(rules: str, sizes: tuple[int, ...], unseen_size: int,
                           updates: int) -> tuple[float, float]:  # fmt: skip
    """Goal-conditioned Reverse RL (the fast distribution preset's network) on random
    structures of ``sizes``: its first evaluations' success and its greedy success on six
    unseen structures of ``unseen_size``."""
    from reverse_rl.agents.rrl.trainer import make_rrl_train
    from reverse_rl.experiments.evaluate import _evaluate_group
    from reverse_rl.experiments.presets import FAST_DISTRIBUTION

    train = [random_structure(n, 1000 + i) for i in range(24) for n in sizes]
    unseen = [random_structure(unseen_size, 5000 + i) for i in range(6)]
    ppo = PPOConfig(
        total_timesteps=16 * 32 * updates, num_envs=16, num_steps=32, minibatch_size=128,
        update_epochs=4, learning_rate=1e-3, head="autoregressive",
        network=FAST_DISTRIBUTION["network"], hidden=(32, 32), eval_episodes=2,
    )  # fmt: skip
    config = RRLConfig(ppo=ppo, disassembly_head="brick", assembly_head="autoregressive")
    env = make_env("disassembly", max(sizes), mask="feasible", goal_in_obs=True, rules=rules)
    trainer = make_rrl_train(config, env, make_bank(train))
    runner, metrics, _ = trainer(jax.random.key(0))
    asm = dataclasses.replace(trainer.learner("assembly").spec, max_bricks=unseen_size)
    params = runner.assembly.params
    stats = _evaluate_group(asm, params, [0], unseen, rules, "feasible", 1)
    success = np.mean([np.asarray(s.success).mean() for s in stats])
    first = float(np.asarray(metrics["assembly/eval/success_rate"])[0, :3].mean())
    return first, float(success)


@pytest.mark.timeout(900)  # about half a minute on a quiet 2-core machine, mostly compiling
def test_goal_conditioned_reverse_rl_learns_a_distribution() -> None:
    first, success = _learns_a_distribution("reference", (4, 5, 6), 6, updates=16)
    assert first < 0.5  # untrained, it rarely builds one
    assert success >= 5 / 6, success


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_goal_conditioned_reverse_rl_learns_the_order_of_physical_rules() -> None:
    # Under physical rules a brick cannot slide in under one that covers it: the policy
    # must place bricks before those that cover them, on structures it has not seen.
    first, success = _learns_a_distribution("physical", (8, 9, 10, 11, 12), 12, updates=40)
    assert first < 0.5
    assert success >= 5 / 6, success


def test_gymnasium_face_observes_the_goal() -> None:
    from reverse_rl.env.gym import BrickAssemblyGymEnv

    structure = random_structure(6, 8)
    flat = BrickAssemblyGymEnv(structure, mask="feasible", goal_in_obs=True)
    split = BrickAssemblyGymEnv(structure, mask="feasible", goal_in_obs=True, dict_obs=True)
    obs, _ = flat.reset(seed=0)
    parts, _ = split.reset(seed=0)
    assert flat.observation_space.contains(obs) and split.observation_space.contains(parts)
    b = structure.assembly_order()[0]
    action = (b, structure.parent[b], structure.position[b])
    obs, *_ = flat.step(action)
    parts, *_ = split.step(action)
    env, params = make("assembly", structure, mask="feasible", goal_in_obs=True)
    expected = np.asarray(env.observe(flat.core_state(), params).features)
    np.testing.assert_array_equal(obs, expected)
    table = expected.reshape(6, 6)
    np.testing.assert_array_equal(parts["current"], table[:, :3])
    np.testing.assert_array_equal(parts["goal"], table[:, 3:5])
    np.testing.assert_array_equal(parts["real"], table[:, 5])
    with pytest.raises(ValueError, match="goal_in_obs"):
        BrickAssemblyGymEnv(structure, dict_obs=True)
