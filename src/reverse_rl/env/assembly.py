"""Assembly: every brick starts loose; build the target structure."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from reverse_rl.env import rules as R
from reverse_rl.env.base import BrickEnv
from reverse_rl.env.types import EnvParams, State


class AssemblyEnv(BrickEnv):
    """Place bricks until every goal connection is made.

    A placement succeeds only if it makes exactly a goal connection of a loose
    brick (and, under ``physical`` rules, its target is already in the
    structure): reward 0.1. The episode terminates on the step that completes
    the structure.
    """

    direction = "assembly"

    def initial_state(self, params: EnvParams) -> State:
        """Every brick loose."""
        loose = jnp.full((self.max_bricks,), -1, dtype=jnp.int32)
        return State(parent=loose, position=loose, step_count=jnp.int32(0))

    def transition(
        self, state: State, action: jax.Array, params: EnvParams
    ) -> tuple[State, jax.Array, jax.Array]:
        """Attach the brick if the placement is the goal's."""
        brick, target, position = action[0], action[1], action[2]
        ok = R.can_place(state, params, brick, target, position, self.rules)
        return R.place(state, brick, target, position), ok, action

    def feasible_mask(self, state: State, params: EnvParams) -> jax.Array:
        """Every physically possible placement (see :func:`rules.placement_mask`)."""
        return R.placement_mask(state, params, self.rules)

    def brick_mask(self, state: State, params: EnvParams) -> jax.Array:
        """Loose bricks (the reference's assembly mask)."""
        return R.movable_bricks(params, self.max_bricks) & ~state.connected

    def is_done_state(self, state: State, params: EnvParams) -> jax.Array:
        """The structure is complete."""
        return R.is_complete(state, params)
