"""The non-reversible effects (slip, drag) and the physical rules that they act under.

Every property is checked against a brute-force reading of the rules written here, from
the state alone: where bricks sit (their chains of parents), what rests on what, which
bricks a drag takes off. Rollouts are jitted once per configuration and batched.
"""

from __future__ import annotations

import subprocess
import sys
from functools import cache

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from reverse_rl.env import State, make, make_env, make_params
from reverse_rl.geometry import BRICK_WIDTH, tree_geometry
from reverse_rl.structures import load, random_structure

PAD = 8
"""Padded size of the structures of the batched rollouts."""
SIZE = 10
"""Padded size of the single steps, so that each configuration compiles once."""
STEPS = 48


@cache
def stepper(direction: str, rules: str):
    """The environment of ``SIZE`` bricks (feasible mask) and its jitted ``step``."""
    env = make_env(direction, SIZE, rules=rules, mask="feasible")
    return env, jax.jit(env.step)


def task(direction, structure, rules, **effects):
    """``(env, step, params)`` of ``structure`` padded to ``SIZE`` bricks."""
    env, step = stepper(direction, rules)
    return env, step, make_params(load(structure, rules=rules), max_bricks=SIZE, **effects)


def batched(structure, values, name):
    """``EnvParams`` of ``structure`` stacked over ``values`` of the effect ``name``."""
    one = [make_params(structure, max_bricks=PAD, **{name: v}) for v in values]
    return jax.tree.map(lambda *x: jnp.stack(x), *one)


@cache
def rollout(direction: str, rules: str):
    """Jitted ``(keys [E], params [E]) -> (states, actions, next states, timesteps)
    [E, T]``: from reset, half the actions a goal connection (assembly) and half drawn
    from the feasible mask, so episodes get far and effects happen."""
    env = make_env(direction, PAD, rules=rules, mask="feasible")

    def one(key, params):
        def body(state, key):
            k_kind, k_masked, k_brick = jax.random.split(key, 3)
            mask = env.observe(state, params).action_mask.reshape(-1)
            index = jax.random.categorical(k_masked, jnp.where(mask, 0.0, -jnp.inf))
            masked = jnp.stack(jnp.unravel_index(index, env.action_shape)).astype(jnp.int32)
            brick = jax.random.randint(k_brick, (), 1, params.n_bricks)
            goal = jnp.stack([brick, params.goal_parent[brick], params.goal_position[brick]])
            use_goal = (direction == "assembly") & (jax.random.uniform(k_kind) < 0.5)
            action = jnp.where(use_goal, goal, masked).astype(jnp.int32)
            after, ts = env.step(state, action, params)
            return after, (state, action, after, ts)

        reset_key, key = jax.random.split(key)
        state, _ = env.reset(reset_key, params)
        return jax.lax.scan(body, state, jax.random.split(key, STEPS))[1]

    return jax.jit(jax.vmap(one))


def where_bricks_are(parent, position):
    """``(present, layer, x)`` from the state's chains of parents (brute force)."""
    layer, x = tree_geometry(parent, position)
    present = layer >= 0
    return present, layer, x


def rests_on(parent, position, rules):
    """bool [N, N]: ``[i, j]`` when ``i`` rests on ``j``, by the rules' definition."""
    n = len(parent)
    if rules == "reference":
        return np.array([[parent[i] == j for j in range(n)] for i in range(n)])
    present, layer, x = where_bricks_are(parent, position)
    return np.array(
        [
            [
                present[i] and present[j] and layer[i] == layer[j] + 1
                and abs(x[i] - x[j]) < BRICK_WIDTH
                for j in range(n)
            ]
            for i in range(n)
        ]
    )  # fmt: skip


def resting_closure(parent, position, brick, rules):
    """The brick and everything resting on it, transitively (brute force)."""
    rests = rests_on(parent, position, rules)
    taken = {brick}
    grew = True
    while grew:
        more = {i for i in range(len(parent)) for j in taken if rests[i, j]} - taken
        grew = bool(more)
        taken |= more
    return taken


structures = st.builds(random_structure, st.integers(3, PAD), st.integers(0, 2**16))


# -- slip ------------------------------------------------------------------------------------


BOTH_RULES = ["physical", pytest.param("reference", marks=pytest.mark.slow)]


@pytest.mark.parametrize("rules", BOTH_RULES)
@settings(max_examples=5, deadline=None)
@given(structure=structures, seed=st.integers())
def test_a_slipped_brick_is_never_in_its_goal_slot(rules, structure, seed):
    slips = (0.0, 0.3, 1.0)  # one batch, vmapped over params with different slips
    params = batched(structure, slips, "slip")
    keys = jax.random.split(jax.random.key(seed % 2**32), len(slips))
    _states, actions, after, ts = jax.tree.map(np.asarray, rollout("assembly", rules)(keys, params))
    goal_parent, goal_position = np.array(structure.parent), np.array(structure.position)
    n = structure.n_bricks
    for e, slip in enumerate(slips):
        returns = np.cumsum(ts.reward[e])
        slipped_any = 0
        for t in range(STEPS):
            b, w, p = actions[e, t]
            parent, position = after.parent[e, t][:n], after.position[e, t][:n]
            at_goal = (parent == goal_parent) & (position == goal_position)
            at_goal[0] = False
            # Returns stay normalized: 0.1 for every brick at its goal, whatever happened.
            np.testing.assert_allclose(returns[t], 0.1 * at_goal.sum(), atol=1e-5)
            if not ts.extras["effective"][e, t] or (b == w and p == 0):
                continue
            landed = position[b]
            assert parent[b] == w == goal_parent[b], "only a correct placement lands"
            if landed != goal_position[b]:
                slipped_any += 1
                assert slip > 0 and abs(landed - goal_position[b]) == 1
                assert not at_goal[b] and ts.reward[e, t] == 0
                assert not ts.terminated[e, t], "a slipped brick leaves the structure unfinished"
                assert tuple(ts.extras["augmented_action"][e, t]) == (b, w, landed)
            elif slip == 1.0:
                raise AssertionError("with slip 1 every placement that lands slips")
        if slip == 0.0:
            assert slipped_any == 0


def test_slip_lands_on_a_free_neighbour_or_stays_loose():
    # Brick 1 goes to (0, 2), brick 2 to (0, 6): side by side, touching.
    env, step, params = task("assembly", "5", "physical", slip=1.0)
    reset = jax.jit(env.reset)  # ten resets: eagerly, each dispatches op by op
    sides = set()
    for seed in range(10):
        state, _ = reset(jax.random.key(seed), params)
        state, ts = step(state, jnp.array([1, 0, 2]), params)
        one = int(state.position[1])
        sides.add(one)
        assert bool(ts.extras["effective"]) and float(ts.reward) == 0.0 and one in (1, 3)
        state, ts = step(state, jnp.array([2, 0, 6]), params)
        if one == 3:  # brick 1 now overlaps brick 2's slot: the placement cannot happen
            assert not bool(ts.extras["effective"])
        else:  # 7 is off the base, so brick 2 slips to 5
            assert bool(ts.extras["effective"]) and int(state.position[2]) == 5
    assert sides == {1, 3}, "both sides, at random"
    # Where neither neighbour is free the brick stays loose (reference rules: slots only).
    s = load([None, (0, 3), (0, 2), (0, 4)], rules="reference")
    env, step, params = task("assembly", s, "reference", slip=1.0)
    state, _ = env.reset(jax.random.key(0), params)
    loose = -np.ones(SIZE, dtype=np.int32)
    parent, position = loose.copy(), loose.copy()
    parent[2:4], position[2:4] = 0, (2, 4)
    state = state.replace(parent=jnp.asarray(parent), position=jnp.asarray(position))
    state, ts = step(state, jnp.array([1, 0, 3]), params)
    assert not bool(ts.extras["effective"]) and int(state.parent[1]) == -1
    assert float(ts.reward) == 0.0 and int(state.step_count) == 1


def test_repair_takes_a_brick_off_only_with_slips_and_nothing_on_it():
    for slip, works in ((0.0, False), (0.5, True)):
        env, step, params = task("assembly", "5", "physical", slip=slip)
        state, ts = env.reset(jax.random.key(1), params)
        state, ts = step(state, jnp.array([1, 0, 2]), params)  # lands on 1, 2 or 3
        assert bool(ts.extras["effective"])
        correct = int(state.position[1]) == 2
        assert bool(ts.observation.action_mask[1, 1, 0]) is works
        state, ts = step(state, jnp.array([1, 1, 0]), params)
        assert bool(ts.extras["effective"]) is works
        if works:
            assert int(state.parent[1]) == -1
            assert np.flatnonzero(np.asarray(ts.extras["removed"])).tolist() == [1]
            assert np.isclose(float(ts.reward), -0.1 if correct else 0.0)
            assert int(ts.extras["augmented_action"][0]) == 1
    # Nothing may be taken off from under another brick.
    env, step, params = task("assembly", "5", "physical", slip=1e-6)
    state, ts = env.reset(jax.random.key(2), params)
    for action in ([1, 0, 2], [3, 1, 3]):
        state, ts = step(state, jnp.array(action), params)
    assert int(state.parent[3]) == 1 and not bool(ts.observation.action_mask[1, 1, 0])
    _, ts = step(state, jnp.array([1, 1, 0]), params)
    assert not bool(ts.extras["effective"])
    assert bool(ts.observation.action_mask[3, 3, 0]), "the top brick may come off"


def test_a_repairing_policy_always_finishes_with_return_one():
    """Behaviour: place each brick in goal order, take a slipped one off again at once."""
    s = load("10")
    env, step, params = task("assembly", s, "physical", slip=0.3)
    slipped = 0
    for seed in range(3):
        state, ts = env.reset(jax.random.key(seed), params)
        total = 0.0
        for b, w, p in s.assembly_actions():  # layer by layer
            while int(state.position[b]) != p:
                state, ts = step(state, jnp.array([b, w, p]), params)
                total += float(ts.reward)
                if int(state.parent[b]) >= 0 and int(state.position[b]) != p:
                    slipped += 1
                    state, ts = step(state, jnp.array([b, b, 0]), params)
                    total += float(ts.reward)
                    assert bool(ts.extras["effective"]) and float(ts.reward) == 0.0
        assert bool(ts.terminated) and np.isclose(total / (0.1 * 9), 1.0)
    assert slipped > 0


# -- drag ------------------------------------------------------------------------------------


@pytest.mark.parametrize("rules", BOTH_RULES)
@settings(max_examples=5, deadline=None)
@given(structure=structures, seed=st.integers())
def test_a_dragged_removal_frees_exactly_the_sub_assembly(rules, structure, seed):
    drags = (0.0, 0.5, 1.0)
    params = batched(structure, drags, "drag")
    keys = jax.random.split(jax.random.key(seed % 2**32), len(drags))
    states, actions, after, ts = jax.tree.map(
        np.asarray, rollout("disassembly", rules)(keys, params)
    )
    n = structure.n_bricks
    seen = {"single": 0, "dragged": 0, "held": 0}
    for e, drag in enumerate(drags):
        for t in range(STEPS):
            b = actions[e, t, 0]
            parent, position = states.parent[e, t][:n], states.position[e, t][:n]
            if b >= n or parent[b] < 0:
                continue
            removed = set(np.flatnonzero(ts.extras["removed"][e, t]).tolist())
            closure = resting_closure(parent, position, b, rules)
            if len(closure) == 1:
                assert ts.extras["effective"][e, t] and removed == {b}
                seen["single"] += 1
            elif ts.extras["effective"][e, t]:
                assert drag > 0 and removed == closure, (removed, closure)
                seen["dragged"] += 1
            else:
                assert drag < 1 and removed == set(), "a failed pull changes nothing"
                np.testing.assert_array_equal(after.parent[e, t], states.parent[e, t])
                seen["held"] += 1
                continue
            expect = np.where(np.isin(np.arange(PAD), list(removed)), -1, states.parent[e, t])
            np.testing.assert_array_equal(after.parent[e, t], expect)
            np.testing.assert_allclose(ts.reward[e, t], 0.1 * len(removed), rtol=1e-6)
            assert tuple(ts.extras["augmented_action"][e, t]) == (b, parent[b], position[b])
    assert seen["single"] > 0


def test_drag_on_the_ten_brick_preset():
    s = load("10")
    env, step, params = task("disassembly", s, "physical", drag=1.0)
    state, ts = env.reset(jax.random.key(0), params)
    assert bool(ts.observation.action_mask[1, 0, 2]), "with drag a carrying brick may be pulled"
    state, ts = step(state, jnp.array([1, 0, 2]), params)
    taken = np.flatnonzero(np.asarray(ts.extras["removed"])).tolist()
    assert taken == sorted(resting_closure(s.parent, s.position, 1, "physical"))
    assert np.isclose(float(ts.reward), 0.1 * len(taken)) and len(taken) > 1
    _, _, params0 = task("disassembly", s, "physical")
    _, ts0 = env.reset(jax.random.key(0), params0)
    assert not bool(ts0.observation.action_mask[1, 0, 2]), "without drag it may not"


# -- physical: held by studs ------------------------------------------------------------------


@settings(max_examples=5, deadline=None)
@given(structure=structures, seed=st.integers())
def test_physical_placements_never_overlap_and_never_slide_under(structure, seed):
    slips = (0.0, 0.5)
    params = batched(structure, slips, "slip")
    keys = jax.random.split(jax.random.key(seed % 2**32), len(slips))
    _states, actions, after, ts = jax.tree.map(
        np.asarray, rollout("assembly", "physical")(keys, params)
    )
    n = structure.n_bricks
    for e in range(len(slips)):
        for t in range(STEPS):
            parent, position = after.parent[e, t][:n], after.position[e, t][:n]
            present, layer, x = where_bricks_are(parent, position)
            assert present[parent >= 0].all(), "every connected brick is held from the base"
            for i in range(n):
                for j in range(i + 1, n):
                    if present[i] and present[j] and layer[i] == layer[j]:
                        assert abs(x[i] - x[j]) >= BRICK_WIDTH, "bricks never overlap"
            b, w, p = actions[e, t]
            if ts.extras["effective"][e, t] and not (b == w and p == 0):
                rests = rests_on(parent, position, "physical")
                assert not rests[:, b].any(), "nothing was above the brick when it went in"


def test_preset_25_refuses_a_brick_under_an_overhang():
    """On the host path (numpy), which runs the same rule functions as the core."""
    s = load("25")  # brick 4 (on brick 1) covers studs of brick 2 as well
    env, params = make("assembly", s, rules="physical", mask="feasible")
    host = jax.tree.map(np.asarray, params)
    loose = -np.ones(25, dtype=np.int32)
    parent, position = loose.copy(), loose.copy()
    parent[[1, 4]], position[[1, 4]] = (0, 1), (1, 5)
    state = State(parent=parent, position=position, step_count=np.int32(0))
    two = (2, 0, 5)  # brick 2's goal connection
    assert not env.feasible_mask(state, host)[two] and not env.can_act(state, two, host)
    parent[4] = position[4] = -1  # without brick 4 it goes in
    assert env.feasible_mask(state, host)[two] and env.can_act(state, two, host)
    # In disassembly brick 2 cannot come out from under brick 4, even with its child gone.
    env, params = make("disassembly", s, rules="physical", mask="feasible")
    host = jax.tree.map(np.asarray, params)
    above_5 = resting_closure(s.parent, s.position, 5, "physical")
    parent, position = np.array(s.parent, dtype=np.int32), np.array(s.position, dtype=np.int32)
    parent[sorted(above_5)] = position[sorted(above_5)] = -1
    state = State(parent=parent, position=position, step_count=np.int32(0))
    assert not (parent == 2).any() and parent[4] == 1
    assert not env.feasible_mask(state, host)[2].any() and not env.can_act(state, two, host)
    ref = make_env("disassembly", 25, rules="reference", mask="feasible")
    assert ref.can_act(state, two, host), "under reference rules only children hold a brick"


# -- without effects nothing is random --------------------------------------------------------


def test_without_effects_the_key_changes_nothing():
    structure = random_structure(SIZE, 3)
    rng = np.random.default_rng(0)
    for direction in ("assembly", "disassembly"):
        env, step, params = task(direction, structure, "physical")
        s1, t1 = env.reset(jax.random.key(1), params)
        assert not np.asarray(s1.key).any(), "nothing draws from the key: it is left zero"
        s2 = s1.replace(key=jax.random.key_data(jax.random.key(2)))  # as if it were random
        for _ in range(25):
            allowed = np.argwhere(np.asarray(t1.observation.action_mask))
            action = jnp.asarray(allowed[rng.integers(len(allowed))], dtype=jnp.int32)
            s1, t1 = step(s1, action, params)
            s2, t2 = step(s2, action, params)
            for x, y in zip(jax.tree.leaves(t1), jax.tree.leaves(t2), strict=True):
                np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
            np.testing.assert_array_equal(np.asarray(s1.parent), np.asarray(s2.parent))
            np.testing.assert_array_equal(np.asarray(s1.position), np.asarray(s2.position))
            removed = np.asarray(t1.extras["removed"])
            assert removed.sum() == (direction == "disassembly") * bool(t1.extras["effective"])


# -- the Gymnasium face equals the core ------------------------------------------------------


@settings(max_examples=6, deadline=None)
@given(
    direction=st.sampled_from(["assembly", "disassembly"]),
    rules=st.sampled_from(["physical", "reference"]),
    chance=st.sampled_from([0.2, 0.7, 1.0]),
    structure_seed=st.integers(0, 2**16),
    seed=st.integers(0, 2**16),
)
def test_the_face_equals_the_core_with_the_same_keys(
    direction, rules, chance, structure_seed, seed
):
    structure = random_structure(SIZE, structure_seed)
    effect = {"slip": chance} if direction == "assembly" else {"drag": chance}
    name = "BrickAssembly-v0" if direction == "assembly" else "BrickDisassembly-v0"
    face = gym.make(f"reverse_rl/{name}", structure=structure, rules=rules, mask="feasible",
                    **effect).unwrapped  # fmt: skip
    core, step, params = task(direction, structure, rules, **effect)
    rng = np.random.default_rng(seed)
    for episode in range(2):
        obs, _ = face.reset(seed=seed) if episode == 0 else face.reset()
        key = jax.random.key(seed)
        state, ts = core.reset(key if episode == 0 else jax.random.fold_in(key, 1), params)
        np.testing.assert_array_equal(face.state.key, np.asarray(state.key))
        for _ in range(20):
            allowed = np.argwhere(face.joint_action_mask())
            goal = [(b, structure.parent[b], structure.position[b]) for b in range(1, SIZE)]
            pick = allowed if rng.random() < 0.5 or direction == "disassembly" else goal
            action = np.asarray(pick[rng.integers(len(pick))])
            obs, reward, terminated, truncated, info = face.step(action)
            state, ts = step(state, jnp.asarray(action, dtype=jnp.int32), params)
            np.testing.assert_array_equal(obs, np.asarray(ts.observation.features))
            np.testing.assert_array_equal(
                face.joint_action_mask(), np.asarray(ts.observation.action_mask)
            )
            assert reward == float(ts.reward)
            assert (terminated, truncated) == (bool(ts.terminated), bool(ts.truncated))
            assert info["effective"] == bool(ts.extras["effective"])
            if info["effective"]:
                removed = np.flatnonzero(np.asarray(ts.extras["removed"])).tolist()
                assert list(info["removed"]) == removed
                if direction == "disassembly":
                    assert info["augmented_action"] == tuple(
                        np.asarray(ts.extras["augmented_action"]).tolist()
                    )
            if terminated or truncated:
                break


# -- the command line ------------------------------------------------------------------------


def test_bad_chances_are_one_line_exit_2_before_jax(tmp_path):
    code = (
        "import sys, reverse_rl.cli as c\n"
        "assert c.main(['train', '--slip', '1.5']) == 2\n"
        "assert c.main(['train', '--drag', '-0.1']) == 2\n"
        "assert c.main(['train', '--slip', 'nan']) == 2\n"
        "assert c.main(['evaluate', '--checkpoint', 'x', '--drag', '2']) == 2\n"
        "sys.exit('jax' in sys.modules)"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, timeout=120, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert done.stderr.strip().splitlines() == [
        "rrl train: error: --slip: must be a chance between 0 and 1, got 1.5",
        "rrl train: error: --drag: must be a chance between 0 and 1, got -0.1",
        "rrl train: error: --slip: must be a chance between 0 and 1, got nan",
        "rrl evaluate: error: --drag: must be a chance between 0 and 1, got 2.0",
    ]
