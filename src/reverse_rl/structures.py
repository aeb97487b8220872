"""Target structures: trees of ``(parent, position)`` connections between bricks.

A structure of ``N`` bricks has brick 0 as its base; every other brick ``i``
sits on exactly one parent at one of ``P = 7`` positions. Position ``p`` puts a
brick ``p - 3`` studs right of its parent's left edge, one layer up, and a 2x4
brick is 4 studs wide, so the structures are two-dimensional walls.

Geometry (studs, layers, overlaps) comes from :mod:`reverse_rl.geometry`,
rule sets from :mod:`reverse_rl.rulesets`; this module imports nothing from
the environments.

Structures come from presets (``"5"``, ``"10"``, ``"25"``: the reference's),
from the paper's array form, from JSON or TOML files, or from a seeded random
generator. Everything is validated before anything else runs; each fault is
reported in one line naming the brick.

File format (JSON or TOML), either a ``goal`` list in the paper's array form::

    {"name": "tower", "goal": [null, [0, 3], [1, 3]]}

or an explicit list of connections (TOML)::

    name = "tower"
    bricks = 3
    [[connections]]
    brick = 1
    parent = 0
    position = 3

TOML has no null, so a TOML ``goal`` writes the base as ``[-1, -1]``. Any
other key is refused.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tomllib
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from reverse_rl.errors import StructureError
from reverse_rl.geometry import (
    BRICK_WIDTH,
    NUM_POSITIONS,
    STUD_OFFSET,
    overlap,
    overlapping_pairs,
    stud_x,
    tree_geometry,
)
from reverse_rl.rulesets import RULE_SETS, RuleSet, rule_set

__all__ = [
    "BRICK_WIDTH", "CONNECTION_KEYS", "FILE_KEYS", "NUM_POSITIONS", "PRESETS", "RULES",
    "RULE_SETS", "STUD_OFFSET", "RuleSet", "Structure", "StructureError", "default_max_steps",
    "dumps", "find_overlaps", "geometry", "load", "random_structure", "save", "validate",
]  # fmt: skip

RULES = RULE_SETS
"""The rule-set names: :data:`reverse_rl.rulesets.RULE_SETS` under its former name."""

PRESETS: dict[str, list[tuple[int, int] | None]] = {
    "5": [None, (0, 2), (0, 6), (1, 3), (2, 5)],
    "10": [None, (0, 2), (0, 6), (1, 3), (2, 5), (3, 1), (3, 6), (4, 6), (6, 1), (7, 2)],
    "25": [
        None, (0, 1), (0, 5), (1, 1), (1, 5), (2, 5), (3, 1), (3, 5), (4, 5), (5, 5), (6, 1),
        (7, 1), (8, 1), (9, 1), (9, 5), (10, 3), (12, 3), (14, 3), (15, 5), (16, 1), (16, 5),
        (17, 1), (18, 5), (19, 5), (20, 5),
    ],
}  # fmt: skip
"""The reference implementation's structures, by number of bricks."""


@dataclasses.dataclass(frozen=True)
class Structure:
    """A validated target structure.

    Construct with :meth:`from_goal`, :func:`load` or :func:`random_structure`,
    which validate; the constructor itself trusts its arguments.
    """

    parent: tuple[int, ...]
    """Parent of each brick; -1 for the base (brick 0)."""
    position: tuple[int, ...]
    """Position (0..6) of each brick on its parent; -1 for the base."""
    name: str = ""
    """A label for pictures and logs."""

    @property
    def n_bricks(self) -> int:
        """Number of bricks, the base included."""
        return len(self.parent)

    # -- construction ------------------------------------------------------------------------

    @classmethod
    def from_goal(cls, goal: Any, name: str = "", rules: str | RuleSet = "reference") -> Structure:
        """Build from the paper's array form: a list with ``None`` (or ``[-1, -1]``)
        for the base and ``(parent, position)`` for every other brick, or an
        ``N x 2`` integer array whose base row is ``-1, -1``."""
        rows = _goal_rows(goal)
        parent = tuple(r[0] for r in rows)
        position = tuple(r[1] for r in rows)
        validate(parent, position, rules=rules)
        return cls(parent=parent, position=position, name=name)

    @classmethod
    def from_connections(
        cls,
        n_bricks: int,
        connections: Iterable[tuple[int, int, int]],
        name: str = "",
        rules: str | RuleSet = "reference",
    ) -> Structure:
        """Build from ``(brick, parent, position)`` connections, which must give
        every brick but the base exactly one parent."""
        if isinstance(n_bricks, bool) or not isinstance(n_bricks, int) or n_bricks < 2:
            raise StructureError(f"a structure needs at least 2 bricks, got {n_bricks!r}")
        parents: list[list[tuple[int, int]]] = [[] for _ in range(n_bricks)]
        for brick, par, pos in connections:
            _check_int(brick, "connection brick")
            if not 0 <= brick < n_bricks:
                raise StructureError(f"brick {brick}: id out of range 0..{n_bricks - 1}")
            parents[brick].append((par, pos))
        if parents[0]:
            raise StructureError("brick 0: the base must not have a parent")
        for brick in range(1, n_bricks):
            if len(parents[brick]) != 1:
                raise StructureError(
                    f"brick {brick}: has {len(parents[brick])} parents, needs exactly 1"
                )
        rows = [(-1, -1)] + [parents[b][0] for b in range(1, n_bricks)]
        return cls.from_goal(rows, name=name, rules=rules)

    # -- views -------------------------------------------------------------------------------

    def goal(self) -> list[tuple[int, int] | None]:
        """The paper's array form, ``None`` for the base."""
        return [None] + [(self.parent[i], self.position[i]) for i in range(1, self.n_bricks)]

    def as_array(self) -> np.ndarray:
        """The ``N x 2`` integer array form, base row ``-1, -1``."""
        return np.stack([np.array(self.parent), np.array(self.position)], axis=1).astype(np.int32)

    def layers(self) -> np.ndarray:
        """Layer of every brick: the base is layer 0, each child one above its parent."""
        return geometry(self.parent, self.position)[0]

    def offsets(self) -> np.ndarray:
        """Left edge of every brick in studs, relative to the base's left edge."""
        return geometry(self.parent, self.position)[1]

    def children(self, brick: int) -> list[int]:
        """Bricks attached directly on top of ``brick``."""
        return [i for i, p in enumerate(self.parent) if p == brick]

    def assembly_order(self) -> list[int]:
        """Bricks other than the base, every parent before its children (breadth first).

        Played in this order, each placement finds its parent in place, so the
        sequence is valid under every rule set; its reverse is an optimal
        disassembly."""
        order: list[int] = []
        frontier = [0]
        while frontier:
            nxt: list[int] = []
            for brick in frontier:
                kids = self.children(brick)
                order.extend(kids)
                nxt.extend(kids)
            frontier = nxt
        return order

    def assembly_actions(self) -> list[tuple[int, int, int]]:
        """An optimal assembly: ``(brick, parent, position)`` in :meth:`assembly_order`."""
        return [(b, self.parent[b], self.position[b]) for b in self.assembly_order()]

    def disassembly_actions(self) -> list[tuple[int, int, int]]:
        """An optimal disassembly: the reverse of :meth:`assembly_actions`."""
        return self.assembly_actions()[::-1]

    def overlaps(self) -> list[tuple[int, int]]:
        """Pairs of bricks that occupy the same studs in one layer."""
        return find_overlaps(self.parent, self.position)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form written by :func:`save`."""
        out: dict[str, Any] = {"goal": [None if g is None else list(g) for g in self.goal()]}
        if self.name:
            out = {"name": self.name, **out}
        return out


def default_max_steps(n_bricks: int) -> int:
    """The reference's episode limit: 50 decisions for up to 5 bricks, else 1000."""
    return 50 if n_bricks <= 5 else 1000


# -- validation ------------------------------------------------------------------------------


def _check_int(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise StructureError(f"{what} must be an integer, got {value!r}")
    return int(value)


def _goal_rows(goal: Any) -> list[tuple[int, int]]:
    if isinstance(goal, np.ndarray):
        if goal.ndim != 2 or goal.shape[1] != 2:
            raise StructureError(f"a goal array must be N x 2, got shape {goal.shape}")
        if not np.issubdtype(goal.dtype, np.integer):
            raise StructureError(f"a goal array must hold integers, got {goal.dtype}")
        goal = goal.tolist()
    if isinstance(goal, (str, bytes)) or not isinstance(goal, Sequence):
        raise StructureError(
            f"a goal must be a list of (parent, position), got {type(goal).__name__}"
        )
    if len(goal) < 2:
        raise StructureError(f"a structure needs at least 2 bricks, got {len(goal)}")
    rows = []
    for i, row in enumerate(goal):
        if row is None:
            rows.append((-1, -1))
            continue
        if isinstance(row, (str, bytes)) or not isinstance(row, Sequence) or len(row) != 2:
            raise StructureError(f"brick {i}: expected (parent, position) or null, got {row!r}")
        rows.append((_check_int(row[0], f"brick {i}: parent"),
                     _check_int(row[1], f"brick {i}: position")))  # fmt: skip
    return rows


def geometry(parent: Sequence[int], position: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """int32 layer and left stud offset of every brick of a valid structure
    (:func:`reverse_rl.geometry.tree_geometry`)."""
    layer, x = tree_geometry(parent, position)
    return layer.astype(np.int32), x.astype(np.int32)


def find_overlaps(parent: Sequence[int], position: Sequence[int]) -> list[tuple[int, int]]:
    """Pairs ``(i, j)``, ``i < j``, of bricks in one layer less than a brick width apart."""
    return overlapping_pairs(*tree_geometry(parent, position))


def _rule_set(rules: str | RuleSet) -> RuleSet:
    try:
        return rule_set(rules)
    except ValueError as exc:
        raise StructureError(str(exc)) from None


def validate(
    parent: Sequence[int], position: Sequence[int], rules: str | RuleSet = "reference"
) -> list[str]:
    """Check a structure; raise :class:`StructureError` on the first fault.

    Returns warnings: overlapping bricks, which rule sets without
    ``forbid_overlaps`` (``reference``: bricks teleport there) allow and the
    others (``physical``) reject. ``rules`` is a rule set or its name.
    """
    ruleset = _rule_set(rules)
    n = len(parent)
    if n < 2:
        raise StructureError(f"a structure needs at least 2 bricks, got {n}")
    if parent[0] != -1 or position[0] != -1:
        raise StructureError("brick 0: the base must have no parent (write null or -1, -1)")
    for i in range(1, n):
        if parent[i] == -1 and position[i] == -1:
            raise StructureError(f"brick {i}: has no parent; only brick 0, the base, may")
        if not 0 <= parent[i] < n:
            raise StructureError(f"brick {i}: parent {parent[i]} out of range 0..{n - 1}")
        if parent[i] == i:
            raise StructureError(f"brick {i}: is its own parent")
        if not 0 <= position[i] < NUM_POSITIONS:
            raise StructureError(
                f"brick {i}: position {position[i]} out of range 0..{NUM_POSITIONS - 1}"
            )
    for i in range(1, n):
        seen = {i}
        j = parent[i]
        while j != 0:
            if j in seen:
                raise StructureError(
                    f"brick {i}: its parents form a cycle and never reach the base"
                )
            seen.add(j)
            j = parent[j]
    slots: dict[tuple[int, int], int] = {}
    for i in range(1, n):
        key = (parent[i], position[i])
        if key in slots:
            raise StructureError(
                f"brick {i}: position {position[i]} on brick {parent[i]} "
                f"is taken by brick {slots[key]}"
            )
        slots[key] = i
    layer, x = tree_geometry(parent, position)
    warnings = [
        f"brick {j}: overlaps brick {i} in layer {int(layer[i])}"
        for i, j in overlapping_pairs(layer, x)
    ]
    if warnings and ruleset.forbid_overlaps:
        raise StructureError(f"{warnings[0]} (not allowed under {ruleset.name} rules)")
    return warnings


# -- files -----------------------------------------------------------------------------------


FILE_KEYS = ("name", "goal", "bricks", "connections")
"""The keys a structure file may have."""
CONNECTION_KEYS = ("brick", "parent", "position")
"""The keys of one entry of a file's ``connections``."""


def _refuse_unknown_keys(
    table: dict[str, Any], known: Sequence[str], where: str, what: str
) -> None:
    unknown = [key for key in table if key not in known]
    if unknown:
        raise StructureError(f"{where}unknown key {unknown[0]!r} ({what} has {', '.join(known)})")


def _from_mapping(data: Any, name: str, rules: str | RuleSet) -> Structure:
    if not isinstance(data, dict):
        raise StructureError("a structure file must hold a table with 'goal' or 'connections'")
    _refuse_unknown_keys(data, FILE_KEYS, "", "a structure file")
    name = str(data.get("name", name))
    if "goal" in data and "connections" in data:
        raise StructureError("give either 'goal' or 'connections', not both")
    if "goal" in data:
        return Structure.from_goal(data["goal"], name=name, rules=rules)
    if "connections" in data:
        if "bricks" not in data:
            raise StructureError("'connections' needs 'bricks', the number of bricks")
        if not isinstance(data["connections"], list):
            raise StructureError(
                "'connections' must be a list of tables with brick, parent and position"
            )
        conns = []
        for k, c in enumerate(data["connections"]):
            if not isinstance(c, dict) or not set(CONNECTION_KEYS) <= c.keys():
                raise StructureError(
                    f"connection {k}: needs 'brick', 'parent' and 'position', got {c!r}"
                )
            _refuse_unknown_keys(c, CONNECTION_KEYS, f"connection {k}: ", "a connection")
            conns.append((c["brick"], c["parent"], c["position"]))
        return Structure.from_connections(data["bricks"], conns, name=name, rules=rules)
    raise StructureError("a structure file must have 'goal' or 'connections'")


def load(spec: Any, rules: str | RuleSet = "reference") -> Structure:
    """A structure from a preset name, a ``.json``/``.toml`` path, an array or a goal
    list, validated under ``rules`` (a rule set or its name)."""
    rules = _rule_set(rules)
    if isinstance(spec, Structure):
        validate(spec.parent, spec.position, rules=rules)
        return spec
    if isinstance(spec, (str, os.PathLike)):
        text = os.fspath(spec)
        if text in PRESETS:
            return Structure.from_goal(PRESETS[text], name=f"{text} bricks", rules=rules)
        path = Path(text)
        if path.is_dir():
            raise StructureError(f"structure {text!r} is a folder, not a .json/.toml file")
        if path.suffix.lower() not in (".json", ".toml"):
            raise StructureError(
                f"unknown structure {text!r}: not a preset ({', '.join(PRESETS)}) "
                "nor a .json/.toml file"
            )
        if not path.is_file():
            raise StructureError(f"structure file not found: {text}")
        try:
            raw = path.read_text()
            data = tomllib.loads(raw) if path.suffix.lower() == ".toml" else json.loads(raw)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise StructureError(f"{text}: cannot be read: {reason}") from None
        try:
            return _from_mapping(data, path.stem, rules)
        except StructureError as exc:
            raise StructureError(f"{text}: {exc}") from None
    return Structure.from_goal(spec, rules=rules)


def dumps(structure: Structure, fmt: str = "json") -> str:
    """The file text of ``structure`` in ``json`` or ``toml``."""
    if fmt == "json":
        return json.dumps(structure.to_dict(), indent=None if structure.n_bricks > 40 else 1) + "\n"
    if fmt == "toml":
        lines = [f"name = {json.dumps(structure.name)}"] if structure.name else []
        rows = ", ".join(
            f"[{p}, {q}]" for p, q in zip(structure.parent, structure.position, strict=True)
        )
        lines.append(f"goal = [{rows}]")
        return "\n".join(lines) + "\n"
    raise StructureError(f"unknown structure format {fmt!r}; choose json or toml")


def save(structure: Structure, path: str | os.PathLike[str]) -> None:
    """Write ``structure`` to a ``.json`` or ``.toml`` file, atomically."""
    from reverse_rl.io import atomic_write_text

    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    atomic_write_text(path, dumps(structure, fmt))


# -- random structures -----------------------------------------------------------------------


def random_structure(
    n_bricks: int, seed: int | np.random.Generator = 0, max_attempts: int = 10_000
) -> Structure:
    """A random valid structure of ``n_bricks`` bricks with no overlaps.

    Each new brick goes onto a random brick already placed, at a random free
    position whose footprint overlaps nothing in its layer, so the result is
    valid under ``physical`` rules as well.
    """
    if isinstance(n_bricks, bool) or not isinstance(n_bricks, int) or n_bricks < 2:
        raise StructureError(f"a structure needs at least 2 bricks, got {n_bricks!r}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    parent, position, layer, x = [-1], [-1], [0], [0]
    attempts = 0
    while len(parent) < n_bricks:
        if attempts == max_attempts:
            raise StructureError(f"could not place {n_bricks} bricks in {max_attempts} attempts")
        attempts += 1
        w = int(rng.integers(len(parent)))
        p = int(rng.integers(NUM_POSITIONS))
        new_layer, new_x = layer[w] + 1, stud_x(x[w], p)
        clash = any(overlap(layer[c], x[c], new_layer, new_x) for c in range(len(parent)))
        if not clash:
            parent.append(w)
            position.append(p)
            layer.append(new_layer)
            x.append(new_x)
    structure = Structure(tuple(parent), tuple(position), name=f"random {n_bricks}")
    validate(structure.parent, structure.position, rules="physical")
    return structure
