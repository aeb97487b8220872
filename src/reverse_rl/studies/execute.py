"""The one executor of studies: jobs grouped into compiled programs, run on a local
process pool or on Ray, each job's folder written to the store.

Jobs whose :func:`~reverse_rl.studies.job.program_key` agree differ only in the traced
numbers of their worlds, so they (every seed of every one) train as one batch in one
program, through the training driver (:mod:`reverse_rl.experiments.driver`). Programs
run in worker processes, one per core (on small CPUs two single-threaded programs beat
one program on two XLA threads): a ``spawn`` pool here, or Ray tasks (``address``; a
local Ray when it is ``"local"``), where a failed program is tried once more and then
reported while the others go on. Nothing here imports JAX at module level: the
parent never starts JAX, and every worker is a fresh process.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from reverse_rl.studies import store
from reverse_rl.studies.job import Job, program_key

__all__ = ["ATTEMPTS", "Execution", "default_cache_dir", "execute", "group_jobs", "run_program"]

ATTEMPTS = 2
"""Tries per program on Ray: a failed one is run once more before it is reported."""


@dataclasses.dataclass(frozen=True)
class Execution:
    """How a study's jobs are run (none of it changes their results)."""

    workers: int = 2
    """Worker processes of the local pool, one core each."""
    cache_dir: str | None = None
    """Where compiled programs are kept between runs (None: not kept)."""
    progress: bool = False
    """Show a progress line per program on stderr (local pool only)."""
    force: bool = False
    """Replace jobs on disk that were made with other settings."""
    address: str | None = None
    """Run the programs as Ray tasks on the cluster there (``local``: a local Ray of
    :attr:`cpus` CPUs); None: on the local process pool."""
    cpus: int | None = None
    """CPUs of a local Ray; every CPU of this machine when None."""


def default_cache_dir() -> str:
    """Where compiled programs are kept between runs (``RRL_CACHE_DIR`` overrides)."""
    base = os.environ.get("XDG_CACHE_HOME", os.path.join(os.path.expanduser("~"), ".cache"))
    return os.environ.get("RRL_CACHE_DIR", os.path.join(base, "reverse-rl", "jax"))


def group_jobs(jobs: Sequence[Job]) -> list[list[Job]]:
    """Jobs grouped by :func:`program_key`, in first-seen order."""
    groups: dict[str, list[Job]] = {}
    for job in jobs:
        groups.setdefault(program_key(job), []).append(job)
    return list(groups.values())


def program_name(group: Sequence[Job]) -> str:
    """How a program is named in progress lines and logs: its first job, and how many more."""
    more = f" (+{len(group) - 1})" if len(group) > 1 else ""
    return group[0].name + more


def _cost(group: Sequence[Job]) -> float:
    """A program's gradient steps, to start the biggest first (the last to start is short)."""
    cfg = group[0].config
    if cfg.sac is not None:  # gradient steps after every train_freq steps of the envs
        sac = cfg.sac
        trainings = sac.total_timesteps / (sac.num_envs * sac.train_freq)
        return trainings * sac.steps_per_training * len(group)
    assert cfg.ppo is not None  # resolved
    learners = 2 if cfg.rrl is not None else 1
    steps = cfg.ppo.total_timesteps + (cfg.rrl.finetune if cfg.rrl else 0)
    return learners * steps * cfg.ppo.update_epochs / cfg.ppo.minibatch_size * len(group)


# --------------------------------------------------------------------------------------------
# One program (inside a worker process)
# --------------------------------------------------------------------------------------------


def run_program(group: Sequence[Job], out: str) -> dict[str, dict[str, float]]:
    """Train every job of a group in one program and write their folders (and their
    derived outputs'). Returns, by job name, the program's seconds (shared): ``setup``
    (trainers and initial parameters), ``compile``, ``run`` (training and the final
    evaluations), ``derived`` and ``wall`` (all of it)."""
    import jax

    from reverse_rl.experiments import driver
    from reverse_rl.experiments.factory import build_trainer
    from reverse_rl.studies.derived import DERIVED

    start = time.perf_counter()
    trainers = [build_trainer(job.config, max_bricks=job.max_bricks) for job in group]
    seeds = group[0].seeds
    batched, runner = driver.start_runs(trainers, seeds)
    jax.block_until_ready(runner)
    times = {"setup": time.perf_counter() - start}
    updates = int(trainers[0].config.num_updates)
    report = _Reporter(program_name(group), _REPORTS) if _REPORTS is not None else None
    runner, metrics, finals = driver.run_to_end(batched, runner, updates, report, times)
    if report is not None:
        report.end()
    n = len(seeds)

    def mine(i: int, tree: Any) -> Any:
        return jax.tree.map(lambda x: x[i * n : (i + 1) * n], tree)

    derived_start = time.perf_counter()
    outputs: dict[str, Any] = {}
    for what in sorted({d for job in group for d in job.derived}):
        outputs[what] = DERIVED[what](batched, runner, seeds, len(group))
    times["derived"] = time.perf_counter() - derived_start
    times["wall"] = time.perf_counter() - start
    for i, job in enumerate(group):
        finals_i = {d: s for d, s in mine(i, finals).items() if d in job.evaluated_on}
        store.write_job(job, Path(out), mine(i, metrics), finals_i, times)
        for what in job.derived:
            found, stats = mine(i, outputs[what])
            store.write_job(job, Path(out), found, {"assembly": stats}, times,
                            name=job.derived_name(what))  # fmt: skip
    return {job.name: times for job in group}


_REPORTS: Any = None
"""In a worker: the queue that progress reports go to (None: no progress shown)."""


class _Reporter:
    """The training program's host hook (see :func:`driver.run_to_end`): averages the
    runs' reports of an update and sends ``(program, update, eval)`` to the parent,
    at most every 0.2 s and for the last update."""

    def __init__(self, name: str, queue: Any):
        self.name, self.queue = name, queue
        self.update, self.sent = 0, 0.0
        self.values: list[float] = []

    def __call__(self, update: Any, eval_return: Any) -> None:
        import numpy as np

        update = int(update)
        if update != self.update:
            if self.values and time.perf_counter() - self.sent > 0.2:
                self.queue.put((self.name, self.update, float(np.nanmean(self.values))))
                self.sent = time.perf_counter()
            self.update, self.values = update, []
        if np.isfinite(eval_return):
            self.values.append(float(eval_return))

    def end(self) -> None:
        mean = sum(self.values) / len(self.values) if self.values else float("nan")
        self.queue.put((self.name, self.update, mean))
        self.queue.put((self.name, None, None))


def _use_cache(cache_dir: str | None) -> None:
    import reverse_rl  # noqa: F401  (the safe XLA flag before JAX)

    if cache_dir:
        import jax

        jax.config.update("jax_compilation_cache_dir", cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def _worker_init(counter: Any, cache_dir: str | None, reports: Any = None) -> None:
    global _REPORTS
    _REPORTS = reports
    # One core per worker: the training programs are chains of small ops that
    # gain nothing from XLA's thread pool and lose to the contention.
    with counter.get_lock():
        index = counter.value
        counter.value += 1
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if len(cores) > 1:
        os.sched_setaffinity(0, {cores[index % len(cores)]})
    _use_cache(cache_dir)


# --------------------------------------------------------------------------------------------
# Orchestration
# --------------------------------------------------------------------------------------------


def execute(
    jobs: Sequence[Job], out: Path, how: Execution | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:  # fmt: skip
    """Run the jobs not yet in ``out``; returns what was trained and reused, the
    programs' seconds and the failed programs (Ray only: a failure on the local pool
    raises)."""
    out, how = Path(out), how or Execution()
    todo = store.check_folder(jobs, out, how.force)
    groups = group_jobs(todo)
    reused = len(jobs) - len(todo)
    if reused:
        log(f"reusing {reused} finished job(s) from {out}")
    start = time.perf_counter()
    times: dict[str, dict[str, float]] = {}
    failed: dict[str, str] = {}
    if groups:
        out.mkdir(parents=True, exist_ok=True)
        order = sorted(groups, key=lambda g: -_cost(g))
        where = f"on Ray ({how.address})" if how.address else (
            f"on {min(how.workers, len(groups))} worker(s)")  # fmt: skip
        log(f"training {len(todo)} job(s) in {len(groups)} program(s) {where}")
        if how.address is None:
            times = _on_pool(order, out, how, log)
        else:
            times, failed = _on_ray(order, out, how, log)
    return {
        "trained": [job.name for job in todo if job.name in times],
        "reused": reused,
        "programs": len(groups),
        "failed": failed,
        "wall_seconds": round(time.perf_counter() - start, 3),
        "group_wall_seconds": {name: round(t["wall"], 3) for name, t in times.items()},
        "group_seconds": {n: {k: round(v, 3) for k, v in t.items()} for n, t in times.items()},
    }


def _said(done: dict[str, dict[str, float]], log: Callable[[str], None]) -> None:
    t = next(iter(done.values()))
    log(f"{', '.join(done)}: compiled in {t['compile']:.1f} s, trained in "
        f"{t['run']:.1f} s ({t['setup']:.1f} s to set up)")  # fmt: skip


def _on_pool(
    groups: list[list[Job]], out: Path, how: Execution, log: Callable[[str], None]
) -> dict[str, dict[str, float]]:
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("spawn")  # a child forked after JAX started hangs
    counter = ctx.Value("i", 0)
    times: dict[str, dict[str, float]] = {}
    reports = ctx.Queue() if how.progress else None
    listener = _show_progress(groups, reports) if reports is not None else None
    try:
        with ProcessPoolExecutor(
            max_workers=max(1, min(how.workers, len(groups))), mp_context=ctx,
            initializer=_worker_init, initargs=(counter, how.cache_dir, reports),
        ) as pool:  # fmt: skip
            futures = [pool.submit(run_program, g, str(out)) for g in groups]
            for fut in as_completed(futures):
                done = fut.result()
                times.update(done)
                if reports is None:  # the progress lines are not to be interleaved
                    _said(done, log)
    finally:
        if reports is not None and listener is not None:
            reports.put(None)
            listener.join()
    return times


def _show_progress(groups: Sequence[Sequence[Job]], reports: Any) -> threading.Thread:
    """A thread that shows the programs' progress lines from the workers' reports."""
    from reverse_rl.experiments.logging import ProgressBoard

    board = ProgressBoard(sys.stderr)
    for group in groups:
        cfg = group[0].config
        steps = cfg.steps_per_update * len(group) * len(group[0].seeds)
        board.add(program_name(group), cfg.num_updates, steps)

    def listen() -> None:
        while (item := reports.get()) is not None:
            name, done, value = item
            if done is None:
                board.end(name)
            else:
                board.update(name, done, value)

    thread = threading.Thread(target=listen, daemon=True)
    thread.start()
    return thread


def _ray_program(group: Sequence[Job], out: str, cache_dir: str | None) -> Any:
    """A program in a Ray worker (a fresh process: nothing forks a running JAX)."""
    _use_cache(cache_dir)
    return run_program(group, out)


def _first_line(exc: BaseException) -> str:
    """A task's error in one line: the cause Ray wraps, its last line of text."""
    cause = getattr(exc, "cause", None) or exc
    text = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {text[-1] if text else ''}".strip()


def start_ray(address: str, cpus: int | None) -> Any:
    """Ray, joined at ``address`` or started locally (``local``); UsageError without it."""
    from reverse_rl.errors import UsageError

    try:
        import ray
    except ImportError:
        raise UsageError("running on Ray needs Ray: pip install 'reverse-rl[sweep]'") from None
    if address == "local":
        ray.init(num_cpus=cpus or os.cpu_count(), include_dashboard=False, log_to_driver=False)
    else:
        ray.init(address=address, log_to_driver=False)
    return ray


def _on_ray(
    groups: list[list[Job]], out: Path, how: Execution, log: Callable[[str], None]
) -> tuple[dict[str, dict[str, float]], dict[str, str]]:
    assert how.address is not None
    ray = start_ray(how.address, how.cpus)
    try:
        gpus = 1 if ray.cluster_resources().get("GPU", 0) >= 1 else 0
        # max_retries=0: the retry is ours, so that an error and a lost worker count alike.
        task = ray.remote(_ray_program).options(num_cpus=1, num_gpus=gpus, max_retries=0)
        attempts: dict[str, int] = {}
        pending: dict[Any, list[Job]] = {}

        def submit(group: list[Job]) -> None:
            name = program_name(group)
            attempts[name] = attempts.get(name, 0) + 1
            pending[task.remote(group, str(out), how.cache_dir)] = group

        for group in groups:
            submit(group)
        times: dict[str, dict[str, float]] = {}
        failed: dict[str, str] = {}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            group = pending.pop(ready[0])
            name = program_name(group)
            try:
                done = ray.get(ready[0])
            except Exception as exc:  # the task's error, or its worker lost
                error = _first_line(exc)
                if attempts[name] < ATTEMPTS:
                    log(f"{name}: failed ({error}); trying once more")
                    submit(group)
                    continue
                log(f"{name}: failed {ATTEMPTS} times: {error}")
                # The jobs it wrote before it failed are finished; the others failed.
                failed.update({j.name: error for j in group if store.status(j, out) != "done"})
                continue
            times.update(done)
            _said(done, log)
        return times, failed
    finally:
        ray.shutdown()
