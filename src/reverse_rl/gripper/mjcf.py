"""The gripper world's scene as a MuJoCo model (MJCF): bricks as boxes of a real 2x4
brick's size on a table, the gripper as a mocap body.

The side view's ``x`` (studs) is MJCF ``x``, its ``z`` (layers) is MJCF ``z`` (up),
and the bricks' two studs of depth lie along ``y``; a stud is 8 mm and a layer 9.6 mm,
in metres here. Every brick but the base is a body with a free joint at its pose; the
base is fastened to the table (it never moves in the world). The studs are drawn
but do not collide: a real brick's hollow underside takes the studs below it, so the
boxes touch face to face.

What holds a built structure together is the studs' clutch, which boxes alone do not
have (a brick may stand three of its four studs out from the one below it). Each
placed brick is welded (an ``equality`` weld named ``clutch_<upper>_<lower>``) to every
placed brick under it that it shares studs with, as the world's support rule has it; a
loose brick has no clutch and rests by friction alone. A held brick is welded to the
gripper (``grasp``). Tray bricks, which are no boxes in the world, stand in columns
beyond the gripper's reach, as the pictures draw them.

Only writing the text needs nothing; :func:`load_model` imports ``mujoco`` (the
``mujoco`` extra), lazily.
"""

from __future__ import annotations

import os
from typing import Any
from xml.sax.saxutils import quoteattr

import numpy as np

from reverse_rl.gripper.physics import BODY_HALF_WIDTH, BODY_HEIGHT, HALF
from reverse_rl.gripper.render import _Scene
from reverse_rl.gripper.types import BRICK_WIDTH, PLACED

__all__ = [
    "BRICK_MASS", "LAYER_M", "STUD_M", "brick_pose", "load_model", "save_scene", "scene_xml",
]  # fmt: skip

STUD_M = 0.008
"""A stud pitch in metres: the unit of ``x``."""
LAYER_M = 0.0096
"""A brick's height in metres: the unit of ``z``."""
DEPTH_STUDS = 2
"""A 2x4 brick's depth, in studs (along MJCF ``y``)."""
BRICK_MASS = 0.0023
"""kg: a 2x4 brick weighs about 2.3 g (it is hollow; the box is its outline)."""

TIMESTEP = 0.0005
"""s: small enough for stiff contacts between grams-light bricks."""
SOLREF = "0.002 1"
"""Contact and weld stiffness (time constant, damping ratio): stiff enough that a brick
sinks a few micrometres into its support, where MuJoCo's default (0.02 s) would let it
sink millimetres, a tenth of a layer."""
SOLIMP = "0.99 0.999 0.0001"
FRICTION = "0.4 0.005 0.0001"
"""ABS on ABS: sliding, torsional, rolling."""

_STUD_RADIUS = 0.0024
_STUD_HEIGHT = 0.0017
_FINGER = 0.25  # finger thickness, studs
_FINGER_LENGTH = 0.9  # layers below the tip
_OPEN = 0.5  # studs each finger stands off a brick's end when open


def _f(*values: float) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def _rgba(hex_color: str, alpha: float = 1.0) -> str:
    return _f(*(int(hex_color[k : k + 2], 16) / 255 for k in (1, 3, 5)), alpha)


def brick_pose(x: float, z: float) -> tuple[float, float, float]:
    """The MJCF position (metres) of the centre of a brick with left edge ``x`` and bottom
    ``z``."""
    return ((x + HALF) * STUD_M, 0.0, (z + 0.5) * LAYER_M)


def _pile_slot(k: int, s: _Scene) -> tuple[float, float]:
    """``(x, z)`` of the ``k``-th brick in the tray: columns no higher than the workspace,
    left to right from the picture's pile."""
    per_column = max(1, int(s.z_hi))
    return s.pile_x + (k // per_column) * (BRICK_WIDTH + 1), float(k % per_column)


def _clutches(s: _Scene) -> list[tuple[int, int]]:
    """``(upper, lower)`` placed bricks on top of each other that share studs."""
    placed = np.flatnonzero(s.status == PLACED).tolist()
    return [
        (i, j)
        for i in placed
        for j in placed
        if abs(s.z[j] - (s.z[i] - 1)) < 1e-4 and abs(s.x[i] - s.x[j]) < BRICK_WIDTH - 1e-4
    ]


def _brick_body(name: str, pos: tuple[float, float, float], color: str, free: bool) -> str:
    half = (BRICK_WIDTH * STUD_M / 2, DEPTH_STUDS * STUD_M / 2, LAYER_M / 2)
    top = half[2] + _STUD_HEIGHT / 2
    studs = "".join(
        f'\n      <geom class="stud" pos="{_f((k - 1.5) * STUD_M, (r - 0.5) * STUD_M, top)}"/>'
        for k in range(BRICK_WIDTH)
        for r in range(DEPTH_STUDS)
    )
    joint = f'\n      <freejoint name="{name}"/>' if free else ""
    return (
        f'    <body name="{name}" pos="{_f(*pos)}">{joint}\n'
        f'      <geom name="{name}" type="box" size="{_f(*half)}" mass="{BRICK_MASS}" '
        f'rgba="{_rgba(color)}"/>{studs}\n'
        f"    </body>\n"
    )


def _gripper_body(s: _Scene) -> str:
    tip = (s.gx * STUD_M, 0.0, s.gz * LAYER_M)
    body = (BODY_HALF_WIDTH * STUD_M, DEPTH_STUDS * STUD_M / 2, BODY_HEIGHT * LAYER_M / 2)
    finger = (_FINGER * STUD_M / 2, DEPTH_STUDS * STUD_M / 2, _FINGER_LENGTH * LAYER_M / 2)
    # Closed, the fingers' inner faces meet a held brick's ends; open, they stand off.
    inner = HALF + (0.0 if s.closed else _OPEN)
    fingers = "".join(
        f'\n      <geom name="finger_{side}" class="gripper" type="box" size="{_f(*finger)}" '
        f'pos="{_f(sign * (inner + _FINGER / 2) * STUD_M, 0, -finger[2])}"/>'
        for side, sign in (("left", -1), ("right", 1))
    )
    return (
        f'    <body name="gripper" mocap="true" pos="{_f(*tip)}">\n'
        f'      <geom name="gripper_body" class="gripper" type="box" size="{_f(*body)}" '
        f'pos="{_f(0, 0, body[2])}"/>{fingers}\n'
        f"    </body>\n"
    )


def scene_xml(structure_or_state: Any, params: Any = None, *, name: str = "gripper_world") -> str:
    """The MJCF text of a gripper-world state (a ``GripperState`` with its task
    ``params``), or with ``params`` None of a structure (preset, file, array or
    Structure) built, as a disassembly starts (the gripper where ``key(0)`` puts it)."""
    if params is None:
        import jax

        from reverse_rl.gripper import make

        env, params = make("disassembly", structure_or_state)
        state = env.initial_state(params, jax.random.key(0))
    else:
        state = structure_or_state
    s = _Scene.of(state, params)
    poses = [(i, brick_pose(s.x[i], s.z[i])) for i in s.solid()]
    if s.holding:
        poses.append((s.held, brick_pose(s.gx - HALF, s.gz - 1)))
    poses += [(i, brick_pose(*_pile_slot(k, s))) for k, i in enumerate(s.tray_order())]
    bodies = [_brick_body(f"brick{i}", pose, s.color(i), i != 0) for i, pose in poses]
    bodies.append(_gripper_body(s))

    welds = [
        f'    <weld name="clutch_{i}_{j}" body1="brick{i}" body2="brick{j}"/>\n'
        for i, j in _clutches(s)
    ]
    if s.holding:
        welds.append(f'    <weld name="grasp" body1="brick{s.held}" body2="gripper"/>\n')

    span_lo = (s.x_lo - HALF - 1) * STUD_M
    span_hi = (_pile_slot(max(len(s.tray_order()) - 1, 0), s)[0] + BRICK_WIDTH + 1) * STUD_M
    centre, half_span = (span_lo + span_hi) / 2, (span_hi - span_lo) / 2
    tray_lo = s.tray_x0 * STUD_M
    tray = (tray_lo + span_hi) / 2, (span_hi - tray_lo) / 2
    height = (s.z_hi + BODY_HEIGHT) * LAYER_M
    camera_y = -2.6 * max(half_span, height)  # a 45 degree view spans it
    return f"""<mujoco model={quoteattr(name)}>
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP}" gravity="0 0 -9.81" cone="elliptic" impratio="10"/>
  <visual><global offwidth="1280" offheight="720"/></visual>
  <default>
    <geom friction="{FRICTION}" solref="{SOLREF}" solimp="{SOLIMP}" margin="0"/>
    <equality solref="{SOLREF}" solimp="{SOLIMP}"/>
    <default class="stud">
      <geom type="cylinder" size="{_f(_STUD_RADIUS, _STUD_HEIGHT / 2)}" contype="0"
            conaffinity="0" density="0" group="1" rgba="1 1 1 0.25"/>
    </default>
    <default class="gripper">
      <geom rgba="0.45 0.47 0.5 1"/>
    </default>
  </default>
  <worldbody>
    <light name="key" directional="true" pos="0 -1 1" dir="0 1 -1"/>
    <camera name="side" pos="{_f(centre, camera_y, height / 2)}" xyaxes="1 0 0 0 0 1"/>
    <geom name="table" type="plane" size="{_f(half_span + 0.05, 0.1, 0.01)}"
          pos="{_f(centre, 0, 0)}" rgba="0.85 0.82 0.77 1"/>
    <geom name="tray_zone" type="box" size="{_f(tray[1], DEPTH_STUDS * STUD_M, 0.0001)}"
          pos="{_f(tray[0], 0, 0.0001)}" contype="0" conaffinity="0" rgba="0.8 0.86 0.92 1"/>
{"".join(bodies)}  </worldbody>
  <equality>
{"".join(welds)}  </equality>
</mujoco>
"""


def save_scene(structure_or_state: Any, path: str | os.PathLike[str], params: Any = None) -> None:
    """Write :func:`scene_xml` to ``path`` (``.xml``), atomically."""
    from pathlib import Path

    from reverse_rl.env.render.layout import _check_suffix
    from reverse_rl.io import atomic_write_text

    path = Path(path)
    _check_suffix(path, (".xml",), "a MuJoCo scene")
    atomic_write_text(path, scene_xml(structure_or_state, params, name=path.stem or "scene"))


def load_model(xml: str) -> Any:
    """``mujoco.MjModel`` of an MJCF text; a one-line ``ImportError`` naming the extra
    where mujoco is not installed."""
    try:
        import mujoco
    except ImportError:
        raise ImportError(
            "loading a scene needs MuJoCo: pip install 'reverse-rl[mujoco]'"
        ) from None
    return mujoco.MjModel.from_xml_string(xml)
