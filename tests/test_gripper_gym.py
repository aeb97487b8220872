"""The gripper world's Gymnasium faces: API checkers, keywords, a scripted episode, the
native vector env against ``SyncVectorEnv`` over the single face, bad input, and SB3."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, VectorEnv

import reverse_rl  # noqa: F401  (registers the ids)
from reverse_rl.gripper.gym import GripperAssemblyGymEnv
from reverse_rl.gripper.types import GLOBAL_FEATURES, SCALE, feature_size
from reverse_rl.gripper.vector import GripperVectorEnv

IDS = {
    "assembly": "reverse_rl/GripperAssembly-v0",
    "disassembly": "reverse_rl/GripperDisassembly-v0",
}
DIRECTIONS = sorted(IDS)
FIVE = feature_size(5)
"""Observation length of preset 5, unpadded."""
K = 4
"""Copies of every vector env here: one compiled program per direction."""


def vector(direction: str, num_envs: int, **kwargs) -> GripperVectorEnv:
    env = gym.make_vec(
        IDS[direction], num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs
    )
    assert isinstance(env, GripperVectorEnv)
    return env


# -- a scripted gripper, from the observation alone --------------------------------------------


def scripted(obs: np.ndarray, direction: str, max_move: float, z_hi: float) -> np.ndarray:
    """float32 [3]: an action that finishes the task from the core's features: the tip
    travels at the top of the workspace, over a target, down onto it; closes on a brick
    (the highest one it should move, or the tray's), opens over the tray or on the lowest
    open goal slot."""
    _, gz, closed, holding, _, to_tray = obs[:GLOBAL_FEATURES]
    per = obs[GLOBAL_FEATURES:].reshape(-1, 10)
    grip = 1.0 if closed else -1.0
    if closed and not holding:  # a grasp that caught nothing
        return np.array([0.0, 0.0, -1.0], np.float32)
    # Bricks to pick up: any solid one but the base in disassembly, loose ones in assembly
    # (dropped off their slot); the highest first, whose top is free.
    wanted = per[:, 1] + per[:, 2] if direction == "disassembly" else per[:, 2]
    solid = np.flatnonzero(wanted > 0)
    solid = solid[solid > 0]
    if not holding and len(solid):
        i = solid[np.argmax(per[solid, 6])]
        target, done = (per[i, 5], per[i, 6]), False
    elif direction == "disassembly":
        if not holding:  # nothing left to take
            return np.array([0.0, 0.0, grip], np.float32)
        target, done = (to_tray + 0.1, z_hi / SCALE - gz), to_tray <= -0.05
    elif not holding:
        target, done = (to_tray + 0.1, 0.0), to_tray <= 0.0
    else:
        open_slots = np.flatnonzero((per[:, 0] > 0) & (per[:, 9] == 0))
        open_slots = open_slots[open_slots > 0]
        i = open_slots[np.argmin(per[open_slots, 8])]
        target, done = (per[i, 7], per[i, 8]), False
    dx, dz = target[0] * SCALE, target[1] * SCALE
    if done or (abs(dx) < 1e-4 and abs(dz) < 1e-4):
        return np.array([0.0, 0.0, -grip], np.float32)  # close on it, or let go
    step = 1.0 / max_move
    if abs(dx) >= 1e-4 and gz * SCALE < z_hi - 1e-4:  # up first, then across, then down
        return np.array([0.0, 1.0, grip], np.float32)
    if abs(dx) >= 1e-4:
        return np.array([np.clip(dx * step, -1, 1), 0.0, grip], np.float32)
    return np.array([0.0, np.clip(dz * step, -1, 1), grip], np.float32)


def script_for(env) -> tuple[float, float]:
    params = env.unwrapped.params
    return float(params.max_move), float(params.z_hi)


# -- API checkers ------------------------------------------------------------------------------


@pytest.mark.parametrize("direction", DIRECTIONS)
def test_gymnasium_check_env(direction):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(IDS[direction], structure="5")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's complaints are warnings: none allowed
        check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize("direction", DIRECTIONS)
def test_sb3_check_env(direction):
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make(IDS[direction], structure="5"), warn=True)
    # SB3 advises normalizing unbounded observations; anything else is a fault.
    assert all("observation" in str(w.message).lower() for w in caught), [
        str(w.message) for w in caught
    ]


def test_spaces():
    for direction in DIRECTIONS:
        env = gym.make(IDS[direction], structure="5")
        assert env.action_space == gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        space = env.observation_space
        assert space.shape == (FIVE,) and space.dtype == np.float32
        obs, info = env.reset(seed=0)
        assert obs.dtype == np.float32 and obs.shape == (FIVE,) and info == {}
        assert space.contains(obs)


def test_make_takes_the_core_keywords():
    numbers = {
        "reward": 0.2, "max_move": 0.25, "grasp_tolerance": 0.4, "snap_tolerance": 0.2,
        "reach_shaping": 1.0, "carry_shaping": 0.5,
    }  # fmt: skip
    env = gym.make(IDS["assembly"], structure="5", max_steps=7, **numbers)
    params = env.unwrapped.params
    for name, value in numbers.items():
        assert float(getattr(params, name)) == pytest.approx(value), name
    assert int(params.max_steps) == 7 and int(params.n_bricks) == 5
    obs, _ = env.reset(seed=3)
    # The tip starts in the tray zone, right of everything: a full step left moves it
    # by max_move; the reach shaping pays (or charges) for its distance to the middle of
    # the tray zone.
    moved, reward, terminated, truncated, info = env.step(np.array([-1.0, 0.0, -1.0]))
    assert moved[0] == pytest.approx(obs[0] - 0.25 / SCALE, abs=1e-6)
    assert info == {"task_reward": 0.0, "effective": True}
    middle = (float(params.tray_x0) + float(params.x_hi)) / 2 / SCALE
    assert reward == pytest.approx(-(abs(middle - moved[0]) - abs(middle - obs[0])), abs=1e-6)
    env.step(np.array([-1.0, 0.0, -1.0]))
    _, reward, *_ = env.step(np.array([-1.0, 0.0, -1.0]))  # now out of the tray zone
    assert reward == pytest.approx(-0.25 / SCALE, abs=1e-6)
    assert not terminated and not truncated
    for t in range(4, 8):
        _, _, terminated, truncated, info = env.step(np.zeros(3, np.float32))
        assert truncated == (t == 7) and not terminated
        assert info["effective"] is False


def test_default_max_steps_and_padding():
    env = gym.make(IDS["disassembly"], structure="5", max_bricks=7)
    assert int(env.unwrapped.params.max_steps) == 100 * 4
    assert env.observation_space.shape == (feature_size(7),)
    obs, _ = env.reset(seed=0)
    padding = obs[GLOBAL_FEATURES:].reshape(7, 10)[5:]
    assert (padding == 0).all()


@pytest.mark.parametrize("direction", DIRECTIONS)
def test_a_scripted_gripper_finishes_the_task(direction):
    env = gym.make(IDS[direction], structure="5", max_steps=2000)
    max_move, z_hi = script_for(env)
    obs, _ = env.reset(seed=1)
    task = 0.0
    for t in range(2000):  # noqa: B007  (t is reported below)
        obs, reward, terminated, truncated, info = env.step(
            scripted(obs, direction, max_move, z_hi)
        )
        assert reward == info["task_reward"]  # no shaping by default
        assert env.observation_space.contains(obs)
        task += info["task_reward"]
        if terminated or truncated:
            break
    assert terminated and not truncated, f"stopped after {t + 1} steps"
    assert task == pytest.approx(0.1 * 4)
    flags = obs[GLOBAL_FEATURES:].reshape(5, 10)
    if direction == "assembly":
        assert flags[1:, 9].all() and flags[1:, 1].all()  # every slot filled, by placed bricks
    else:
        assert flags[1:, 4].all() and obs[4] == pytest.approx(4 / 5)  # all in the tray


# -- the vector env --------------------------------------------------------------------------


@pytest.mark.parametrize("direction", DIRECTIONS)
def test_make_vec_gives_the_native_vector_env(direction):
    padded = vector(direction, K, structure="5", max_bricks=7, max_steps=9, max_move=0.3)
    assert padded.single_observation_space.shape == (feature_size(7),)
    assert int(padded.params.max_steps) == 9 and float(padded.params.max_move) == pytest.approx(0.3)
    env = vector(direction, K, structure="5")
    assert isinstance(env, VectorEnv) and env.num_envs == K
    assert env.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    assert env.single_action_space == gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    assert env.action_space.shape == (K, 3)
    assert env.single_observation_space == gym.make(IDS[direction]).observation_space
    assert env.observation_space.shape == (K, FIVE)
    obs, info = env.reset(seed=1)
    assert obs.dtype == np.float32 and obs.shape == (K, FIVE) and info == {}
    assert len({tuple(row[:2]) for row in obs}) == K  # each copy's tip starts elsewhere
    env.action_space.seed(0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    assert reward.shape == (K,) and reward.dtype == np.float64
    assert terminated.dtype == np.bool_ and truncated.dtype == np.bool_
    assert info["effective"].shape == (K,) and info["_effective"].all()
    assert info["task_reward"].dtype == np.float64
    env.close()
    assert env.closed


@pytest.mark.parametrize("direction", DIRECTIONS)
def test_same_arrays_as_sync_vector_env_over_the_single_env(direction):
    """Same seeds, same actions: every step's observations, rewards, flags, final
    observations and infos are the single face's vectorized by Gymnasium (SAME_STEP),
    through episodes that end by termination and by truncation."""
    k, kwargs = K, {"structure": "5", "max_steps": 130, "max_move": 1.0}
    ours = vector(direction, k, **kwargs)
    sync = gym.make_vec(
        IDS[direction], num_envs=k, vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP}, **kwargs,
    )  # fmt: skip
    max_move, z_hi = script_for(sync.envs[0])
    obs, _ = ours.reset(seed=5)
    np.testing.assert_array_equal(obs, sync.reset(seed=5)[0])
    rng = np.random.default_rng(0)
    noise = np.array([0.0, 0.05, 1.0, 0.2])  # copy 2 acts at random: it truncates
    ends = {"terminated": 0, "truncated": 0}
    for _ in range(300):
        actions = np.stack([scripted(o, direction, max_move, z_hi) for o in obs])
        random = rng.uniform(-1, 1, size=(k, 3)).astype(np.float32)
        actions = np.where(rng.random((k, 1)) < noise[:, None], random, actions)
        a, b = ours.step(actions), sync.step(actions)
        for x, y in zip(a[:4], b[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        obs, done, info, theirs = a[0], a[2] | a[3], a[4], b[4]
        ends["terminated"] += int(a[2].sum())
        ends["truncated"] += int(a[3].sum())
        for name in ("task_reward", "effective"):
            # Copies that ended report their reset's info; the step's is in final_info.
            assert info[f"_{name}"].tolist() == (~done).tolist()
            live = ~done
            if live.any():
                np.testing.assert_array_equal(info[name][live], theirs[name][live])
        if done.any():
            np.testing.assert_array_equal(info["_final_obs"], theirs["_final_obs"])
            for i in np.flatnonzero(done):
                np.testing.assert_array_equal(info["final_obs"][i], theirs["final_obs"][i])
            for name in ("task_reward", "effective"):
                final, other = info["final_info"], theirs["final_info"]
                assert final[f"_{name}"].tolist() == other[f"_{name}"].tolist()
                np.testing.assert_array_equal(final[name][done], other[name][done])
        else:
            assert "final_obs" not in info
    assert ends["terminated"] >= 3 and ends["truncated"] >= 2, ends


def test_seeding_and_partial_reset_match_sync():
    k, kwargs = K, {"structure": "5"}
    ours = vector("disassembly", k, **kwargs)
    sync = gym.make_vec(
        IDS["disassembly"], num_envs=k, vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP}, **kwargs,
    )  # fmt: skip
    first = ours.reset(seed=11)[0]
    np.testing.assert_array_equal(first, ours.reset(seed=11)[0])
    assert not np.array_equal(first, ours.reset(seed=12)[0])
    np.testing.assert_array_equal(ours.reset(seed=11)[0], sync.reset(seed=11)[0])
    actions = np.tile(np.array([0.5, -1.0, -1.0], np.float32), (k, 1))
    moved = ours.step(actions)[0]
    np.testing.assert_array_equal(moved, sync.step(actions)[0])
    mask = np.array([True, False, True, False])
    # The marked copies start their next episode (from the key the last one handed on).
    obs = ours.reset(options={"reset_mask": mask})[0]
    np.testing.assert_array_equal(obs, sync.reset(options={"reset_mask": mask})[0])
    np.testing.assert_array_equal(obs[~mask], moved[~mask])
    assert not np.array_equal(obs[mask], first[mask])  # a new episode, a new start
    np.testing.assert_array_equal(ours.reset()[0], sync.reset()[0])


# -- bad input ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("action", "fault"),
    [
        ([1.5, 0.0, 0.0], r"\[-1, 1\]"),
        ([0.0, -1.01, 0.0], r"\[-1, 1\]"),
        ([2, 0, 0], r"\[-1, 1\]"),
        ([np.nan, 0.0, 0.0], "finite"),
        ([0.0, 0.0, np.inf], "finite"),
        ([0.0, 0.0], "shape"),
        ([[0.0, 0.0, 0.0]], "shape"),
        ("abc", "dtype"),
        ([True, False, True], "dtype"),
    ],
)
def test_bad_actions_raise_one_clear_line(action, fault):
    env = gym.make(IDS["assembly"], structure="5")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=fault) as error:
        env.step(action)
    message = str(error.value)
    assert "\n" not in message and "action" in message and "(vx, vz, grip)" in message


def test_vector_bad_input_is_refused():
    env = vector("assembly", K, structure="5")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((K, 3), np.float32))
    env.reset(seed=0)
    actions = np.zeros((K, 3), np.float32)
    actions[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"finite; got \[0.0, 0.0, nan\] for copy 1"):
        env.step(actions)
    actions[1, 2] = -3.0
    with pytest.raises(ValueError, match=r"\[-1, 1\]; got .* for copy 1"):
        env.step(actions)
    with pytest.raises(ValueError, match=f"{K} x 3 numbers"):
        env.step(np.zeros((2, 3), np.float32))
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": np.array([True, False])})
    for seed in (-1, 2**32, [1, 2, 3], 1.5):
        with pytest.raises(ValueError, match="seed"):
            env.reset(seed=seed)
    with pytest.raises(ValueError, match="num_envs"):
        vector("assembly", 0, structure="5")


def test_other_rules_and_render_modes_are_refused():
    with pytest.raises(ValueError, match="physical"):
        gym.make(IDS["assembly"], structure="5", rules="reference")
    with pytest.raises(ValueError, match="render_mode"):
        GripperAssemblyGymEnv(structure="5", render_mode="ansi")


@pytest.mark.parametrize("direction", DIRECTIONS)
def test_render(direction):
    env = gym.make(IDS[direction], structure="5", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    for _ in range(4):
        env.step(np.array([-1.0, -1.0, -1.0], np.float32))
    later = env.render()
    assert later.shape == first.shape and not np.array_equal(later, first)  # the tip moved


# -- a learner ---------------------------------------------------------------------------------


def test_sb3_ppo_runs():
    from stable_baselines3 import PPO

    env = gym.make(IDS["disassembly"], structure="5", reach_shaping=1.0)
    model = PPO("MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=256)
    assert model.num_timesteps >= 256
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action)
