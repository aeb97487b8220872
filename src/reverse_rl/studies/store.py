"""A study's folder: one folder per job under ``OUT/runs/``, each marked by its fingerprint.

A finished job's folder holds ``metrics.csv`` (one row per update per seed),
``evaluation.csv`` (one row per seed and evaluated direction), ``episodes.csv`` (every
final evaluation episode) and, written last as its completion mark, ``summary.json``
with the job's :func:`~reverse_rl.studies.job.fingerprint` and settings. A rerun reuses
every job whose mark matches and never overwrites one made otherwise unless told to.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from reverse_rl.errors import UsageError
from reverse_rl.experiments.evaluate import evaluation_rows, write_evaluation_csv
from reverse_rl.experiments.logging import csv_text, six_digits
from reverse_rl.experiments.provenance import machine
from reverse_rl.experiments.provenance import versions as package_versions
from reverse_rl.io import atomic_write_text
from reverse_rl.studies.job import Job, fingerprint, settings

__all__ = [
    "FILES",
    "ResultsConflict",
    "check_folder",
    "folder",
    "read_csv",
    "read_episodes",
    "read_metrics",
    "status",
    "versions",
    "write_job",
]

FILES = ("metrics.csv", "evaluation.csv", "episodes.csv", "summary.json")
"""A finished job's files."""


class ResultsConflict(UsageError):
    """A results folder holds a job made with other settings."""


def folder(out: Path, name: str) -> Path:
    """The folder of job ``name``: ``OUT/runs/<name>``."""
    return Path(out) / "runs" / name


def versions() -> dict[str, Any]:
    """Package versions and the machine, as ``rrl train`` records them."""
    return {**package_versions(), **machine()}


def _status(path: Path, mark: str) -> str:
    if path.exists() and not path.is_dir():
        return "different"  # something else is in its place
    summary = path / "summary.json"
    if not summary.is_file():
        return "different" if path.exists() and any(path.iterdir()) else "missing"
    try:
        data = json.loads(summary.read_text())
    except (OSError, json.JSONDecodeError):
        return "different"
    if data.get("fingerprint") != mark or not all((path / f).is_file() for f in FILES):
        return "different"
    return "done"


def status(job: Job, out: Path) -> str:
    """``done`` (reusable: it and its derived outputs), ``missing`` or ``different``
    (something made with other settings on disk)."""
    mark = fingerprint(job)
    names = [job.name, *(job.derived_name(d) for d in job.derived)]
    found = [_status(folder(out, n), mark) for n in names]
    if "different" in found:
        return "different"
    return "done" if all(s == "done" for s in found) else "missing"


def check_folder(jobs: Sequence[Job], out: Path, force: bool) -> list[Job]:
    """The jobs still to run in ``out``; :class:`ResultsConflict` where it holds jobs made
    with other settings (unless ``force``: they are run again and replaced)."""
    found = {job.name: status(job, out) for job in jobs}
    if len(found) < len(jobs):
        raise ValueError("two jobs of the study share a name")
    clashes = [name for name, s in found.items() if s == "different"]
    if clashes and not force:
        shown = ", ".join(clashes[:3]) + ("..." if len(clashes) > 3 else "")
        raise ResultsConflict(
            f"{out} holds results made with other settings ({shown}); "
            "choose another --out or pass --force to replace them"
        )
    return [job for job in jobs if found[job.name] != "done"]


def write_job(
    job: Job, out: Path, metrics: Mapping[str, np.ndarray], finals: Mapping[str, Any],
    times: Mapping[str, float], name: str | None = None,
) -> None:  # fmt: skip
    """Write one job's folder (``name``: one of its derived outputs' instead), with
    ``summary.json`` last, as its completion mark. ``metrics`` are ``[S, updates]``,
    ``finals`` the final evaluations by direction (fields ``[S, episodes]``), ``times``
    its program's seconds (shared by the program's jobs)."""
    path = folder(out, name or job.name)
    names = sorted(metrics)
    rows = []
    for s, seed in enumerate(job.seeds):
        for u in range(metrics[names[0]].shape[1]):
            rows.append([seed, u, *(six_digits(metrics[k][s, u]) for k in names)])
    atomic_write_text(path / "metrics.csv", csv_text(["seed", "update", *names], rows))
    write_evaluation_csv(path / "evaluation.csv", evaluation_rows(job.seeds, finals))
    episodes = []
    for direction, stats in finals.items():
        for s, seed in enumerate(job.seeds):
            ret, length, success = stats.return_normalized[s], stats.length[s], stats.success[s]
            for e in range(len(ret)):
                episodes.append([seed, direction, e, six_digits(ret[e]), int(length[e]),
                                 int(success[e])])  # fmt: skip
    atomic_write_text(path / "episodes.csv", csv_text(
        ["seed", "evaluated_on", "episode", "return_normalized", "episode_length", "success"],
        episodes))  # fmt: skip
    summary = {
        "job": name or job.name,
        "fingerprint": fingerprint(job),
        "settings": settings(job),
        "wall_seconds_of_group": round(times["wall"], 3),
        "seconds_of_group": {k: round(v, 3) for k, v in times.items()},
        "versions": versions(),
    }
    atomic_write_text(path / "summary.json", json.dumps(summary, indent=1) + "\n")


# --------------------------------------------------------------------------------------------
# Reading a finished job back (for the reports)
# --------------------------------------------------------------------------------------------


def read_csv(path: Path) -> list[dict[str, str]]:
    """A CSV file's rows as dicts."""
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def read_metrics(out: Path, name: str) -> dict[str, np.ndarray]:
    """A job's ``metrics.csv`` as arrays ``[seeds, updates]`` by name (seeds in order;
    an empty or ``nan`` entry is NaN)."""
    rows = read_csv(folder(out, name) / "metrics.csv")
    seeds = sorted({int(r["seed"]) for r in rows})
    updates = 1 + max(int(r["update"]) for r in rows)
    names = [k for k in rows[0] if k not in ("seed", "update")]
    arrays = {k: np.full((len(seeds), updates), np.nan) for k in names}
    index = {s: i for i, s in enumerate(seeds)}
    for r in rows:
        i, u = index[int(r["seed"])], int(r["update"])
        for k in names:
            arrays[k][i, u] = float(r[k]) if r[k] not in ("", "nan") else np.nan
    return arrays


def read_episodes(out: Path, name: str, direction: str) -> dict[str, np.ndarray]:
    """A job's final evaluation episodes on ``direction``, ``[S, episodes]`` by column."""
    rows = [r for r in read_csv(folder(out, name) / "episodes.csv")
            if r["evaluated_on"] == direction]  # fmt: skip
    seeds = list(dict.fromkeys(r["seed"] for r in rows))
    columns = ("return_normalized", "episode_length", "success")
    return {c: np.array([[float(r[c]) for r in rows if r["seed"] == s] for s in seeds])
            for c in columns}  # fmt: skip
