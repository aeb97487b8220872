"""Sweeps: a grid of ``rrl train`` runs, one Ray task per cell, merged into ``sweep.csv``.

A spec is a TOML file. Its top-level keys are fields of
:class:`~reverse_rl.experiments.config.TrainConfig` (``ppo.<field>`` for the PPO
hyper-parameters, as a dotted key or a ``[ppo]`` table) that every cell shares;
its ``[grid]`` table gives, for any such field, the list of values to sweep::

    algo = "rrl"
    preset = "fast"
    seeds = 2
    [grid]
    structure = ["5", "10"]
    "ppo.learning_rate" = [0.0003, 0.001]

The cells are the grid's product (here 4). Each is one run, all its seeds
vmapped in one jitted program, trained by :func:`reverse_rl.experiments.runs.train`
inside a Ray task into ``OUT/cells/<cell>/`` (the run folder of ``rrl train``).
The spec is read and every cell's config resolved and checked before Ray or
JAX start, so a bad spec is refused in one line. A cell whose folder holds a
finished run of the same config is skipped; one with a checkpoint resumes
from it; a failed cell is tried once more, then reported with its error while
the others go on. At the end, ``sweep.csv`` holds one row per cell, seed and
evaluated direction (the ``evaluation.csv`` columns and the swept fields),
``sweep.json`` every cell's status, and ``sweep.png`` the final returns.

Nothing here imports JAX or Ray at module level: the driver never starts JAX,
and the Ray workers are fresh processes, so nothing forks a running JAX.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import itertools
import json
import os
import re
import time
import tomllib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from reverse_rl.agents.config import PPOConfig
from reverse_rl.errors import UsageError
from reverse_rl.experiments.config import (
    RUN_CONTROL,
    TrainConfig,
    from_dict,
    resolve,
    saved_config,
    to_dict,
)
from reverse_rl.experiments.evaluate import EVALUATION_COLUMNS
from reverse_rl.experiments.logging import csv_text
from reverse_rl.io import atomic_write_text

__all__ = [
    "ATTEMPTS",
    "Cell",
    "Spec",
    "cell_status",
    "load_spec",
    "run_cell",
    "run_sweep",
    "sweep_rows",
]

ATTEMPTS = 2
"""Tries per cell: a failed cell is run once more before it is reported."""

NOT_SWEPT = ("out", "force", "resume", "progress", "console", "quiet")
"""TrainConfig fields a spec may not set: the sweep decides them per cell."""


def _word(value: Any) -> str:
    """A swept value in a folder name: a structure file by its stem, anything else as text."""
    text = str(value)
    if isinstance(value, str) and ("/" in text or text.endswith((".json", ".toml"))):
        return Path(text).stem
    return text


@dataclasses.dataclass(frozen=True)
class Cell:
    """One point of the grid: its swept values and the run they make."""

    values: tuple[tuple[str, Any], ...]
    """``(field, value)`` of every swept field, in the grid's order."""
    config: TrainConfig
    """The resolved config of its run (``out`` not yet the cell's folder)."""

    @property
    def key(self) -> str:
        """Hash of everything that changes the run's results (not where it is written)."""
        data = to_dict(self.config)
        for name in RUN_CONTROL:
            data.pop(name, None)
        text = json.dumps(data, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:10]

    @property
    def name(self) -> str:
        """Folder name: the swept values, readable, then :attr:`key`."""
        words = [f"{field}={_word(value)}" for field, value in self.values]
        slug = re.sub(r"[^A-Za-z0-9._=-]+", "_", "_".join(words))[:80]
        return f"{slug}-{self.key}" if slug else self.key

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


def _fields() -> dict[str, Any]:
    """Every field a spec may name, dotted, with its dataclass field."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(TrainConfig):
        if f.name not in NOT_SWEPT and f.name != "ppo":
            out[f.name] = f
    for f in dataclasses.fields(PPOConfig):
        out[f"ppo.{f.name}"] = f
    return out


def _flatten(table: Mapping[str, Any], where: str) -> dict[str, Any]:
    """Dotted keys for a ``[ppo]`` sub-table; every other value as it is."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        if key == "ppo" and isinstance(value, Mapping):
            for k, v in value.items():
                out[f"ppo.{k}"] = v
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
    top = {k: v for k, v in values.items() if not k.startswith("ppo.")}
    ppo = {k[4:]: v for k, v in values.items() if k.startswith("ppo.")}
    try:
        return resolve(from_dict(TrainConfig, top), ppo_overrides=ppo)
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
    grid_table = data.pop("grid", {})
    if not isinstance(grid_table, Mapping):
        raise UsageError(f"{where}grid: expected a table of lists, got {grid_table!r}")
    fixed, grid = _flatten(data, where), _flatten(grid_table, where + "grid.")
    _check_names(list(fixed), where)
    _check_names(list(grid), where, "grid")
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
    keys = [c.key for c in cells]
    if len(set(keys)) < len(keys):
        raise UsageError(f"{where}two cells of the grid make the same run; drop the repeats")
    return Spec(path, fixed, grid, tuple(cells))


# --------------------------------------------------------------------------------------------
# A cell's folder
# --------------------------------------------------------------------------------------------


def cell_folder(out: Path, cell: Cell) -> Path:
    """Where a cell's run goes: ``OUT/cells/<name>``."""
    return Path(out) / "cells" / cell.name


def _same_run(saved: TrainConfig | None, cell: Cell) -> bool:
    if saved is None:
        return False
    ours, theirs = to_dict(cell.config), to_dict(saved)
    for name in RUN_CONTROL:
        ours.pop(name, None)
        theirs.pop(name, None)
    return ours == theirs


def cell_status(out: Path, cell: Cell) -> str:
    """``done`` (a finished run of this config), ``partial`` (a checkpoint to resume),
    ``missing``, or ``other`` (a folder that holds something else)."""
    folder = cell_folder(out, cell)
    if not folder.exists():
        return "missing"
    if not folder.is_dir():
        return "other"
    try:
        saved = saved_config(folder)
    except UsageError:
        return "other"
    if saved is None:
        return "other" if any(folder.iterdir()) else "missing"
    if not _same_run(saved, cell):
        return "other"
    if (folder / "evaluation.csv").is_file():
        return "done"
    if (folder / "checkpoints" / "latest.msgpack").is_file():
        return "partial"
    return "other"


def run_cell(
    config: dict[str, Any], folder: str, status: str, cache_dir: str | None = None
) -> dict[str, Any]:
    """Train one cell's run into ``folder`` (in a Ray worker): fresh, resumed from its
    checkpoint (``status == "partial"``) or replacing what is there (``"other"``).
    With ``cache_dir``, compiled programs are kept there, so cells of one shape and
    static configuration (and reruns) compile once.

    Returns the wall seconds and the run's summary line; raises ``RuntimeError``
    with the run's own error when it does not finish.
    """
    import reverse_rl  # noqa: F401  (the safe XLA flag, before JAX)

    if cache_dir:
        import jax

        jax.config.update("jax_compilation_cache_dir", cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    from reverse_rl.experiments import runs

    cfg = from_dict(TrainConfig, config)
    cfg = dataclasses.replace(
        cfg, out=folder, progress=False, console=False, resume=status == "partial",
        force=status == "other",
    )  # fmt: skip
    if status == "other" and Path(folder).exists() and not Path(folder).is_dir():
        raise RuntimeError(f"{folder} is a file, not a folder")
    start, cpu = time.perf_counter(), time.process_time()
    said, errors = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(errors):
            code = runs.train(cfg, command=["rrl", "sweep"])
    except UsageError as exc:
        raise RuntimeError(str(exc)) from None
    if code != 0:
        lines = [ln for ln in errors.getvalue().splitlines() if "error" in ln] or [
            f"rrl train exited with {code}"
        ]
        raise RuntimeError(lines[-1].removeprefix("rrl train: error: "))
    return {
        "seconds": round(time.perf_counter() - start, 3),
        # CPU time of this worker on the cell (compilation included): what the cell costs
        # a quiet machine, where the wall time says how busy this one was.
        "cpu_seconds": round(time.process_time() - cpu, 3),
        "summary": said.getvalue().strip(),
    }


# --------------------------------------------------------------------------------------------
# The sweep
# --------------------------------------------------------------------------------------------


def _first_line(exc: BaseException) -> str:
    """A task's error in one line: the cause Ray wraps, its last line of text."""
    cause = getattr(exc, "cause", None) or exc
    text = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {text[-1] if text else ''}".strip()


def _start_ray(address: str | None, cpus: int | None) -> Any:
    try:
        import ray
    except ImportError:
        raise UsageError("rrl sweep needs Ray: pip install 'reverse-rl[sweep]'") from None
    if address is None:
        ray.init(num_cpus=cpus or os.cpu_count(), include_dashboard=False, log_to_driver=False)
    else:
        ray.init(address=address, log_to_driver=False)
    return ray


def run_sweep(
    spec: Spec,
    out: Path,
    address: str | None = None,
    cpus: int | None = None,
    cache_dir: str | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run every cell of ``spec`` that is not finished in ``out`` on Ray, then write
    ``sweep.csv``, ``sweep.json`` and the figure; returns the summary of ``sweep.json``.

    Without ``address`` a local Ray with ``cpus`` CPUs (all by default) is
    started; with it, the cluster there is joined (``OUT``, and ``cache_dir``
    where given, must then be folders every node sees). With nothing left to
    run, Ray is not started.
    """
    out = Path(out)
    started = time.perf_counter()
    status = {cell.name: cell_status(out, cell) for cell in spec.cells}
    todo = [cell for cell in spec.cells if status[cell.name] != "done"]
    skipped = len(spec.cells) - len(todo)
    if skipped:
        log(f"skipping {skipped} finished cell(s) of {len(spec.cells)} in {out}")
    results: dict[str, dict[str, Any]] = {
        c.name: {"status": "done", "skipped": True} for c in spec.cells if c not in todo
    }
    if todo:
        out.mkdir(parents=True, exist_ok=True)
        ray = _start_ray(address, cpus)
        try:
            results.update(_run_on_ray(ray, todo, out, status, cache_dir, log))
        finally:
            ray.shutdown()
    rows = sweep_rows(spec, out)
    atomic_write_text(out / "sweep.csv", csv_text(sweep_columns(spec), rows))
    summary = {
        "spec": str(spec.path),
        "grid": spec.grid,
        "fixed": spec.fixed,
        "address": address or "local",
        "cells": [
            {"cell": c.name, "values": dict(c.values), **results[c.name]} for c in spec.cells
        ],
        "skipped": skipped,
        "failed": sum(r["status"] == "failed" for r in results.values()),
        "wall_seconds": round(time.perf_counter() - started, 3),
    }
    atomic_write_text(out / "sweep.json", json.dumps(summary, indent=1, default=str) + "\n")
    if rows:
        from reverse_rl.experiments.figures import sweep_figure

        paths = sweep_figure(spec, rows, out / "sweep")
        log("figure: " + ", ".join(map(str, paths)))
    log(
        f"sweep: {len(spec.cells) - summary['failed']} of {len(spec.cells)} cell(s) done "
        f"({skipped} skipped, {summary['failed']} failed) in {summary['wall_seconds']:.1f} s; "
        f"{out / 'sweep.csv'}"
    )
    return summary


def _run_on_ray(
    ray: Any, todo: Sequence[Cell], out: Path, status: Mapping[str, str],
    cache_dir: str | None, log: Callable[[str], None],
) -> dict[str, dict[str, Any]]:  # fmt: skip
    gpus = 1 if ray.cluster_resources().get("GPU", 0) >= 1 else 0
    # max_retries=0: the retry is ours, so that an error and a lost worker count alike.
    task = ray.remote(run_cell).options(num_cpus=1, num_gpus=gpus, max_retries=0)
    log(f"running {len(todo)} cell(s) on Ray ({ray.cluster_resources().get('CPU', 0):.0f} CPUs"
        f"{', 1 GPU per cell' if gpus else ''})")  # fmt: skip
    attempts: dict[str, int] = {}
    pending: dict[Any, Cell] = {}

    def submit(cell: Cell) -> None:
        attempts[cell.name] = attempts.get(cell.name, 0) + 1
        # A retry finds whatever the failed try left: it resumes or replaces it.
        state = status[cell.name] if attempts[cell.name] == 1 else cell_status(out, cell)
        ref = task.remote(to_dict(cell.config), str(cell_folder(out, cell)), state, cache_dir)
        pending[ref] = cell

    for cell in todo:
        submit(cell)
    results: dict[str, dict[str, Any]] = {}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        cell = pending.pop(ready[0])
        try:
            result = ray.get(ready[0])
        except Exception as exc:  # the task's error, or its worker lost
            error = _first_line(exc)
            if attempts[cell.name] < ATTEMPTS:
                log(f"cell {cell.label}: failed ({error}); trying once more")
                submit(cell)
                continue
            log(f"cell {cell.label}: failed {ATTEMPTS} times: {error}")
            results[cell.name] = {"status": "failed", "error": error,
                                  "attempts": attempts[cell.name]}  # fmt: skip
            continue
        log(f"cell {cell.label}: done in {result['seconds']:.1f} s "
            f"({result['cpu_seconds']:.1f} CPU s)")  # fmt: skip
        results[cell.name] = {"status": "done", "attempts": attempts[cell.name], **result}
    return results


def sweep_columns(spec: Spec) -> list[str]:
    """``sweep.csv``'s header: the cell, the swept fields, then ``evaluation.csv``'s."""
    return ["cell", *spec.grid, *EVALUATION_COLUMNS]


def sweep_rows(spec: Spec, out: Path) -> list[list[Any]]:
    """Rows of ``sweep.csv`` from every finished cell's ``evaluation.csv``."""
    rows = []
    for cell in spec.cells:
        path = cell_folder(out, cell) / "evaluation.csv"
        if cell_status(out, cell) != "done":
            continue
        with path.open(newline="") as f:
            for row in csv.DictReader(f):
                rows.append([cell.name, *(v for _, v in cell.values),
                             *(row[c] for c in EVALUATION_COLUMNS)])  # fmt: skip
    return rows
