"""Frozen data of the brick environments.

Shapes use ``N`` for the padded number of bricks (the environment's static
``max_bricks``) and ``P`` for the number of connection positions (7). Every
array is a JAX array in the functional core (numpy on the Gymnasium face's
host path, which runs the same rule functions); every container is an
immutable pytree, so states can be carried through ``lax.scan`` and batched
with ``vmap``.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from flax import struct

from reverse_rl.geometry import BRICK_WIDTH, NUM_POSITIONS, STUD_OFFSET

__all__ = [
    "BRICK_WIDTH",
    "NUM_POSITIONS",
    "STUD_OFFSET",
    "Array",
    "EnvParams",
    "Observation",
    "State",
    "TimeStep",
]


Array = Any
"""What the rule functions take and give: a JAX array or tracer in the functional
core, a numpy array or scalar on the Gymnasium face's host path."""


@struct.dataclass
class EnvParams:
    """The numbers of one task: its target structure, padded to ``N`` bricks.

    Everything here may be traced, so one compiled program serves every
    structure of up to ``N`` bricks and parameter sweeps can be vmapped.
    """

    goal_parent: Array
    """int32 [N]: parent of each brick in the target; -1 for the base and padding."""
    goal_position: Array
    """int32 [N]: position (0..P-1) on the parent; -1 for the base and padding."""
    goal_layer: Array
    """int32 [N]: layer of each brick in the target (base 0); 0 for padding."""
    goal_x: Array
    """int32 [N]: left edge of each brick in studs, the base's at 0; 0 for padding."""
    n_bricks: Array
    """int32 []: number of real bricks; bricks ``n_bricks..N-1`` are padding."""
    max_steps: Array
    """int32 []: decisions after which an episode is truncated."""
    reward: Array
    """float32 []: reward of one successful placement or removal (0.1)."""
    completion_reward: Array
    """bool []: pay the whole ``reward * (n_bricks - 1)`` on the step that completes
    the task, nothing per step (the ``completion`` reward mode); False in the reference."""
    slip: Array
    """float32 []: chance that a placement which would be correct lands one position off
    (see :func:`reverse_rl.env.effects.slip_outcome`); 0 switches slips off, and with
    them the assembly's repair action ``(b, b, 0)``, which takes brick ``b`` off."""
    drag: Array
    """float32 []: chance that a removal of a brick with bricks resting on it takes it
    off together with everything resting on it; 0 (no drag) leaves such a removal
    impossible, as without effects."""


@struct.dataclass
class State:
    """The world: which bricks are connected, and where."""

    parent: Array
    """int32 [N]: brick each brick is attached to; -1 when loose (and for the base)."""
    position: Array
    """int32 [N]: position on that parent; -1 when loose."""
    step_count: Array
    """int32 []: decisions taken in this episode."""
    key: Array = struct.field(default_factory=lambda: np.zeros(2, dtype=np.uint32))
    """uint32 [2]: the raw data of the episode's key (``jax.random.key_data``), from
    which each step draws its chances (:func:`reverse_rl.env.effects.effect_draws`);
    constant within an episode. Only the effects (``EnvParams.slip``, ``drag``) read
    it: with both 0 the world is deterministic. Zeros unless given."""

    @property
    def connected(self) -> Array:
        """bool [N]: whether each brick is attached to a parent (never the base)."""
        return self.parent >= 0


@struct.dataclass
class Observation:
    """What the agent sees, with the actions it may take."""

    features: jax.Array
    """float32 [3N]: per brick ``[is_connected, connected_to, position]``, -1 for none.

    Exactly the reference environment's observation when ``N`` equals the
    structure's size. With ``goal_in_obs`` float32 [6N]: per brick those three, then
    ``[goal_parent, goal_position, is_real]`` (see :func:`rules.goal_features`)."""
    action_mask: jax.Array
    """bool [N, N, P]: allowed ``(brick, target, position)`` triples.

    Never all False: where nothing is allowed (a terminal state) every action is
    allowed instead, so no softmax sees an empty support."""


@struct.dataclass
class TimeStep:
    """The result of ``reset`` or ``step``."""

    observation: Observation
    reward: jax.Array
    """float32 []: reward of the step that led here (0 after ``reset``)."""
    terminated: jax.Array
    """bool []: the task is finished; do not bootstrap."""
    truncated: jax.Array
    """bool []: the step limit cut the episode; bootstrap from ``observation``."""
    extras: dict[str, Any]
    """Per-step facts, identical keys for both directions:

    - ``effective`` (bool []): the action changed the structure;
    - ``augmented_action`` (int32 [3]): ``(brick, parent, position)`` of the
      connection the action made or removed; ``(-1, -1, -1)`` when it did nothing.
    - ``removed`` (bool [N]): the bricks that came off in this step (one for a
      plain removal or an assembly repair, a whole sub-assembly for a dragged one).
    """

    @property
    def done(self) -> jax.Array:
        """bool []: the episode ended, by termination or truncation."""
        return self.terminated | self.truncated

    @property
    def task_reward(self) -> jax.Array:
        """float32 []: the task's reward alone. A world with shaping terms (the gripper
        world's) gives it as ``extras["task_reward"]`` beside ``reward``, which the learner
        sees; every return that is reported counts this one."""
        return self.extras.get("task_reward", self.reward)
