"""Assembly: every brick starts loose; build the target structure."""

from __future__ import annotations

import jax.numpy as jnp

from reverse_rl.env import rules as R
from reverse_rl.env.base import BrickEnv
from reverse_rl.env.types import Array, EnvParams, State


class AssemblyEnv(BrickEnv):
    """Place bricks until every goal connection is made.

    A placement succeeds only if it makes exactly a goal connection of a loose
    brick (and, where the rule set's ``placement_needs_support`` holds, its
    target is already in the structure): reward 0.1. The episode terminates on
    the step that completes the structure.
    """

    direction = "assembly"

    def initial_state(self, params: EnvParams) -> State:
        """Every brick loose."""
        loose = jnp.full((self.max_bricks,), -1, dtype=jnp.int32)
        return State(parent=loose, position=loose, step_count=jnp.int32(0))

    def can_act(self, state: State, action: Array, params: EnvParams) -> Array:
        """The placement is the goal's (see :func:`rules.can_place`)."""
        return R.can_place(state, params, action[0], action[1], action[2], self.rules)

    def act(self, state: State, action: Array) -> State:
        """Attach the brick."""
        return R.place(state, action[0], action[1], action[2])

    def augmented_action(self, state: State, action: Array) -> Array:
        """The placement itself."""
        return action  # type: ignore[no-any-return]

    def feasible_mask(self, state: State, params: EnvParams) -> Array:
        """Every physically possible placement (see :func:`rules.placement_mask`)."""
        return R.placement_mask(state, params, self.rules)

    def brick_mask(self, state: State, params: EnvParams) -> Array:
        """Loose bricks (the reference's assembly mask)."""
        return R.movable_bricks(params, self.max_bricks) & ~state.connected

    def is_done_state(self, state: State, params: EnvParams) -> Array:
        """The structure is complete."""
        return R.is_complete(state, params)
