"""A native Gymnasium vector env over the vmapped functional core.

``gymnasium.make_vec("reverse_rl/BrickAssembly-v0", num_envs=K,
vectorization_mode="vector_entry_point", structure="10", rules="reference",
mask="none", max_steps=None, slip=0.0, drag=0.0)`` (and ``BrickDisassembly-v0``) gives a
:class:`BrickVectorEnv`: ``K`` copies of the task stepped by one jitted,
vmapped call of the core's :class:`~reverse_rl.env.wrappers.AutoReset`, with
numpy arrays in and out. The states stay on the JAX device between calls; a
step sends the actions and brings back the observations, rewards, flags and
the finished episodes' last observations.

Autoreset is Gymnasium's ``SAME_STEP`` mode (``metadata["autoreset_mode"]``),
which is what the core does: on the step that ends an episode, the returned
observation is already the next episode's first, and the observation the step
really led to is in ``info["final_obs"]`` (an object array, ``None`` where no
episode ended; ``info["_final_obs"]`` marks where one did), with that step's
info in ``info["final_info"]``. The action of every step is used; none is
swallowed by a reset. Gymnasium's own ``SyncVectorEnv`` over the single env,
in this mode, returns the same arrays (tests/test_vector.py checks it).

Masks are not computed by ``step``: :meth:`BrickVectorEnv.action_masks`
(sb3-contrib's per-branch format, ``[K, N + N + 7]``) and
:meth:`BrickVectorEnv.joint_action_masks` (``[K, N, N, 7]``) compute them for
the current states when asked, so a learner that does not use a mask does not
pay for one.

With effects (``slip``, ``drag``), each copy draws from its own episode key, which
``AutoReset`` derives from the keys of :meth:`BrickVectorEnv.reset`'s seed: the same
seed gives the same trajectories, but not the single env's (whose keys follow its own
episodes).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from reverse_rl.env import AutoReset, make
from reverse_rl.env.types import NUM_POSITIONS
from reverse_rl.rulesets import RuleSet

__all__ = ["BrickAssemblyVectorEnv", "BrickDisassemblyVectorEnv", "BrickVectorEnv"]


# The env (a frozen, hashable dataclass) is static, so every vector env of one shape and
# configuration shares these compiled programs.


def _reset(env: AutoReset, keys: jax.Array, params: Any) -> tuple[Any, jax.Array]:
    state, ts = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    return state, ts.observation.features


def _reset_where(
    env: AutoReset, state: Any, keys: jax.Array, where: jax.Array, params: Any
) -> tuple[Any, jax.Array]:
    fresh, _ = jax.vmap(env.reset, in_axes=(0, None))(keys, params)

    def pick(new: jax.Array, old: jax.Array) -> jax.Array:
        return jnp.where(where.reshape(where.shape + (1,) * (new.ndim - 1)), new, old)

    state = jax.tree.map(pick, fresh, state)
    return state, jax.vmap(env.observe, in_axes=(0, None))(state.env_state, params).features


def _step(
    env: AutoReset, state: Any, actions: jax.Array, params: Any
) -> tuple[Any, dict[str, jax.Array]]:
    state, ts = jax.vmap(env.step, in_axes=(0, 0, None))(state, actions, params)
    out = {
        "obs": ts.observation.features,
        "reward": ts.reward,
        "terminated": ts.terminated,
        "truncated": ts.truncated,
        "effective": ts.extras["effective"],
        "final_obs": ts.extras["final_observation"].features,
    }
    if env.direction == "disassembly":
        out["augmented_action"] = ts.extras["augmented_action"]
    return state, out


def _joint_masks(env: AutoReset, state: Any, params: Any) -> jax.Array:
    return jax.vmap(env.action_mask, in_axes=(0, None))(state.env_state, params)


def _marginal_masks(env: AutoReset, state: Any, params: Any) -> jax.Array:
    mask = _joint_masks(env, state, params)
    return jnp.concatenate([mask.any(axis=(2, 3)), mask.any(axis=(1, 3)), mask.any(axis=(1, 2))], 1)


_reset_jit = jax.jit(_reset, static_argnums=0)
_reset_where_jit = jax.jit(_reset_where, static_argnums=0)
_step_jit = jax.jit(_step, static_argnums=0)
_joint_masks_jit = jax.jit(_joint_masks, static_argnums=0)
_marginal_masks_jit = jax.jit(_marginal_masks, static_argnums=0)


def same_step_returns(
    out: dict[str, np.ndarray], step_info: Callable[[dict[str, np.ndarray], np.ndarray], dict]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    """Gymnasium's ``SAME_STEP`` returns from a vmapped ``AutoReset`` step's arrays on the
    host (``obs``, ``reward``, ``terminated``, ``truncated``, ``final_obs`` and what
    ``step_info(out, where)`` reads): a copy whose episode ended reports its reset's
    (empty) info, and the ending step's observation and info are in ``final_obs`` and
    ``final_info``, as Gymnasium's own vector envs give them."""
    done = out["terminated"] | out["truncated"]
    info = step_info(out, ~done)
    if done.any():
        ended = np.flatnonzero(done)
        final = np.full(done.shape[0], None, dtype=object)
        final[ended] = list(np.array(out["final_obs"][ended]))
        info.update(
            final_obs=final, _final_obs=done, final_info=step_info(out, done), _final_info=done
        )
    return (
        np.array(out["obs"]),
        out["reward"].astype(np.float64),
        out["terminated"],
        out["truncated"],
        info,
    )


class BrickVectorEnv(VectorEnv):
    """``num_envs`` copies of one brick task behind Gymnasium's vector API; see the module
    docstring.

    Spaces are the single env's, batched: observations float32 ``[K, 3N]``,
    actions ``MultiDiscrete`` ``[K, 3]`` of ``(brick, target, position)``.
    ``step`` returns rewards float64 ``[K]`` and ``terminated``/``truncated``
    bool ``[K]``; ``info["effective"]`` (bool ``[K]``) says which actions
    changed the structure, and in disassembly ``info["augmented_action"]``
    (int32 ``[K, 3]``, -1 where nothing was removed) gives each removal's
    ``(brick, parent, position)``.
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}  # noqa: RUF012
    direction: ClassVar[str] = ""

    def __init__(
        self,
        num_envs: int = 1,
        structure: Any = "10",
        rules: str | RuleSet = "reference",
        mask: str = "none",
        max_steps: int | None = None,
        slip: float = 0.0,
        drag: float = 0.0,
    ):
        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        core, self.params = make(
            self.direction, structure, rules=rules, mask=mask, max_steps=max_steps,
            slip=slip, drag=drag,
        )  # fmt: skip
        self.env = AutoReset(core)
        """The wrapped functional core (unpadded), stepped vmapped."""
        self.num_envs = num_envs
        n = core.max_bricks
        self.single_action_space = gymnasium.spaces.MultiDiscrete([n, n, NUM_POSITIONS])
        self.single_observation_space = gymnasium.spaces.Box(
            low=-1.0, high=float(max(n - 1, NUM_POSITIONS - 1)), shape=(3 * n,), dtype=np.float32
        )
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self._upper = np.array([n, n, NUM_POSITIONS])
        self._key = jax.random.key(0)
        self._state: Any = None

    # -- keys ---------------------------------------------------------------------------------

    def _keys(self) -> jax.Array:
        self._key, sub = jax.random.split(self._key)
        return jax.random.split(sub, self.num_envs)

    # -- the API ------------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start every episode, or, with ``options={"reset_mask": bool [K]}``, those marked.

        ``seed`` (an int) seeds :attr:`np_random` and the keys of the copies' resets;
        a list of seeds is refused (the copies share one key stream).
        """
        if seed is not None and not isinstance(seed, int):
            raise ValueError(f"seed must be an int or None, got {seed!r}")
        super().reset(seed=seed)
        if seed is not None:
            self._key = jax.random.key(seed)
        where = (options or {}).get("reset_mask")
        if where is not None:
            where = np.asarray(where)
            if where.shape != (self.num_envs,) or where.dtype != np.bool_:
                raise ValueError(f"reset_mask must be bool [{self.num_envs}], got {where.shape}")
            if self._state is None:
                raise ValueError("reset_mask needs a first reset of every copy")
            self._state, obs = _reset_where_jit(
                self.env, self._state, self._keys(), jnp.asarray(where), self.params
            )
        else:
            self._state, obs = _reset_jit(self.env, self._keys(), self.params)
        return np.array(obs), {}

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every copy with its ``(brick, target, position)``; episodes that end start
        again in the same step (``SAME_STEP`` autoreset).

        Raises ``ValueError`` for actions of the wrong shape, a non-integer dtype
        or out of range, and ``RuntimeError`` before the first :meth:`reset`.
        """
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions)
        if a.shape != (self.num_envs, 3) or a.dtype.kind not in "iu":
            raise ValueError(
                f"actions are {self.num_envs} x 3 integers (brick, target, position); "
                f"got shape {a.shape} and dtype {a.dtype}"
            )
        if (a < 0).any() or (a >= self._upper).any():
            raise ValueError(
                f"actions out of range: each must be below {tuple(self._upper.tolist())}"
            )
        self._state, out = _step_jit(self.env, self._state, a.astype(np.int32), self.params)
        return same_step_returns(jax.device_get(out), self._step_info)

    @staticmethod
    def _step_info(out: dict[str, np.ndarray], where: np.ndarray) -> dict[str, Any]:
        info = {"effective": out["effective"], "_effective": where}
        if "augmented_action" in out:
            info["augmented_action"] = out["augmented_action"]
            info["_augmented_action"] = where & out["effective"]
        return info

    def action_masks(self) -> np.ndarray:
        """bool ``[K, N + N + 7]``: every copy's per-branch marginals of the configured
        mask (sb3-contrib's ``MultiDiscrete`` format), for the current states."""
        if self._state is None:
            raise RuntimeError("call reset() before action_masks()")
        # A writable copy: learners (torch) may refuse read-only arrays.
        return np.array(_marginal_masks_jit(self.env, self._state, self.params))

    def joint_action_masks(self) -> np.ndarray:
        """bool ``[K, N, N, 7]``: every copy's configured mask over ``(brick, target,
        position)`` (the core's ``Observation.action_mask``), for the current states."""
        if self._state is None:
            raise RuntimeError("call reset() before joint_action_masks()")
        return np.array(_joint_masks_jit(self.env, self._state, self.params))


class BrickAssemblyVectorEnv(BrickVectorEnv):
    """The vector env of ``reverse_rl/BrickAssembly-v0``."""

    direction = "assembly"


class BrickDisassemblyVectorEnv(BrickVectorEnv):
    """The vector env of ``reverse_rl/BrickDisassembly-v0``."""

    direction = "disassembly"
