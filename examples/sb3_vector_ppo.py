"""Train sb3-contrib's MaskablePPO on the native vector env (5-brick assembly, feasible mask).

Stable-Baselines3 has its own ``VecEnv`` interface rather than Gymnasium's
``VectorEnv``; the small adapter below is all it takes, because the native env
already resets in the same step (SB3's convention) and hands out every copy's
mask at once. 20k steps cost about 170 CPU seconds on a 2-core x86_64 CPU (SB3's
update dominates; fewer --timesteps finish sooner); that budget trains the policy to
place about one brick of four, direct PPO needs more to build 5 bricks:

    python examples/sb3_vector_ppo.py --timesteps 20000
"""

from __future__ import annotations

import argparse
from typing import Any

import gymnasium as gym
import numpy as np
from sb3_contrib import MaskablePPO
from stable_baselines3.common.vec_env import VecEnv

import reverse_rl  # noqa: F401  (registers the environment ids)


class SB3VecEnv(VecEnv):
    """A Gymnasium ``SAME_STEP`` vector env (this package's native one) as an SB3 ``VecEnv``."""

    def __init__(self, env: Any):
        self.env = env
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
        self._actions: np.ndarray | None = None
        self._seed: int | None = None

    def reset(self) -> np.ndarray:
        obs, _ = self.env.reset(seed=self._seed)
        self._seed = None
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        obs, reward, terminated, truncated, info = self.env.step(self._actions)
        done = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(done):  # SB3 keeps the last observation and the cause
            infos[i]["terminal_observation"] = info["final_obs"][i]
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, reward.astype(np.float32), done, infos

    def action_masks(self) -> np.ndarray:
        return self.env.action_masks()

    def env_method(self, name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list:
        # MaskablePPO asks every copy for its mask by name; one call answers for all.
        if name == "action_masks":
            return list(self.env.action_masks())
        raise AttributeError(f"the vector env has no per-copy method {name!r}")

    def get_attr(self, name: str, indices: Any = None) -> list:
        return [getattr(self.env, name)] * self.num_envs

    def set_attr(self, name: str, value: Any, indices: Any = None) -> None:
        setattr(self.env, name, value)

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * self.num_envs

    def seed(self, seed: int | None = None) -> list[int | None]:
        self._seed = seed
        return [seed] * self.num_envs

    def close(self) -> None:
        self.env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--envs", type=int, default=16)
    parser.add_argument("--structure", default="5")
    args = parser.parse_args()

    native = gym.make_vec(
        "reverse_rl/BrickAssembly-v0", num_envs=args.envs,
        vectorization_mode="vector_entry_point", structure=args.structure, mask="feasible",
    )  # fmt: skip
    env = SB3VecEnv(native)
    model = MaskablePPO("MlpPolicy", env, n_steps=128, batch_size=256, seed=0, verbose=0)
    model.learn(total_timesteps=args.timesteps)

    # Greedy episodes on the same copies, until each has finished one.
    obs = env.reset()
    returns, finished = np.zeros(args.envs), np.zeros(args.envs, dtype=bool)
    scores = np.zeros(args.envs)
    while not finished.all():
        action, _ = model.predict(obs, action_masks=env.action_masks(), deterministic=True)
        obs, reward, done, _ = env.step(action)
        returns += reward
        scores = np.where(done & ~finished, returns, scores)
        finished |= done
        returns[done] = 0.0
    normalized = scores / (0.1 * (int(native.single_action_space.nvec[0]) - 1))
    print(f"MaskablePPO, {args.timesteps} steps on {args.envs} copies: greedy normalized "
          f"return {normalized.mean():.2f} (per copy: {np.round(normalized, 2)})")  # fmt: skip


if __name__ == "__main__":
    main()
