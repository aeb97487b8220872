"""The Gymnasium face: API checkers, learners, and equality with the functional core."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import warnings
from functools import cache

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from reverse_rl.env import AutoReset, make, make_params
from reverse_rl.env.gym import BrickGymEnv
from reverse_rl.structures import load, random_structure

IDS = {"assembly": "reverse_rl/BrickAssembly-v0", "disassembly": "reverse_rl/BrickDisassembly-v0"}
PRESETS = ("5", "10", "25")
HAVE_RENDER = importlib.util.find_spec("reverse_rl.env.render") is not None
PAD = 12
"""Padded size of the core in the property tests: one compilation per configuration."""


def face(direction: str, **kwargs) -> BrickGymEnv:
    return gym.make(IDS[direction], **kwargs).unwrapped


# -- API checkers ----------------------------------------------------------------------------


@pytest.mark.parametrize("structure", PRESETS)
@pytest.mark.parametrize("direction", sorted(IDS))
def test_gymnasium_check_env(direction, structure):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(IDS[direction], structure=structure, mask="feasible")
    # check_env also remakes the env in every declared render mode: that needs render.py.
    check_env(env.unwrapped, skip_render_check=not HAVE_RENDER)


@pytest.mark.parametrize("structure", PRESETS)
@pytest.mark.parametrize("direction", sorted(IDS))
def test_sb3_check_env(direction, structure):
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # advice about unnormalized observations, not errors
        check_env(gym.make(IDS[direction], structure=structure), warn=True)


def test_spaces_under_every_rule_set():
    for direction in IDS:
        for rules in ("reference", "physical"):
            for structure, n in (("5", 5), ("25", 25)):
                env = face(direction, structure=structure, rules=rules)
                assert env.action_space == gym.spaces.MultiDiscrete([n, n, 7])
                space = env.observation_space
                assert space.shape == (3 * n,) and space.dtype == np.float32
                assert (space.low == -1).all() and (space.high == max(n - 1, 6)).all()


# One direction in the default suite: both faces are checked against the core below.
@pytest.mark.parametrize(
    "direction", ["assembly", pytest.param("disassembly", marks=pytest.mark.slow)]
)
def test_maskable_ppo_learns(direction):
    from sb3_contrib import MaskablePPO

    env = gym.make(IDS[direction], structure="5", mask="feasible")
    model = MaskablePPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=2, seed=0)
    model.learn(total_timesteps=192)
    assert model.num_timesteps >= 192
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, action_masks=env.unwrapped.action_masks(), deterministic=True)
    assert env.action_space.contains(action)


def test_importing_does_not_import_jax():
    code = "import reverse_rl, gymnasium, sys; assert 'jax' not in sys.modules, 'jax imported'"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


# -- actions and masks -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "action",
    [[5, 0, 0], [0, 5, 0], [0, 0, 7], [-1, 0, 0], [1, 0], [[1, 0, 2]], [1.0, 0.0, 2.0], "abc"],
)
def test_bad_actions_raise(action):
    env = gym.make(IDS["assembly"], structure="5")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


def test_infeasible_action_is_flagged_no_op():
    env = gym.make(IDS["assembly"], structure="5")
    obs, _ = env.reset(seed=0)
    obs2, reward, terminated, truncated, info = env.step(np.array([1, 0, 0]))  # goal is (0, 2)
    assert info == {"effective": False} and reward == 0.0
    assert (obs2 == obs).all() and not terminated and not truncated
    _, reward, *_, info = env.step([1, 0, 2])
    assert info == {"effective": True} and reward == pytest.approx(0.1)


def test_augmented_action_only_on_successful_removal():
    env = gym.make(IDS["disassembly"], structure="5")
    env.reset(seed=0)
    *_, info = env.step([1, 0, 0])  # brick 3 sits on brick 1
    assert info == {"effective": False}
    *_, info = env.step([3, 0, 0])
    assert info == {"effective": True, "augmented_action": (3, 1, 3)}


@pytest.mark.parametrize("mask", ["none", "brick", "feasible"])
@pytest.mark.parametrize("direction", sorted(IDS))
def test_action_masks_format(direction, mask):
    env = face(direction, structure="5", mask=mask)
    env.reset(seed=0)
    masks = env.action_masks()
    assert masks.shape == (5 + 5 + 7,) and masks.dtype == bool
    joint = env.joint_action_mask()
    assert joint.shape == (5, 5, 7)
    expected = [joint.any(axis=(1, 2)), joint.any(axis=(0, 2)), joint.any(axis=(0, 1))]
    np.testing.assert_array_equal(masks, np.concatenate(expected))
    if mask == "none":
        assert masks.all()
    elif mask == "brick":  # every brick but the base is loose (assembly) or connected
        np.testing.assert_array_equal(masks[:5], [False, True, True, True, True])
    elif direction == "disassembly":
        np.testing.assert_array_equal(masks[:5], [False, False, False, True, True])  # leaves 3, 4
        np.testing.assert_array_equal(masks[5:10], [False, True, True, False, False])
        np.testing.assert_array_equal(masks[10:], [0, 0, 0, 1, 0, 1, 0])


def test_masked_random_play_completes():
    """A random agent restricted to the feasible mask's support never wastes a removal."""
    env = face("disassembly", structure="25", mask="feasible")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(24):
        allowed = np.argwhere(env.joint_action_mask())
        _, _, terminated, _, info = env.step(allowed[rng.integers(len(allowed))])
        assert info["effective"] and not terminated
    _, reward, terminated, _, info = env.step([0, 0, 0])  # the reference's extra final step
    assert terminated and reward == 0.0 and not info["effective"]


@pytest.mark.skipif(not HAVE_RENDER, reason="reverse_rl.env.render is not there yet")
@pytest.mark.parametrize("direction", sorted(IDS))
def test_render(direction):
    text = gym.make(IDS[direction], structure="5", render_mode="ansi")
    text.reset(seed=0)
    picture = text.render()
    assert isinstance(picture, str) and picture.strip()
    rgb = gym.make(IDS[direction], structure="5", render_mode="rgb_array")
    rgb.reset(seed=0)
    image = rgb.render()
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3


def test_unknown_render_mode_raises():
    from reverse_rl.env.gym import BrickAssemblyGymEnv

    with pytest.raises(ValueError, match="render_mode"):
        BrickAssemblyGymEnv(render_mode="human")


# -- the face equals the core ----------------------------------------------------------------


@cache
def core_rollout(direction: str, rules: str, mask: str, size: int):
    """A jitted ``(params, actions[T, 3]) -> (first timestep, states, timesteps)`` of the core."""
    env = make(direction, "5", rules=rules, mask=mask, max_bricks=size)[0]

    def run(params, actions):
        def body(state, action):
            state, ts = env.step(state, action, params)
            return state, (state, ts)

        state, first = env.reset(jax.random.key(0), params)
        return first, *jax.lax.scan(body, state, actions)[1]

    return jax.jit(run)


# 20 examples: each steps two faces from Python (one jitted call a step); the rollouts of
# the core they are checked against compile once per (direction, rules, mask).
@settings(max_examples=20, deadline=None)
@given(
    direction=st.sampled_from(sorted(IDS)),
    rules=st.sampled_from(["reference", "physical"]),
    mask=st.sampled_from(["none", "brick", "feasible"]),
    n=st.integers(2, PAD),
    structure_seed=st.integers(0, 2**16),
    action_seed=st.integers(0, 2**16),
    max_steps=st.integers(1, 40),
    greedy=st.sampled_from([0.0, 0.5, 0.9]),
)
def test_face_matches_core(
    direction, rules, mask, n, structure_seed, action_seed, max_steps, greedy
):
    steps = 40
    structure = random_structure(n, structure_seed)
    env = face(direction, structure=structure, rules=rules, mask=mask, max_steps=max_steps)
    rng = np.random.default_rng(action_seed)
    # A twin with the feasible mask steers part of the actions, so that episodes progress.
    guide = face(direction, structure=structure, rules=rules, mask="feasible")
    record = []
    obs, _ = env.reset(seed=action_seed)
    guide.reset()
    for _ in range(steps):
        loose = [b for b in range(1, n) if guide.state.parent[b] < 0]
        u = rng.random()
        if u < greedy / 2 and direction == "assembly" and loose:
            b = loose[rng.integers(len(loose))]
            action = np.array([b, structure.parent[b], structure.position[b]])
        elif u < greedy:
            allowed = np.argwhere(guide.joint_action_mask())
            action = allowed[rng.integers(len(allowed))]
        else:
            action = rng.integers(0, [n, n, 7])
        joint, marginals = env.joint_action_mask().copy(), env.action_masks()
        out = env.step(action)
        guide.step(action)
        record.append((action, joint, marginals, obs, *out, env.core_state()))
        obs = out[0]
        if out[2] or out[3]:
            break
    event("terminated" if record[-1][6] else "truncated" if record[-1][7] else "running")

    params = make_params(load(structure), max_bricks=PAD, max_steps=max_steps)
    actions = np.zeros((steps, 3), dtype=np.int32)
    actions[: len(record)] = [r[0] for r in record]
    first, states, ts = core_rollout(direction, rules, mask, PAD)(params, jnp.asarray(actions))
    features = np.asarray(ts.observation.features)
    core_mask = np.asarray(ts.observation.action_mask)
    first_mask = np.asarray(first.observation.action_mask)
    for t, step in enumerate(record):
        _, joint, marginals, before, after, reward, terminated, truncated, info, state = step
        mask_before = first_mask if t == 0 else core_mask[t - 1]
        np.testing.assert_array_equal(joint, mask_before[:n, :n])
        expected = [
            mask_before[:n, :n].any(axis=(1, 2)),
            mask_before[:n, :n].any(axis=(0, 2)),
            mask_before[:n, :n].any(axis=(0, 1)),
        ]
        np.testing.assert_array_equal(marginals, np.concatenate(expected))
        np.testing.assert_array_equal(after, features[t, : 3 * n], err_msg=f"step {t}")
        assert (features[t, 3 * n :].reshape(-1, 3) == [0, -1, -1]).all()
        assert reward == float(ts.reward[t])
        assert terminated is bool(ts.terminated[t]) and truncated is bool(ts.truncated[t])
        assert info["effective"] is bool(ts.extras["effective"][t])
        augmented = tuple(int(v) for v in ts.extras["augmented_action"][t])
        if direction == "disassembly" and info["effective"]:
            assert info["augmented_action"] == augmented
        else:
            assert "augmented_action" not in info
        assert int(states.step_count[t]) == t + 1 == int(state.step_count)
        np.testing.assert_array_equal(state.parent, states.parent[t, :n])
        np.testing.assert_array_equal(state.position, states.position[t, :n])
        assert len(before) == 3 * n


@pytest.mark.parametrize("rules", ["reference", "physical"])
@pytest.mark.parametrize("direction", sorted(IDS))
def test_face_matches_auto_reset_core_on_preset(direction, rules):
    """Same actions, same trajectory, across episode ends, on an unpadded preset."""
    steps = 300
    core, params = make(direction, "5", rules=rules, mask="feasible")
    wrapped = AutoReset(core)
    env = face(direction, structure="5", rules=rules, mask="feasible")
    rng = np.random.default_rng(1)
    env.reset(seed=1)
    record = []
    for _ in range(steps):
        allowed = np.argwhere(env.joint_action_mask())
        if rng.random() < 0.7:
            action = allowed[rng.integers(len(allowed))]
        else:
            action = rng.integers(0, [5, 5, 7])
        masks = env.action_masks()
        out = env.step(action)
        record.append((action, masks, *out))
        if out[2] or out[3]:
            out = (env.reset()[0], *out[1:])
        record[-1] = (*record[-1], out[0])

    def run(key, actions):
        def body(state, action):
            state, ts = wrapped.step(state, action, params)
            return state, ts

        state, _ = wrapped.reset(key, params)
        return jax.lax.scan(body, state, actions)[1]

    ts = jax.jit(run)(env.key, jnp.asarray(np.array([r[0] for r in record], dtype=np.int32)))
    assert sum(bool(d) for d in np.asarray(ts.done)) >= 3, "the test should cross episode ends"
    for t, (_, _, final, reward, terminated, truncated, info, next_obs) in enumerate(record):
        np.testing.assert_array_equal(final, ts.extras["final_observation"].features[t])
        np.testing.assert_array_equal(next_obs, ts.observation.features[t])
        assert reward == float(ts.reward[t])
        assert info["effective"] == bool(ts.extras["effective"][t])
        assert terminated == bool(ts.terminated[t]) and truncated == bool(ts.truncated[t])


def test_constructing_a_face_leaves_jax_unstarted_so_vector_envs_fork_safely():
    # In a fresh interpreter: Gymnasium's async vector env builds one environment in the
    # parent to read its spaces, then forks its workers; with JAX's runtime started in
    # the parent, the fork warns (and can hang). Warnings are errors here.
    code = (
        "import gymnasium as gym, reverse_rl\n"
        "from jax._src import xla_bridge\n"
        "gym.make('reverse_rl/BrickAssembly-v0', structure='5')\n"
        "assert not xla_bridge._backends, 'gym.make started JAX'\n"
        "make = lambda: gym.make('reverse_rl/BrickDisassembly-v0', structure='5')\n"
        "envs = gym.vector.AsyncVectorEnv([make, make], context='fork')\n"
        "assert not xla_bridge._backends, 'the vector env started JAX in the parent'\n"
        "obs, _ = envs.reset(seed=0)\n"
        "_, reward, *_ = envs.step(envs.action_space.sample())\n"
        "envs.close()\n"
        "assert obs.shape == (2, 15) and reward.shape == (2,)\n"
    )
    done = subprocess.run(
        [sys.executable, "-W", "error::RuntimeWarning", "-c", code],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
