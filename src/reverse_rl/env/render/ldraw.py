"""LDraw models (``.ldr``): one 2x4 brick part per brick, one building step each."""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from reverse_rl.env.render.layout import _as_structure, _check_suffix, layer_color
from reverse_rl.geometry import BRICK_WIDTH
from reverse_rl.io import atomic_write_text
from reverse_rl.structures import Structure, StructureError

LDU_PER_STUD = 20
LDU_PER_BRICK = 24
LDRAW_PART = "3001.dat"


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
