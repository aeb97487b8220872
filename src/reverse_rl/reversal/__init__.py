"""What Reverse RL needs from a world: the :class:`Reversal` protocol and its one reversal in time.

Reverse RL learns assembly from disassembly experience. A world takes part by providing a
:class:`Reversal`: its two directions (the ``assembly`` and ``disassembly`` environment
objects), ``reverse``, which maps one column of a disassembly rollout to assembly
experience (:class:`ReversedSteps`), and ``replays``, which checks one reversed step in
the assembly world. A world writes only its per-step mapping (what a disassembly step is
as an assembly transition) and hands it to :func:`reverse_episodes`, which reverses every
episode of the column in time (:func:`segment_permutation`): the permutation, the open
ends and the bookkeeping are written here once for every world.

:func:`reversal_for` picks the reversal of the worlds this package ships: the brick
world's (:mod:`~reverse_rl.reversal.bricks`) and the gripper world's
(:mod:`~reverse_rl.reversal.gripper`). A world of one's own passes its reversal object
to the trainer instead (see ``docs/reverse_rl_for_your_world.md``).
"""

from __future__ import annotations

from typing import Any

from reverse_rl.env.disassembly import DisassemblyEnv
from reverse_rl.gripper.core import GripperDisassemblyEnv
from reverse_rl.reversal.bricks import BrickReversal
from reverse_rl.reversal.gripper import GripperReversal
from reverse_rl.reversal.protocol import (
    Reversal,
    ReversedSteps,
    Trajectory,
    fraction_kept,
    loop_steps,
    reverse_episodes,
    segment_bounds,
    segment_permutation,
    splice_loops,
    step_tasks,
)

__all__ = [
    "BrickReversal",
    "GripperReversal",
    "Reversal",
    "ReversedSteps",
    "Trajectory",
    "fraction_kept",
    "loop_steps",
    "reversal_for",
    "reverse_episodes",
    "segment_bounds",
    "segment_permutation",
    "splice_loops",
    "step_tasks",
]


def reversal_for(env: Any) -> Reversal:
    """The reversal of a disassembly environment of one of this package's worlds: the
    brick world's or the gripper world's. Raises ``ValueError`` for an assembly
    environment or an environment of another world (whose author passes its own
    :class:`Reversal` instead)."""
    if isinstance(env, DisassemblyEnv):
        return BrickReversal.of(env)
    if isinstance(env, GripperDisassemblyEnv):
        return GripperReversal.of(env)
    direction = getattr(env, "direction", None)
    if direction != "disassembly":
        raise ValueError(f"Reverse RL learns from disassembly; got a {direction} environment")
    raise ValueError(
        f"no reversal for a {type(env).__name__}: pass the world's own Reversal "
        "(reverse_rl.reversal.Reversal) instead of its environment"
    )
