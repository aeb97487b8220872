"""Disassembly: the target starts fully built; take it apart."""

from __future__ import annotations

import jax.numpy as jnp

from reverse_rl.env import rules as R
from reverse_rl.env.base import BrickEnv
from reverse_rl.env.types import Array, EnvParams, State


class DisassemblyEnv(BrickEnv):
    """Remove bricks until none is connected.

    Only the brick of an action matters: it is removed if it is connected with
    nothing on top (reward 0.1), and the step reports the removed connection
    ``(brick, parent, position)`` as its augmented action: the assembly action
    that undoes it.

    When the episode ends is the rule set's :meth:`~reverse_rl.rulesets.RuleSet.disassembly_ends`:
    under ``reference`` rules one step after the last removal (the agent acts
    once more at the empty structure, for no reward), as in the published
    environment; under ``physical`` rules on the last removal.
    """

    direction = "disassembly"

    def initial_state(self, params: EnvParams) -> State:
        """The target structure, fully built."""
        return State(
            parent=params.goal_parent, position=params.goal_position, step_count=jnp.int32(0)
        )

    def can_act(self, state: State, action: Array, params: EnvParams) -> Array:
        """Nothing is on top of the brick (see :func:`rules.can_remove`)."""
        return R.can_remove(state, params, action[0])

    def act(self, state: State, action: Array) -> State:
        """Detach the brick."""
        return R.remove(state, action[0])

    def augmented_action(self, state: State, action: Array) -> Array:
        """The brick with its current ``(parent, position)``: the placement that undoes
        the removal."""
        brick = action[0]
        xp = R.array_namespace(state.parent)
        return xp.asarray([brick, state.parent[brick], state.position[brick]])

    def feasible_mask(self, state: State, params: EnvParams) -> Array:
        """Removable bricks at their current connection (see :func:`rules.removal_mask`)."""
        return R.removal_mask(state, params)

    def brick_mask(self, state: State, params: EnvParams) -> Array:
        """Connected bricks (the reference's disassembly mask)."""
        return R.movable_bricks(params, self.max_bricks) & state.connected

    def is_done_state(self, state: State, params: EnvParams) -> Array:
        """No brick is connected."""
        return R.is_disassembled(state)

    def ends_episode(self, was_done: Array, is_done: Array) -> Array:
        """As the rule set says (:meth:`~reverse_rl.rulesets.RuleSet.disassembly_ends`)."""
        return self.rules.disassembly_ends(was_done, is_done)  # type: ignore[no-any-return]
