"""Disassembly: the target starts fully built; take it apart."""

from __future__ import annotations

import jax.numpy as jnp

from reverse_rl.env import effects
from reverse_rl.env import rules as R
from reverse_rl.env.base import BrickEnv
from reverse_rl.env.types import Array, EnvParams, State


class DisassemblyEnv(BrickEnv):
    """Remove bricks until none is connected.

    Only the brick of an action matters: it is removed if it is connected with
    nothing resting on it (reward 0.1), and the step reports the removed
    connection ``(brick, parent, position)`` as its augmented action: the
    assembly action that undoes it. With drag (``params.drag > 0``) a brick
    that others rest on may be pulled too: with chance ``drag`` it comes off
    with everything resting on it (0.1 per brick; the augmented action is
    still the pulled brick's connection, ``extras["removed"]`` says which
    came off), otherwise nothing happens.

    When the episode ends is the rule set's :meth:`~reverse_rl.rulesets.RuleSet.disassembly_ends`:
    under ``reference`` rules one step after the last removal (the agent acts
    once more at the empty structure, for no reward), as in the published
    environment; under ``physical`` rules on the last removal.
    """

    direction = "disassembly"

    def initial_state(self, params: EnvParams) -> State:
        """The target structure, fully built."""
        return State(
            parent=params.goal_parent, position=params.goal_position, step_count=jnp.int32(0),
            key=jnp.zeros(R.KEY_SHAPE, dtype=jnp.uint32),
        )  # fmt: skip

    def can_act(self, state: State, action: Array, params: EnvParams) -> Array:
        """Nothing rests on the brick (see :func:`rules.can_remove`), or, with drag,
        something does (:func:`effects.can_drag`)."""
        removes = R.can_remove(state, params, action[0], self.rules)
        return removes | R.when(
            params.drag > 0,
            lambda: effects.can_drag(state, params, action[0], self.rules),
            lambda: R.array_namespace(state.parent).zeros_like(removes),
        )

    def chancy(self, state: State, action: Array, params: EnvParams) -> Array:
        """A removal of a brick that others rest on, in a world with drag."""
        return effects.can_drag(state, params, action[0], self.rules)

    def act(
        self, state: State, action: Array, params: EnvParams, draws: Array | None = None
    ) -> tuple[State, Array, Array, Array]:
        """Detach the brick; a dragged one, with chance ``params.drag``, together with
        everything resting on it (:func:`effects.sub_assembly`)."""
        xp = R.array_namespace(state.parent)
        brick = action[0]
        if draws is None:  # a plain removal
            taken = xp.arange(self.max_bricks) == brick
            return R.remove(state, brick), xp.asarray(True), taken, xp.asarray(1, dtype=xp.int32)
        taken = effects.sub_assembly(state, params, brick, self.rules)
        dragged = taken.sum() > 1
        lands = ~dragged | (draws[0] < params.drag)
        return R.remove_all(state, taken), lands, taken, taken.sum().astype(xp.int32)

    def feasible_mask(self, state: State, params: EnvParams) -> Array:
        """Removable bricks at their current connection (see :func:`rules.removal_mask`)."""
        return R.removal_mask(state, params, self.rules)

    def brick_mask(self, state: State, params: EnvParams) -> Array:
        """Connected bricks (the reference's disassembly mask)."""
        return R.movable_bricks(params, self.max_bricks) & state.connected

    def is_done_state(self, state: State, params: EnvParams) -> Array:
        """No brick is connected."""
        return R.is_disassembled(state)

    def ends_episode(self, was_done: Array, is_done: Array) -> Array:
        """As the rule set says (:meth:`~reverse_rl.rulesets.RuleSet.disassembly_ends`)."""
        return self.rules.disassembly_ends(was_done, is_done)  # type: ignore[no-any-return]
