"""The functional core: determinism, invariants, limits, masks, wrappers, batching, reversal."""

from __future__ import annotations

from functools import cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from reverse_rl.env import AutoReset, State, make, make_env, make_params
from reverse_rl.env import rules as R
from reverse_rl.structures import (
    BRICK_WIDTH,
    NUM_POSITIONS,
    STUD_OFFSET,
    Structure,
    geometry,
    load,
    random_structure,
)

PAD = 12
"""Padded size of most tests here, so each configuration compiles once."""
DIRECTIONS = ("assembly", "disassembly")
RULES = ("reference", "physical")
MASKS = ("none", "brick", "feasible")


@cache
def jitted(direction: str, rules: str, mask: str, size: int = PAD):
    """The environment of a configuration with its jitted ``reset`` and ``step``."""
    env = make_env(direction, size, rules=rules, mask=mask)
    return env, jax.jit(env.reset), jax.jit(env.step)


def params_of(structure, size: int = PAD, max_steps: int | None = None):
    return make_params(load(structure), max_bricks=size, max_steps=max_steps)


def play(direction, rules, structure, actions, mask="none", size=PAD, max_steps=None):
    """Timesteps (numpy pytrees) and states of a sequence of actions from reset."""
    _, reset, step = jitted(direction, rules, mask, size)
    params = params_of(structure, size, max_steps)
    state, ts = reset(jax.random.key(0), params)
    states, steps = [state], [ts]
    for action in actions:
        state, ts = step(state, jnp.asarray(action, dtype=jnp.int32), params)
        states.append(state)
        steps.append(ts)

    def stacked(items):
        return jax.tree.map(lambda *x: np.stack(x), *items)

    return stacked(states), stacked(steps)


# -- random rollouts -------------------------------------------------------------------------


@cache
def random_rollout(direction: str, rules: str, mask: str, steps: int):
    """Jitted ``(key, batched params) -> timesteps [T, E]`` of auto-reset play mixing
    uniform actions, actions drawn from the observed mask and goal connections."""
    env = AutoReset(make_env(direction, PAD, rules=rules, mask=mask))
    upper = jnp.array(env.action_shape)

    def one(key, params):
        def body(carry, key):
            state, ts = carry
            k_kind, k_uniform, k_masked, k_brick = jax.random.split(key, 4)
            uniform = jax.random.randint(k_uniform, (3,), 0, upper)
            flat = ts.observation.action_mask.reshape(-1)
            index = jax.random.categorical(k_masked, jnp.where(flat, 0.0, -jnp.inf))
            masked = jnp.stack(jnp.unravel_index(index, env.action_shape)).astype(jnp.int32)
            brick = jax.random.randint(k_brick, (), 1, params.n_bricks)
            goal = jnp.stack([brick, params.goal_parent[brick], params.goal_position[brick]])
            kind = jax.random.randint(k_kind, (), 0, 3)
            action = jnp.select([kind == 0, kind == 1], [uniform, masked], goal)
            state, next_ts = env.step(state, action, params)
            return (state, next_ts), (action, ts.observation, next_ts)

        key, reset_key = jax.random.split(key)
        carry = env.reset(reset_key, params)
        return jax.lax.scan(body, carry, jax.random.split(key, steps))[1]

    return jax.jit(jax.vmap(one, in_axes=(0, 0), out_axes=1))


def batch_params(structures, max_steps=None):
    params = [params_of(s, PAD, max_steps) for s in structures]
    return jax.tree.map(lambda *x: jnp.stack(x), *params)


def some_structures(seed: int, count: int = 6):
    rng = np.random.default_rng(seed)
    sizes = rng.integers(2, PAD + 1, size=count - 2)
    return ["5", "10", *(random_structure(int(n), rng) for n in sizes)]


def test_same_key_same_trajectory():
    run = random_rollout("disassembly", "reference", "feasible", 200)
    params = batch_params(some_structures(0))
    keys = jax.random.split(jax.random.key(7), 6)
    first, second = run(keys, params), run(keys, params)
    for a, b in zip(jax.tree.leaves(first), jax.tree.leaves(second), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    other = run(jax.random.split(jax.random.key(8), 6), params)
    assert not np.array_equal(np.asarray(first[0]), np.asarray(other[0]))


def check_valid_states(
    parent, position, step_count, goal_parent, goal_position, n_bricks, max_steps, closed
):
    """Every invariant of a reachable state, over arrays ``[..., N]``."""
    ids = np.arange(parent.shape[-1])
    real = ids < n_bricks[..., None]
    connected = parent >= 0
    assert ((parent >= -1) & (parent < n_bricks[..., None])).all()
    assert ((position >= -1) & (position < NUM_POSITIONS)).all()
    np.testing.assert_array_equal(connected, position >= 0)
    assert not connected[..., 0].any(), "the base never gets a parent"
    assert not (connected & ~real).any(), "padding never enters the structure"
    held = np.where(connected, parent, goal_parent) == goal_parent
    assert (held & (np.where(connected, position, goal_position) == goal_position)).all(), (
        "only goal connections are ever made"
    )
    assert ((step_count >= 0) & (step_count <= max_steps)).all()
    if closed:  # every connected brick rests on the base or on a connected brick
        under = np.take_along_axis(connected, np.maximum(parent, 0), axis=-1) | (parent == 0)
        assert (under | ~connected).all()


@pytest.mark.parametrize("rules", RULES)
@pytest.mark.parametrize("direction", DIRECTIONS)
def test_random_rollouts_stay_valid(direction, rules):
    structures = some_structures(1)
    max_steps = 60
    params = batch_params(structures, max_steps)
    # Uniform actions are part of the mixture; the feasible mask adds mask-drawn ones.
    run = random_rollout(direction, rules, "feasible", 200)
    actions, obs, ts = run(jax.random.split(jax.random.key(1), len(structures)), params)
    final = ts.extras["final_state"]
    check_valid_states(
        np.asarray(final.parent),
        np.asarray(final.position),
        np.asarray(final.step_count),
        np.asarray(params.goal_parent)[None],
        np.asarray(params.goal_position)[None],
        np.asarray(params.n_bricks)[None],
        max_steps,
        closed=direction == "disassembly" or rules == "physical",
    )
    features = np.asarray(ts.extras["final_observation"].features)
    expected = jax.vmap(jax.vmap(R.features))(final)
    np.testing.assert_array_equal(features, np.asarray(expected))
    done = np.asarray(ts.done)
    assert done.any(), "episodes should end within the rollout"
    assert not (np.asarray(ts.terminated) & np.asarray(ts.truncated)).any()
    effective = np.asarray(ts.extras["effective"])
    np.testing.assert_allclose(np.asarray(ts.reward), np.where(effective, 0.1, 0.0), rtol=1e-6)
    assert np.asarray(obs.action_mask).any(axis=(-3, -2, -1)).all(), "masks are never empty"
    if direction == "disassembly":
        # Before the end, a removal succeeds exactly when the mask allows its brick.
        a = np.asarray(actions)
        t, e = np.indices(a.shape[:2])
        allowed = np.asarray(obs.action_mask)[t, e, a[..., 0]].any(axis=(-1, -2))
        started = np.asarray(obs.features)[..., 0::3].any(axis=-1)
        np.testing.assert_array_equal(effective, allowed & started)


# -- limits and episode ends -----------------------------------------------------------------


@pytest.mark.parametrize(("structure", "limit"), [("5", 50), ("10", 1000), ("25", 1000)])
def test_reference_limits(structure, limit):
    _, params = make("assembly", structure)
    assert int(params.max_steps) == limit


@pytest.mark.parametrize(("structure", "limit"), [("5", 50), ("10", 1000)])
@pytest.mark.parametrize("direction", DIRECTIONS)
def test_no_ops_truncate_at_the_limit(direction, structure, limit):
    env, params = make(direction, structure)

    def run(params):
        state, _ = env.reset(jax.random.key(0), params)
        no_op = jnp.zeros(3, dtype=jnp.int32)  # the base can be neither placed nor removed
        return jax.lax.scan(lambda s, _: env.step(s, no_op, params), state, None, limit)[1]

    ts = jax.jit(run)(params)
    truncated = np.asarray(ts.truncated)
    assert truncated[-1] and not truncated[:-1].any()
    assert not np.asarray(ts.terminated).any()
    assert not np.asarray(ts.extras["effective"]).any()


@pytest.mark.parametrize("structure", ["5", "10"])
def test_reference_minimum_lengths(structure):
    s = load(structure)
    n = s.n_bricks
    _, ts = play("assembly", "reference", s, s.assembly_actions())
    assert np.asarray(ts.terminated[1:]).tolist() == [False] * (n - 2) + [True]
    assert np.asarray(ts.extras["effective"][1:]).all()
    # Disassembly under reference rules: N - 1 removals, then one more step at the empty state.
    _, ts = play("disassembly", "reference", s, [*s.disassembly_actions(), (0, 0, 0)])
    assert np.asarray(ts.terminated[1:]).tolist() == [False] * (n - 1) + [True]
    assert float(ts.reward[-1]) == 0.0 and not ts.extras["effective"][-1]
    np.testing.assert_allclose(ts.reward[1:].sum(), 0.1 * (n - 1), rtol=1e-5)


def test_completion_on_the_last_step_is_termination_not_truncation():
    s = load("5")
    _, ts = play("assembly", "reference", s, s.assembly_actions(), max_steps=s.n_bricks - 1)
    assert bool(ts.terminated[-1]) and not bool(ts.truncated[-1])
    _, ts = play("assembly", "reference", s, s.assembly_actions()[:-1], max_steps=s.n_bricks - 2)
    assert bool(ts.truncated[-1]) and not bool(ts.terminated[-1])


@pytest.mark.parametrize("structure", ["5", "10"])
def test_physical_disassembly_records_the_terminal_state(structure):
    s = load(structure)
    _, ts = play("disassembly", "physical", s, s.disassembly_actions())
    n = s.n_bricks
    assert np.asarray(ts.terminated[1:]).tolist() == [False] * (n - 2) + [True]
    assert np.asarray(ts.extras["effective"][1:]).all()
    assert (np.asarray(ts.observation.features[-1]).reshape(-1, 3)[:n] == [0, -1, -1]).all()


def test_physical_refuses_placement_on_a_loose_brick():
    s = load("5")  # brick 3 goes on brick 1 at position 3
    for rules, works in (("reference", True), ("physical", False)):
        _, ts = play("assembly", rules, s, [(3, 1, 3)], mask="feasible")
        assert bool(ts.extras["effective"][-1]) is works
        assert bool(ts.observation.action_mask[0][3, 1, 3]) is works


def test_physical_mask_refuses_overlaps():
    s = load("5")  # brick 1 at (0, 2) covers studs -1..2 of layer 1
    for rules, free in (("reference", [1, 1, 0, 1, 1, 1, 1]), ("physical", [0] * 6 + [1])):
        _, ts = play("assembly", rules, s, [(1, 0, 2)], mask="feasible")
        mask = np.asarray(ts.observation.action_mask[-1])
        np.testing.assert_array_equal(mask[2, 0], free)


# -- masks -----------------------------------------------------------------------------------


def brute_force_mask(direction, rules, structure: Structure, parent, position):
    """The feasible mask from its definition, one action at a time, geometry from the state."""
    n = structure.n_bricks
    mask = np.zeros((PAD, PAD, NUM_POSITIONS), dtype=bool)
    connected = [parent[b] >= 0 for b in range(n)]
    present = [b == 0 or connected[b] for b in range(n)]
    where = {0: (0, 0)}

    def locate(b):  # under physical rules every present brick's chain reaches the base
        if b not in where:
            lay, x = locate(parent[b])
            where[b] = (lay + 1, x + position[b] - STUD_OFFSET)
        return where[b]

    def covered(lay, x):  # some present brick of layer ``lay`` covers studs of x..x+3
        return any(ly == lay and abs(xx - x) < BRICK_WIDTH for ly, xx in where.values())

    if rules == "physical":
        for b in range(n):
            if present[b]:
                locate(b)
    if direction == "disassembly":
        for b in range(1, n):
            if not connected[b] or any(parent[c] == b for c in range(n)):
                continue
            if rules == "physical" and covered(where[b][0] + 1, where[b][1]):
                continue  # a brick rests on it without being its child
            mask[b, parent[b], position[b]] = True
        return mask
    for b in range(1, n):
        for w in range(n):
            for p in range(NUM_POSITIONS):
                if connected[b] or w == b:
                    continue
                if any(parent[c] == w and position[c] == p for c in range(n)):
                    continue
                if rules == "physical":
                    if not present[w]:
                        continue
                    new_layer, new_x = where[w][0] + 1, where[w][1] + p - STUD_OFFSET
                    if covered(new_layer, new_x) or covered(new_layer + 1, new_x):
                        continue  # an overlap, or sliding in under a brick
                mask[b, w, p] = True
    return mask


def reachable_state(direction, rules, structure: Structure, rng):
    """A random state an episode can reach: a subset of the goal connections,
    closed under parents where the rules require it (``keep``: that closure)."""
    n = structure.n_bricks
    chosen = rng.random(n) < rng.random()
    chosen[0] = False
    keep = chosen.copy()
    for b in range(1, n):
        if keep[b]:
            c = structure.parent[b]
            while c > 0:
                keep[c] = True
                c = structure.parent[c]
    connected = chosen if direction == "assembly" and rules == "reference" else keep
    parent = np.full(PAD, -1, dtype=np.int32)
    position = np.full(PAD, -1, dtype=np.int32)
    parent[:n] = np.where(connected, structure.parent, -1)
    position[:n] = np.where(connected, structure.position, -1)
    return parent, position, keep


def regrow(structure: Structure, keep, rng) -> Structure:
    """Another target with the same connections for ``keep`` (closed under parents)
    and random new ones for every other brick, still free of overlaps."""
    n = structure.n_bricks
    layer, x = geometry(structure.parent, structure.position)
    parent, position = list(structure.parent), list(structure.position)
    placed = [b for b in range(n) if b == 0 or keep[b]]
    where = {b: (int(layer[b]), int(x[b])) for b in placed}
    taken = {(parent[b], position[b]) for b in placed if b}
    for b in range(1, n):
        if keep[b]:
            continue
        while True:
            w = placed[rng.integers(len(placed))]
            p = int(rng.integers(NUM_POSITIONS))
            spot = (where[w][0] + 1, where[w][1] + p - STUD_OFFSET)
            if (w, p) in taken or any(
                lay == spot[0] and abs(xx - spot[1]) < BRICK_WIDTH for lay, xx in where.values()
            ):
                continue
            parent[b], position[b] = w, p
            placed.append(b)
            where[b] = spot
            taken.add((w, p))
            break
    return Structure.from_goal(list(zip(parent, position, strict=True)), rules="physical")


@cache
def mask_fn(direction: str, rules: str):
    """Jitted ``(state, params) -> (mask for each of MASKS, feasible, brick, effective,
    effective_actions)``: ``effective`` from stepping every action, one at a time."""
    envs = [make_env(direction, PAD, rules=rules, mask=mask) for mask in MASKS]
    env = envs[0]
    shape = env.action_shape
    every_action = jnp.stack(jnp.unravel_index(jnp.arange(np.prod(shape)), shape), axis=1)

    def masks(state, params):
        def effective(action):
            return env.step(state, action.astype(jnp.int32), params)[1].extras["effective"]

        return (
            [e.action_mask(state, params) for e in envs],
            env.feasible_mask(state, params),
            env.brick_mask(state, params),
            jax.vmap(effective)(every_action).reshape(shape),
            env.effective_actions(state, params),
        )

    return jax.jit(masks)


@settings(max_examples=40, deadline=None)
@given(
    direction=st.sampled_from(DIRECTIONS),
    rules=st.sampled_from(RULES),
    n=st.integers(2, PAD),
    seed=st.integers(0, 2**16),
)
def test_masks_follow_the_spec(direction, rules, n, seed):
    rng = np.random.default_rng(seed)
    structure = random_structure(n, rng)
    parent, position, keep = reachable_state(direction, rules, structure, rng)
    state = State(jnp.asarray(parent), jnp.asarray(position), step_count=jnp.int32(0))
    got, feasible, brick, effective, at_once = jax.tree.map(
        np.asarray, mask_fn(direction, rules)(state, params_of(structure))
    )
    np.testing.assert_array_equal(at_once, effective)
    # The goal decides which action succeeds, never which is allowed.
    other = mask_fn(direction, rules)(state, params_of(regrow(structure, keep, rng)))
    for a, b in zip(
        jax.tree.leaves((got, feasible, brick)), jax.tree.leaves(other[:3]), strict=True
    ):
        np.testing.assert_array_equal(a, np.asarray(b))

    connected = parent >= 0
    movable = (np.arange(PAD) >= 1) & (np.arange(PAD) < n)
    np.testing.assert_array_equal(
        brick, movable & (connected if direction == "disassembly" else ~connected)
    )
    expected = brute_force_mask(direction, rules, structure, parent, position)
    np.testing.assert_array_equal(feasible, expected)
    if direction == "assembly":  # (a removal names its brick, whatever its target)
        assert not (effective & ~feasible).any(), "every placement that succeeds is allowed"
    else:
        assert (effective[feasible]).all(), "every allowed removal succeeds"
    ended = connected[1:n].all() if direction == "assembly" else not connected.any()
    assert got[0].all(), "mask none allows everything"
    for mask, raw in zip(
        got[1:], (np.broadcast_to(brick[:, None, None], got[0].shape), feasible), strict=True
    ):
        if ended:
            assert not raw.any() and mask.all(), "at the end an empty mask becomes all True"
        else:
            np.testing.assert_array_equal(mask, raw)
            # Under physical rules a brick placed early may overhang the slot of one
            # placed later, which can then never go in: assembly can reach dead ends.
            dead_end = direction == "assembly" and rules == "physical" and not effective.any()
            assert dead_end or (mask & effective).any(), "some allowed action succeeds"


# -- the auto-reset wrapper ------------------------------------------------------------------


def test_auto_reset_keeps_the_true_end_and_episode_stats():
    s = load("5")
    env, params = make("disassembly", s, mask="feasible")
    wrapped = AutoReset(env)
    actions = [*s.disassembly_actions(), (0, 0, 0)] * 2
    state, first = jax.jit(wrapped.reset)(jax.random.key(0), params)
    step = jax.jit(wrapped.step)
    out = []
    for a in actions:
        state, ts = step(state, jnp.asarray(a, dtype=jnp.int32), params)
        out.append(ts)
    n = s.n_bricks
    for episode in range(2):
        for t in range(n):
            ts = out[episode * n + t]
            last = t == n - 1
            assert bool(ts.terminated) is last and not bool(ts.truncated)
            assert int(ts.extras["episode_length"]) == (n if last else 0)
            np.testing.assert_allclose(
                float(ts.extras["episode_return"]), 0.1 * (n - 1) if last else 0.0, rtol=1e-6
            )
        ts = out[episode * n + n - 1]
        np.testing.assert_array_equal(ts.observation.features, first.observation.features)
        final = np.asarray(ts.extras["final_observation"].features).reshape(-1, 3)
        assert (final == [0, -1, -1]).all()
        assert (np.asarray(ts.extras["final_state"].parent) == -1).all()
        np.testing.assert_array_equal(ts.observation.action_mask, first.observation.action_mask)


def test_auto_reset_on_truncation():
    env, params = make("assembly", "5", max_steps=3)
    wrapped = AutoReset(env)
    state, first = jax.jit(wrapped.reset)(jax.random.key(0), params)
    step = jax.jit(wrapped.step)
    for t in range(3):
        state, ts = step(state, jnp.array([1, 0, 2] if t == 0 else [0, 0, 0]), params)
    assert bool(ts.truncated) and not bool(ts.terminated)
    assert int(ts.extras["episode_length"]) == 3
    np.testing.assert_allclose(float(ts.extras["episode_return"]), 0.1, rtol=1e-6)
    assert float(ts.extras["final_observation"].features[3]) == 1.0  # brick 1 stayed on
    np.testing.assert_array_equal(ts.observation.features, first.observation.features)
    assert int(state.env_state.step_count) == 0 and int(state.episode_length) == 0


# -- batching and compilation ----------------------------------------------------------------


def test_vmap_over_structures_of_different_sizes():
    structures = [load("5"), load("10"), random_structure(7, 3), random_structure(PAD, 4)]
    params = batch_params(structures)
    length = max(s.n_bricks for s in structures)
    actions = np.zeros((len(structures), length, 3), dtype=np.int32)
    for i, s in enumerate(structures):
        actions[i, : s.n_bricks - 1] = s.disassembly_actions()
    env, reset, _ = jitted("disassembly", "reference", "feasible")
    states, ts = jax.vmap(reset)(jax.random.split(jax.random.key(0), len(structures)), params)
    batched = []
    vmapped_step = jax.jit(jax.vmap(env.step))
    for t in range(length):
        states, ts = vmapped_step(states, jnp.asarray(actions[:, t]), params)
        batched.append(ts)
    for i, s in enumerate(structures):
        _, alone = play("disassembly", "reference", s, actions[i], mask="feasible")
        _, small = play("disassembly", "reference", s, actions[i], mask="feasible", size=s.n_bricks)
        for t in range(length):
            ts = jax.tree.map(lambda x, i=i: np.asarray(x[i]), batched[t])
            one, unpadded = alone.observation, small.observation
            np.testing.assert_array_equal(ts.observation.features, one.features[t + 1])
            np.testing.assert_array_equal(ts.observation.action_mask, one.action_mask[t + 1])
            features = ts.observation.features[: 3 * s.n_bricks]
            np.testing.assert_array_equal(features, unpadded.features[t + 1])
            assert bool(ts.terminated) == bool(alone.terminated[t + 1])
            assert bool(ts.terminated) == bool(small.terminated[t + 1])
            assert float(ts.reward) == float(alone.reward[t + 1]) == float(small.reward[t + 1])


def test_step_compiles_once_per_padded_size():
    env = make_env("assembly", PAD, rules="physical", mask="feasible")
    traces = []

    def counted(state, action, params):
        traces.append(None)
        return env.step(state, action, params)

    step = jax.jit(counted)
    reset = jitted("assembly", "physical", "feasible")[1]
    for structure in ["5", "10", random_structure(3, 0), random_structure(PAD, 1)]:
        params = params_of(structure)
        state, _ = reset(jax.random.key(0), params)
        jax.block_until_ready(step(state, jnp.array([1, 0, 2], dtype=jnp.int32), params))
    assert len(traces) == 1
    assert step._cache_size() == 1


# -- disassembly, reversed, is assembly ------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(
    rules=st.sampled_from(RULES),
    n=st.integers(2, PAD),
    seed=st.integers(0, 2**16),
    optimal=st.booleans(),
)
def test_reversed_disassembly_replays_as_assembly(rules, n, seed, optimal):
    rng = np.random.default_rng(seed)
    structure = random_structure(n, rng)
    params = params_of(structure)
    _, reset, step = jitted("disassembly", rules, "feasible")
    state, ts = reset(jax.random.key(0), params)
    augmented = []
    plan = structure.disassembly_actions()
    for t in range(n - 1):
        if optimal:
            brick = plan[t][0]
        else:  # any removal order the feasible mask allows
            allowed = np.argwhere(np.asarray(ts.observation.action_mask))
            brick = allowed[rng.integers(len(allowed))][0]
        # Only the brick matters to a removal: the other branches are noise.
        action = (brick, int(rng.integers(PAD)), int(rng.integers(NUM_POSITIONS)))
        state, ts = step(state, jnp.asarray(action, dtype=jnp.int32), params)
        assert bool(ts.extras["effective"])
        augmented.append(tuple(int(v) for v in ts.extras["augmented_action"]))
    assert not np.asarray(state.connected).any()
    assert bool(ts.terminated) is (rules == "physical")

    _, reset, step = jitted("assembly", rules, "feasible")
    state, ts = reset(jax.random.key(0), params)
    for t, action in enumerate(reversed(augmented)):
        assert bool(ts.observation.action_mask[action]), f"{action} not allowed"
        state, ts = step(state, jnp.asarray(action, dtype=jnp.int32), params)
        assert bool(ts.extras["effective"])
        assert bool(ts.terminated) is (t == n - 2)
    np.testing.assert_array_equal(np.asarray(state.parent)[:n], structure.parent)
    np.testing.assert_array_equal(np.asarray(state.position)[:n], structure.position)
