"""Run folders: create, resume and finish a training run, chunk by chunk.

A run is a resolved :class:`~reverse_rl.experiments.config.TrainConfig`.
:func:`train` checks everything first (the structure is loaded and validated
and the trainer built before JAX compiles anything), then trains every seed in
chunks of ``checkpoint_every`` updates through the training driver
(:mod:`reverse_rl.experiments.driver`) and keeps the run folder current after
every chunk::

    runs/ppo-assembly-5-paper/
      config.json                 resolved config, command line, versions, machine (written first)
      metrics.csv                 one row per update and seed
      evaluation.csv              final deterministic evaluation, per seed and direction
      checkpoints/latest.msgpack  everything needed to continue (+ latest.json)
      models/last/<direction>.msgpack   policy parameters of every seed (+ .json)
      models/best/<direction>.msgpack   the best evaluated parameters of every seed (+ .json)
      tensorboard/seed_<seed>/    optional event files

Ctrl-C (or SIGTERM) lets the current chunk finish and be checkpointed; the run
then continues with ``resume`` and ends exactly as an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from reverse_rl.evaluation import EpisodeStats
from reverse_rl.experiments import driver, run_folder
from reverse_rl.experiments import logging as run_logging
from reverse_rl.experiments.checkpoint import Checkpoint, save_models, write_json
from reverse_rl.experiments.codec import to_dict
from reverse_rl.experiments.config import TrainConfig
from reverse_rl.experiments.driver import policies_of
from reverse_rl.experiments.evaluate import evaluation_rows, write_evaluation_csv
from reverse_rl.experiments.factory import build_trainer
from reverse_rl.experiments.integrity import seal
from reverse_rl.experiments.provenance import invocation, machine, versions
from reverse_rl.experiments.resolve import resolve
from reverse_rl.experiments.run_folder import RUN_OUTPUTS
from reverse_rl.structures import Structure, validate

__all__ = [  # a run from Python: its config, its trainer, its checkpoint and policies
    "EXIT_INTERRUPTED",
    "EXIT_NONFINITE",
    "RUN_OUTPUTS",
    "TrainConfig",
    "build_trainer",
    "load_checkpoint",
    "load_structure",
    "machine",
    "policies_of",
    "resolve",
    "train",
    "versions",
]

EXIT_NONFINITE = 3
"""Exit code of a run stopped by a non-finite loss."""
EXIT_INTERRUPTED = 130
"""Exit code of a run stopped by SIGINT or SIGTERM (after a checkpoint)."""


def load_structure(cfg: TrainConfig) -> Structure:
    """The run's structure, validated under its rules (``cfg`` resolved)."""
    return cfg.world.load()


def _checkpoint(cfg: TrainConfig, path: Path | None = None) -> Checkpoint:
    if path is not None:
        return Checkpoint.of(path, cfg, load_structure(cfg))
    where, metrics = cfg.run_dir / "checkpoints" / "latest.msgpack", cfg.run_dir / "metrics.csv"
    return Checkpoint.of(where, cfg, load_structure(cfg), metrics)


def load_checkpoint(
    cfg: TrainConfig, trainer: Any, path: str | Path | None = None
) -> tuple[Any, driver.Best, int]:
    """The runner (batched over seeds), best policies and update count of a run's checkpoint
    (``checkpoints/latest.msgpack`` in its folder unless ``path`` is given)."""
    cfg = resolve(cfg)
    checkpoint = _checkpoint(cfg, Path(path) if path is not None else None)
    return checkpoint.load(trainer, driver.seed_keys(cfg.seed_values))


# --------------------------------------------------------------------------------------------
# The run folder
# --------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[threading.Event]:
    """An event set by the first SIGINT or SIGTERM; a second one stops at once.

    Outside the main thread (where handlers cannot be installed) the event
    simply never fires.
    """
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def handler(signum: int, frame: Any) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()
        print(
            f"rrl train: {signal.Signals(signum).name}: stopping after this chunk "
            "(again to stop now)",
            file=sys.stderr,
            flush=True,
        )

    for sig in previous:
        signal.signal(sig, handler)
    try:
        yield stop
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def _first_nonfinite(metrics: Mapping[str, np.ndarray], count: int) -> tuple[int, int, str] | None:
    """``(step, seed index, name)`` of the first non-finite loss in a chunk, else None.

    Losses are the ``losses/*`` metrics (prefixed ones too); explained variance
    is a diagnostic that is NaN by definition when the value targets are constant. A run
    in phases (``charts/finetuning``, see :mod:`reverse_rl.agents.rrl.finetune`) reports a loss
    that its phase does not compute as NaN in every seed; that is not a failure.
    """
    phased = "charts/finetuning" in metrics
    names = [n for n in sorted(metrics) if "/losses/" in n and not n.endswith("explained_variance")]
    for i in range(count):
        for name in names:
            column = metrics[name][:, i]
            bad = ~np.isfinite(column)
            if phased and np.isnan(column).all():
                continue
            if bad.any():
                return i, int(np.argmax(bad)), name
    return None


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------


def train(cfg: TrainConfig, command: Sequence[str] | None = None) -> int:
    """Run (or resume) the training of ``cfg`` into its run folder; returns the exit code.

    0 when done; :data:`EXIT_INTERRUPTED` after SIGINT or SIGTERM (the current
    chunk finished and checkpointed); :data:`EXIT_NONFINITE` when a loss turns
    non-finite (nothing of that chunk checkpointed). Bad input raises
    :class:`UsageError` before anything is written or compiled. ``command`` is
    the command line recorded in ``config.json`` (``sys.argv`` when None).
    """
    started = time.perf_counter()
    if (cfg.ppo is None and cfg.sac is None) or cfg.world.rules is None:
        raise ValueError("runs.train needs a resolved config (resolve.train_config)")
    structure = load_structure(cfg)
    for warning in validate(
        structure.parent, structure.position, rules=cfg.world.rules or "reference"
    ):
        print(f"rrl train: warning: {warning}", file=sys.stderr)
    run = cfg.run_dir
    if cfg.tensorboard:
        run_logging.tensorboard_writer_class()  # refuse now, not after compiling
    if cfg.wandb:
        run_logging.wandb_module()
    trainer = build_trainer(cfg)  # cheap (nothing compiles) and may refuse: before --force deletes
    try:
        with run_folder.opened(run, cfg.resume, cfg.force):
            return _train(cfg, trainer, structure, command, started)
    except KeyboardInterrupt:  # a second interrupt: at once, wherever it landed
        again = f"continue with: rrl train --resume --out {run}"
        if not (run / "checkpoints").is_dir():
            again = "no checkpoint was written yet"
        print(f"rrl train: stopped at once; {again}", file=sys.stderr)
        return EXIT_INTERRUPTED


def _train(
    cfg: TrainConfig, trainer: Any, structure: Structure, command: Sequence[str] | None,
    started: float,
) -> int:  # fmt: skip
    """:func:`train` in its run folder, the folder locked and ready."""
    run = cfg.run_dir
    seeds = cfg.seed_values
    checkpoint = _checkpoint(cfg)
    num_updates = int(trainer.config.num_updates)
    keys = driver.seed_keys(seeds)

    with _stop_on_signals() as stop:
        if cfg.resume:
            found = run_folder.resume_point(run, checkpoint)
            runner, best, done = checkpoint.load(trainer, keys, found)
        else:
            write_json(
                run / "config.json",
                seal(
                    {
                        "config": to_dict(cfg),
                        "config_hash": checkpoint.config_hash,
                        "structure": structure.to_dict(),
                        **invocation(command),
                        "versions": versions(),
                        "machine": machine(),
                    }
                ),
            )
            runner = trainer.init(keys)
            best, done = driver.initial_best(trainer, runner), 0
            checkpoint.save(runner, best, done, seeds)

        specs = trainer.policy_specs()
        model_meta = {
            "seeds": list(seeds),
            **to_dict(cfg.world),
            "structure": structure.to_dict(),
            "algo": cfg.algo,
            "preset": cfg.preset,
            "config_hash": checkpoint.config_hash,
        }
        every = cfg.checkpoint_every
        log = _run_log(cfg, run, seeds, num_updates, done)
        bar = _progress(cfg, num_updates)
        try:
            while done < num_updates:
                count = min(every, num_updates - done)
                new_runner, new_best, metrics = driver.run_chunk(
                    trainer, runner, best, done, count, every
                )
                bad = _first_nonfinite(metrics, count)
                if bad is not None:
                    step, s, name = bad
                    log.append_csv_only(done + 1, metrics, step + 1)
                    print(
                        f"rrl train: error: non-finite {name} at update {done + step + 1} of "
                        f"seed {seeds[s]}; stopped, the last good checkpoint (update {done}) "
                        f"is {checkpoint.path}",
                        file=sys.stderr,
                    )
                    return EXIT_NONFINITE
                log.append(done + 1, metrics, count)
                runner, best, done = new_runner, new_best, done + count
                save_models(run, trainer, runner, best, specs, model_meta, done)
                checkpoint.save(runner, best, done, seeds)
                bar.update(done, run_logging.latest_eval(metrics, count))
                if stop.is_set() and done < num_updates:
                    print(
                        f"rrl train: interrupted at update {done} of {num_updates}; continue "
                        f"with: rrl train --resume --out {run}",
                        file=sys.stderr,
                    )
                    return EXIT_INTERRUPTED
        finally:
            bar.close()
            log.close()

        finals = driver.final_evaluations(trainer, runner)
        best = driver.with_final(trainer, runner, best, finals, num_updates)
        save_models(run, trainer, runner, best, specs, model_meta, done)
        write_evaluation_csv(run / "evaluation.csv", evaluation_rows(seeds, finals))
    print(_summary(cfg, finals, done, time.perf_counter() - started))
    return 0


def _run_log(
    cfg: TrainConfig, run: Path, seeds: Sequence[int], total: int, done: int
) -> run_logging.RunLog:
    """``metrics.csv`` and the sinks the options ask for."""
    from reverse_rl.experiments.config import computed

    hparams = run_logging.hyperparameters(computed(cfg))
    sinks: list[run_logging.Sink] = []
    console = cfg.console if cfg.console is not None else not sys.stdout.isatty()
    if console and not cfg.quiet:
        sinks.append(run_logging.Console(total, len(seeds), sys.stdout, name=str(run)))
    if cfg.wandb:
        sinks.append(run_logging.WandB(run, seeds, hparams, cfg.wandb_project, cfg.wandb_mode))
    resumed_at = done if cfg.resume else None
    return run_logging.RunLog(run, seeds, cfg.tensorboard, resumed_at, sinks, hparams)


def _progress(cfg: TrainConfig, total: int) -> run_logging.Progress:
    steps = cfg.steps_per_update * cfg.seeds
    quiet = cfg.quiet or cfg.progress is False
    what = cfg.world.structures if cfg.world.structures is not None else cfg.world.structure
    return run_logging.Progress(f"{cfg.algo} {what}", total, steps, quiet=quiet)


def _summary(
    cfg: TrainConfig, finals: Mapping[str, EpisodeStats], updates: int, seconds: float
) -> str:
    parts = []
    for d, stats in finals.items():
        per_seed = np.asarray(stats.return_normalized).mean(axis=-1)
        solved = int((np.asarray(stats.success).mean(axis=-1) == 1.0).sum())
        parts.append(
            f"{d} return {per_seed.mean():.2f} ± {per_seed.std():.2f} "
            f"(solved {solved}/{len(per_seed)} seeds)"
        )
    return f"{cfg.run_dir}: {updates} updates x {cfg.seeds} seeds in {seconds:.1f} s; " + "; ".join(
        parts
    )
