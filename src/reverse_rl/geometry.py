"""Where bricks are: the one place where positions become studs and layers.

A brick at position ``p`` on its parent sits ``p - 3`` studs right of the
parent's left edge, one layer up; a 2x4 brick is 4 studs wide, so two bricks of
one layer overlap when their left edges are less than 4 studs apart. The base,
brick 0, is layer 0 with its left edge at stud 0.

:func:`stud_x` and :func:`overlap` are plain arithmetic, so Python numbers,
numpy arrays and (traced) JAX arrays all run them, broadcasting like any
arithmetic. A leaf module: it imports nothing from the package.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

NUM_POSITIONS = 7
"""``P``: connection positions on top of a brick."""
STUD_OFFSET = 3
"""Position ``STUD_OFFSET`` puts a brick straight on its parent."""
BRICK_WIDTH = 4
"""Studs along a 2x4 brick, seen from the side."""


def stud_x(parent_x: Any, position: Any) -> Any:
    """Left edge, in studs, of a brick at ``position`` on a parent whose left edge
    is at ``parent_x``."""
    return parent_x + position - STUD_OFFSET


def overlap(layer: Any, x: Any, other_layer: Any, other_x: Any) -> Any:
    """Whether a brick at ``(layer, x)`` shares studs with one at ``(other_layer,
    other_x)``: one layer, left edges less than a brick width apart (touching
    bricks do not overlap). Elementwise on arrays."""
    return (layer == other_layer) & (abs(x - other_x) < BRICK_WIDTH)


def tree_geometry(
    parent: Sequence[int] | np.ndarray, position: Sequence[int] | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """int64 ``(layer, x)`` of every brick whose chain of parents reaches the base.

    ``parent[i]`` is brick ``i``'s parent (-1: none), ``position[i]`` its
    position. Bricks the base does not carry, directly or through others (loose
    bricks, bricks on loose bricks, cycles, parents out of range), get layer -1
    and x 0; in a valid target structure every brick is reached.
    """
    par = np.asarray(parent, dtype=np.int64).reshape(-1)
    pos = np.asarray(position, dtype=np.int64).reshape(-1)
    n = par.size
    children: list[list[int]] = [[] for _ in range(n)]
    for i in range(1, n):
        if 0 <= par[i] < n:
            children[par[i]].append(i)
    layer = np.full(n, -1, dtype=np.int64)
    x = np.zeros(n, dtype=np.int64)
    layer[0] = 0
    frontier = [0]
    while frontier:
        below = frontier
        frontier = []
        for w in below:
            for i in children[w]:
                if layer[i] < 0:  # a cycle through the base cannot exist, but stay finite
                    layer[i] = layer[w] + 1
                    x[i] = stud_x(x[w], pos[i])
                    frontier.append(i)
    return layer, x


def overlapping_pairs(layer: np.ndarray, x: np.ndarray) -> list[tuple[int, int]]:
    """Pairs ``(i, j)``, ``i < j``, of placed bricks (layer >= 0) that overlap."""
    placed = np.asarray(layer) >= 0
    hit = overlap(layer[:, None], x[:, None], layer[None, :], x[None, :])
    hit &= placed[:, None] & placed[None, :]
    i, j = np.nonzero(np.triu(hit, k=1))
    return list(zip(i.tolist(), j.tolist(), strict=True))
