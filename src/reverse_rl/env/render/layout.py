"""Where the bricks of a state are drawn, shared by every output kind: placement,
bounds, the lines that list loose bricks, and the colour of each layer."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from reverse_rl.geometry import BRICK_WIDTH, tree_geometry
from reverse_rl.rulesets import RuleSet
from reverse_rl.structures import Structure, load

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


def layer_color(layer: int) -> tuple[int, str]:
    """``(LDraw colour code, hex sRGB)`` of a brick in ``layer`` (layer 0 is the base)."""
    if layer <= 0:
        return BASE_COLOR
    return LAYER_COLORS[(layer - 1) % len(LAYER_COLORS)]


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
    layer, x = tree_geometry(par, pos)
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


def _check_suffix(path: Path, allowed: Sequence[str], what: str) -> str:
    suffix = path.suffix.lower()
    if suffix not in allowed:
        raise ValueError(
            f"cannot write {what} to {str(path)!r}: the file name must end in " + ", ".join(allowed)
        )
    return suffix


def _as_structure(structure: Any, rules: str | RuleSet) -> Structure:
    return structure if isinstance(structure, Structure) else load(structure, rules=rules)
