"""The replay buffer: a ring that wraps, samples only what it holds, and vmaps over seeds."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reverse_rl.agents.replay import (
    ReplayBuffer,
    Transitions,
    add,
    add_where,
    empty,
    sample,
    sample_mixed,
)


def steps(first: int, count: int, features: int = 2) -> Transitions:
    """``count`` transitions numbered from ``first``: every field carries the number."""
    ids = jnp.arange(first, first + count, dtype=jnp.float32)
    return Transitions(
        observations=jnp.repeat(ids[:, None], features, axis=1),
        actions=-ids[:, None],
        rewards=ids,
        next_observations=jnp.repeat(ids[:, None] + 0.5, features, axis=1),
        terminated=ids % 2 == 0,
        truncated=ids % 3 == 0,
    )


EXAMPLE = jax.tree.map(lambda x: x[0], steps(0, 1))


def test_an_empty_buffer_has_the_example_s_shapes_and_dtypes() -> None:
    buffer = empty(7, EXAMPLE)
    assert buffer.capacity == 7 and int(buffer.size) == 0 and int(buffer.position) == 0
    assert buffer.data.observations.shape == (7, 2) and buffer.data.actions.shape == (7, 1)
    assert buffer.data.terminated.dtype == jnp.bool_ and buffer.data.rewards.dtype == jnp.float32
    with pytest.raises(ValueError, match="capacity"):
        empty(0, EXAMPLE)


def test_adding_wraps_around_overwriting_the_oldest_in_order() -> None:
    buffer = empty(5, EXAMPLE)
    add_jit = jax.jit(add)
    for i in range(3):  # 6 transitions of 2 each into 5 slots
        buffer = add_jit(buffer, steps(2 * i, 2))
    assert int(buffer.size) == 5 and int(buffer.position) == 1
    # Transition 5 overwrote slot 0 (the oldest, transition 0); slots 1..4 hold 1..4.
    np.testing.assert_array_equal(buffer.data.rewards, [5, 1, 2, 3, 4])
    np.testing.assert_array_equal(buffer.data.next_observations[:, 0], [5.5, 1.5, 2.5, 3.5, 4.5])
    np.testing.assert_array_equal(buffer.data.terminated, [False, False, True, False, True])
    np.testing.assert_array_equal(buffer.data.truncated, [False, False, False, True, False])
    # A batch that wraps in its middle keeps its order across the seam.
    buffer = add(buffer, steps(10, 5))
    np.testing.assert_array_equal(buffer.data.rewards, [14, 10, 11, 12, 13])
    assert int(buffer.position) == 1


def test_a_batch_larger_than_the_ring_is_refused() -> None:
    with pytest.raises(ValueError, match="does not fit"):
        add(empty(3, EXAMPLE), steps(0, 4))


def test_sampling_draws_only_filled_slots_uniformly_and_keeps_transitions_whole() -> None:
    buffer = add(empty(100, EXAMPLE), steps(1, 3))  # slots 0..2 of 100
    drawn = jax.jit(sample, static_argnums=2)(buffer, jax.random.key(0), 3000)
    ids = np.asarray(drawn.rewards)
    assert set(ids.tolist()) == {1.0, 2.0, 3.0}
    counts = np.bincount(ids.astype(int))[1:]
    assert counts.min() > 900 and counts.max() < 1100  # 1000 each, binomial sd 26
    # Every field of a drawn transition comes from the same slot.
    np.testing.assert_array_equal(drawn.observations[:, 0], ids)
    np.testing.assert_array_equal(drawn.actions[:, 0], -ids)
    np.testing.assert_array_equal(drawn.next_observations[:, 1], ids + 0.5)
    np.testing.assert_array_equal(drawn.terminated, ids % 2 == 0)


def test_a_full_ring_samples_every_slot() -> None:
    buffer = add(add(empty(4, EXAMPLE), steps(0, 3)), steps(3, 3))
    ids = np.asarray(sample(buffer, jax.random.key(1), 400).rewards)
    assert set(ids.tolist()) == {2.0, 3.0, 4.0, 5.0}


def test_buffers_vmap_over_seeds_as_one_per_seed() -> None:
    seeds = 3
    buffers = jax.vmap(lambda _: empty(4, EXAMPLE))(jnp.arange(seeds))
    assert buffers.data.rewards.shape == (seeds, 4) and buffers.capacity == 4
    batches = jax.vmap(lambda s: steps(0, 3))(jnp.arange(seeds))
    batches = batches.replace(rewards=batches.rewards + 10 * jnp.arange(seeds)[:, None])
    keys = jax.random.split(jax.random.key(2), seeds)

    def one(buffer: ReplayBuffer, batch: Transitions, key: jax.Array) -> Transitions:
        return sample(add(add(buffer, batch), batch), key, 64)

    together = jax.jit(jax.vmap(one))(buffers, batches, keys)
    one_jit = jax.jit(one)
    for s in range(seeds):
        alone = one_jit(jax.tree.map(lambda x, s=s: x[s], buffers),
                    jax.tree.map(lambda x, s=s: x[s], batches), keys[s])  # fmt: skip
        np.testing.assert_array_equal(together.rewards[s], alone.rewards)
        assert set(np.asarray(alone.rewards).tolist()) <= {10.0 * s, 10.0 * s + 1, 10.0 * s + 2}


def test_mixed_sampling_takes_its_fraction_from_the_prior_buffer_first() -> None:
    online = add(empty(8, EXAMPLE), steps(0, 4))
    prior = add(empty(8, EXAMPLE), steps(100, 4))
    mixed = jax.jit(sample_mixed, static_argnums=(3, 4))
    ids = np.asarray(mixed(online, prior, jax.random.key(3), 10, 0.5).rewards)
    assert (ids[:5] >= 100).all() and (ids[5:] < 4).all()
    assert set(ids[:5].tolist()) <= {100.0, 101.0, 102.0, 103.0}
    assert (np.asarray(mixed(online, prior, jax.random.key(4), 7, 0.0).rewards) < 4).all()
    assert (np.asarray(mixed(online, prior, jax.random.key(5), 7, 1.0).rewards) >= 100).all()
    with pytest.raises(ValueError, match="prior_fraction"):
        sample_mixed(online, prior, jax.random.key(6), 8, 1.5)


def test_add_where_writes_only_the_kept_transitions_in_order_and_wraps() -> None:
    buffer = empty(5, EXAMPLE)
    keep = jnp.array([True, False, True, True])
    buffer = jax.jit(add_where)(buffer, steps(0, 4), keep)
    assert int(buffer.size) == 3 and int(buffer.position) == 3
    np.testing.assert_array_equal(buffer.data.rewards, [0, 2, 3, 0, 0])
    # Nothing kept: nothing written, nothing moved.
    same = add_where(buffer, steps(10, 4), jnp.zeros(4, bool))
    np.testing.assert_array_equal(same.data.rewards, buffer.data.rewards)
    assert int(same.size) == 3 and int(same.position) == 3
    # Three more kept, of four: they wrap around past the ring's end.
    buffer = add_where(buffer, steps(10, 4), jnp.array([True, True, False, True]))
    assert int(buffer.size) == 5 and int(buffer.position) == 1
    np.testing.assert_array_equal(buffer.data.rewards, [13, 2, 3, 10, 11])
    np.testing.assert_array_equal(buffer.data.actions[:, 0], [-13, -2, -3, -10, -11])
    with pytest.raises(ValueError, match="does not fit"):
        add_where(buffer, steps(0, 6), jnp.ones(6, bool))
