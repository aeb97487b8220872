"""Turning a :class:`~reverse_rl.structures.Structure` into padded :class:`EnvParams`."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from reverse_rl.env.types import EnvParams
from reverse_rl.structures import Structure, StructureError, default_max_steps

REWARD = 0.1
"""Reward of one successful placement or removal, as in the reference."""


REWARD_MODES = ("per_step", "completion")


MAX_STEPS = 2**31 - 1
"""The largest episode limit: steps are counted in int32."""


def check_settings(max_steps: Any, slip: Any, drag: Any) -> None:
    """:class:`StructureError` (a ``ValueError``) for an episode limit that is not a whole
    number of steps in ``[1, MAX_STEPS]`` (None: the structure's default) or chances
    outside ``[0, 1]``."""
    if max_steps is not None:
        whole = isinstance(max_steps, (int, np.integer)) and not isinstance(max_steps, bool)
        if not whole or not 1 <= max_steps <= MAX_STEPS:
            raise StructureError(
                f"max_steps must be a whole number of steps from 1 to {MAX_STEPS}, "
                f"got {max_steps!r}"
            )
    for name, chance in (("slip", slip), ("drag", drag)):
        if not isinstance(chance, (int, float, np.number)) or not 0.0 <= chance <= 1.0:
            raise StructureError(f"{name} must be a chance between 0 and 1, got {chance!r}")


def make_params(
    structure: Structure,
    max_bricks: int | None = None,
    max_steps: int | None = None,
    reward_mode: str = "per_step",
    slip: float = 0.0,
    drag: float = 0.0,
) -> EnvParams:
    """Parameters for ``structure``, padded with inert bricks to ``max_bricks``.

    Padding bricks have no goal, are never in the structure and are masked out
    by every non-trivial mask, so structures of different sizes share one
    compiled program when they share ``max_bricks``. ``slip`` and ``drag`` are
    the chances of the non-reversible effects (see :class:`EnvParams`), each in
    ``[0, 1]``; 0 leaves the world exactly as it is without them.
    """
    host = host_params(structure, max_bricks, max_steps, reward_mode, slip, drag)
    return jax.tree.map(jnp.asarray, host)  # type: ignore[no-any-return]


def host_params(
    structure: Structure,
    max_bricks: int | None = None,
    max_steps: int | None = None,
    reward_mode: str = "per_step",
    slip: float = 0.0,
    drag: float = 0.0,
) -> EnvParams:
    """:func:`make_params` as numpy arrays (cheap to make by the thousand and stack)."""
    n = structure.n_bricks
    size = n if max_bricks is None else max_bricks
    if size < n:
        raise StructureError(f"structure has {n} bricks, more than max_bricks={size}")
    if reward_mode not in REWARD_MODES:
        raise StructureError(f"unknown reward mode {reward_mode!r}; choose per_step or completion")
    check_settings(max_steps, slip, drag)
    steps = default_max_steps(n) if max_steps is None else max_steps

    def padded(values: np.ndarray, fill: int) -> np.ndarray:
        out = np.full(size, fill, dtype=np.int32)
        out[:n] = values
        return out

    return EnvParams(
        goal_parent=padded(np.array(structure.parent), -1),
        goal_position=padded(np.array(structure.position), -1),
        goal_layer=padded(structure.layers(), 0),
        goal_x=padded(structure.offsets(), 0),
        n_bricks=np.int32(n),
        max_steps=np.int32(steps),
        reward=np.float32(REWARD),
        completion_reward=np.bool_(reward_mode == "completion"),
        slip=np.float32(slip),
        drag=np.float32(drag),
    )
