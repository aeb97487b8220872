"""Frozen data of the gripper world: its state, its parameters and its constants.

Shapes use ``N`` for the padded number of bricks (the environment's static
``max_bricks``). Units: ``x`` in studs along the studs, ``z`` in layers (one brick
height is 1); the world is a 2-D side view. Every container is an immutable pytree,
so states can be carried through ``lax.scan`` and batched with ``vmap``.
"""

from __future__ import annotations

from flax import struct

from reverse_rl.env.types import Array
from reverse_rl.geometry import BRICK_WIDTH

__all__ = [
    "ABSENT", "ACTION_SIZE", "BRICK_WIDTH", "FEATURES_PER_BRICK", "GLOBAL_FEATURES", "HELD",
    "LOOSE", "PLACED", "SCALE", "STEPS_PER_BRICK", "TRAY", "GripperParams", "GripperState",
    "default_max_steps", "feature_size",
]  # fmt: skip

ABSENT = 0
"""Status of a padding brick: not part of the task, never anywhere."""
PLACED = 1
"""Status of a brick sitting on whole studs on a placed brick (the base is always placed)."""
LOOSE = 2
"""Status of a brick resting where it fell, not on whole studs: it fills no slot."""
HELD = 3
"""Status of the brick in the gripper's fingers (at most one)."""
TRAY = 4
"""Status of a brick in the tray, the store right of the structure: not a physical box."""

ACTION_SIZE = 3
"""``(vx, vz, grip)``, each in ``[-1, 1]``."""
FEATURES_PER_BRICK = 10
"""Observation numbers per brick (see :meth:`GripperEnv.observe`)."""
GLOBAL_FEATURES = 6
"""Observation numbers about the gripper and the tray, ahead of the bricks'."""
SCALE = 10.0
"""Studs (or layers) per observation unit: keeps distances in the observation near 1."""


def feature_size(max_bricks: int) -> int:
    """Length of ``Observation.features`` for ``max_bricks`` bricks."""
    return GLOBAL_FEATURES + FEATURES_PER_BRICK * max_bricks


STEPS_PER_BRICK = 100
"""The default episode limit per brick to move. A scripted solution at full speed along
straight lines takes 49 to 55 per brick of the 5-brick preset; a learned policy wanders
and corrects, and at 60 per brick the limit, not the task, ended its episodes."""


def default_max_steps(n_bricks: int) -> int:
    """The gripper world's episode limit: :data:`STEPS_PER_BRICK` per brick to move (the
    base stays)."""
    return STEPS_PER_BRICK * (n_bricks - 1)


@struct.dataclass
class GripperState:
    """Where the bricks and the gripper are."""

    x: Array
    """float32 [N]: left edge of each brick; a held brick's follows the tip, a tray brick's
    is ``tray_x0`` (it is not a box), a padding brick's 0."""
    z: Array
    """float32 [N]: bottom of each brick; 0 for tray and padding bricks."""
    status: Array
    """int32 [N]: ``ABSENT``, ``PLACED``, ``LOOSE``, ``HELD`` or ``TRAY``."""
    tray_rank: Array
    """int32 [N]: order in the tray, last in highest (-1 when not in the tray)."""
    gripper: Array
    """float32 [2]: ``(gx, gz)``, the gripper's tip; its body is the box
    ``[gx - 0.5, gx + 0.5] x [gz, gz + 1]``."""
    closed: Array
    """bool []: the fingers are closed (holding a brick or not)."""
    held: Array
    """int32 []: index of the held brick, -1 when none."""
    step_count: Array
    """int32 []: steps taken in this episode."""
    key: Array
    """uint32 [2]: zeros; nothing here draws chances, but the brick world's state has a key
    and wrappers treat both worlds alike."""


@struct.dataclass
class GripperParams:
    """The numbers of one task: its goal slots, padded to ``N`` bricks, and the world's
    constants. Everything may be traced, so one compiled program serves every structure
    of up to ``N`` bricks."""

    goal_x: Array
    """float32 [N]: left edge of each goal slot (brick ``i``'s in the target); 0 for
    padding."""
    goal_z: Array
    """float32 [N]: layer of each goal slot (the base's is 0); 0 for padding."""
    goal_valid: Array
    """bool [N]: the slot is one to fill: True for the real bricks ``1..n_bricks-1``."""
    n_bricks: Array
    """int32 []: real bricks, the base included; bricks ``n_bricks..N-1`` are padding."""
    max_steps: Array
    """int32 []: steps after which an episode is truncated."""
    reward: Array
    """float32 []: reward of one slot filled (assembly) or one brick put in the tray
    (disassembly); the reverse step costs as much."""
    max_move: Array
    """float32 []: studs (layers) the tip moves per step at ``|v| = 1``."""
    grasp_tolerance: Array
    """float32 []: how far (Euclidean) the tip may be from a brick's grasp point, the top
    centre, for the fingers to catch it."""
    snap_tolerance: Array
    """float32 []: how far from whole studs (and how far above a whole layer) a released
    brick may be and still snap onto the studs."""
    reach_shaping: Array
    """float32 []: weight of the distance-to-next-brick shaping potential (0: off)."""
    carry_shaping: Array
    """float32 []: weight of the carry shaping potential (0: off)."""
    x_lo: Array
    """float32 []: leftmost tip position."""
    x_hi: Array
    """float32 []: rightmost tip position (inside the tray zone)."""
    z_hi: Array
    """float32 []: highest tip position; the lowest is 1, so a held brick stays above the
    table."""
    tray_x0: Array
    """float32 []: left edge of the tray zone ``gx >= tray_x0``."""
