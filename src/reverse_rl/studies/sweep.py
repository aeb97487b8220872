"""Sweeps: a grid of ``rrl train`` configs, each cell a job of the study core, merged into
``sweep.csv``.

A spec is a TOML file. Its top-level keys are options of ``rrl train`` in their field
names (``structure``, ``slip``, ``ppo.<field>`` and ``rrl.<field>`` for the learners,
as dotted keys or ``[ppo]`` and ``[rrl]`` tables, and the short names ``head``,
``reversal``, ...) that every cell shares; its ``[grid]`` table gives, for any such
field, the list of values to sweep::

    algo = "rrl"
    preset = "fast"
    seeds = 2
    [grid]
    structure = ["5", "10"]
    "ppo.learning_rate" = [0.0003, 0.001]

The cells are the grid's product (here 4). Each is one job (its config resolved as
``rrl train`` resolves it), run by the executor (:mod:`reverse_rl.studies.execute`) on
Ray into ``OUT/runs/<cell>/``: cells that differ only in traced numbers (episode
limits, structures of one size) share one compiled program. The spec is read and every
cell's config resolved and checked before Ray or JAX start, so a bad spec is refused in
one line. A finished cell is skipped on a rerun; a failed program is tried once more,
then reported with its error while the others go on. At the end, ``sweep.csv`` holds
one row per cell, seed and evaluated direction (the ``evaluation.csv`` columns and the
swept fields), ``sweep.json`` every cell's status, and ``sweep.png`` the final returns.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from reverse_rl.errors import UsageError
from reverse_rl.experiments.codec import WORLD
from reverse_rl.experiments.config import TrainConfig
from reverse_rl.experiments.evaluate import EVALUATION_COLUMNS
from reverse_rl.experiments.logging import csv_text
from reverse_rl.experiments.resolve import ALIASES, leaf_paths, train_config
from reverse_rl.io import atomic_write_text
from reverse_rl.studies.job import Job, fingerprint
from reverse_rl.studies.store import folder, read_csv, status

__all__ = ["Cell", "Spec", "Sweep", "load_spec", "sweep_columns", "sweep_rows"]

NOT_SWEPT = ("out", "force", "resume", "progress", "console", "quiet")
"""TrainConfig fields a spec may not set: they say how one run is carried out, and the
sweep carries its cells out itself."""


def _word(value: Any) -> str:
    """A swept value in a folder name: a structure file by its stem, anything else as text."""
    text = str(value)
    if isinstance(value, str) and ("/" in text or text.endswith((".json", ".toml"))):
        return Path(text).stem
    return text


@dataclasses.dataclass(frozen=True)
class Cell:
    """One point of the grid: its swept values and the job they make."""

    values: tuple[tuple[str, Any], ...]
    """``(field, value)`` of every swept field, in the grid's order."""
    config: TrainConfig
    """The resolved config of its run."""

    @functools.cached_property
    def job(self) -> Job:
        """Its job: named by the swept values, readable, then its fingerprint (made once:
        the fingerprint reads the structure)."""
        job = Job("", self.config)
        words = [f"{field}={_word(value)}" for field, value in self.values]
        slug = re.sub(r"[^A-Za-z0-9._=-]+", "_", "_".join(words))[:80]
        key = fingerprint(job)[:10]
        return dataclasses.replace(job, name=f"{slug}-{key}" if slug else key)

    @property
    def name(self) -> str:
        """Its folder's name under ``OUT/runs/``."""
        return self.job.name

    @property
    def label(self) -> str:
        """The swept values in one line, for logs and figures."""
        return ", ".join(f"{field}={value}" for field, value in self.values) or "(no grid)"


@dataclasses.dataclass(frozen=True)
class Spec:
    """A read and checked sweep spec."""

    path: Path
    """The TOML file."""
    fixed: dict[str, Any]
    """Fields every cell shares, by dotted name."""
    grid: dict[str, list[Any]]
    """Swept fields and their values, in the file's order."""
    cells: tuple[Cell, ...]
    """The grid's product, first field slowest."""


# --------------------------------------------------------------------------------------------
# The spec
# --------------------------------------------------------------------------------------------


def _fields() -> set[str]:
    """Every name a spec may give: the options of ``rrl train`` as field names."""
    names = {path.removeprefix(WORLD) for path in leaf_paths(TrainConfig)}
    return (names | set(ALIASES)) - set(NOT_SWEPT)


def _flatten(table: Mapping[str, Any], where: str) -> dict[str, Any]:
    """Dotted keys for ``[ppo]``, ``[rrl]`` and ``[sac]`` sub-tables; every other value as it
    is."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        if key in ("ppo", "rrl", "sac") and isinstance(value, Mapping):
            for k, v in value.items():
                out[f"{key}.{k}"] = v
        else:
            out[key] = value
    return out


def _spec_words(message: str) -> str:
    """A config error in the spec's words: ``--ppo.learning-rate`` -> ``ppo.learning_rate``."""
    return re.sub(r"--([a-z0-9][a-z0-9.-]*)", lambda m: m[1].replace("-", "_"), message)


def _check_names(names: Sequence[str], where: str, section: str = "") -> None:
    known = _fields()
    within = f" in [{section}]" if section else ""
    for name in names:
        if name in NOT_SWEPT:
            raise UsageError(f"{where}{name}{within}: set by the sweep for each cell, not a spec")
        if name not in known:
            raise UsageError(
                f"{where}unknown field {name!r}{within} (fields of rrl train's options)"
            )


def _cell_config(values: Mapping[str, Any]) -> TrainConfig:
    """The resolved TrainConfig of dotted ``values`` (UsageError in the spec's words)."""
    try:
        return train_config(values)
    except (UsageError, ValueError) as exc:
        raise UsageError(_spec_words(str(exc))) from None


def load_spec(path: str | Path) -> Spec:
    """Read, check and expand a spec; :class:`UsageError` (one line) for anything wrong.

    Every cell's config is resolved here (structures loaded and validated, the
    PPO settings checked), so nothing wrong is found after Ray has started.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise UsageError(f"{path}: no such spec file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: cannot read it: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"{path}: not valid TOML: {exc}") from None
    where = f"{path}: "
    if not data:
        raise UsageError(f"{path}: an empty spec; give rrl train's options, and [grid]")
    had_grid = "grid" in data
    grid_table = data.pop("grid", {})
    if not isinstance(grid_table, Mapping):
        raise UsageError(f"{where}grid: expected a table of lists, got {grid_table!r}")
    fixed, grid = _flatten(data, where), _flatten(grid_table, where + "grid.")
    _check_names(list(fixed), where)
    _check_names(list(grid), where, "grid")
    if had_grid and not grid:
        raise UsageError(f"{where}grid: an empty table; give each swept field its list of values")
    for name, values in grid.items():
        if not isinstance(values, list) or not values:
            raise UsageError(f"{where}grid.{name}: expected a non-empty list, got {values!r}")
        if name in fixed:
            raise UsageError(f"{where}{name}: both fixed and in the grid; give it once")
    cells = []
    for combo in itertools.product(*grid.values()):
        values = tuple(zip(grid, combo, strict=True))
        try:
            config = _cell_config({**fixed, **dict(values)})
        except UsageError as exc:
            at = ", ".join(f"{k}={v!r}" for k, v in values)
            raise UsageError(f"{where}{exc}" + (f" (cell {at})" if at else "")) from None
        cells.append(Cell(values, config))
    keys = [c.name for c in cells]
    if len(set(keys)) < len(keys):
        raise UsageError(f"{where}two cells of the grid make the same run; drop the repeats")
    return Spec(path, fixed, grid, tuple(cells))


# --------------------------------------------------------------------------------------------
# The study
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A spec's cells as a study: its report is ``sweep.csv``, ``sweep.json`` and a figure."""

    spec: Spec
    name: str = "sweep"

    def jobs(self, out: Path) -> list[Job]:
        return [cell.job for cell in self.spec.cells]

    def report(
        self, jobs: Sequence[Job], out: Path, meta: dict[str, Any], log: Callable[[str], None]
    ) -> None:
        spec = self.spec
        rows = sweep_rows(spec, out)
        atomic_write_text(out / "sweep.csv", csv_text(sweep_columns(spec), rows))
        failed = meta.get("failed", {})
        trained = set(meta.get("trained", ()))
        cells = []
        for c in spec.cells:
            state = {"status": "failed", "error": failed[c.name]} if c.name in failed else {
                "status": "done", "skipped": c.name not in trained}  # fmt: skip
            cells.append({"cell": c.name, "values": dict(c.values), **state})
        summary = {**meta, "spec": str(spec.path), "grid": spec.grid, "fixed": spec.fixed,
                   "cells": cells, "skipped": sum(c.get("skipped") is True for c in cells),
                   "failed": len(failed)}  # fmt: skip
        atomic_write_text(out / "sweep.json", json.dumps(summary, indent=1, default=str) + "\n")
        if rows:
            from reverse_rl.studies.figures import sweep_figure

            paths = sweep_figure(spec, sweep_columns(spec), rows, out / "sweep")
            log("figure: " + ", ".join(map(str, paths)))
        done = len(spec.cells) - len(failed)
        log(f"sweep: {done} of {len(spec.cells)} cell(s) done ({summary['skipped']} skipped, "
            f"{len(failed)} failed); {out / 'sweep.csv'}")  # fmt: skip


def sweep_columns(spec: Spec) -> list[str]:
    """``sweep.csv``'s header: the cell, the swept fields, then ``evaluation.csv``'s."""
    return ["cell", *spec.grid, *EVALUATION_COLUMNS]


def sweep_rows(spec: Spec, out: Path) -> list[list[Any]]:
    """Rows of ``sweep.csv`` from every finished cell's ``evaluation.csv``."""
    rows = []
    for cell in spec.cells:
        if status(cell.job, out) != "done":
            continue
        for row in read_csv(folder(out, cell.name) / "evaluation.csv"):
            rows.append([cell.name, *(v for _, v in cell.values),
                         *(row[c] for c in EVALUATION_COLUMNS)])  # fmt: skip
    return rows
