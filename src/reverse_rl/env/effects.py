"""The non-reversible effects of the brick world (``EnvParams.slip`` and ``drag``) as rules.

A placement may slip one position off its slot (:func:`slip_outcome`); a brick with
bricks resting on it may be dragged out with all of them (:func:`can_drag`,
:func:`sub_assembly`); where placements slip, the assembly may take a brick off again
(:func:`can_repair`). Each step's chances come from the episode's own key and the step
count (:func:`effect_draws`, :func:`episode_key`), so that the core and the Gymnasium
face, given the same draws, do the same thing. Like :mod:`reverse_rl.env.rules`, which
these build on, every function serves numpy and JAX arrays alike.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from reverse_rl.env.rules import (
    array_namespace,
    can_remove,
    carried,
    carries,
    is_repair,
    movable,
    repeat,
    resting,
    slot_free,
)
from reverse_rl.env.types import Array, EnvParams, State
from reverse_rl.rulesets import RuleSet

__all__ = [
    "can_drag", "can_repair", "effect_draws", "effects_on", "episode_key", "slip_outcome",
    "sub_assembly",
]  # fmt: skip


def effects_on(params: EnvParams) -> Array:
    """bool []: the world has a non-reversible effect (``slip`` or ``drag`` above 0)."""
    return (params.slip > 0) | (params.drag > 0)


def effect_draws(key: Array, step_count: Array) -> jax.Array:
    """float32 [2]: the chances of one step, uniform in [0, 1): whether its effect
    happens, and which way a slip goes. ``key`` is ``State.key``; the draws depend
    on nothing else than the key and the step, so any caller gets the same."""
    base = jax.random.wrap_key_data(jnp.asarray(key, dtype=jnp.uint32))
    return jax.random.uniform(jax.random.fold_in(base, step_count), (2,), dtype=jnp.float32)


def episode_key(key: Array) -> jax.Array:
    """uint32 [2]: ``State.key`` of an episode reset with ``key`` (typed or raw): a
    stream of its own, so that a caller who keeps using ``key`` draws other numbers."""
    return jax.random.key_data(jax.random.fold_in(key, 0x51_1D))


def slip_outcome(
    state: State, params: EnvParams, target: Array, position: Array, draws: Array,
    rules: RuleSet,
) -> tuple[Array, Array]:  # fmt: skip
    """``(lands, position)`` of a placement that would be correct at ``position``.

    With chance ``params.slip`` (``draws[0] < slip``) it slips to ``position - 1``
    or ``position + 1``, whichever slot is free (:func:`~reverse_rl.env.rules.slot_free`), the two
    equally likely (``draws[1]``); where neither is, the brick stays loose
    (``lands`` False). Otherwise it lands where it was put.
    """
    xp = array_namespace(state.parent)
    slips = draws[0] < params.slip
    left = slot_free(state, params, target, position - 1, rules)
    right = slot_free(state, params, target, position + 1, rules)
    go_left = left & (~right | (draws[1] < 0.5))
    shifted = xp.where(go_left, position - 1, position + 1)
    return ~slips | left | right, xp.where(slips, shifted, position)


def can_repair(state: State, params: EnvParams, action: Array, rules: RuleSet) -> Array:
    """bool []: ``action`` is the assembly's repair ``(b, b, 0)`` of a brick that can come
    off (:func:`~reverse_rl.env.rules.can_remove`), in a world with slips, where a brick
    may need taking off again. Never a placement: a brick is never its own target."""
    brick, target, position = action[0], action[1], action[2]
    repair = is_repair(brick, target, position)
    return (params.slip > 0) & repair & can_remove(state, params, brick, rules)


def sub_assembly(state: State, params: EnvParams, brick: Array, rules: RuleSet) -> Array:
    """bool [N]: ``brick`` and everything resting on it, directly or through others:
    what comes off with it when it is dragged out."""
    xp = array_namespace(state.parent)
    size = state.parent.shape[0]
    rests = resting(state, params, rules)
    # Every pass reaches one layer higher; N - 1 passes reach the top of any chain.
    return repeat(
        size - 1,
        lambda taken: taken | (rests & taken[None, :]).any(axis=1),
        xp.asarray(xp.arange(size) == brick),
    )


def can_drag(state: State, params: EnvParams, brick: Array, rules: RuleSet) -> Array:
    """bool []: ``brick`` is connected with bricks resting on it, in a world with drag:
    pulling it takes it off, with everything on it, with chance ``params.drag``."""
    held = carried(state, params, rules)[brick] if rules.held_by_studs else carries(state, brick)
    return (params.drag > 0) & movable(brick, params) & state.connected[brick] & held
