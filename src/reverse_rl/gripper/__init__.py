"""The gripper brick world: a continuous gripper moves identical 2x4 bricks in a 2-D
side view, between a tray and the goal slots of a target structure.

``make(direction, structure, ...)`` returns an environment object (code, static
shapes) and its ``GripperParams`` (numbers, traced), as :func:`reverse_rl.env.make`
does for the brick world::

    env, params = make("disassembly", "5")
    state, ts = env.reset(key, params)
    state, ts = env.step(state, jnp.array([0.5, -1.0, 0.0]), params)

The rules are in :mod:`reverse_rl.gripper.physics`; ``docs/gripper.md`` describes
the world.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from reverse_rl.gripper.core import (
    RULES,
    GripperAssemblyEnv,
    GripperDisassemblyEnv,
    GripperEnv,
    check_rules,
)
from reverse_rl.gripper.types import (
    ABSENT,
    ACTION_SIZE,
    HELD,
    LOOSE,
    PLACED,
    SCALE,
    TRAY,
    GripperParams,
    GripperState,
    default_max_steps,
    feature_size,
)
from reverse_rl.structures import StructureError, load

DIRECTIONS: dict[str, type[GripperEnv]] = {
    "assembly": GripperAssemblyEnv,
    "disassembly": GripperDisassemblyEnv,
}

NUMBERS: dict[str, float] = {
    "reward": 0.1,
    "max_move": 0.5,
    "grasp_tolerance": 0.5,
    "snap_tolerance": 0.25,
    "reach_shaping": 0.0,
    "carry_shaping": 0.0,
}
"""The world's constants that ``make_params`` takes by name, with their defaults (see
:class:`GripperParams`)."""

MAX_STEPS = 2**31 - 1
"""The largest episode limit: steps are counted in int32."""
TRAY_GAP = 4
"""Free studs between the structure's rightmost brick and the tray zone."""
MARGIN = 4
"""Studs of workspace left of the structure and right of the tray's edge."""
HEADROOM = 3
"""Layers of workspace above the structure's top layer (the tip's highest point is this
far above that layer's bottom)."""

__all__ = [
    "ABSENT", "ACTION_SIZE", "DIRECTIONS", "HELD", "LOOSE", "NUMBERS", "PLACED", "SCALE",
    "TRAY", "GripperAssemblyEnv", "GripperDisassemblyEnv", "GripperEnv", "GripperParams",
    "GripperState", "default_max_steps", "feature_size", "from_world", "make", "make_env",
    "make_params",
]  # fmt: skip


def check_numbers(numbers: dict[str, Any]) -> dict[str, float]:
    """The defaults of :data:`NUMBERS` updated with ``numbers``; ``ValueError`` in one line
    for an unknown name or a value out of range."""
    unknown = [name for name in numbers if name not in NUMBERS]
    if unknown:
        raise ValueError(
            f"unknown gripper parameter {unknown[0]!r}; choose from {', '.join(NUMBERS)}"
        )
    values = {**NUMBERS, **numbers}
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
            raise ValueError(f"{name} must be a number, got {value!r}")
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    if values["max_move"] == 0:
        raise ValueError("max_move must be greater than 0, got 0")
    if values["snap_tolerance"] >= 0.5:
        raise ValueError(
            f"snap_tolerance must be below 0.5 (half a stud), got {values['snap_tolerance']!r}"
        )
    return {name: float(value) for name, value in values.items()}


def check_max_steps(max_steps: Any) -> None:
    """``ValueError`` in one line for an episode limit that is not a whole number of steps
    in ``[1, MAX_STEPS]`` (None, the structure's default, passes)."""
    if max_steps is None:
        return
    whole = isinstance(max_steps, (int, np.integer)) and not isinstance(max_steps, bool)
    if not whole or not 1 <= max_steps <= MAX_STEPS:
        raise ValueError(
            f"max_steps must be a whole number of steps from 1 to {MAX_STEPS}, got {max_steps!r}"
        )


def make_params(
    structure: Any,
    max_bricks: int | None = None,
    max_steps: int | None = None,
    **numbers: float,
) -> GripperParams:
    """Parameters for ``structure`` (a Structure, preset name, file or goal array,
    validated under physical rules), padded with absent bricks to ``max_bricks``;
    ``numbers`` override :data:`NUMBERS` by name. The workspace follows from the
    structure: :data:`MARGIN` studs left of it, the tray zone :data:`TRAY_GAP` studs right
    of it and :data:`MARGIN` studs wide, :data:`HEADROOM` layers above it."""
    struct_ = load(structure, rules="physical")
    n = struct_.n_bricks
    size = n if max_bricks is None else max_bricks
    if size < n:
        raise StructureError(f"structure has {n} bricks, more than max_bricks={size}")
    check_max_steps(max_steps)
    values = check_numbers(numbers)
    layer, x = struct_.layers(), struct_.offsets()
    tray_x0 = float(x.max()) + 4 + TRAY_GAP

    def padded(column: np.ndarray) -> np.ndarray:
        out = np.zeros(size, dtype=np.float32)
        out[:n] = column
        return out

    host = GripperParams(
        goal_x=padded(x),
        goal_z=padded(layer),
        goal_valid=(np.arange(size) >= 1) & (np.arange(size) < n),
        n_bricks=np.int32(n),
        max_steps=np.int32(default_max_steps(n) if max_steps is None else max_steps),
        reward=np.float32(values["reward"]),
        max_move=np.float32(values["max_move"]),
        grasp_tolerance=np.float32(values["grasp_tolerance"]),
        snap_tolerance=np.float32(values["snap_tolerance"]),
        reach_shaping=np.float32(values["reach_shaping"]),
        carry_shaping=np.float32(values["carry_shaping"]),
        x_lo=np.float32(x.min() - MARGIN),
        x_hi=np.float32(tray_x0 + MARGIN),
        z_hi=np.float32(layer.max() + HEADROOM),
        tray_x0=np.float32(tray_x0),
    )
    return jax.tree.map(jnp.asarray, host)  # type: ignore[no-any-return]


def make_env(direction: str, max_bricks: int, rules: str = "physical") -> GripperEnv:
    """The gripper environment object for ``direction`` (``assembly`` or
    ``disassembly``)."""
    if direction not in DIRECTIONS:
        raise ValueError(f"unknown direction {direction!r}; choose assembly or disassembly")
    return DIRECTIONS[direction](max_bricks=max_bricks, rules=rules)


def make(
    direction: str,
    structure: Any,
    rules: str = "physical",
    max_bricks: int | None = None,
    max_steps: int | None = None,
    **numbers: float,
) -> tuple[GripperEnv, GripperParams]:
    """A gripper environment and its parameters for a structure (preset, path, array or
    Structure); see :func:`make_params`."""
    check_rules(rules)
    struct_ = load(structure, rules="physical")
    size = struct_.n_bricks if max_bricks is None else max_bricks
    env = make_env(direction, size, rules=rules)
    return env, make_params(struct_, max_bricks=size, max_steps=max_steps, **numbers)


def from_world(
    direction: str, world: Any, max_bricks: int | None = None, structure: Any = None
) -> tuple[GripperEnv, GripperParams]:
    """The gripper environment of ``direction`` in a :class:`~reverse_rl.world.World`
    (one structure, physical rules, no effects, no mask) and its parameters; ``structure``
    (a Structure), where given, replaces the one the world names (a saved run's goal)."""
    if world.structures is not None:
        raise ValueError("the gripper world: structure distributions are not supported yet")
    check_rules(world.rules or RULES)
    if getattr(world, "slip", 0.0) or getattr(world, "drag", 0.0):
        raise ValueError("the gripper world has no slip or drag; leave them at 0")
    if (getattr(world, "mask", None) or "none") != "none":
        raise ValueError(f"the gripper world has no action mask, got mask={world.mask!r}")
    if getattr(world, "reward_mode", "per_step") != "per_step":
        raise ValueError(
            f"the gripper world pays per step only, got reward_mode={world.reward_mode!r}"
        )
    chosen = world.structure if structure is None else structure
    return make(
        direction, chosen, max_bricks=max_bricks, max_steps=world.max_steps,
        reach_shaping=getattr(world, "reach_shaping", 0.0),
        carry_shaping=getattr(world, "carry_shaping", 0.0),
    )  # fmt: skip
