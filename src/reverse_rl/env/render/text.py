"""Terminal pictures: layers as lines of text, two characters a stud."""

from __future__ import annotations

from typing import Any

from reverse_rl.env.render.layout import Placement, _Bounds, _footer, _state_arrays, place_bricks
from reverse_rl.geometry import BRICK_WIDTH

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
