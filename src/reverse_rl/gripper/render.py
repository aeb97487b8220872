"""Pictures of the gripper world seen from the side: RGB arrays, PNG files and GIFs.

A picture shows the table, the tray zone (``gx >= tray_x0``, shaded) with the tray's
bricks stacked beyond the gripper's reach, the goal slots as dashed outlines, every
brick coloured by its status and the gripper, open (fingers spread) or closed, with
the brick it holds. Every picture of one task's parameters has the same size (it
spans the workspace, not the bricks), so the frames of an episode make a GIF as they
are. Drawn with Pillow; the frames are written by the brick world's writer,
:func:`reverse_rl.env.render.save_frames`.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from reverse_rl.env.render.layout import BASE_COLOR
from reverse_rl.gripper.physics import BODY_HALF_WIDTH, BODY_HEIGHT, HALF
from reverse_rl.gripper.types import BRICK_WIDTH, HELD, LOOSE, PLACED, TRAY

__all__ = ["STATUS_COLORS", "TRAY_GAP", "episode_frames", "picture", "save_episode", "save_picture"]

# LDraw colours (as in the brick world's pictures), one per status.
STATUS_COLORS = {
    "base": BASE_COLOR[1],  # dark grey
    "slot": "#237841",  # green: PLACED in a goal slot
    "placed": "#F2CD37",  # yellow: PLACED on whole studs, but not in a goal slot
    "loose": "#FE8A18",  # orange: LOOSE, where it fell
    "held": "#0055BF",  # blue: in the fingers
    "tray": "#A0A5A9",  # light grey: in the tray
}
"""Face colour of a brick by what it is doing (hex sRGB)."""

TRAY_GAP = 3.0
"""Studs between the gripper's reach (a held brick's right edge at ``x_hi + 2``) and the
drawn pile of tray bricks, which are no boxes and so never in the way."""

_LAYER = 1.2  # a layer is 9.6 mm, a stud pitch 8 mm
_STUD_W = 0.6
_STUD_H = 0.2
_TABLE = 0.4  # table thickness, in layers
_MARGIN = 0.5
_GOAL_TOL = 1e-4
_INK = (34, 34, 34)


def _rgb(hex_color: str) -> tuple[int, int, int]:
    return tuple(int(hex_color[k : k + 2], 16) for k in (1, 3, 5))  # type: ignore[return-value]


def _ink(face: tuple[int, int, int]) -> tuple[int, int, int]:
    """Dark text on a light face, white on a dark one."""
    r, g, b = face
    return (27, 27, 27) if 0.299 * r + 0.587 * g + 0.114 * b > 150 else (255, 255, 255)


def _shade(rgb: tuple[int, int, int], amount: float) -> tuple[int, int, int]:
    """Mix towards white (amount > 0) or black (amount < 0)."""
    target = 255 if amount > 0 else 0
    return tuple(round(c + (target - c) * abs(amount)) for c in rgb)  # type: ignore[return-value]


@dataclasses.dataclass(frozen=True)
class _Frame:
    """World-to-pixel map of one task's pictures (world: studs right, layers up)."""

    x_min: float
    x_max: float
    z_max: float
    scale: float
    """Pixels per stud."""
    title_px: int

    @property
    def width(self) -> int:
        return round((self.x_max - self.x_min) * self.scale)

    @property
    def height(self) -> int:
        return self.title_px + round((self.z_max + _TABLE) * _LAYER * self.scale)

    def px(self, x: float) -> float:
        return (x - self.x_min) * self.scale

    def py(self, z: float) -> float:
        return self.title_px + (self.z_max - z) * _LAYER * self.scale

    def box(self, x0: float, x1: float, z0: float, z1: float) -> tuple[float, float, float, float]:
        return (self.px(x0), self.py(z1), self.px(x1), self.py(z0))


@dataclasses.dataclass(frozen=True)
class _Scene:
    """The numbers of a state and its task, as numpy (from JAX or numpy arrays)."""

    x: np.ndarray
    z: np.ndarray
    status: np.ndarray
    tray_rank: np.ndarray
    gx: float
    gz: float
    closed: bool
    held: int
    goal_x: np.ndarray
    goal_z: np.ndarray
    goal_valid: np.ndarray
    x_lo: float
    x_hi: float
    z_hi: float
    tray_x0: float

    @classmethod
    def of(cls, state: Any, params: Any) -> _Scene:
        g = np.asarray(state.gripper, dtype=float)
        return cls(
            x=np.asarray(state.x, dtype=float), z=np.asarray(state.z, dtype=float),
            status=np.asarray(state.status), tray_rank=np.asarray(state.tray_rank),
            gx=float(g[0]), gz=float(g[1]), closed=bool(state.closed), held=int(state.held),
            goal_x=np.asarray(params.goal_x, dtype=float),
            goal_z=np.asarray(params.goal_z, dtype=float),
            goal_valid=np.asarray(params.goal_valid, dtype=bool),
            x_lo=float(params.x_lo), x_hi=float(params.x_hi), z_hi=float(params.z_hi),
            tray_x0=float(params.tray_x0),
        )  # fmt: skip

    def in_slot(self, i: int) -> bool:
        """Whether brick ``i`` is PLACED exactly in a goal slot (any: bricks are alike)."""
        hit = (np.abs(self.goal_x - self.x[i]) < _GOAL_TOL) & (
            np.abs(self.goal_z - self.z[i]) < _GOAL_TOL
        )
        return bool(self.status[i] == PLACED and (hit & self.goal_valid).any())

    def solid(self) -> list[int]:
        """Bricks that are boxes where they are: placed (the base too) or loose."""
        return np.flatnonzero((self.status == PLACED) | (self.status == LOOSE)).tolist()

    @property
    def holding(self) -> bool:
        """Whether a brick hangs in the fingers."""
        return self.held >= 0 and bool(self.status[self.held] == HELD)

    def color(self, i: int) -> str:
        """Brick ``i``'s colour in :data:`STATUS_COLORS`."""
        status = int(self.status[i])
        if i == 0:
            return STATUS_COLORS["base"]
        if status == PLACED:
            return STATUS_COLORS["slot"] if self.in_slot(i) else STATUS_COLORS["placed"]
        if status == LOOSE:
            return STATUS_COLORS["loose"]
        return STATUS_COLORS["held"] if status == HELD else STATUS_COLORS["tray"]

    def tray_order(self) -> list[int]:
        """Tray bricks, first in (lowest rank) first."""
        tray = np.flatnonzero(self.status == TRAY)
        return sorted(tray.tolist(), key=lambda i: int(self.tray_rank[i]))

    @property
    def pile_x(self) -> float:
        """Left edge of the drawn tray pile."""
        return self.x_hi + HALF + TRAY_GAP


def _frame(scene: _Scene, width: int, title: bool) -> _Frame:
    x_min = scene.x_lo - HALF - _MARGIN
    x_max = scene.pile_x + BRICK_WIDTH + _MARGIN
    scale = width / (x_max - x_min)
    z_max = scene.z_hi + BODY_HEIGHT + _MARGIN
    title_px = round(float(np.clip(width / 32, 13, 22))) + 8 if title else 0
    return _Frame(x_min, x_max, z_max, scale, title_px)


def _font(size: float) -> Any:
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=max(8.0, size))
    except TypeError:  # Pillow before 10.1: one bitmap size
        return ImageFont.load_default()


def _dashed_box(draw: Any, box: Sequence[float], fill: Any, dash: float, width: int) -> None:
    x0, y0, x1, y1 = box
    for a, b, horizontal, at in ((x0, x1, True, y0), (x0, x1, True, y1),
                                 (y0, y1, False, x0), (y0, y1, False, x1)):  # fmt: skip
        t = a
        while t < b:
            u = min(t + dash, b)
            line = [(t, at), (u, at)] if horizontal else [(at, t), (at, u)]
            draw.line(line, fill=fill, width=width)
            t += 2 * dash


def _brick(
    draw: Any, f: _Frame, x: float, z: float, color: str, height: float = 1.0,
    label: str | None = None, font: Any = None,
) -> None:  # fmt: skip
    """A 2x4 brick (left edge ``x``, bottom ``z``); studs only at full height."""
    face = _rgb(color)
    edge = _shade(face, -0.45)
    line = max(1, round(f.scale / 14))
    if height >= 1.0:
        stud_top = z + height + _STUD_H / _LAYER  # _STUD_H is in studs
        for k in range(BRICK_WIDTH):
            sx = x + k + (1 - _STUD_W) / 2
            draw.rectangle(f.box(sx, sx + _STUD_W, z + height - 0.05, stud_top), fill=face,
                           outline=edge, width=line)  # fmt: skip
    draw.rectangle(f.box(x, x + BRICK_WIDTH, z, z + height), fill=face, outline=edge, width=line)
    if label is not None and height >= 1.0:
        draw.text((f.px(x + HALF), f.py(z + 0.5)), label, fill=_ink(face), font=font, anchor="mm")


def _gripper(draw: Any, f: _Frame, s: _Scene) -> None:
    steel, dark = (150, 156, 162), (70, 74, 78)
    line = max(1, round(f.scale / 14))
    gx, gz = s.gx, s.gz
    top = f.z_max + 1.0
    rod = 0.15
    draw.rectangle(f.box(gx - rod, gx + rod, gz + BODY_HEIGHT, top), fill=steel, outline=dark,
                   width=line)  # fmt: skip
    draw.rectangle(f.box(gx - BODY_HALF_WIDTH, gx + BODY_HALF_WIDTH, gz, gz + BODY_HEIGHT),
                   fill=dark, outline=_INK, width=line)  # fmt: skip
    # The fingers hang from a bar at the tip; closed they are upright at the brick's ends,
    # open they are splayed outwards.
    reach, bar = HALF + 0.25, 0.18
    draw.rectangle(f.box(gx - reach, gx + reach, gz, gz + bar), fill=steel, outline=dark,
                   width=line)  # fmt: skip
    spread = 0.0 if s.closed else 0.7
    for side in (-1, 1):
        inner, outer = gx + side * HALF, gx + side * reach
        finger = [(inner, gz), (outer, gz), (outer + side * spread, gz - 0.9),
                  (inner + side * spread, gz - 0.9)]  # fmt: skip
        draw.polygon([(f.px(x), f.py(z)) for x, z in finger], fill=steel, outline=dark)


def picture(state: Any, params: Any, *, width: int = 640, title: str | None = None,
            names: bool = True) -> np.ndarray:  # fmt: skip
    """The gripper world's ``state`` (a :class:`~reverse_rl.gripper.types.GripperState`,
    JAX or numpy) in its task ``params``, as a uint8 ``H x W x 3`` array, ``width``
    pixels wide. ``title`` adds a line above; ``names`` labels bricks with their index.

    Bricks are coloured by :data:`STATUS_COLORS`; goal slots not yet filled show as
    dashed outlines. Pictures of one ``params`` (and title or not) have one size."""
    from PIL import Image, ImageDraw

    if width < 64:
        raise ValueError(f"width must be at least 64 pixels, got {width}")
    s = _Scene.of(state, params)
    f = _frame(s, int(width), title is not None)
    img = Image.new("RGB", (f.width, f.height), "white")
    draw = ImageDraw.Draw(img)
    font = _font(f.scale * 0.75)
    line = max(1, round(f.scale / 14))

    # the tray zone, then the table across the whole picture
    draw.rectangle(f.box(s.tray_x0, f.x_max, 0, f.z_max), fill=(234, 240, 246))
    draw.line([(f.px(s.tray_x0), f.py(0)), (f.px(s.tray_x0), f.py(f.z_max))],
              fill=(150, 170, 190), width=line)  # fmt: skip
    draw.text((f.px(s.tray_x0) + 3, f.py(f.z_max) + 2), "tray", fill=(90, 110, 130), font=font)
    draw.rectangle(f.box(f.x_min, f.x_max, -_TABLE, 0), fill=(216, 210, 196))
    draw.rectangle(f.box(f.x_min, f.x_max, -0.05, 0), fill=(185, 177, 160))

    for g in np.flatnonzero(s.goal_valid):  # outlines first: a brick in its slot covers it
        dash = max(2.0, f.scale / 3)
        box = f.box(s.goal_x[g], s.goal_x[g] + BRICK_WIDTH, s.goal_z[g], s.goal_z[g] + 1)
        _dashed_box(draw, box, (60, 60, 60), dash, line)

    for i in sorted(s.solid(), key=lambda i: (s.z[i], i)):  # lower first: studs under bodies
        _brick(draw, f, s.x[i], s.z[i], s.color(i), label=str(i) if names else None, font=font)

    pile = s.tray_order()
    if pile:  # a pile no higher than the workspace: thin slabs when it would be higher
        h = min(1.0, s.z_hi / len(pile))
        for k, i in enumerate(pile):
            _brick(draw, f, s.pile_x, k * h, s.color(i), height=h,
                   label=str(i) if names else None, font=font)  # fmt: skip

    if s.holding:
        _brick(draw, f, s.gx - HALF, s.gz - 1, s.color(s.held),
               label=str(s.held) if names else None, font=font)  # fmt: skip
    _gripper(draw, f, s)

    if title is not None:
        draw.rectangle((0, 0, f.width, f.title_px), fill="white")
        draw.text((6, f.title_px / 2), title, fill=_INK, font=_font(f.title_px - 8), anchor="lm")
    return np.asarray(img)


def episode_frames(
    states: Sequence[Any], params: Any, titles: Sequence[str] | None = None, *,
    width: int = 480, names: bool = True,
) -> list[np.ndarray]:  # fmt: skip
    """:func:`picture` of each state of an episode (one size), titled by ``titles``."""
    if titles is not None and len(titles) != len(states):
        raise ValueError(f"{len(titles)} titles for {len(states)} states")
    return [
        picture(st, params, width=width, names=names,
                title=None if titles is None else titles[k])
        for k, st in enumerate(states)
    ]  # fmt: skip


def save_episode(
    states: Sequence[Any], params: Any, path: str | os.PathLike[str],
    titles: Sequence[str] | None = None, *, width: int = 480, frame_ms: int = 100,
    names: bool = True,
) -> None:  # fmt: skip
    """Write an episode's states as an animated ``.gif`` (``frame_ms`` per frame; the last
    lingers) or a ``.png`` strip of frames, atomically."""
    from reverse_rl.env.render import save_frames

    frames = episode_frames(states, params, titles, width=width, names=names)
    save_frames(frames, path, frame_ms, last_ms=max(1000, 3 * frame_ms))


def save_picture(
    state: Any, params: Any, path: str | os.PathLike[str], *, width: int = 640,
    title: str | None = None, names: bool = True,
) -> None:  # fmt: skip
    """Write :func:`picture` of ``state`` to a ``.png`` file (or a one-frame ``.gif``),
    atomically."""
    from reverse_rl.env.render import save_frames

    save_frames([picture(state, params, width=width, title=title, names=names)], path)
