"""Gymnasium face of the brick environments.

``gymnasium.make("reverse_rl/BrickAssembly-v0", structure="10", rules="reference",
mask="none", max_steps=None, render_mode=None)`` (and ``BrickDisassembly-v0``)
gives an ordinary single environment for Stable-Baselines3, sb3-contrib's
``MaskablePPO`` or any other Gymnasium client.

Speed: a jitted core step called from Python costs 50 to 150 µs of dispatch
and conversion on a small CPU, so a face built on it would run at about 10
thousand steps per second (see benchmarks/env_throughput.py). The face instead
keeps one unbatched episode on the host in :class:`HostRules`, the fast host
path of the same rules: the core (``make``) still builds the task's parameters
and initial state, and tests/test_gym.py proves, by property tests over random
structures and actions, that both give identical trajectories and masks. A
change to ``rules.py`` or ``BrickEnv.step`` must be made here as well; those
tests fail until it is.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium
import jax
import numpy as np
from gymnasium import spaces

from reverse_rl.env import make
from reverse_rl.env.rules import features
from reverse_rl.env.types import BRICK_WIDTH, NUM_POSITIONS, STUD_OFFSET, State
from reverse_rl.structures import load

__all__ = ["BrickAssemblyGymEnv", "BrickDisassemblyGymEnv", "BrickGymEnv", "HostRules"]


class HostRules:
    """The fast host path of ``rules.py`` and ``BrickEnv.step`` for one unpadded episode.

    Built from the core's ``EnvParams`` and initial state, so it adds no task
    definition of its own; each method names the core function it mirrors.
    The state lives in Python lists because scalar access to them is several
    times cheaper than to numpy arrays at these sizes.
    """

    def __init__(self, direction: str, rules: str, mask: str, params: Any, initial: State):
        self.assembly = direction == "assembly"
        self.physical = rules == "physical"
        self.mask = mask
        self.n = int(params.n_bricks)
        self.goal_parent = np.asarray(params.goal_parent).tolist()
        self.goal_position = np.asarray(params.goal_position).tolist()
        self.max_steps = int(params.max_steps)
        # The core's reward is a float32; handing out its exact value keeps trajectories equal.
        self.reward = float(np.float32(params.reward))
        self.initial_parent = np.asarray(initial.parent).tolist()
        self.initial_position = np.asarray(initial.position).tolist()
        self.initial_features = np.asarray(features(initial))
        self.initial_children = [self.initial_parent.count(b) for b in range(self.n)]
        n = self.n
        self.not_self = ~np.eye(n, dtype=bool)
        # Static part of rules.placement_mask's overlap test: would a brick at
        # (target, position) overlap brick `other`, were `other` present?
        layer = np.asarray(params.goal_layer)[:n]
        x = np.asarray(params.goal_x)[:n]
        new_x = x[:, None] + np.arange(NUM_POSITIONS)[None, :] - STUD_OFFSET
        self.clash = (layer[None, None, :] == layer[:, None, None] + 1) & (
            np.abs(x[None, None, :] - new_x[:, :, None]) < BRICK_WIDTH
        )  # [target, position, other]
        self.reset()

    def reset(self) -> None:
        """Back to the initial state (``BrickEnv.reset``)."""
        self.parent = list(self.initial_parent)
        self.position = list(self.initial_position)
        self.features = self.initial_features.copy()
        self.children = list(self.initial_children)
        self.n_connected = self.n - self.parent.count(-1)
        self.step_count = 0
        self._mask: np.ndarray | None = None
        self._marginals: np.ndarray | None = None

    def _write_features(self, b: int) -> None:
        # rules.features, one brick at a time.
        p = self.parent[b]
        self.features[3 * b : 3 * b + 3] = (float(p >= 0), p, self.position[b])

    def step(self, b: int, w: int, p: int) -> tuple[bool, bool, bool, tuple[int, int, int]]:
        """``(effective, terminated, truncated, augmented)`` for an in-range action."""
        parent = self.parent
        if self.assembly:
            # rules.can_place
            ok = (
                b >= 1
                and parent[b] < 0
                and b != w
                and self.goal_parent[b] == w
                and self.goal_position[b] == p
                and (not self.physical or w == 0 or parent[w] >= 0)
            )
            augmented = (b, w, p)
            if ok:
                parent[b], self.position[b] = w, p
                self.children[w] += 1
                self.n_connected += 1
            terminated = self.n_connected == self.n - 1  # rules.is_complete
        else:
            # rules.can_remove
            ok = b >= 1 and parent[b] >= 0 and self.children[b] == 0
            augmented = (b, parent[b], self.position[b])
            before = self.n_connected
            if ok:
                self.children[parent[b]] -= 1
                parent[b], self.position[b] = -1, -1
                self.n_connected -= 1
            # DisassemblyEnv.is_terminal: reference rules end one step after the last removal.
            terminated = (before if not self.physical else self.n_connected) == 0
        if ok:
            self._write_features(b)
            self._mask = self._marginals = None
        self.step_count += 1
        truncated = self.step_count >= self.max_steps and not terminated
        return ok, terminated, truncated, augmented

    def joint_mask(self) -> np.ndarray:
        """bool [N, N, P]: ``BrickEnv.action_mask`` of the current state (cached, read-only)."""
        if self._mask is None:
            self._mask = self._compute_mask()
            self._mask.flags.writeable = False
        return self._mask

    def marginals(self) -> np.ndarray:
        """bool [N + N + P]: per-branch marginals of :meth:`joint_mask` (cached, read-only)."""
        if self._marginals is None:
            mask = self.joint_mask()
            self._marginals = np.concatenate(
                [mask.any(axis=(1, 2)), mask.any(axis=(0, 2)), mask.any(axis=(0, 1))]
            )
            self._marginals.flags.writeable = False
        return self._marginals

    def _compute_mask(self) -> np.ndarray:
        n = self.n
        shape = (n, n, NUM_POSITIONS)
        if self.mask == "none":
            return np.ones(shape, dtype=bool)
        parent = np.array(self.parent)
        position = np.array(self.position)
        connected = parent >= 0
        movable = np.arange(n) >= 1
        if self.mask == "brick":
            allowed = movable & (~connected if self.assembly else connected)
            mask = np.broadcast_to(allowed[:, None, None], shape)
        elif self.assembly:  # rules.placement_mask
            slot_ok = np.ones((n, NUM_POSITIONS), dtype=bool)
            slot_ok[parent[connected], position[connected]] = False  # rules.occupied_slots
            target_ok = np.ones(n, dtype=bool)
            if self.physical:
                present = connected.copy()  # rules.in_structure
                present[0] = True
                target_ok = present
                slot_ok &= ~(self.clash & present).any(axis=-1)
            mask = (
                (movable & ~connected)[:, None, None]
                & target_ok[None, :, None]
                & self.not_self[:, :, None]
                & slot_ok[None, :, :]
            )
        else:  # rules.removal_mask
            has_children = np.array(self.children) > 0
            removable = np.flatnonzero(movable & connected & ~has_children)
            mask = np.zeros(shape, dtype=bool)
            mask[removable, parent[removable], position[removable]] = True
        return mask if mask.any() else np.ones(shape, dtype=bool)  # rules.never_empty


class BrickGymEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """One brick environment behind Gymnasium's API; see the module docstring.

    Observation: float32 ``[3N]``, per brick ``[is_connected, connected_to,
    position]`` with -1 for none (the reference's). Action: ``MultiDiscrete([N,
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
        rules: str = "reference",
        mask: str = "none",
        max_steps: int | None = None,
        render_mode: str | None = None,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            modes = ", ".join(self.metadata["render_modes"])
            raise ValueError(f"unknown render_mode {render_mode!r}; choose None, {modes}")
        self.render_mode = render_mode
        self.structure = load(structure, rules=rules)
        self.core, self.params = make(
            self.direction, self.structure, rules=rules, mask=mask, max_steps=max_steps
        )
        self.host = HostRules(
            self.direction, rules, mask, self.params, self.core.initial_state(self.params)
        )
        n = self.structure.n_bricks
        self.action_space = spaces.MultiDiscrete([n, n, NUM_POSITIONS])
        self.observation_space = spaces.Box(
            low=-1.0, high=float(max(n - 1, NUM_POSITIONS - 1)), shape=(3 * n,), dtype=np.float32
        )
        self.key = jax.random.key(0)
        """The JAX key made from the last seed given to :meth:`reset`.

        The core's ``reset`` does not use its key (the tasks are deterministic),
        so the face need not split it per episode; it is kept for clients that
        drive the functional core beside this face."""
        self._upper = (n, n, NUM_POSITIONS)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; ``seed`` also becomes :attr:`key`."""
        super().reset(seed=seed)
        if seed is not None:
            self.key = jax.random.key(seed)
        self.host.reset()
        return self.host.features.copy(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Take ``action = (brick, target, position)``.

        Raises ``ValueError`` for a wrongly shaped, non-integer or out-of-range
        action; an in-range action that is infeasible is a no-op with reward 0
        and ``info["effective"] = False``.
        """
        b, w, p = self._check_action(action)
        host = self.host
        ok, terminated, truncated, augmented = host.step(b, w, p)
        info: dict[str, Any] = {"effective": ok}
        if ok and not host.assembly:
            info["augmented_action"] = augmented
        return host.features.copy(), host.reward if ok else 0.0, terminated, truncated, info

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
        return self.host.joint_mask()

    def action_masks(self) -> np.ndarray:
        """bool ``[N + N + 7]``: per-branch marginals of the configured mask,
        concatenated, the format sb3-contrib's ``MaskablePPO`` expects for a
        ``MultiDiscrete`` space."""
        return self.host.marginals().copy()

    def core_state(self) -> State:
        """The current state as the functional core's :class:`State`."""
        import jax.numpy as jnp

        host = self.host
        return State(
            parent=jnp.asarray(host.parent, dtype=jnp.int32),
            position=jnp.asarray(host.position, dtype=jnp.int32),
            step_count=jnp.int32(host.step_count),
        )

    def render(self) -> Any:
        """A text picture (``ansi``) or an RGB image (``rgb_array``) of the current
        structure; ``None`` without a render mode."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass one to make()")
            return None
        from reverse_rl.env import render

        parent = np.array(self.host.parent, dtype=np.int32)
        position = np.array(self.host.position, dtype=np.int32)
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
