"""Disassembly: the target starts fully built; take it apart."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from reverse_rl.env import rules as R
from reverse_rl.env.base import BrickEnv
from reverse_rl.env.types import EnvParams, State


class DisassemblyEnv(BrickEnv):
    """Remove bricks until none is connected.

    Only the brick of an action matters: it is removed if it is connected with
    nothing on top (reward 0.1), and the step reports the removed connection
    ``(brick, parent, position)`` as its augmented action: the assembly action
    that undoes it.

    Under ``reference`` rules the episode ends one step after the last removal
    (the agent acts once more at the empty structure, for no reward), as in the
    published environment; under ``physical`` rules it terminates on the last
    removal.
    """

    direction = "disassembly"

    def initial_state(self, params: EnvParams) -> State:
        """The target structure, fully built."""
        return State(
            parent=params.goal_parent, position=params.goal_position, step_count=jnp.int32(0)
        )

    def transition(
        self, state: State, action: jax.Array, params: EnvParams
    ) -> tuple[State, jax.Array, jax.Array]:
        """Detach the brick if nothing is on top of it."""
        brick = action[0]
        ok = R.can_remove(state, params, brick)
        augmented = jnp.stack([brick, state.parent[brick], state.position[brick]])
        return R.remove(state, brick), ok, augmented

    def feasible_mask(self, state: State, params: EnvParams) -> jax.Array:
        """Removable bricks at their current connection (see :func:`rules.removal_mask`)."""
        return R.removal_mask(state, params)

    def brick_mask(self, state: State, params: EnvParams) -> jax.Array:
        """Connected bricks (the reference's disassembly mask)."""
        return R.movable_bricks(params, self.max_bricks) & state.connected

    def is_done_state(self, state: State, params: EnvParams) -> jax.Array:
        """No brick is connected."""
        return R.is_disassembled(state)

    def is_terminal(self, state: State, next_state: State, params: EnvParams) -> jax.Array:
        """Nothing is connected: before this step (reference) or after it (physical)."""
        return self.is_done_state(state if self.rules == "reference" else next_state, params)
