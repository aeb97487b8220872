"""Brick assembly and disassembly as functional JAX environments.

``make(direction, structure, ...)`` returns an environment object (code, static
shapes) and its ``EnvParams`` (numbers, traced), in the manner of gymnax::

    env, params = make("disassembly", "10", rules="reference", mask="feasible")
    state, ts = env.reset(key, params)
    state, ts = env.step(state, action, params)

``rules`` is a :class:`~reverse_rl.rulesets.RuleSet` or its name; ``env.rules``
is always the RuleSet. ``from_world(direction, world)`` builds the same pair from one
:class:`~reverse_rl.world.World` value (a structure or a distribution of them).
"""

from __future__ import annotations

from typing import Any

from reverse_rl.env.assembly import AssemblyEnv
from reverse_rl.env.base import BrickEnv
from reverse_rl.env.disassembly import DisassemblyEnv
from reverse_rl.env.params import make_params
from reverse_rl.env.types import EnvParams, Observation, State, TimeStep
from reverse_rl.env.wrappers import AutoReset, AutoResetState
from reverse_rl.rulesets import PHYSICAL, REFERENCE, RULE_SETS, RuleSet, rule_set

DIRECTIONS = {"assembly": AssemblyEnv, "disassembly": DisassemblyEnv}

__all__ = [
    "DIRECTIONS", "PHYSICAL", "REFERENCE", "RULE_SETS", "AssemblyEnv", "AutoReset",
    "AutoResetState", "BrickEnv", "DisassemblyEnv", "EnvParams", "Observation", "RuleSet", "State",
    "TimeStep", "from_world", "make", "make_env", "make_params", "rule_set",
]  # fmt: skip


def make_env(
    direction: str,
    max_bricks: int,
    rules: str | RuleSet = "reference",
    mask: str = "none",
    goal_in_obs: bool = False,
) -> BrickEnv:
    """The environment object for ``direction`` (``assembly`` or ``disassembly``)."""
    if direction not in DIRECTIONS:
        raise ValueError(f"unknown direction {direction!r}; choose assembly or disassembly")
    return DIRECTIONS[direction](
        max_bricks=max_bricks, rules=rule_set(rules), mask=mask, goal_in_obs=goal_in_obs
    )


def make(
    direction: str,
    structure: Any,
    rules: str | RuleSet = "reference",
    mask: str = "none",
    max_bricks: int | None = None,
    max_steps: int | None = None,
    reward_mode: str = "per_step",
    slip: float = 0.0,
    drag: float = 0.0,
    goal_in_obs: bool = False,
) -> tuple[BrickEnv, EnvParams]:
    """An environment and its parameters for a structure (preset, path, array or Structure);
    ``slip`` and ``drag`` are the chances of the non-reversible effects (0: none)."""
    from reverse_rl.structures import load

    struct_ = load(structure, rules=rules)
    size = struct_.n_bricks if max_bricks is None else max_bricks
    env = make_env(direction, size, rules=rules, mask=mask, goal_in_obs=goal_in_obs)
    params = make_params(
        struct_, max_bricks=size, max_steps=max_steps, reward_mode=reward_mode,
        slip=slip, drag=drag,
    )  # fmt: skip
    return env, params


def from_world(
    direction: str, world: Any, max_bricks: int | None = None, goal_in_obs: bool = False,
    structure: Any = None,
) -> tuple[BrickEnv, Any]:  # fmt: skip
    """The environment of ``direction`` in a :class:`~reverse_rl.world.World` and its
    parameters: the structure's :class:`EnvParams`, or for a distribution
    (``world.structures``) the bank of its structures, one drawn at every reset (the
    observation then carries the goal). ``max_bricks`` pads to that many bricks;
    ``structure`` (a Structure), where given, replaces the one the world names."""
    rules = world.rules or "reference"
    mask = world.mask or "none"
    if world.structures is None or structure is not None:
        return make(
            direction, world.structure if structure is None else structure, rules=rules,
            mask=mask, max_bricks=max_bricks,
            max_steps=world.max_steps, reward_mode=world.reward_mode, slip=world.slip,
            drag=world.drag, goal_in_obs=goal_in_obs,
        )  # fmt: skip
    from reverse_rl.distributions import parse
    from reverse_rl.env.bank import make_bank

    dist = parse(world.structures, rules=rules)
    size = dist.max_bricks if max_bricks is None else max_bricks
    env = make_env(direction, size, rules=rules, mask=mask, goal_in_obs=True)
    bank = make_bank(dist.structures, size, world.max_steps, world.reward_mode, world.slip,
                     world.drag)  # fmt: skip
    return env, bank
