"""Pictures of structures and episodes: terminal text, images, GIFs and LDraw models.

Everything here draws a *state*: per-brick ``parent``/``position`` arrays in
which ``-1`` marks a loose brick (and the base, brick 0, which never has a
parent). A target :class:`~reverse_rl.structures.Structure` is the state in
which every brick is connected. Bricks whose chain of parents reaches the base
are drawn where they sit; the reference rules also allow a brick to be attached
to a brick that is itself still loose, and such a "floating" brick has no place
yet, so it is listed rather than drawn.

Images are drawn with matplotlib on an Agg canvas (imported lazily, never
``pyplot``); episodes are replayed in the JAX environments (also imported
lazily), so importing this module costs only numpy.
"""

from __future__ import annotations

import dataclasses
import io
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from reverse_rl.io import atomic_write_bytes, atomic_write_text
from reverse_rl.structures import BRICK_WIDTH, STUD_OFFSET, Structure, StructureError, load

if TYPE_CHECKING:
    from matplotlib.figure import Figure

IMAGE_SUFFIXES = (".png", ".pdf", ".svg")
"""File types of :func:`save_structure_image`."""
EPISODE_SUFFIXES = (".gif", ".png", ".txt", ".ldr")
"""File types of :func:`save_episode`."""

# LDraw colour codes with their sRGB values (from LDraw's LDConfig), one per layer
# so that the picture and the LDraw model agree; the base is always dark grey.
BASE_COLOR = (72, "#6C6E68")
LAYER_COLORS = (
    (4, "#C91A09"),  # red
    (1, "#0055BF"),  # blue
    (14, "#F2CD37"),  # yellow
    (2, "#237841"),  # green
    (25, "#FE8A18"),  # orange
    (322, "#36AEBF"),  # medium azure
    (27, "#BBE90B"),  # lime
    (26, "#923978"),  # magenta
    (19, "#E4CD9E"),  # tan
)

LDU_PER_STUD = 20
LDU_PER_BRICK = 24
LDRAW_PART = "3001.dat"

# Side view proportions of a real 2x4 brick, in stud pitches (8 mm): 9.6 mm tall,
# studs 4.8 mm wide and 1.7 mm high.
_BRICK_H = 1.2
_STUD_W = 0.6
_STUD_H = 0.2
_TABLE_H = 0.35
_MARGIN = 0.6
_DPI = 100


def layer_color(layer: int) -> tuple[int, str]:
    """``(LDraw colour code, hex sRGB)`` of a brick in ``layer`` (layer 0 is the base)."""
    if layer <= 0:
        return BASE_COLOR
    return LAYER_COLORS[(layer - 1) % len(LAYER_COLORS)]


# -- where the bricks of a state are ---------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Placement:
    """The geometry of a (possibly partial) structure."""

    layer: np.ndarray
    """int [n]: layer of each brick in the structure (base 0); -1 for the others."""
    x: np.ndarray
    """int [n]: left edge in studs, the base's at 0; 0 for bricks not in the structure."""
    loose: tuple[int, ...]
    """Bricks attached to nothing."""
    floating: tuple[int, ...]
    """Attached bricks whose chain of parents does not reach the base."""

    @property
    def placed(self) -> list[int]:
        """Bricks in the structure, the base first, lower layers first."""
        return sorted(np.flatnonzero(self.layer >= 0).tolist(), key=lambda i: (self.layer[i], i))


def place_bricks(parent: Any, position: Any, n_bricks: int | None = None) -> Placement:
    """Layers and offsets of the bricks of a state that are in the structure.

    ``parent``/``position`` may be padded (as in the environments); only the
    first ``n_bricks`` entries are real. Connections are trusted to be within
    ``0..6`` but ids are not: a parent out of range or a cycle just leaves its
    bricks floating.
    """
    par = np.asarray(parent).astype(np.int64).reshape(-1)
    pos = np.asarray(position).astype(np.int64).reshape(-1)
    if par.shape != pos.shape:
        raise ValueError(f"parent and position differ in length: {par.size} != {pos.size}")
    n = par.size if n_bricks is None else int(n_bricks)
    if not 1 <= n <= par.size:
        raise ValueError(f"n_bricks must be in 1..{par.size}, got {n_bricks}")
    par, pos = par[:n], pos[:n]
    children: list[list[int]] = [[] for _ in range(n)]
    for i in range(1, n):
        if 0 <= par[i] < n:
            children[par[i]].append(i)
    layer = np.full(n, -1, dtype=np.int64)
    x = np.zeros(n, dtype=np.int64)
    layer[0] = 0
    frontier = [0]
    while frontier:
        nxt = []
        for w in frontier:
            for i in children[w]:
                if layer[i] < 0:  # a cycle through the base cannot exist, but stay finite
                    layer[i] = layer[w] + 1
                    x[i] = x[w] + pos[i] - STUD_OFFSET
                    nxt.append(i)
        frontier = nxt
    loose = tuple(i for i in range(1, n) if par[i] < 0)
    floating = tuple(i for i in range(1, n) if par[i] >= 0 and layer[i] < 0)
    return Placement(layer=layer, x=x, loose=loose, floating=floating)


@dataclasses.dataclass(frozen=True)
class _Bounds:
    x_min: int
    x_max: int
    layers: int

    @classmethod
    def of(cls, placement: Placement) -> _Bounds:
        placed = placement.placed
        xs = placement.x[placed]
        return cls(int(xs.min()), int(xs.max()) + BRICK_WIDTH, int(placement.layer.max()) + 1)

    def union(self, other: _Bounds) -> _Bounds:
        return _Bounds(
            min(self.x_min, other.x_min), max(self.x_max, other.x_max),
            max(self.layers, other.layers),
        )  # fmt: skip


def _state_arrays(parent: Any, position: Any) -> tuple[Any, Any]:
    """Accept ``(parent, position)``, or one object carrying both (a Structure, a State)."""
    if position is None:
        if isinstance(parent, (str, os.PathLike)):
            parent = load(parent)
        if not (hasattr(parent, "parent") and hasattr(parent, "position")):
            raise TypeError("give parent and position arrays, or a Structure or State")
        return parent.parent, parent.position
    return parent, position


def _bounds_for(placement: Placement, extent: Any) -> _Bounds:
    own = _Bounds.of(placement)
    if extent is None:
        return own
    return own.union(_Bounds.of(place_bricks(*_state_arrays(extent, None))))


def _list_line(label: str, bricks: Iterable[int]) -> str:
    return f"{label}: {', '.join(str(b) for b in bricks)}"


def _footer(placement: Placement, always: bool = False) -> list[str]:
    lines = []
    if placement.loose or always:
        lines.append(_list_line("loose", placement.loose) if placement.loose else "loose: none")
    if placement.floating:
        lines.append(_list_line("floating (on loose bricks)", placement.floating))
    return lines


# -- text ------------------------------------------------------------------------------------

_CHARS_PER_STUD = 2


def _text_brick(brick: int, names: bool) -> str:
    inner = BRICK_WIDTH * _CHARS_PER_STUD - 2
    fill = "=" if brick == 0 else " "  # the base reads as a solid foundation
    label = str(brick) if names else ""
    return "[" + label.center(inner, fill) + "]"


def _text_picture(
    placement: Placement, bounds: _Bounds, names: bool, always_loose: bool = False
) -> str:
    width = (bounds.x_max - bounds.x_min) * _CHARS_PER_STUD
    tag = len(str(bounds.layers - 1))
    rows: list[list[str]] = [[" "] * width for _ in range(bounds.layers)]
    owner: list[list[int]] = [[-1] * width for _ in range(bounds.layers)]
    for b in placement.placed:
        row, start = int(placement.layer[b]), (int(placement.x[b]) - bounds.x_min) * _CHARS_PER_STUD
        for k, ch in enumerate(_text_brick(b, names)):
            c = start + k
            # Reference rules allow overlapping bricks; mark the shared studs
            # instead of letting one brick silently hide the other.
            rows[row][c] = "X" if owner[row][c] >= 0 else ch
            owner[row][c] = b
    lines = [
        f"{layer:>{tag}} | {''.join(rows[layer])}".rstrip()
        for layer in range(bounds.layers - 1, -1, -1)
    ]
    lines.append(" " * tag + " +-" + "-" * width)
    return "\n".join(lines + _footer(placement, always_loose))


def render_text(
    parent: Any, position: Any = None, n_bricks: int | None = None, names: bool = True
) -> str:
    """A terminal picture of a state: layers top to bottom, loose bricks below.

    Each brick is drawn 4 studs wide at its offset, two characters a stud
    (``[  3   ]``; the base is ``[==0===]``), behind its layer number. Bricks
    sharing studs (allowed by the reference rules) show ``X`` where they meet.
    ``parent`` may also be a Structure, a State or a structure spec, with
    ``position`` left out. ``names=False`` leaves the bricks blank.
    """
    placement = place_bricks(*_state_arrays(parent, position), n_bricks=n_bricks)
    return _text_picture(placement, _Bounds.of(placement), names)


# -- images ----------------------------------------------------------------------------------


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


def _check_suffix(path: Path, allowed: Sequence[str], what: str) -> str:
    suffix = path.suffix.lower()
    if suffix not in allowed:
        raise ValueError(
            f"cannot write {what} to {str(path)!r}: the file name must end in " + ", ".join(allowed)
        )
    return suffix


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


# -- episodes --------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class EpisodeStep:
    """One state of a replayed episode: the state after ``action``."""

    step: int
    """Decisions taken so far (0 for the initial state)."""
    action: tuple[int, int, int] | None
    """``(brick, target, position)`` that led here; None for the initial state."""
    parent: np.ndarray
    """int [N]: the state's parents (-1 loose), padding included."""
    position: np.ndarray
    """int [N]: the state's positions (-1 loose)."""
    reward: float
    effective: bool
    """Whether the action changed the structure."""
    terminated: bool
    truncated: bool
    augmented_action: tuple[int, int, int]
    """``(brick, parent, position)`` of the connection made or removed; -1s if none."""


def _normalize_actions(actions: Iterable[Any]) -> list[tuple[int, int, int]]:
    out = []
    for k, a in enumerate(actions):
        row = np.asarray(a).reshape(-1)
        if row.size == 1:  # a bare brick id: enough for a removal
            row = np.array([int(row[0]), 0, 0])
        if row.size != 3 or not np.issubdtype(row.dtype, np.integer):
            raise ValueError(f"action {k}: expected (brick, target, position) integers, got {a!r}")
        out.append((int(row[0]), int(row[1]), int(row[2])))
    return out


def replay(
    structure: Any, actions: Iterable[Any], direction: str = "assembly",
    rules: str = "reference", max_steps: int | None = None,
) -> list[EpisodeStep]:  # fmt: skip
    """Play ``actions`` in the JAX core environment; the initial state and one entry per step.

    Actions are ``(brick, target, position)`` triples (a bare brick id is
    accepted for disassembly). Replay stops at the end of the episode
    (termination or truncation); later actions are ignored.
    """
    import jax

    from reverse_rl.env import make

    acts = _normalize_actions(actions)
    env, params = make(direction, structure, rules=rules, max_steps=max_steps)
    step = jax.jit(env.step)
    state, ts = env.reset(jax.random.key(0), params)

    def record(k: int, action: tuple[int, int, int] | None) -> EpisodeStep:
        return EpisodeStep(
            step=k, action=action,
            parent=np.asarray(state.parent), position=np.asarray(state.position),
            reward=float(ts.reward), effective=bool(ts.extras["effective"]),
            terminated=bool(ts.terminated), truncated=bool(ts.truncated),
            augmented_action=tuple(int(v) for v in np.asarray(ts.extras["augmented_action"])),  # type: ignore[arg-type]
        )  # fmt: skip

    steps = [record(0, None)]
    for k, action in enumerate(acts, start=1):
        state, ts = step(state, np.asarray(action, dtype=np.int32), params)
        steps.append(record(k, action))
        if steps[-1].terminated or steps[-1].truncated:
            break
    return steps


def _step_title(s: EpisodeStep, direction: str) -> str:
    if s.action is None:
        return "step 0: start, " + ("all bricks loose" if direction == "assembly" else "built")
    b, w, p = s.action
    verb = f"place {b} on {w} at {p}" if direction == "assembly" else f"remove {b}"
    outcome = f"+{s.reward:g}" if s.effective else "no effect"
    end = ", done" if s.terminated else ", time limit" if s.truncated else ""
    return f"step {s.step}: {verb} ({outcome}{end})"


def _as_structure(structure: Any, rules: str) -> Structure:
    return structure if isinstance(structure, Structure) else load(structure, rules=rules)


def episode_frames(
    structure: Any, actions: Iterable[Any], direction: str = "assembly", *,
    rules: str = "reference", kind: str = "rgb", width: int = 480, names: bool = True,
    steps: Sequence[EpisodeStep] | None = None,
) -> list[Any]:  # fmt: skip
    """Pictures of an episode: the initial state, then one per step, each titled
    with its step index and action.

    ``kind="rgb"`` gives uint8 arrays of one size (laid out for the whole
    target), ``kind="text"`` strings. ``steps`` (from :func:`replay`) skips the
    replay.
    """
    if kind not in ("rgb", "text"):
        raise ValueError(f"unknown frame kind {kind!r}; choose rgb or text")
    target = _as_structure(structure, rules)
    if steps is None:
        steps = replay(target, actions, direction, rules=rules)
    n = target.n_bricks
    target_place = place_bricks(target.parent, target.position)
    bounds = _Bounds.of(target_place)
    frames: list[Any] = []
    if kind == "text":
        for s in steps:
            placement = place_bricks(s.parent, s.position, n_bricks=n)
            picture = _text_picture(placement, bounds.union(_Bounds.of(placement)), names, True)
            frames.append(_step_title(s, direction) + "\n" + picture)
        return frames
    placements = [place_bricks(s.parent, s.position, n_bricks=n) for s in steps]
    # The caption lists loose bricks and, if any step has them, floating ones;
    # reserving the same lines in every frame keeps the frames one size.
    lines = 2 if any(p.floating for p in placements) else 1
    canvas = _Canvas(bounds, int(width), True, lines)
    fig = _new_figure()  # one figure for every frame: creating figures dominates the cost
    for s, placement in zip(steps, placements, strict=True):
        _draw(fig, placement, canvas, _step_title(s, direction), _footer(placement, True), names)
        frames.append(_to_rgb(fig, canvas))
    return frames


def placement_order(steps: Sequence[EpisodeStep], direction: str) -> list[int]:
    """Bricks in the order an episode's effective steps put them in place.

    For disassembly this is the reverse of the removals: the assembly that
    undoes the episode."""
    moved = [s.augmented_action[0] for s in steps if s.action is not None and s.effective]
    return moved if direction == "assembly" else moved[::-1]


def save_episode(
    structure: Any, actions: Iterable[Any], direction: str, path: str | os.PathLike[str], *,
    rules: str = "reference", width: int | None = None, frame_ms: int = 800, names: bool = True,
) -> list[EpisodeStep]:  # fmt: skip
    """Replay ``actions`` and write the episode, by suffix: ``.gif`` (animated),
    ``.png`` (the frames side by side), ``.txt`` (text frames) or ``.ldr``
    (an LDraw model with one step per brick put in place). Returns the steps.
    """
    path = Path(path)
    suffix = _check_suffix(path, EPISODE_SUFFIXES, "an episode")
    target = _as_structure(structure, rules)
    steps = replay(target, actions, direction, rules=rules)
    if suffix == ".ldr":
        atomic_write_text(path, to_ldraw(target, placement_order(steps, direction), name=path.name))
        return steps
    if suffix == ".txt":
        frames = episode_frames(
            target, (), direction, rules=rules, kind="text", names=names, steps=steps
        )
        atomic_write_text(path, "\n\n".join(frames) + "\n")
        return steps
    from PIL import Image

    frame_width = width or (480 if suffix == ".gif" else 320)
    rgb = episode_frames(
        target, (), direction, rules=rules, width=frame_width, names=names, steps=steps
    )
    buf = io.BytesIO()
    if suffix == ".png":
        gap = np.full((rgb[0].shape[0], 6, 3), 255, dtype=np.uint8)
        strip = np.concatenate([part for f in rgb for part in (f, gap)][:-1], axis=1)
        Image.fromarray(strip).save(buf, format="PNG", optimize=True)
    else:
        images = [
            Image.fromarray(f).quantize(colors=255, method=Image.Quantize.MEDIANCUT,
                                        dither=Image.Dither.NONE)
            for f in rgb
        ]  # fmt: skip
        durations = [frame_ms] * (len(images) - 1) + [frame_ms * 3]  # linger on the result
        images[0].save(buf, format="GIF", save_all=True, append_images=images[1:],
                       duration=durations, loop=0, disposal=1)  # fmt: skip
    atomic_write_bytes(path, buf.getvalue())
    return steps


# -- LDraw -----------------------------------------------------------------------------------


def _ldraw_sequence(structure: Structure, sequence: Iterable[Any] | None) -> list[int]:
    if sequence is None:
        return structure.assembly_order()
    order: list[int] = []
    for k, item in enumerate(sequence):
        row = np.asarray(item).reshape(-1)
        if row.size not in (1, 3) or not np.issubdtype(row.dtype, np.integer):
            raise StructureError(f"sequence entry {k}: expected a brick id, got {item!r}")
        b = int(row[0])
        if not 1 <= b < structure.n_bricks:
            raise StructureError(
                f"sequence entry {k}: brick {b} out of range 1..{structure.n_bricks - 1}"
            )
        if b in order:
            raise StructureError(f"sequence entry {k}: brick {b} placed twice")
        order.append(b)
    return order


def to_ldraw(structure: Any, sequence: Iterable[Any] | None = None, name: str | None = None) -> str:
    """An LDraw model (``.ldr``) of a structure, one building step per brick.

    Each brick is part ``3001.dat`` (brick 2x4) in its layer's colour, at LDraw
    units (20 per stud, 24 per brick height, ``-Y`` up), with the base's top at
    the origin. The base comes first, then ``sequence`` (brick ids, or
    ``(brick, parent, position)`` actions; default: the structure's assembly
    order), each followed by ``0 STEP``, so a viewer builds the model in that
    order. Bricks left out of ``sequence`` are left out of the model.
    """
    target = _as_structure(structure, "reference")
    order = [0, *_ldraw_sequence(target, sequence)]
    layers, offsets = target.layers(), target.offsets()
    title = target.name or f"{target.n_bricks} bricks"
    file_name = name or ("".join(c if c.isalnum() else "_" for c in title).strip("_") + ".ldr")
    lines = [
        f"0 {title}",
        f"0 Name: {file_name}",
        "0 Author: reverse-rl",
        f"0 // {len(order)} of {target.n_bricks} bricks, base first; goal: "
        + " ".join("-" if g is None else f"{g[0]}:{g[1]}" for g in target.goal()),
    ]
    for b in order:
        code = layer_color(int(layers[b]))[0]
        x = (int(offsets[b]) + BRICK_WIDTH / 2) * LDU_PER_STUD
        y = -LDU_PER_BRICK * int(layers[b])
        lines.append(f"0 // brick {b}")
        lines.append(f"1 {code} {x:g} {y} 0 1 0 0 0 1 0 0 0 1 {LDRAW_PART}")
        lines.append("0 STEP")
    return "\n".join(lines) + "\n"


def save_ldraw(
    structure: Any, path: str | os.PathLike[str], sequence: Iterable[Any] | None = None
) -> None:
    """Write :func:`to_ldraw` of ``structure`` to ``path`` (``.ldr``), atomically."""
    path = Path(path)
    _check_suffix(path, (".ldr",), "an LDraw model")
    atomic_write_text(path, to_ldraw(structure, sequence, name=path.name))
