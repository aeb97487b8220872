"""Assembly: every brick starts loose; build the target structure."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from reverse_rl.env import effects
from reverse_rl.env import rules as R
from reverse_rl.env.base import BrickEnv
from reverse_rl.env.types import Array, EnvParams, State


class AssemblyEnv(BrickEnv):
    """Place bricks until every goal connection is made.

    A placement succeeds only if it makes exactly a goal connection of a loose
    brick into a free slot (where the rule set's ``placement_needs_support``
    holds, its target must already be in the structure; under ``physical`` rules
    nothing may be in the brick's way): reward 0.1. The episode terminates on
    the step that completes the structure.

    With slips (``params.slip > 0``) such a placement may land one position off
    (:func:`effects.slip_outcome`), for reward 0, and the action ``(b, b, 0)``
    (never a placement) takes brick ``b`` off again where nothing rests on it:
    reward 0 for a brick that was not at its goal, -0.1 for one that was (its
    placement's reward returned), so a normalized return stays at most 1.
    """

    direction = "assembly"

    def initial_state(self, params: EnvParams) -> State:
        """Every brick loose."""
        loose = jnp.full((self.max_bricks,), -1, dtype=jnp.int32)
        return State(
            parent=loose, position=loose, step_count=jnp.int32(0),
            key=jnp.zeros(R.KEY_SHAPE, dtype=jnp.uint32),
        )  # fmt: skip

    def can_act(self, state: State, action: Array, params: EnvParams) -> Array:
        """The placement is the goal's (see :func:`rules.can_place`), or a repair
        (:func:`effects.can_repair`)."""
        places = R.can_place(state, params, action[0], action[1], action[2], self.rules)
        return places | R.when(
            params.slip > 0,
            lambda: effects.can_repair(state, params, action, self.rules),
            lambda: R.array_namespace(state.parent).zeros_like(places),
        )

    def chancy(self, state: State, action: Array, params: EnvParams) -> Array:
        """A correct placement in a world with slips."""
        return (params.slip > 0) & R.can_place(
            state, params, action[0], action[1], action[2], self.rules
        )

    def act(
        self, state: State, action: Array, params: EnvParams, draws: Array | None = None
    ) -> tuple[State, Array, Array, Array]:
        """Attach the brick, where it lands; or, for a repair, take it off."""
        xp = R.array_namespace(state.parent)
        brick, target, position = action[0], action[1], action[2]
        repair = R.is_repair(brick, target, position)
        if draws is None:
            lands, where = xp.asarray(True), position
        else:
            lands, where = effects.slip_outcome(state, params, target, position, draws, self.rules)
        # A repair is never a placement (a brick is never its own target): one or the other.
        nxt = dataclasses.replace(
            state,
            parent=R._set(state.parent, brick, xp.where(repair, -1, target)),
            position=R._set(state.position, brick, xp.where(repair, -1, where)),
        )
        gain = xp.where(
            repair, -R.at_goal(state, params)[brick].astype(xp.int32), (where == position) * 1
        ).astype(xp.int32)
        removed = (xp.arange(self.max_bricks) == brick) & repair
        return nxt, repair | lands, removed, gain

    def feasible_mask(self, state: State, params: EnvParams) -> Array:
        """Every physically possible placement and repair (see :func:`rules.placement_mask`)."""
        return R.placement_mask(state, params, self.rules)

    def brick_mask(self, state: State, params: EnvParams) -> Array:
        """Loose bricks (the reference's assembly mask), and with slips the bricks that
        a repair can take off."""
        xp = R.array_namespace(state.parent)
        loose = R.movable_bricks(params, self.max_bricks) & ~state.connected
        repairable = R.when(
            params.slip > 0,
            lambda: R.can_remove(state, params, xp.arange(self.max_bricks), self.rules),
            lambda: xp.zeros_like(loose),
        )
        return loose | repairable

    def is_done_state(self, state: State, params: EnvParams) -> Array:
        """The structure is complete."""
        return R.is_complete(state, params)
