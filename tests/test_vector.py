"""The native vector env: Gymnasium's vector API contract, and equality with
``SyncVectorEnv`` over the single env in the same autoreset mode."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, VectorEnv

import reverse_rl  # noqa: F401  (registers the ids)
from reverse_rl.env.vector import BrickVectorEnv

IDS = {"assembly": "reverse_rl/BrickAssembly-v0", "disassembly": "reverse_rl/BrickDisassembly-v0"}


def vector(direction: str, num_envs: int, **kwargs) -> BrickVectorEnv:
    env = gym.make_vec(
        IDS[direction], num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs
    )
    assert isinstance(env, BrickVectorEnv)
    return env


@pytest.mark.parametrize("direction", sorted(IDS))
def test_make_vec_gives_the_native_vector_env(direction):
    env = vector(direction, 6, structure="10", mask="feasible")
    assert isinstance(env, VectorEnv) and env.num_envs == 6
    assert env.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    assert env.single_action_space == gym.spaces.MultiDiscrete([10, 10, 7])
    assert env.action_space.shape == (6, 3)
    assert env.single_observation_space.shape == (30,)
    assert env.observation_space.shape == (6, 30)
    obs, info = env.reset(seed=1)
    assert obs.dtype == np.float32 and obs.shape == (6, 30) and info == {}
    assert env.observation_space.contains(obs)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    assert reward.shape == (6,) and reward.dtype == np.float64
    assert terminated.dtype == np.bool_ and truncated.dtype == np.bool_
    assert terminated.shape == truncated.shape == (6,)
    assert info["effective"].shape == (6,) and info["_effective"].all()
    assert env.action_masks().shape == (6, 27) and env.action_masks().dtype == np.bool_
    assert env.joint_action_masks().shape == (6, 10, 10, 7)
    env.close()
    assert env.closed


@pytest.mark.parametrize("direction", sorted(IDS))
def test_same_arrays_as_sync_vector_env_over_the_single_env(direction):
    """Every step's observations, rewards, flags, final observations, effects and masks
    are the single env's, vectorized by Gymnasium in ``SAME_STEP`` mode."""
    k, kwargs = 5, {"structure": "5", "mask": "feasible", "max_steps": 12}
    ours = vector(direction, k, **kwargs)
    sync = gym.make_vec(
        IDS[direction], num_envs=k, vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP}, **kwargs,
    )  # fmt: skip
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(ours.reset(seed=0)[0], sync.reset(seed=0)[0])
    ended = 0
    for _ in range(60):
        # Mostly allowed actions, so that episodes end by termination as well as truncation.
        masks = ours.joint_action_masks()
        singles = [e.unwrapped.joint_action_mask() for e in sync.envs]
        np.testing.assert_array_equal(masks, np.stack(singles))
        np.testing.assert_array_equal(
            ours.action_masks(), np.stack([e.unwrapped.action_masks() for e in sync.envs])
        )
        allowed = [np.argwhere(m) for m in masks]
        actions = np.stack([a[rng.integers(len(a))] for a in allowed])
        random = rng.integers(0, [5, 5, 7], size=(k, 3))
        actions = np.where(rng.random((k, 1)) < 0.8, actions, random)
        a, b = ours.step(actions), sync.step(actions)
        for x, y in zip(a[:4], b[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        done = a[2] | a[3]
        # Copies that ended report their reset's info; the step's is in final_info.
        assert a[4]["_effective"].tolist() == (~done).tolist()
        if "effective" in b[4]:
            live = b[4]["_effective"]
            np.testing.assert_array_equal(a[4]["effective"][live], b[4]["effective"][live])
        if done.any():
            ended += int(done.sum())
            np.testing.assert_array_equal(a[4]["_final_obs"], b[4]["_final_obs"])
            for i in np.flatnonzero(done):
                np.testing.assert_array_equal(a[4]["final_obs"][i], b[4]["final_obs"][i])
            final, theirs = a[4]["final_info"], b[4]["final_info"]
            assert final["_effective"].tolist() == theirs["_effective"].tolist() == done.tolist()
            np.testing.assert_array_equal(final["effective"][done], theirs["effective"][done])
        else:
            assert "final_obs" not in a[4]
        if direction == "disassembly":
            eff = a[4]["effective"]
            assert (a[4]["augmented_action"][~eff] == -1).all()
            for i in np.flatnonzero(a[4]["_augmented_action"]):
                assert tuple(a[4]["augmented_action"][i]) == b[4]["augmented_action"][i]
    assert ended >= k  # both kinds of ending were seen, in every copy
    assert a[2].dtype == b[2].dtype


@pytest.mark.parametrize("effects", [{}, {"slip": 0.3, "drag": 0.2}])
def test_seeding_and_partial_reset(effects):
    env = vector("assembly", 4, structure="5", **effects)
    actions = np.random.default_rng(1).integers(0, [5, 5, 7], size=(30, 4, 3))

    def trajectory(seed: int) -> list[np.ndarray]:
        out = [env.reset(seed=seed)[0]]
        for a in actions:
            out.extend(env.step(a)[:2])
        return out

    first, again = trajectory(7), trajectory(7)
    for x, y in zip(first, again, strict=True):
        np.testing.assert_array_equal(x, y)
    assert env.np_random_seed == 7
    if effects:
        return
    # Only the marked copies start over.
    start, _ = env.reset(seed=0)
    goal = (1, int(env.params.goal_parent[1]), int(env.params.goal_position[1]))
    moved, reward, *_ = env.step(np.array([goal] * 4))
    assert (reward > 0).all()
    assert not np.array_equal(moved, start)
    obs, _ = env.reset(options={"reset_mask": np.array([True, False, True, False])})
    np.testing.assert_array_equal(obs[[0, 2]], start[[0, 2]])
    np.testing.assert_array_equal(obs[[1, 3]], moved[[1, 3]])


def test_bad_input_is_refused():
    env = vector("assembly", 3, structure="5")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((3, 3), dtype=np.int64))
    env.reset()
    with pytest.raises(ValueError, match="3 x 3 integers"):
        env.step(np.zeros((2, 3), dtype=np.int64))
    with pytest.raises(ValueError, match="3 x 3 integers"):
        env.step(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="out of range"):
        env.step(np.array([[5, 0, 0]] * 3))
    with pytest.raises(ValueError, match="num_envs"):
        vector("assembly", 0, structure="5")
