"""What assembly and disassembly share: construction, ``reset`` and ``step``.

The public ``step`` enforces the invariants once (range checks, step counting,
termination versus truncation, rewards, masks); a direction only supplies its
initial state, its transition and its feasible mask, all from ``rules``.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp

from reverse_rl.env import rules as R
from reverse_rl.env.types import NUM_POSITIONS, EnvParams, Observation, State, TimeStep


@dataclasses.dataclass(frozen=True)
class BrickEnv:
    """A brick environment of static shape; all numbers come in ``EnvParams``.

    The object holds no state and is hashable, so it can be closed over by
    jitted functions or passed as a static argument.
    """

    max_bricks: int
    """``N``: bricks per structure, padding included (fixes every array shape)."""
    rules: str = "reference"
    """``reference`` (the published environment) or ``physical``."""
    mask: str = "none"
    """``none``, ``brick`` (the reference's per-brick mask) or ``feasible`` (joint)."""

    direction: ClassVar[str] = ""

    def __post_init__(self) -> None:
        if self.rules not in R.RULE_SETS:
            raise ValueError(
                f"unknown rules {self.rules!r}; choose one of {', '.join(R.RULE_SETS)}"
            )
        if self.mask not in R.MASKS:
            raise ValueError(f"unknown mask {self.mask!r}; choose one of {', '.join(R.MASKS)}")
        if self.max_bricks < 2:
            raise ValueError(f"max_bricks must be at least 2, got {self.max_bricks}")

    # -- shapes ------------------------------------------------------------------------------

    @property
    def num_positions(self) -> int:
        """``P``: positions on top of a brick."""
        return NUM_POSITIONS

    @property
    def action_shape(self) -> tuple[int, int, int]:
        """Sizes of the three action branches ``(brick, target, position)``."""
        return (self.max_bricks, self.max_bricks, NUM_POSITIONS)

    @property
    def feature_size(self) -> int:
        """Length of ``Observation.features``: 3 numbers per brick."""
        return 3 * self.max_bricks

    # -- what a direction supplies -----------------------------------------------------------

    def initial_state(self, params: EnvParams) -> State:
        """The state an episode starts from."""
        raise NotImplementedError

    def transition(
        self, state: State, action: jax.Array, params: EnvParams
    ) -> tuple[State, jax.Array, jax.Array]:
        """``(next_state, effective, augmented_action)`` for an in-range action."""
        raise NotImplementedError

    def feasible_mask(self, state: State, params: EnvParams) -> jax.Array:
        """bool [N, N, P]: the joint mask of physically possible actions."""
        raise NotImplementedError

    def brick_mask(self, state: State, params: EnvParams) -> jax.Array:
        """bool [N]: the reference's coarse per-brick mask."""
        raise NotImplementedError

    def is_terminal(self, state: State, next_state: State, params: EnvParams) -> jax.Array:
        """bool []: whether the step from ``state`` to ``next_state`` ends the episode:
        by default, when it reaches the goal."""
        return self.is_done_state(next_state, params)

    def is_done_state(self, state: State, params: EnvParams) -> jax.Array:
        """bool []: the task's goal holds in ``state`` (built, or taken apart)."""
        raise NotImplementedError

    # -- the public API ----------------------------------------------------------------------

    def action_mask(self, state: State, params: EnvParams) -> jax.Array:
        """bool [N, N, P]: the configured mask, never empty."""
        if self.mask == "none":
            return jnp.ones(self.action_shape, dtype=bool)
        if self.mask == "brick":
            allowed = self.brick_mask(state, params)
        else:
            allowed = self.feasible_mask(state, params)
        mask = R.brick_rows(allowed) if self.mask == "brick" else allowed
        return R.never_empty(mask)

    def observe(self, state: State, params: EnvParams) -> Observation:
        """The observation of ``state``, with its action mask."""
        return Observation(features=R.features(state), action_mask=self.action_mask(state, params))

    def reset(self, key: jax.Array, params: EnvParams) -> tuple[State, TimeStep]:
        """Start an episode. The key is unused by these deterministic tasks but kept
        so that every environment resets the same way."""
        del key
        state = self.initial_state(params)
        return state, TimeStep(
            observation=self.observe(state, params),
            reward=jnp.float32(0.0),
            terminated=jnp.bool_(False),
            truncated=jnp.bool_(False),
            extras={
                "effective": jnp.bool_(False),
                "augmented_action": jnp.full((3,), -1, dtype=jnp.int32),
            },
        )

    def step(self, state: State, action: jax.Array, params: EnvParams) -> tuple[State, TimeStep]:
        """Take ``action = (brick, target, position)``; deterministic.

        Out-of-range actions (a policy can't produce them; the Gymnasium face
        rejects them) do nothing. An action that is in range but infeasible is a
        no-op with reward 0, as in the reference.
        """
        action = jnp.asarray(action, dtype=jnp.int32)
        upper = jnp.array(self.action_shape, dtype=jnp.int32)
        in_range = ((action >= 0) & (action < upper)).all()
        safe = jnp.clip(action, 0, upper - 1)
        moved, effective, augmented = self.transition(state, safe, params)
        effective &= in_range
        next_state = jax.tree.map(lambda a, b: jnp.where(effective, a, b), moved, state)
        next_state = next_state.replace(step_count=state.step_count + 1)
        terminated = self.is_terminal(state, next_state, params)
        truncated = (next_state.step_count >= params.max_steps) & ~terminated
        # The step that achieves the goal is the last effective one, even where the
        # episode ends a step later (reference disassembly).
        completes = effective & self.is_done_state(next_state, params)
        return next_state, TimeStep(
            observation=self.observe(next_state, params),
            reward=R.step_reward(effective, completes, params),
            terminated=terminated,
            truncated=truncated,
            extras={
                "effective": effective,
                "augmented_action": jnp.where(effective, augmented, -1).astype(jnp.int32),
            },
        )
