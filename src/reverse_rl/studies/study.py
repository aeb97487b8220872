"""A study: a list of jobs and the report made from their folders, run by one executor.

Every study of ``rrl reproduce`` and ``rrl sweep`` is a value with two methods
(:class:`Study`); :func:`run_study` runs any of them: it lists the jobs, runs (or
reuses) them through :func:`~reverse_rl.studies.execute.execute` and hands the
finished folders to the study's report, with what was run and where recorded beside
it. A new study is one new module of that kind (``docs/new_study.md``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

from reverse_rl.errors import UsageError
from reverse_rl.studies.execute import Execution, execute
from reverse_rl.studies.job import Job
from reverse_rl.studies.store import versions

__all__ = ["Study", "run_study"]


class Study(Protocol):
    """What a study is: its jobs, and how their results become its tables and figures."""

    @property
    def name(self) -> str:
        """Its name in logs (``table1``, ``irreversible``, ...)."""
        ...

    def jobs(self, out: Path) -> list[Job]:
        """Its jobs (it may write inputs they read under ``out``: structure files)."""
        ...

    def report(
        self, jobs: Sequence[Job], out: Path, meta: dict[str, Any], log: Callable[[str], None]
    ) -> None:
        """Write its tables and figures from the finished jobs' folders in ``out``;
        ``meta`` (command, versions, what was trained and reused) goes beside them."""
        ...


def run_study(
    study: Study, out: Path, how: Execution | None = None, argv: Sequence[str] = (),
    log: Callable[[str], None] = print,
) -> dict[str, Any]:  # fmt: skip
    """Run (or reuse) every job of ``study`` in ``out``, then its report; returns the
    record written beside the report. ``argv`` is the command line (``rrl ...``)."""
    start = time.perf_counter()
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot make the folder: {exc.strerror or exc}") from None
    jobs = study.jobs(out)
    summary = execute(jobs, out, how or Execution(), log)
    meta = {
        "study": study.name,
        "command": " ".join(["rrl", *list(argv)[1:]]) if argv else "",
        "versions": versions(),
        **summary,
    }
    meta["wall_seconds"] = round(time.perf_counter() - start, 3)  # so far: the training's
    finished = [job for job in jobs if job.name not in summary["failed"]]
    study.report(finished, out, meta, log)
    meta["wall_seconds"] = round(time.perf_counter() - start, 3)
    log(f"done in {meta['wall_seconds']:.1f} s ({summary['programs']} program(s) trained, "
        f"{summary['reused']} job(s) reused); results in {out}")  # fmt: skip
    return meta
