"""A run folder before a run writes in it: made, locked, cleaned, and checked to resume.

:func:`opened` makes the folder (or finds it, to resume), holds its lock
(:mod:`reverse_rl.experiments.lock`) for the run's life, refuses to overwrite a
run without ``--force``, and removes the temporaries that writes of a killed run
left. :func:`resume_point` picks the checkpoint a resume starts from, says which,
and checks ``config.json`` and ``metrics.csv`` against it, all before anything
compiles. What the folder promises is written in ``docs/run_folder.md``.
"""

from __future__ import annotations

import contextlib
import shutil
import sys
from collections.abc import Iterator
from pathlib import Path

from reverse_rl.errors import UsageError
from reverse_rl.experiments import lock, metrics_csv
from reverse_rl.experiments.checkpoint import Checkpoint, Found
from reverse_rl.experiments.integrity import read_sealed
from reverse_rl.io import remove_temporaries

__all__ = ["RUN_OUTPUTS", "opened", "resume_point"]

RUN_OUTPUTS = (
    "config.json",
    "metrics.csv",
    "evaluation.csv",
    "checkpoints",
    "models",
    "tensorboard",
)
"""What a run writes in its folder (and ``force`` removes)."""


def _make(run: Path, resume: bool) -> None:
    if run.exists() and not run.is_dir():
        raise UsageError(f"--out: {run} is a file, not a folder")
    if resume and not run.is_dir():
        raise UsageError(f"nothing to resume in {run}: no such folder")
    try:
        run.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out: cannot create {run}: {exc.strerror or exc}") from None


def _prepare(run: Path, resume: bool, force: bool) -> None:
    """With the lock held: what is there may be resumed, or replaced with ``force``."""
    checkpoints = run / "checkpoints"
    if resume:
        if not any((checkpoints / f"{n}.msgpack").is_file() for n in ("latest", "previous")):
            raise UsageError(f"nothing to resume in {run}: no checkpoints/latest.msgpack")
        return
    if any(p.name != lock.LOCK_NAME for p in run.iterdir()):
        if not force:
            raise UsageError(
                f"run folder {run} exists and is not empty; "
                "use --force to replace it or --resume to continue it"
            )
        for name in RUN_OUTPUTS:
            target = run / name
            if target.is_dir():
                shutil.rmtree(target)
            elif target.exists():
                target.unlink()


@contextlib.contextmanager
def opened(run: Path, resume: bool, force: bool) -> Iterator[None]:
    """``run`` ready for one writer, this process, for the block (see the module
    docstring); :class:`UsageError` in one line for a folder that cannot be made or
    written, a run there without ``force`` or ``resume``, or another writer."""
    _make(run, resume)
    with lock.hold(run):
        try:
            _prepare(run, resume, force)
            remove_temporaries(run)
        except PermissionError as exc:
            raise UsageError(f"--out: cannot write in {run}: {exc.strerror}") from None
        yield


def resume_point(run: Path, checkpoint: Checkpoint) -> Found:
    """The checkpoint a resume of ``run`` starts from: the latest, or the previous one
    where the latest is damaged or incomplete (a warning says why), named on stderr;
    ``config.json`` is checked and ``metrics.csv`` cut back to what that checkpoint
    recorded (:func:`~reverse_rl.experiments.metrics_csv.restore`)."""
    read_sealed(run / "config.json", "the run's config")
    found = checkpoint.find(fallback=True)
    for problem in found.skipped:
        print(f"rrl train: warning: {problem}", file=sys.stderr)
    metrics_csv.restore(run / "metrics.csv", found.update, found.info.get("metrics"))
    print(f"rrl train: resuming from {found.path} (update {found.update})", file=sys.stderr)
    return found
