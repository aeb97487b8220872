"""A native Gymnasium vector env over the vmapped gripper core.

``gymnasium.make_vec("reverse_rl/GripperAssembly-v0", num_envs=K,
vectorization_mode="vector_entry_point", structure="5", rules="physical",
max_steps=None, max_bricks=None, **numbers)`` (and ``GripperDisassembly-v0``) gives a
:class:`GripperVectorEnv`: ``K`` copies of the task stepped by one jitted, vmapped call
of the core under :class:`~reverse_rl.env.wrappers.AutoReset`, numpy arrays in and out.
The states stay on the JAX device between calls.

Autoreset is Gymnasium's ``SAME_STEP`` mode, as in the brick world's vector env
(:mod:`reverse_rl.env.vector`): on the step that ends an episode the returned
observation is the next episode's first; ``info["final_obs"]`` (an object array,
``None`` where no episode ended; ``info["_final_obs"]`` marks where one did) holds the
observation the step led to and ``info["final_info"]`` that step's info.

Keys: ``reset(seed=s)`` starts copy ``i`` from ``jax.random.key(s + i)``, and every
later episode of a copy from the key its previous episode handed on
(:func:`~reverse_rl.gripper.gym.episode_start`), so the copies walk the episodes of
Gymnasium's ``SyncVectorEnv`` over the single face seeded the same way
(tests/test_gripper_gym.py checks it step by step).
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from reverse_rl.env.vector import same_step_returns
from reverse_rl.env.wrappers import AutoReset, AutoResetState
from reverse_rl.gripper.gym import (
    ACTION_SIZE,
    check_action,
    episode_start,
    make_task,
    observation_space,
)

__all__ = [
    "GripperAssemblyVectorEnv",
    "GripperDisassemblyVectorEnv",
    "GripperVectorEnv",
]

SEED_LIMIT = 2**32
"""Seeds of the copies, ``s .. s + K - 1``, are uint32."""


def _fresh(env: AutoReset, params: Any, key: jax.Array) -> AutoResetState:
    state, key = episode_start(env.env, params, key)
    return AutoResetState(state, jnp.float32(0.0), jnp.int32(0), key)


def _pick(where: jax.Array, new: Any, old: Any) -> Any:
    def one(a: jax.Array, b: jax.Array) -> jax.Array:
        return jnp.where(where.reshape(where.shape + (1,) * (a.ndim - 1)), a, b)

    return jax.tree.map(one, new, old)


def _observe(env: AutoReset, state: AutoResetState, params: Any) -> jax.Array:
    return jax.vmap(env.observe, in_axes=(0, None))(state.env_state, params).features


def _seeded(
    env: AutoReset, state: Any, seeds: jax.Array, where: jax.Array, params: Any
) -> tuple[AutoResetState, jax.Array]:
    """Copies marked by ``where`` start from ``key(seeds[i])``; ``state`` None: all."""
    keys = jax.vmap(jax.random.key)(seeds)
    fresh = jax.vmap(_fresh, in_axes=(None, None, 0))(env, params, keys)
    state = fresh if state is None else _pick(where, fresh, state)
    return state, _observe(env, state, params)


def _chained(
    env: AutoReset, state: AutoResetState, where: jax.Array, params: Any
) -> tuple[AutoResetState, jax.Array]:
    """Copies marked by ``where`` start their next episode from their own key."""
    fresh = jax.vmap(_fresh, in_axes=(None, None, 0))(env, params, state.key)
    state = _pick(where, fresh, state)
    return state, _observe(env, state, params)


def _step(
    env: AutoReset, state: AutoResetState, actions: jax.Array, params: Any
) -> tuple[AutoResetState, dict[str, jax.Array]]:
    state, ts = jax.vmap(env.step, in_axes=(0, 0, None))(state, actions, params)
    return state, {
        "obs": ts.observation.features,
        "reward": ts.reward,
        "terminated": ts.terminated,
        "truncated": ts.truncated,
        "effective": ts.extras["effective"],
        "task_reward": ts.extras["task_reward"],
        "final_obs": ts.extras["final_observation"].features,
    }


# The wrapped core is static: vector envs of one configuration share these programs.
_seeded_jit = jax.jit(_seeded, static_argnums=0)
_chained_jit = jax.jit(_chained, static_argnums=0)
_step_jit = jax.jit(_step, static_argnums=0)


class GripperVectorEnv(VectorEnv):
    """``num_envs`` copies of one gripper task behind Gymnasium's vector API; see the
    module docstring.

    Spaces are the single face's, batched: observations float32 ``[K, F]``, actions
    ``Box([-1, 1])`` ``[K, 3]``. ``step`` returns rewards float64 ``[K]`` and
    ``terminated``/``truncated`` bool ``[K]``; ``info["task_reward"]`` (float64 ``[K]``)
    and ``info["effective"]`` (bool ``[K]``) are the single face's, for the copies
    whose episode goes on (``final_info`` has them for those that ended).
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}  # noqa: RUF012
    direction: ClassVar[str] = ""

    def __init__(self, num_envs: int = 1, **settings: Any):
        """``settings``: the single face's, the keywords of
        :func:`~reverse_rl.gripper.gym.make_task`."""
        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        core, self.params = make_task(self.direction, **settings)
        self.env = AutoReset(core)  # type: ignore[arg-type]
        """The wrapped functional core, stepped vmapped."""
        self.num_envs = num_envs
        self.single_action_space = gymnasium.spaces.Box(-1.0, 1.0, (ACTION_SIZE,), np.float32)
        self.single_observation_space = observation_space(core, self.params)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self._state: Any = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start every episode, or, with ``options={"reset_mask": bool [K]}``, those marked.

        ``seed`` (an int): copy ``i`` starts from ``jax.random.key(seed + i)``; without
        one, each copy starts its next episode from its own key (the first reset without
        a seed draws one from :attr:`np_random`). A list of seeds is refused.
        """
        if seed is not None and (
            not isinstance(seed, (int, np.integer)) or isinstance(seed, bool)
            or not 0 <= seed <= SEED_LIMIT - self.num_envs
        ):  # fmt: skip
            raise ValueError(
                f"seed must be None or an int from 0 to {SEED_LIMIT - self.num_envs} "
                f"(copy i is seeded seed + i), got {seed!r}"
            )
        super().reset(seed=seed)
        where = np.ones(self.num_envs, dtype=bool)
        mask = (options or {}).get("reset_mask")
        if mask is not None:
            where = np.asarray(mask)
            if where.shape != (self.num_envs,) or where.dtype != np.bool_:
                raise ValueError(
                    f"reset_mask must be bool [{self.num_envs}], got {where.dtype} {where.shape}"
                )
            if self._state is None:
                raise ValueError("reset_mask needs a first reset of every copy")
        if seed is None and self._state is None:
            seed = int(self.np_random.integers(SEED_LIMIT - self.num_envs))
        if seed is not None:
            seeds = np.arange(seed, seed + self.num_envs, dtype=np.uint32)
            # Without a mask every copy starts afresh: one program for every such reset.
            old = None if mask is None else self._state
            self._state, obs = _seeded_jit(self.env, old, seeds, where, self.params)
        else:
            self._state, obs = _chained_jit(self.env, self._state, where, self.params)
        return np.array(obs), {}

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every copy with its ``(vx, vz, grip)``; episodes that end start again in
        the same step (``SAME_STEP`` autoreset).

        Raises ``ValueError`` for actions of the wrong shape or dtype, NaN or infinity,
        or outside ``[-1, 1]``, and ``RuntimeError`` before the first :meth:`reset`.
        """
        k = self.num_envs
        a = check_action(actions, (k, ACTION_SIZE), f"actions are {k} x 3 numbers", "actions")
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        self._state, out = _step_jit(self.env, self._state, a, self.params)
        return same_step_returns(jax.device_get(out), self._step_info)

    @staticmethod
    def _step_info(out: dict[str, np.ndarray], where: np.ndarray) -> dict[str, Any]:
        return {
            "task_reward": out["task_reward"].astype(np.float64),
            "_task_reward": where,
            "effective": out["effective"],
            "_effective": where,
        }


class GripperAssemblyVectorEnv(GripperVectorEnv):
    """The vector env of ``reverse_rl/GripperAssembly-v0``."""

    direction = "assembly"


class GripperDisassemblyVectorEnv(GripperVectorEnv):
    """The vector env of ``reverse_rl/GripperDisassembly-v0``."""

    direction = "disassembly"
