"""Gymnasium face of the brick environments.

``gymnasium.make("reverse_rl/BrickAssembly-v0", structure="10", rules="reference",
mask="none", max_steps=None, render_mode=None, slip=0.0, drag=0.0)`` (and
``BrickDisassembly-v0``) gives an ordinary single environment for Stable-Baselines3, sb3-contrib's
``MaskablePPO`` or any other Gymnasium client.

The face runs the functional core's own rules, not a copy. The core
(``make``) builds the environment object, the task's parameters and the
initial state; the face steps one unpadded episode on the host with that
object's methods, the pieces ``BrickEnv.step`` is made of, called on numpy
arrays: ``effective_actions`` (``can_act`` of every action), ``chancy``,
``act``, ``augmented_action``, ``is_done_state``, ``outcome`` and
``action_mask``. Where an effect may happen (``chancy``), the step's draws
come from the core's own ``effects.effect_draws`` with the episode's key, so
face and core agree given the same keys.

Speed: a jitted core step called from Python costs 50 to 150 µs of dispatch
and conversion on a small CPU (about 10 thousand steps per second, see
benchmarks/env_throughput.py). On the host, what depends on a structure alone
(features, which actions take effect, whether the task is done, the mask) is
computed once per structure and kept for when an episode comes back to it, and
``outcome``, a pure function of a step's few facts, is memoized, so most steps
cost a few lookups. tests/test_gym.py checks, by property tests over random
structures and actions, that face and jitted core give identical trajectories
and masks.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import gymnasium
import jax
import numpy as np
from gymnasium import spaces

from reverse_rl.env import effects, make
from reverse_rl.env import rules as R
from reverse_rl.env.params import check_settings
from reverse_rl.env.types import NUM_POSITIONS, State
from reverse_rl.rulesets import RuleSet
from reverse_rl.structures import load

__all__ = ["BrickAssemblyGymEnv", "BrickDisassemblyGymEnv", "BrickGymEnv"]


CACHE_BYTES = 8 << 20
"""About how much memory one face's facts about visited structures may take
(each holds two ``N x N x 7`` bool tables: 1.4 KB at 10 bricks, 8.8 KB at 25)."""


_effect_draws = jax.jit(effects.effect_draws)
"""The core's draws of one step, on the host: called only where an effect may happen."""


def _on_host(tree: Any) -> Any:
    # numpy copies; 0-d ones as numpy scalars, which numpy handles faster than 0-d arrays.
    return jax.tree.map(lambda leaf: np.asarray(leaf)[()], tree)


@dataclasses.dataclass
class _Facts:
    """What depends on one structure alone, from the core's functions."""

    board: State
    """The structure (its ``step_count`` is not the episode's; see ``BrickGymEnv.state``)."""
    features: np.ndarray
    done: Any
    """``is_done_state``, a numpy bool."""
    effective: np.ndarray
    """``effective_actions``: which actions change the structure."""
    mask: np.ndarray | None = None
    """The configured mask, read-only, once asked for."""
    marginals: np.ndarray | None = None
    """Per-branch marginals of ``mask`` (sb3-contrib's format), once asked for."""


class BrickGymEnv(gymnasium.Env[Any, np.ndarray]):
    """One brick environment behind Gymnasium's API; see the module docstring.

    Observation: float32 ``[3N]``, per brick ``[is_connected, connected_to,
    position]`` with -1 for none (the reference's). With ``goal_in_obs=True`` float32
    ``[6N]``, per brick those three, its goal ``(parent, position)`` and 1 for a real
    brick (the core's :func:`~reverse_rl.env.rules.goal_features`); with
    ``dict_obs=True`` besides, a ``Dict`` of ``current`` ``[N, 3]``, ``goal`` ``[N, 2]``
    and ``real`` ``[N]`` holding the same numbers. Action: ``MultiDiscrete([N,
    N, 7])``, ``(brick, target, position)``. ``info["effective"]`` says whether
    the action changed the structure; in disassembly a successful removal also
    reports ``info["augmented_action"] = (brick, parent, position)``.
    :meth:`action_masks` gives the configured mask in sb3-contrib's format.
    """

    # Gymnasium declares ``metadata`` as an instance attribute, so no ClassVar here.
    metadata: dict[str, Any] = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}  # noqa: RUF012
    direction: ClassVar[str] = ""

    def __init__(
        self,
        structure: Any = "10",
        rules: str | RuleSet = "reference",
        mask: str = "none",
        max_steps: int | None = None,
        render_mode: str | None = None,
        slip: float = 0.0,
        drag: float = 0.0,
        goal_in_obs: bool = False,
        dict_obs: bool = False,
    ):
        if dict_obs and not goal_in_obs:
            raise ValueError("dict_obs splits the goal-conditioned observation: set goal_in_obs")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            modes = ", ".join(self.metadata["render_modes"])
            raise ValueError(f"unknown render_mode {render_mode!r}; choose None, {modes}")
        if mask not in R.MASKS:
            raise ValueError(f"unknown mask {mask!r}; choose one of {', '.join(R.MASKS)}")
        check_settings(max_steps, slip, drag)  # here, not at the first reset
        self.render_mode = render_mode
        self.structure = load(structure, rules=rules)
        """The target structure."""
        self._settings = (rules, mask, max_steps, slip, drag, goal_in_obs)
        self.dict_obs = dict_obs
        n = self.structure.n_bricks
        self.action_space = spaces.MultiDiscrete([n, n, NUM_POSITIONS])
        high = float(max(n - 1, NUM_POSITIONS - 1))
        per_brick = R.GOAL_FEATURES if goal_in_obs else 3
        self.observation_space: spaces.Space[Any] = spaces.Box(
            low=-1.0, high=high, shape=(per_brick * n,), dtype=np.float32
        )
        if dict_obs:
            self.observation_space = spaces.Dict(
                {
                    "current": spaces.Box(-1.0, high, (n, 3), np.float32),
                    "goal": spaces.Box(-1.0, high, (n, 2), np.float32),
                    "real": spaces.Box(0.0, 1.0, (n,), np.float32),
                }
            )
        self._seed = 0
        self._key: jax.Array | None = None
        self._effects = bool(slip > 0 or drag > 0)
        self._episode = 0
        self._episode_key: np.ndarray | None = None
        self._upper = (n, n, NUM_POSITIONS)

    # What needs JAX's runtime (the core's parameters and first state) is built on first
    # use, not here: Gymnasium's vector envs construct one environment in the parent
    # process to read its spaces and then fork, and a process forked after JAX's runtime
    # started can hang. Constructing a face therefore never starts it.
    _LAZY: ClassVar[frozenset[str]] = frozenset(
        {"core", "params", "_host_params", "_initial", "_cache", "_cache_size", "_now",
         "_steps", "_outcomes"}
    )  # fmt: skip

    def __getattr__(self, name: str) -> Any:
        # Called only for attributes not set yet: the lazy ones start the core once.
        if name in type(self)._LAZY and "core" not in self.__dict__:
            self._start()
            return getattr(self, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def _start(self) -> None:
        rules, mask, max_steps, slip, drag, goal_in_obs = self._settings
        self.core, self.params = make(
            self.direction, self.structure, rules=rules, mask=mask, max_steps=max_steps,
            slip=slip, drag=drag, goal_in_obs=goal_in_obs,
        )  # fmt: skip
        """The functional core's environment (unpadded) and its ``EnvParams``."""
        self._host_params = _on_host(self.params)
        self._initial = _on_host(self.core.initial_state(self.params))
        # Episodes revisit structures, and all that the face needs about one is a pure
        # function of it: computed once per structure, while the cache has room.
        self._cache: dict[bytes, _Facts] = {}
        self._cache_size = max(1, CACHE_BYTES // (2 * self.core.max_bricks**2 * NUM_POSITIONS))
        self._now = self._facts(self._initial)
        self._steps = 0
        # ``outcome`` is a pure function of a step's facts, of which there are a few
        # per step count (the gain of a drag adds a few more): memoized, it costs the
        # face a lookup a step.
        self._outcomes: dict[tuple[Any, Any, Any, int, int], tuple[bool, bool, float]] = {}

    @property
    def key(self) -> jax.Array:
        """The JAX key made from the last seed given to :meth:`reset` (0 before any).

        The episode that ``reset(seed=s)`` starts is the core's ``reset(key)``
        with this key, ``jax.random.key(s)``; the ``k``-th episode after it that
        ``reset()`` starts uses ``jax.random.fold_in(key, k)``. Only the effects
        (``slip``, ``drag``) draw from it, and the face derives an episode's key
        from it only when one of them may happen."""
        if self._key is None:
            self._key = jax.random.key(self._seed)
        return self._key

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Start an episode; ``seed`` also becomes :attr:`key`."""
        super().reset(seed=seed)
        if seed is not None:
            self._seed, self._key = seed, None
            self._episode = 0
        else:
            self._episode += 1
        self._episode_key = None  # derived when first needed
        self._now = self._facts(self._initial)
        self._steps = 0
        return self._observation(), {}

    def _observation(self) -> Any:
        feats = self._now.features.copy()
        if not self.dict_obs:
            return feats
        table = feats.reshape(-1, R.GOAL_FEATURES)
        return {"current": table[:, :3], "goal": table[:, 3:5], "real": table[:, 5].copy()}

    @property
    def state(self) -> State:
        """The current state, as the core's :class:`State` of numpy arrays."""
        return dataclasses.replace(
            self._now.board, step_count=np.int32(self._steps), key=self._state_key()
        )

    def _state_key(self) -> np.ndarray:
        """``State.key`` of this episode, as the core's ``reset`` sets it."""
        if self._episode_key is None:
            if not self._effects:  # nothing draws from it, and the core leaves it zero
                self._episode_key = self._initial.key
            else:
                key = (
                    self.key if self._episode == 0 else jax.random.fold_in(self.key, self._episode)
                )
                self._episode_key = np.asarray(effects.episode_key(key))
        return self._episode_key

    def _facts(self, board: State) -> _Facts:
        key = board.parent.tobytes() + board.position.tobytes()
        facts = self._cache.get(key)
        if facts is None:
            if len(self._cache) >= self._cache_size:
                self._cache.clear()  # simpler than evicting, and rare
            params = self._host_params
            facts = self._cache[key] = _Facts(
                board=board,
                features=self.core.observe_features(board, params),
                done=self.core.is_done_state(board, params),
                effective=self.core.effective_actions(board, params),
            )
        return facts

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Take ``action = (brick, target, position)``.

        Raises ``ValueError`` for a wrongly shaped, non-integer or out-of-range
        action; an in-range action that is infeasible is a no-op with reward 0
        and ``info["effective"] = False``.
        """
        action = self._check_action(action)
        core, before, params = self.core, self._now, self._host_params
        effective, gain = before.effective[action], 1
        if effective:
            draws = None
            if self._effects and core.chancy(before.board, action, params):
                draws = np.asarray(_effect_draws(self._state_key(), self._steps))
            board, lands, removed, gain = core.act(before.board, action, params, draws)
            effective, gain = bool(lands), int(gain)
        info: dict[str, Any] = {"effective": bool(effective)}
        if effective:
            if self.direction == "disassembly":
                augmented = core.augmented_action(before.board, board, action)
                info["augmented_action"] = tuple(augmented.tolist())
            if self._effects:  # the reference's info stays the reference's
                info["removed"] = tuple(np.flatnonzero(removed).tolist())
            self._now = self._facts(board)
        self._steps += 1
        step = (effective, before.done, self._now.done, self._steps, gain)
        outcome = self._outcomes.get(step)
        if outcome is None:
            terminated, truncated, reward = core.outcome(*step[:4], params, step[4])
            outcome = self._outcomes[step] = (bool(terminated), bool(truncated), float(reward))
        terminated, truncated, reward = outcome
        return self._observation(), reward, terminated, truncated, info

    def _check_action(self, action: Any) -> tuple[int, int, int]:
        a = action if type(action) is np.ndarray else np.asarray(action)
        if a.shape != (3,) or a.dtype.kind not in "iu":
            raise ValueError(
                "an action is 3 integers (brick, target, position); "
                f"got shape {a.shape} and dtype {a.dtype}"
            )
        b, w, p = a.tolist()
        n, _, positions = self._upper
        if not (0 <= b < n and 0 <= w < n and 0 <= p < positions):
            raise ValueError(
                f"action {(b, w, p)} out of range: brick and target must be in 0..{n - 1}, "
                f"position in 0..{positions - 1}"
            )
        return b, w, p

    def joint_action_mask(self) -> np.ndarray:
        """bool ``[N, N, 7]``: the configured mask over ``(brick, target, position)``,
        the core's ``Observation.action_mask``; never all False."""
        now = self._now
        if now.mask is None:
            now.mask = self.core.action_mask(now.board, self._host_params)
            now.mask.flags.writeable = False  # handed out uncopied
        return now.mask

    def action_masks(self) -> np.ndarray:
        """bool ``[N + N + 7]``: per-branch marginals of the configured mask,
        concatenated, the format sb3-contrib's ``MaskablePPO`` expects for a
        ``MultiDiscrete`` space."""
        now = self._now
        if now.marginals is None:
            mask = self.joint_action_mask()
            now.marginals = np.concatenate(
                [mask.any(axis=(1, 2)), mask.any(axis=(0, 2)), mask.any(axis=(0, 1))]
            )
        return now.marginals.copy()

    def core_state(self) -> State:
        """The current state as the functional core's :class:`State` of JAX arrays."""
        return jax.tree.map(jax.numpy.asarray, self.state)

    def render(self) -> Any:
        """A text picture (``ansi``) or an RGB image (``rgb_array``) of the current
        structure; ``None`` without a render mode."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass one to make()")
            return None
        from reverse_rl.env import render

        parent, position = self._now.board.parent, self._now.board.position
        if self.render_mode == "ansi":
            return render.render_text(parent, position, self.structure.n_bricks)
        # The target's extent and a reserved line of loose bricks keep an episode's frames
        # one size (only a line of bricks on loose bricks, reference rules, can add to it).
        return render.structure_rgb(
            parent,
            position,
            n_bricks=self.structure.n_bricks,
            extent=self.structure,
            show_loose=True,
        )


class BrickAssemblyGymEnv(BrickGymEnv):
    """``reverse_rl/BrickAssembly-v0``: start with every brick loose, build the target."""

    direction = "assembly"


class BrickDisassemblyGymEnv(BrickGymEnv):
    """``reverse_rl/BrickDisassembly-v0``: start fully built, take the target apart."""

    direction = "disassembly"
