"""The paper's Table 1 and Figure 3, reproduced by one command.

Experiments that can share a compiled program (same algorithm, static
configuration, array shapes and number of updates) are grouped; each group
trains every seed of every structure as one batch of runs, in one go, through
the training driver (:mod:`reverse_rl.experiments.driver`). Groups
run in worker processes, one per core, because on small CPUs two
single-threaded programs beat one program on two XLA threads.

Every experiment writes its own folder under ``OUT/runs/``: ``metrics.csv``
(one row per update per seed), ``evaluation.csv`` (one row per seed and
evaluated direction), ``episodes.csv`` (every final evaluation episode) and,
last, ``summary.json``, whose fingerprint says which configuration produced
it. A rerun reuses every experiment whose summary matches and never overwrites
one that does not, unless told to.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from reverse_rl.errors import UsageError
from reverse_rl.experiments.config import Preset, Target
from reverse_rl.experiments.evaluate import evaluation_rows, write_evaluation_csv
from reverse_rl.experiments.experiment import (
    Experiment,
    group_experiments,
    seed_values,
    table1_experiments,
    update_experiments,
)
from reverse_rl.experiments.logging import csv_text, six_digits
from reverse_rl.experiments.provenance import machine
from reverse_rl.experiments.provenance import versions as package_versions
from reverse_rl.experiments.tables import format_table, markdown_table, table1_rows, write_table1
from reverse_rl.io import atomic_write_text

__all__ = [
    "ResultsConflict",
    "default_cache_dir",
    "experiment_status",
    "reproduce",
    "run_experiments",
    "run_group",
    "table1_experiments",
    "versions",
    "write_experiment",
]

# --------------------------------------------------------------------------------------------
# Running (inside a worker process)
# --------------------------------------------------------------------------------------------


def run_group(group: Sequence[Experiment], out: str) -> dict[str, dict[str, float]]:
    """Train every experiment of a group in one program and write their folders.

    Returns, by experiment name, the group's seconds (shared): ``setup`` (trainers and
    initial parameters), ``compile`` (lowering and compiling the one program), ``run``
    (training and the final evaluations) and ``wall`` (all of it)."""
    import jax

    from reverse_rl.experiments import driver
    from reverse_rl.experiments.factory import build_trainer

    start = time.perf_counter()
    trainers = [build_trainer(exp.train_config(), max_bricks=exp.max_bricks) for exp in group]
    n = len(group[0].seeds)
    batched, runner = driver.start_runs(trainers, group[0].seeds)
    jax.block_until_ready(runner)
    times = {"setup": time.perf_counter() - start}
    updates = int(trainers[0].config.num_updates)
    report = _Reporter(program_name(group), _REPORTS) if _REPORTS is not None else None
    _, metrics, finals = driver.run_to_end(batched, runner, updates, report, times)
    if report is not None:
        report.end()
    times["wall"] = time.perf_counter() - start
    for i, exp in enumerate(group):
        mine = slice(i * n, (i + 1) * n)
        write_experiment(
            exp, Path(out), {k: v[mine] for k, v in metrics.items()},
            {d: jax.tree.map(lambda x, sl=mine: x[sl], s) for d, s in finals.items()}, times,
        )  # fmt: skip
    return {exp.name: times for exp in group}


def write_experiment(
    exp: Experiment, out: Path, metrics: dict[str, np.ndarray], finals: dict[str, Any],
    times: dict[str, float],
) -> None:  # fmt: skip
    """Write one experiment's folder; ``summary.json`` last, as its completion mark.
    ``times`` are its group's seconds (:func:`run_group`)."""
    folder = out / "runs" / exp.name
    names = sorted(metrics)
    rows = []
    for s, seed in enumerate(exp.seeds):
        for u in range(metrics[names[0]].shape[1]):
            rows.append([seed, u, *(six_digits(metrics[k][s, u]) for k in names)])
    atomic_write_text(folder / "metrics.csv", csv_text(["seed", "update", *names], rows))
    evaluated = {d: finals[d] for d in exp.evaluated_on}
    write_evaluation_csv(folder / "evaluation.csv", evaluation_rows(exp.seeds, evaluated))
    episodes = []
    for direction, stats in evaluated.items():
        for s, seed in enumerate(exp.seeds):
            ret, length = stats.return_normalized[s], stats.length[s]
            success = stats.success[s]
            for e in range(len(ret)):
                episodes.append([seed, direction, e, six_digits(ret[e]), int(length[e]),
                                 int(success[e])])  # fmt: skip
    atomic_write_text(folder / "episodes.csv", csv_text(
        ["seed", "evaluated_on", "episode", "return_normalized", "episode_length", "success"],
        episodes))  # fmt: skip
    summary = {
        "experiment": exp.name,
        "fingerprint": exp.fingerprint(),
        "settings": exp.settings(),
        "wall_seconds_of_group": round(times["wall"], 3),
        "seconds_of_group": {k: round(v, 3) for k, v in times.items()},
        "versions": versions(),
    }
    atomic_write_text(folder / "summary.json", json.dumps(summary, indent=1) + "\n")


def versions() -> dict[str, Any]:
    """Package versions and the machine, as ``rrl train`` records them."""
    return {**package_versions(), **machine()}


_REPORTS: Any = None
"""In a worker: the queue that progress reports go to (None: no progress shown)."""


def program_name(group: Sequence[Experiment]) -> str:
    """How a program's progress line names it: its first experiment, and how many more."""
    more = f" (+{len(group) - 1})" if len(group) > 1 else ""
    return group[0].name + more


class _Reporter:
    """The training program's host hook (see :func:`driver.run_to_end`): averages the
    runs' reports of an update and sends ``(program, update, eval)`` to the parent,
    at most every 0.2 s and for the last update."""

    def __init__(self, name: str, queue: Any):
        self.name, self.queue = name, queue
        self.update, self.sent = 0, 0.0
        self.values: list[float] = []

    def __call__(self, update: Any, eval_return: Any) -> None:
        update = int(update)
        if update != self.update:
            if self.values and time.perf_counter() - self.sent > 0.2:
                self.queue.put((self.name, self.update, float(np.nanmean(self.values))))
                self.sent = time.perf_counter()
            self.update, self.values = update, []
        if np.isfinite(eval_return):
            self.values.append(float(eval_return))

    def end(self) -> None:
        mean = float(np.nanmean(self.values)) if self.values else float("nan")
        self.queue.put((self.name, self.update, mean))
        self.queue.put((self.name, None, None))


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
    import reverse_rl  # noqa: F401  (the safe XLA flag before JAX)

    if cache_dir:
        import jax

        jax.config.update("jax_compilation_cache_dir", cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def default_cache_dir() -> str:
    """Where compiled programs are kept between runs (``RRL_CACHE_DIR`` overrides)."""
    base = os.environ.get("XDG_CACHE_HOME", os.path.join(os.path.expanduser("~"), ".cache"))
    return os.environ.get("RRL_CACHE_DIR", os.path.join(base, "reverse-rl", "jax"))


# --------------------------------------------------------------------------------------------
# Orchestration
# --------------------------------------------------------------------------------------------


class ResultsConflict(UsageError):
    """A results folder holds an experiment made with other settings."""


def experiment_status(exp: Experiment, out: Path) -> str:
    """``done`` (reusable), ``missing`` or ``different`` (other settings on disk)."""
    folder = out / "runs" / exp.name
    summary = folder / "summary.json"
    if not summary.is_file():
        return "different" if folder.exists() and any(folder.iterdir()) else "missing"
    try:
        data = json.loads(summary.read_text())
    except (OSError, json.JSONDecodeError):
        return "different"
    files = ("metrics.csv", "evaluation.csv", "episodes.csv")
    complete = all((folder / f).is_file() for f in files)
    if data.get("fingerprint") != exp.fingerprint() or not complete:
        return "different"
    return "done"


def run_experiments(
    experiments: Sequence[Experiment],
    out: Path,
    force: bool = False,
    workers: int = 2,
    cache_dir: str | None = None,
    progress: bool = False,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run what is not on disk yet; returns counts and timings."""
    status = {exp.name: experiment_status(exp, out) for exp in experiments}
    clashes = [name for name, s in status.items() if s == "different"]
    if clashes and not force:
        raise ResultsConflict(
            f"{out} holds results made with other settings ({', '.join(clashes)}); "
            "choose another --out or pass --force to replace them"
        )
    todo = [exp for exp in experiments if status[exp.name] != "done"]
    groups = group_experiments(todo)
    reused = len(experiments) - len(todo)
    if reused:
        log(f"reusing {reused} finished experiment(s) from {out}")
    start = time.perf_counter()
    times: dict[str, dict[str, float]] = {}
    if groups:
        log(f"training {len(todo)} experiment(s) in {len(groups)} program(s) "
            f"on {min(workers, len(groups))} worker(s)")  # fmt: skip
        times = _dispatch(groups, out, workers, cache_dir, progress, log)
    return {
        "trained": [exp.name for exp in todo],
        "reused": reused,
        "programs": len(groups),
        "wall_seconds": round(time.perf_counter() - start, 3),
        "group_wall_seconds": {name: round(t["wall"], 3) for name, t in times.items()},
        "group_seconds": {n: {k: round(v, 3) for k, v in t.items()} for n, t in times.items()},
    }


def _dispatch(
    groups: list[list[Experiment]], out: Path, workers: int, cache_dir: str | None,
    progress: bool, log: Callable[[str], None],
) -> dict[str, dict[str, float]]:  # fmt: skip
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("spawn")
    counter = ctx.Value("i", 0)
    times: dict[str, dict[str, float]] = {}
    reports = ctx.Queue() if progress else None
    listener = _show_progress(groups, reports) if reports is not None else None
    # The biggest programs first, so that the last one to start is a short one.
    order = sorted(groups, key=lambda g: -_cost(g[0]) * len(g))
    try:
        with ProcessPoolExecutor(
            max_workers=max(1, min(workers, len(groups))), mp_context=ctx,
            initializer=_worker_init, initargs=(counter, cache_dir, reports),
        ) as pool:  # fmt: skip
            futures = [pool.submit(run_group, g, str(out)) for g in order]
            for fut in as_completed(futures):
                done = fut.result()
                times.update(done)
                t = next(iter(done.values()))
                if reports is None:  # the progress lines are not to be interleaved
                    log(f"{', '.join(done)}: compiled in {t['compile']:.1f} s, trained in "
                        f"{t['run']:.1f} s ({t['setup']:.1f} s to set up)")  # fmt: skip
    finally:
        if reports is not None and listener is not None:
            reports.put(None)
            listener.join()
    return times


def _show_progress(groups: Sequence[Sequence[Experiment]], reports: Any) -> threading.Thread:
    """A thread that shows the programs' progress lines from the workers' reports."""
    from reverse_rl.experiments.logging import ProgressBoard

    board = ProgressBoard(sys.stderr)
    for group in groups:
        s = group[0].settings()
        ppo = s.get("ppo") or s["rrl"]["ppo"]
        steps = ppo["num_envs"] * ppo["num_steps"] * len(group) * len(group[0].seeds)
        batch = ppo["num_envs"] * ppo["num_steps"]
        board.add(program_name(group), max(1, -(-ppo["total_timesteps"] // batch)), steps)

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


def _cost(exp: Experiment) -> float:
    s = exp.settings()
    cfg = s.get("ppo") or s["rrl"]["ppo"]
    learners = 1 if exp.method == "ppo" else 2
    return learners * cfg["total_timesteps"] * cfg["update_epochs"] / cfg["minibatch_size"]


# --------------------------------------------------------------------------------------------
# The command
# --------------------------------------------------------------------------------------------


def reproduce(
    what: Target = "all",
    preset: Preset = "fast",
    seeds: int = 8,
    out: Path = Path("results/fast"),
    smoke: bool = False,
    force: bool = False,
    workers: int = 2,
    cache: bool = True,
    progress: bool = False,
    argv: Sequence[str] = (),
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run (or reuse) the experiments of ``what``, then write the table and the figures.

    ``argv`` is the command line (``rrl ...``) recorded beside the results.
    """
    start = time.perf_counter()
    if what == "updates":
        experiments = update_experiments(preset, seed_values(seeds), smoke)
    else:
        experiments = table1_experiments(preset, seed_values(seeds), smoke)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = run_experiments(
        experiments, out, force=force, workers=workers,
        cache_dir=default_cache_dir() if cache else None, progress=progress, log=log,
    )  # fmt: skip
    meta = {
        "preset": preset,
        "seeds": list(seed_values(seeds)),
        "smoke": smoke,
        "command": " ".join(["rrl", *list(argv)[1:]]) if argv else "",
        "versions": versions(),
        **summary,
    }
    if what in ("all", "table1"):
        rows = table1_rows(experiments, out)
        meta["wall_seconds"] = round(time.perf_counter() - start, 3)
        write_table1(rows, out, meta)
        log(format_table(rows))
    if what == "updates":
        rows = table1_rows(experiments, out)
        atomic_write_text(out / "assembly_updates.md", markdown_table(rows))
        atomic_write_text(
            out / "assembly_updates.json", json.dumps({**meta, "rows": rows}, indent=1)
        )
        log(format_table(rows))
    if what in ("all", "figure3"):
        from reverse_rl.experiments.figures import assembly_curves, figure3

        paths = figure3(experiments, out)
        curve_paths, _ = assembly_curves(experiments, out)
        log("figures: " + ", ".join(str(p) for p in [*paths, *curve_paths]))
    meta["wall_seconds"] = round(time.perf_counter() - start, 3)
    log(f"done in {meta['wall_seconds']:.1f} s ({summary['programs']} program(s) trained, "
        f"{summary['reused']} experiment(s) reused); results in {out}")  # fmt: skip
    return meta
