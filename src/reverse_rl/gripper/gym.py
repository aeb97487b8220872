"""Gymnasium face of the gripper worlds.

``gymnasium.make("reverse_rl/GripperAssembly-v0", structure="5", rules="physical",
max_steps=None, max_bricks=None, render_mode=None, **numbers)`` (and
``GripperDisassembly-v0``) gives an ordinary single environment for Stable-Baselines3's
``PPO``/``SAC`` or any other Gymnasium client with a ``Box`` action space. ``numbers`` are
the core's own (``reverse_rl.gripper.NUMBERS``: ``reward``, ``max_move``,
``grasp_tolerance``, ``snap_tolerance``, ``reach_shaping``, ``carry_shaping``); one left
out keeps the core's default. ``render_mode="rgb_array"`` draws the state with
:func:`reverse_rl.gripper.render.picture`.

Every step is one call of the jitted functional core (:meth:`GripperEnv.step` of
``reverse_rl.gripper.core``), shared by every face of one configuration: the face adds
only the checks of the action and the conversion to numpy. The state stays a JAX pytree
between steps (:attr:`GripperGymEnv.state`).

Episodes and keys: a start state is drawn from a key (the tip's place). ``reset(seed=s)``
starts from ``jax.random.key(s)``; every later episode, until the next seed, starts from
the key that :func:`episode_start` hands on, the rule of
:class:`~reverse_rl.env.wrappers.AutoReset`. So the vector env
(:mod:`reverse_rl.gripper.vector`), whose copy ``i`` is seeded ``s + i`` as Gymnasium's
``SyncVectorEnv`` seeds its environments, walks the same episodes as ``K`` single faces.
A first ``reset()`` without a seed draws one from :attr:`np_random` (random, as
Gymnasium's own environments).

Constructing a face makes the core's parameters, JAX arrays, so it starts JAX's
runtime: Gymnasium's async vector env, which builds one environment in the parent before
it starts its workers, needs ``context="spawn"`` (or ``"forkserver"``) with it; the
native vector env needs neither.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from reverse_rl.gripper import make
from reverse_rl.gripper.types import ACTION_SIZE, SCALE, feature_size

__all__ = [
    "GripperAssemblyGymEnv",
    "GripperDisassemblyGymEnv",
    "GripperGymEnv",
    "check_action",
    "episode_start",
    "make_task",
    "observation_space",
]

ACTION_NAMES = "(vx, vz, grip)"


def episode_start(core: Any, params: Any, key: jax.Array) -> tuple[Any, jax.Array]:
    """The first state of the episode of ``key``, and the key the next episode starts
    from: ``AutoReset``'s rule (start with ``key``, go on with ``split(key)[0]``)."""
    return core.start(params, key), jax.random.split(key)[0]


def observation_space(core: Any, params: Any) -> spaces.Box:
    """The features' box: every one lies in ``[-B, B]``, ``B = (x_hi - x_lo + z_hi + 1) /
    SCALE``. The tip stays in the workspace (``x_lo <= 0 < x_hi``, ``1 <= gz <= z_hi``),
    a brick's grasp point and a goal slot's lie within half a stud of it and no higher
    than ``z_hi + 1``, so no position, nor any difference of two, is longer; the flags
    and the tray's share are in ``[0, 1]``."""
    bound = float((params.x_hi - params.x_lo + params.z_hi + 1.0) / SCALE)
    return spaces.Box(-bound, bound, (feature_size(core.max_bricks),), np.float32)


def make_task(
    direction: str,
    structure: Any = "5",
    rules: str = "physical",
    max_steps: int | None = None,
    max_bricks: int | None = None,
    reward: float | None = None,
    max_move: float | None = None,
    grasp_tolerance: float | None = None,
    snap_tolerance: float | None = None,
    reach_shaping: float | None = None,
    carry_shaping: float | None = None,
) -> tuple[Any, Any]:
    """The core's environment and ``GripperParams`` for a face's keywords (those of both
    faces): the core's ``make`` with every number that is not None; one left None keeps
    the core's default (``reverse_rl.gripper.NUMBERS``)."""
    numbers = {
        "reward": reward, "max_move": max_move, "grasp_tolerance": grasp_tolerance,
        "snap_tolerance": snap_tolerance, "reach_shaping": reach_shaping,
        "carry_shaping": carry_shaping,
    }  # fmt: skip
    given = {name: value for name, value in numbers.items() if value is not None}
    return make(
        direction, structure, rules=rules, max_bricks=max_bricks, max_steps=max_steps, **given
    )


def check_action(action: Any, shape: tuple[int, ...], layout: str, name: str) -> np.ndarray:
    """``action`` as float32 of ``shape``, or one ``ValueError`` line naming what is
    wrong: the shape, a non-numeric dtype, NaN or infinity, a value outside ``[-1, 1]``.
    ``layout`` says what is expected (``"an action is 3 numbers"``), ``name`` what it is."""
    a = action if type(action) is np.ndarray else np.asarray(action)
    if a.shape != shape or a.dtype.kind not in "fiu":
        raise ValueError(
            f"{layout} {ACTION_NAMES} in [-1, 1]; got shape {a.shape} and dtype {a.dtype}"
        )
    a = a.astype(np.float32, copy=False)
    if not np.isfinite(a).all():
        raise ValueError(f"{name} {ACTION_NAMES} must be finite; got {_shown(a)}")
    if (np.abs(a) > 1.0).any():
        raise ValueError(f"{name} {ACTION_NAMES} must lie in [-1, 1]; got {_shown(a)}")
    return a


def _shown(a: np.ndarray) -> str:
    # One line, whatever the batch: a vector env's first offending copy.
    if a.ndim == 1:
        return str(a.tolist())
    row = int(np.flatnonzero(~(np.isfinite(a) & (np.abs(a) <= 1.0)).all(axis=1))[0])
    return f"{a[row].tolist()} for copy {row}"


def _step(core: Any, state: Any, action: jax.Array, params: Any) -> tuple[Any, jax.Array]:
    state, ts = core.step(state, action, params)
    # One float32 vector, so the host fetches one array a step (each fetch costs):
    # the features, then the reward, the task's reward and the three flags (0 or 1).
    facts = [ts.reward, ts.extras["task_reward"], ts.terminated, ts.truncated,
             ts.extras["effective"]]  # fmt: skip
    tail = jnp.stack([jnp.asarray(f, jnp.float32) for f in facts])
    return state, jnp.concatenate([ts.observation.features, tail])


def _start(core: Any, params: Any, key: jax.Array) -> tuple[Any, jax.Array, jax.Array]:
    state, key = episode_start(core, params, key)
    return state, key, core.observe(state, params).features


# The core (a frozen, hashable dataclass) is static: faces of one configuration share
# these programs, and different structures of one ``max_bricks`` share them too.
_step_jit = jax.jit(_step, static_argnums=0)
_start_jit = jax.jit(_start, static_argnums=0)


class GripperGymEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """One gripper environment behind Gymnasium's API; see the module docstring.

    Observation: float32 ``[feature_size(max_bricks)]``, the core's features.
    Action: ``Box([-1, 1]^3)`` float32, ``(vx, vz, grip)``. ``info["task_reward"]``
    is the task's reward without the shaping terms, ``info["effective"]`` whether the
    step changed the state.
    """

    # Gymnasium declares ``metadata`` as an instance attribute, so no ClassVar here.
    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012
    direction: ClassVar[str] = ""

    def __init__(self, render_mode: str | None = None, **settings: Any):
        """``settings``: the keywords of :func:`make_task` (``structure``, ``rules``,
        ``max_steps``, ``max_bricks`` and the core's numbers)."""
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; choose None or rgb_array")
        self.render_mode = render_mode
        self.core, self.params = make_task(self.direction, **settings)
        """The functional core's environment and its ``GripperParams``."""
        self.action_space = spaces.Box(-1.0, 1.0, (ACTION_SIZE,), np.float32)
        self.observation_space = observation_space(self.core, self.params)
        self._key: jax.Array | None = None
        self._state: Any = None

    @property
    def state(self) -> Any:
        """The current ``GripperState`` (JAX arrays); None before the first reset."""
        return self._state

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: from ``jax.random.key(seed)``, or, without a seed, from the
        key the previous episode handed on (see the module docstring)."""
        super().reset(seed=seed)
        if seed is None and self._key is None:
            seed = int(self.np_random.integers(2**31))
        if seed is not None:
            self._key = jax.random.key(seed)
        self._state, self._key, obs = _start_jit(self.core, self.params, self._key)
        return np.array(obs), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Take ``action = (vx, vz, grip)``.

        Raises ``ValueError`` for a wrongly shaped or non-numeric action, NaN or
        infinity, or a value outside ``[-1, 1]``; ``RuntimeError`` before :meth:`reset`.
        """
        a = check_action(action, (ACTION_SIZE,), "an action is 3 numbers", "the action")
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        self._state, out = _step_jit(self.core, self._state, a, self.params)
        out = np.array(out)  # a writable copy: learners may refuse read-only arrays
        obs, (reward, task, terminated, truncated, effective) = out[:-5], out[-5:].tolist()
        info = {"task_reward": task, "effective": effective == 1.0}
        return obs, reward, terminated == 1.0, truncated == 1.0, info

    def render(self) -> np.ndarray | None:
        """An RGB picture (uint8 ``H x W x 3``, one size for the task) of the current
        state (:func:`reverse_rl.gripper.render.picture`); None without a render mode."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass one to make()")
            return None
        if self._state is None:
            raise RuntimeError("call reset() before render()")
        from reverse_rl.gripper.render import picture

        return picture(jax.device_get(self._state), self.params)


class GripperAssemblyGymEnv(GripperGymEnv):
    """``reverse_rl/GripperAssembly-v0``: take the bricks from the tray, build the target."""

    direction = "assembly"


class GripperDisassemblyGymEnv(GripperGymEnv):
    """``reverse_rl/GripperDisassembly-v0``: take the built target apart into the tray."""

    direction = "disassembly"
