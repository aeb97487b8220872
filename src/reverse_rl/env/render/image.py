"""Pictures seen from the side: matplotlib figures, RGB arrays, PNG, PDF and SVG files.

Drawn with matplotlib on an Agg canvas, imported lazily (never ``pyplot``).
"""

from __future__ import annotations

import dataclasses
import io
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from reverse_rl.env.render.layout import (
    Placement,
    _Bounds,
    _bounds_for,
    _check_suffix,
    _footer,
    _state_arrays,
    layer_color,
    place_bricks,
)
from reverse_rl.geometry import BRICK_WIDTH
from reverse_rl.io import atomic_write_bytes
from reverse_rl.structures import Structure, load

if TYPE_CHECKING:
    from matplotlib.figure import Figure

IMAGE_SUFFIXES = (".png", ".pdf", ".svg")
"""File types of :func:`save_structure_image`."""

# Side view proportions of a real 2x4 brick, in stud pitches (8 mm): 9.6 mm tall,
# studs 4.8 mm wide and 1.7 mm high.
_BRICK_H = 1.2
_STUD_W = 0.6
_STUD_H = 0.2
_TABLE_H = 0.35
_MARGIN = 0.6
_DPI = 100


def _shade(hex_color: str, amount: float) -> tuple[float, float, float]:
    """Mix towards white (amount > 0) or black (amount < 0)."""
    rgb = np.array([int(hex_color[k : k + 2], 16) for k in (1, 3, 5)], dtype=float) / 255
    target = 1.0 if amount > 0 else 0.0
    return tuple((rgb + (target - rgb) * abs(amount)).tolist())  # type: ignore[return-value]


def _ink(hex_color: str) -> str:
    r, g, b = (int(hex_color[k : k + 2], 16) for k in (1, 3, 5))
    return "#1b1b1b" if 0.299 * r + 0.587 * g + 0.114 * b > 150 else "white"


def _rect(x0: float, y0: float, w: float, h: float) -> list[tuple[float, float]]:
    return [(x0, y0), (x0 + w, y0), (x0 + w, y0 + h), (x0, y0 + h)]


@dataclasses.dataclass(frozen=True)
class _Canvas:
    """Pixel layout of one picture; equal bounds give equal sizes (GIF frames)."""

    bounds: _Bounds
    width: int
    title: bool
    caption_lines: int

    @property
    def x_lim(self) -> tuple[float, float]:
        return self.bounds.x_min - _MARGIN, self.bounds.x_max + _MARGIN

    @property
    def y_lim(self) -> tuple[float, float]:
        return -_TABLE_H, self.bounds.layers * _BRICK_H + _STUD_H + _MARGIN / 2

    @property
    def stud_px(self) -> float:
        lo, hi = self.x_lim
        return self.width / (hi - lo)

    @property
    def text_pt(self) -> float:
        return float(np.clip(self.width / 45, 8, 14))

    @property
    def line_px(self) -> int:
        return round(self.text_pt / 72 * _DPI * 1.7)

    @property
    def title_px(self) -> int:
        return self.line_px + 4 if self.title else 0

    @property
    def caption_px(self) -> int:
        return self.caption_lines * self.line_px + (4 if self.caption_lines else 0)

    @property
    def axes_px(self) -> int:
        lo, hi = self.y_lim
        return round((hi - lo) * self.stud_px)

    @property
    def height(self) -> int:
        return self.axes_px + self.title_px + self.caption_px


def _draw(
    fig: Figure, placement: Placement, canvas: _Canvas, title: str | None,
    caption: Sequence[str], names: bool,
) -> None:  # fmt: skip
    from matplotlib.collections import PolyCollection

    fig.clear()
    fig.set_size_inches(canvas.width / _DPI, canvas.height / _DPI)
    fig.set_facecolor("white")
    ax = fig.add_axes((0.0, canvas.caption_px / canvas.height, 1.0, canvas.axes_px / canvas.height))
    ax.set_axis_off()
    ax.set_xlim(*canvas.x_lim)
    ax.set_ylim(*canvas.y_lim)

    px = canvas.stud_px
    edge_pt = max(0.4, 0.035 * px * 72 / _DPI)
    polys: list[list[tuple[float, float]]] = []
    faces: list[Any] = []
    edges: list[Any] = []
    widths: list[float] = []

    def add(poly: list[tuple[float, float]], face: Any, edge: Any = "none", lw: float = 0) -> None:
        polys.append(poly)
        faces.append(face)
        edges.append(edge)
        widths.append(lw)

    lo, hi = canvas.x_lim
    add(_rect(lo, -_TABLE_H, hi - lo, _TABLE_H), "#d8d2c4")  # the table the base stands on
    add(_rect(lo, -0.04, hi - lo, 0.04), "#b9b1a0")
    labels = []
    # Lower layers first: an upper brick's body then covers the studs it sits on,
    # as it does on a real brick.
    for b in placement.placed:
        layer, x0 = int(placement.layer[b]), float(placement.x[b])
        y0 = layer * _BRICK_H
        color = layer_color(layer)[1]
        dark = _shade(color, -0.45)
        for k in range(BRICK_WIDTH):
            sx = x0 + k + (1 - _STUD_W) / 2
            add(_rect(sx, y0 + _BRICK_H - 0.05, _STUD_W, _STUD_H + 0.05), color, dark, edge_pt)
            add(_rect(sx + 0.08, y0 + _BRICK_H + 0.02, 0.12, _STUD_H - 0.06), _shade(color, 0.45))
        add(_rect(x0, y0, BRICK_WIDTH, _BRICK_H), color, dark, edge_pt)
        add(_rect(x0 + 0.06, y0 + _BRICK_H - 0.16, BRICK_WIDTH - 0.12, 0.1), _shade(color, 0.3))
        add(_rect(x0 + 0.06, y0 + 0.05, BRICK_WIDTH - 0.12, 0.1), _shade(color, -0.18))
        labels.append((b, x0, y0, color))
    ax.add_collection(
        PolyCollection(polys, facecolors=faces, edgecolors=edges, linewidths=widths,
                       joinstyle="round", antialiaseds=True)
    )  # fmt: skip
    if names:
        label_pt = float(np.clip(0.42 * _BRICK_H * px * 72 / _DPI, 5, 26))
        for b, x0, y0, color in labels:
            ax.text(
                x0 + BRICK_WIDTH / 2, y0 + _BRICK_H * 0.48, "base 0" if b == 0 else str(b),
                ha="center", va="center", fontsize=label_pt * (0.8 if b == 0 else 1.0),
                fontweight="bold", color=_ink(color), zorder=5,
            )  # fmt: skip
    if title:
        fig.text(0.5, 1 - canvas.title_px / 2 / canvas.height, title, ha="center", va="center",
                 fontsize=canvas.text_pt, color="#222222")  # fmt: skip
    for k, line in enumerate(caption):
        y = (canvas.caption_px - 2 - (k + 0.5) * canvas.line_px) / canvas.height
        fig.text(0.02, y, line, ha="left", va="center", fontsize=canvas.text_pt * 0.9,
                 color="#444444")  # fmt: skip


def _new_figure() -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(dpi=_DPI)
    FigureCanvasAgg(fig)
    return fig


def _to_rgb(fig: Figure, canvas: _Canvas) -> np.ndarray:
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())  # type: ignore[attr-defined]
    rgb = rgba[..., :3].copy()
    if rgb.shape[:2] != (canvas.height, canvas.width):  # figsize rounding, at most a pixel
        from PIL import Image

        rgb = np.asarray(Image.fromarray(rgb).resize((canvas.width, canvas.height)))
    return rgb


def _picture_spec(
    parent: Any, position: Any, n_bricks: int | None, extent: Any, title: str | None,
    width: int, always_loose: bool,
) -> tuple[Placement, _Canvas, list[str]]:  # fmt: skip
    placement = place_bricks(*_state_arrays(parent, position), n_bricks=n_bricks)
    if width < 64:
        raise ValueError(f"width must be at least 64 pixels, got {width}")
    caption = _footer(placement, always_loose)
    canvas = _Canvas(_bounds_for(placement, extent), int(width), bool(title), len(caption))
    return placement, canvas, caption


def structure_figure(
    structure_or_state: Any, position: Any = None, *, n_bricks: int | None = None,
    title: str | None = None, width: int = 640, names: bool = True, extent: Any = None,
) -> Figure:  # fmt: skip
    """A matplotlib Figure of a structure or state seen from the side.

    Bricks are 2x4 toy bricks with studs on top, one colour per layer; the
    base (brick 0) is dark grey on a table. ``structure_or_state`` is a
    Structure, a State, a structure spec, or a ``parent`` array with
    ``position`` given. ``width`` is in pixels (at 100 dpi); the height follows
    from the structure. ``extent`` (a Structure) fixes the drawn area, so all
    pictures of its states have the same size. Loose and floating bricks are
    listed below the picture.
    """
    placement, canvas, caption = _picture_spec(
        structure_or_state, position, n_bricks, extent, title, width, False
    )
    if title is None and isinstance(structure_or_state, Structure) and structure_or_state.name:
        title = structure_or_state.name
        canvas = dataclasses.replace(canvas, title=True)
    fig = _new_figure()
    _draw(fig, placement, canvas, title, caption, names)
    return fig


def structure_rgb(
    parent: Any, position: Any = None, *, n_bricks: int | None = None, title: str | None = None,
    width: int = 480, names: bool = True, extent: Any = None, show_loose: bool = False,
) -> np.ndarray:  # fmt: skip
    """The picture of :func:`structure_figure` as a uint8 ``H x W x 3`` array.

    ``show_loose=True`` always reserves the line listing loose bricks, so
    pictures of different states of one ``extent`` have the same height.
    """
    placement, canvas, caption = _picture_spec(
        parent, position, n_bricks, extent, title, width, show_loose
    )
    fig = _new_figure()
    _draw(fig, placement, canvas, title, caption, names)
    return _to_rgb(fig, canvas)


def save_structure_image(
    structure: Any, path: str | os.PathLike[str], *, title: str | None = None,
    width: int = 640, names: bool = True,
) -> None:  # fmt: skip
    """Write the picture of a structure (or state) to ``.png``, ``.pdf`` or ``.svg``."""
    path = Path(path)
    suffix = _check_suffix(path, IMAGE_SUFFIXES, "an image")
    if isinstance(structure, (str, os.PathLike)):
        structure = load(structure)
    fig = structure_figure(structure, title=title, width=width, names=names)
    buf = io.BytesIO()
    fig.savefig(buf, format=suffix.lstrip("."), dpi=_DPI, facecolor="white",
                metadata=_metadata(suffix))  # fmt: skip
    atomic_write_bytes(path, buf.getvalue())


def _metadata(suffix: str) -> dict[str, Any]:
    # Without these, the files carry a creation date and differ on every run.
    if suffix == ".png":
        return {"Software": "reverse-rl"}
    if suffix == ".pdf":
        return {"Creator": "reverse-rl", "Producer": "reverse-rl", "CreationDate": None}
    return {"Creator": "reverse-rl", "Date": None}
