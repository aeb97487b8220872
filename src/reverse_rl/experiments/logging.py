"""A run's metrics log: ``metrics.csv`` always; a console line per chunk, TensorBoard
(with the run's hyper-parameters) and Weights & Biases on request; and the progress
line a person watches.

:class:`RunLog` is the one interface the training loop writes through: after
each chunk it hands over the metrics of every seed (``[S, chunk]`` arrays by
name) and the log appends them to every sink it keeps. A sink is anything with
``append(first, metrics, count)`` and ``close()`` (:class:`Sink`).
"""

from __future__ import annotations

import importlib.util
import math
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol, TextIO

import numpy as np

from reverse_rl.errors import UsageError
from reverse_rl.experiments.metrics_csv import MetricsCSV
from reverse_rl.experiments.metrics_csv import csv_text as csv_text  # where callers find it
from reverse_rl.experiments.metrics_csv import six_digits as six_digits


def tensorboard_writer_class() -> Any:
    """``SummaryWriter`` from tensorboardX or torch; :class:`UsageError` if neither exists."""
    try:
        from tensorboardX import SummaryWriter

        return SummaryWriter
    except ImportError:
        pass
    # torch's writer needs the tensorboard package: look for it before paying for torch.
    if importlib.util.find_spec("tensorboard") is not None:
        try:
            from torch.utils.tensorboard import SummaryWriter

            return SummaryWriter
        except ImportError:
            pass
    raise UsageError(
        "--tensorboard: TensorBoard output is unavailable: install tensorboardX "
        "(pip install 'reverse-rl[tensorboard]')"
    )


class Sink(Protocol):
    """Where a run's metrics go, chunk by chunk."""

    def append(self, first: int, metrics: Mapping[str, np.ndarray], count: int) -> None:
        """Take updates ``first .. first + count - 1`` of every seed (metrics ``[S, >= count]``)."""
        ...

    def close(self) -> None:
        """Finish (flush files, end remote runs)."""
        ...


def hyperparameters(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """A config as flat ``{dotted name: value}`` of numbers, booleans and text (what
    TensorBoard's hparams and W&B's config take); lists and ``None`` become text."""
    out: dict[str, Any] = {}
    for key, value in config.items():
        if isinstance(value, Mapping):
            out.update(hyperparameters(value, f"{prefix}{key}."))
        elif isinstance(value, bool | int | float | str):
            out[prefix + key] = value
        else:
            out[prefix + key] = str(value)
    return out


def _step_of(metrics: Mapping[str, np.ndarray], s: int, i: int, first: int) -> int:
    if "charts/global_step" in metrics:
        return int(metrics["charts/global_step"][s, i])
    return first + i


HPARAM_METRICS = ("assembly/eval/return_normalized", "disassembly/eval/return_normalized")
"""The scalars that TensorBoard's HPARAMS view shows beside the hyper-parameters."""


class TensorBoard:
    """One event folder per seed, ``<folder>/seed_<seed>``; each metric is a scalar at
    ``charts/global_step`` (or the update number where there is none). With ``hparams``
    (a flat config, :func:`hyperparameters`), closing adds the run's hyper-parameters
    and seed to every seed's folder with the last logged evaluation returns, for
    TensorBoard's HPARAMS view."""

    def __init__(
        self, folder: Path, seeds: Sequence[int], hparams: Mapping[str, Any] | None = None
    ):
        cls = tensorboard_writer_class()
        self.seeds = list(seeds)
        self.writers = [cls(str(folder / f"seed_{seed}")) for seed in seeds]
        self.hparams = dict(hparams) if hparams is not None else None
        self.last: dict[str, np.ndarray] = {}
        self.last_step: list[int] = [0] * len(self.seeds)

    def append(self, first: int, metrics: Mapping[str, np.ndarray], count: int) -> None:
        """Add the scalars of updates ``first .. first + count - 1`` (metrics [S, L])."""
        for s, writer in enumerate(self.writers):
            for i in range(count):
                step = _step_of(metrics, s, i, first)
                for name, values in metrics.items():
                    writer.add_scalar(name, float(values[s, i]), step)
            self.last_step[s] = _step_of(metrics, s, count - 1, first)
            writer.flush()
        self.last = {n: metrics[n][:, count - 1] for n in HPARAM_METRICS if n in metrics}

    def close(self) -> None:
        """Write the hyper-parameters (where given), then close every writer."""
        for s, writer in enumerate(self.writers):
            if self.hparams is not None and self.last:
                scores = {n: float(v[s]) for n, v in self.last.items()}
                self._write_hparams(writer, {**self.hparams, "seed": self.seeds[s]}, scores)
            writer.close()

    @staticmethod
    def _write_hparams(
        writer: Any, hparams: Mapping[str, Any], scores: Mapping[str, float]
    ) -> None:
        # Into the seed's own event file: ``add_hparams`` would open a second writer, whose
        # file (named by the second and the host) can replace the first. The summaries
        # name the evaluation scalars the run logged under the same tags.
        get_file_writer = getattr(writer, "_get_file_writer", None)
        if get_file_writer is None:  # a writer without event files of its own
            return
        if type(writer).__module__.startswith("tensorboardX"):
            from tensorboardX.summary import hparams as summaries
        else:
            from torch.utils.tensorboard.summary import hparams as summaries
        file_writer = get_file_writer()
        for summary in summaries(dict(hparams), dict(scores)):
            file_writer.add_summary(summary)


def wandb_module() -> Any:
    """The ``wandb`` package; :class:`UsageError` if it is not installed."""
    try:
        import wandb
    except ImportError:
        raise UsageError(
            "--wandb: Weights & Biases is not installed: pip install 'reverse-rl[wandb]'"
        ) from None
    return wandb


class WandB:
    """One Weights & Biases run per seed, grouped under the run folder's name, with the
    config (flat, plus the seed) and every metric at ``charts/global_step``. Files go
    to ``<folder>/wandb``; ``mode="offline"`` needs no network or account (upload
    later with ``wandb sync``)."""

    def __init__(
        self, folder: Path, seeds: Sequence[int], hparams: Mapping[str, Any],
        project: str, mode: str,
    ):  # fmt: skip
        wandb = wandb_module()
        (folder / "wandb").mkdir(parents=True, exist_ok=True)
        self.runs = [
            wandb.init(
                project=project,
                group=folder.name,
                name=f"{folder.name}-seed{seed}",
                dir=str(folder),
                mode=mode,
                config={**hparams, "seed": seed},
                reinit="create_new",
            )
            for seed in seeds
        ]

    def append(self, first: int, metrics: Mapping[str, np.ndarray], count: int) -> None:
        """Log updates ``first .. first + count - 1`` of every seed (metrics [S, L])."""
        for s, run in enumerate(self.runs):
            for i in range(count):
                row = {name: float(values[s, i]) for name, values in metrics.items()}
                run.log(row, step=_step_of(metrics, s, i, first))

    def close(self) -> None:
        """Finish every run (writes its files)."""
        for run in self.runs:
            run.finish()


def _mean(values: np.ndarray) -> float:
    finite = np.asarray(values, dtype=np.float64)
    finite = finite[np.isfinite(finite)]
    return float(finite.mean()) if finite.size else math.nan


def _number(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    if abs(x) >= 1e6:
        return f"{x / 1e6:.2f}M"
    if abs(x) >= 1e3:
        return f"{x / 1e3:.1f}k"
    return f"{x:.3g}"


SUMMARY = (
    ("eval/return_normalized", "eval"),
    ("rollout/ep_return_mean", "return"),
    ("losses/policy_loss", "pi_loss"),
    ("losses/value_loss", "v_loss"),
)
"""The metrics of a console line, by their names after a direction's prefix."""


def summary_parts(metrics: Mapping[str, np.ndarray], count: int) -> list[str]:
    """The main metrics of a chunk as ``name value`` words, means over seeds: the last
    update's evaluation and rollout returns, and the chunk's mean losses, by direction."""
    parts = []
    prefixes = sorted({n[: n.index("eval/")] for n in metrics if "eval/" in n})
    for p in prefixes:
        short = p.rstrip("/")[:3] + " " if p else ""
        for name, label in SUMMARY:
            if p + name not in metrics:
                continue
            values = metrics[p + name][:, :count]
            value = _mean(values[:, -1]) if "loss" not in name else _mean(values)
            parts.append(f"{short}{label} {_number(value)}")
    return parts


class Console:
    """A line per chunk on ``stream``: updates done, environment steps, the main metrics
    (:func:`summary_parts`) and environment steps per second over the chunk."""

    def __init__(self, total: int, seeds: int, stream: TextIO | None = None, name: str = ""):
        self.total, self.seeds, self.name = total, seeds, name
        self.stream = stream if stream is not None else sys.stdout
        self.clock = time.perf_counter()
        self.steps: float | None = None

    def append(self, first: int, metrics: Mapping[str, np.ndarray], count: int) -> None:
        """Print the line of updates ``first .. first + count - 1``."""
        now = time.perf_counter()
        steps = _mean(metrics["charts/global_step"][:, count - 1]) if (
            "charts/global_step" in metrics) else math.nan  # fmt: skip
        rate = math.nan
        if self.steps is not None and math.isfinite(steps):
            rate = (steps - self.steps) * self.seeds / max(now - self.clock, 1e-9)
        self.steps, self.clock = steps, now
        head = f"{self.name}: " if self.name else ""
        words = [f"update {first + count - 1}/{self.total}", f"steps {_number(steps)}",
                 *summary_parts(metrics, count), f"{_number(rate)} steps/s"]  # fmt: skip
        print(head + "  ".join(words), file=self.stream, flush=True)

    def close(self) -> None:
        """Nothing to finish."""


class Progress:
    """One line per program that a person can watch: updates done, environment steps per
    second (all seeds), the latest evaluation return and the time left.

    On a terminal the line is rewritten in place; elsewhere (log files, CI) a plain
    line is printed at most every ``every`` seconds, and once at the end. ``quiet``
    prints nothing."""

    def __init__(
        self, name: str, total: int, steps_per_update: int, stream: TextIO | None = None,
        quiet: bool = False, every: float = 10.0, live: bool | None = None,
    ):  # fmt: skip
        self.name, self.total, self.steps_per_update = name, total, steps_per_update
        self.stream = stream if stream is not None else sys.stderr
        self.quiet, self.every = quiet, every
        self.live = self.stream.isatty() if live is None else live
        self.start = time.perf_counter()
        self.first_done: int | None = None
        self.last_print = -math.inf
        self.done, self.ret = 0, math.nan
        self.printed: int | None = None
        self.width = 0

    def update(self, done: int, eval_return: float = math.nan) -> None:
        """``done`` updates finished; ``eval_return``: the latest evaluation (normalized)."""
        now = time.perf_counter()
        if self.first_done is None:  # rates from the first report on (compilation apart)
            self.first_done, self.start = done, now
        self.done = done
        if math.isfinite(eval_return):
            self.ret = eval_return
        if self.quiet or (not self.live and now - self.last_print < self.every):
            return
        self.last_print, self.printed = now, done
        self._write(self.line(now))

    def line(self, now: float | None = None) -> str:
        """The progress line as it stands."""
        now = time.perf_counter() if now is None else now
        seconds = now - self.start
        updates = self.done - (self.first_done or 0)
        rate = updates / seconds if seconds > 0 and updates > 0 else math.nan
        eta = (self.total - self.done) / rate if math.isfinite(rate) and rate > 0 else math.nan
        eta_text = f"{eta:.0f} s" if math.isfinite(eta) else "-"
        return (f"{self.name}: {self.done}/{self.total} updates  "
                f"{_number(rate * self.steps_per_update)} env steps/s  "
                f"eval {_number(self.ret)}  ETA {eta_text}")  # fmt: skip

    def _write(self, text: str) -> None:
        if self.live:
            pad = " " * max(0, self.width - len(text))
            self.width = len(text)
            self.stream.write("\r" + text + pad)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        """The last line, kept on screen."""
        if self.quiet:
            return
        if not self.live and self.printed != self.done:  # the last state, unless shown
            self._write(self.line())
        elif self.live:
            self.stream.write("\n")
            self.stream.flush()


class ProgressBoard:
    """The :class:`Progress` lines of several programs running at once: on a terminal
    one line per program, rewritten in place (the block is redrawn at most every
    ``redraw`` seconds); elsewhere the running programs' plain lines every ``every``
    seconds and each program's last line when it ends. ``quiet`` prints nothing."""

    def __init__(
        self, stream: TextIO | None = None, quiet: bool = False, every: float = 10.0,
        redraw: float = 0.25, live: bool | None = None,
    ):  # fmt: skip
        self.stream = stream if stream is not None else sys.stderr
        self.quiet, self.every, self.redraw = quiet, every, redraw
        self.live = self.stream.isatty() if live is None else live
        self.lines: dict[str, Progress] = {}
        self.ended: set[str] = set()
        self.drawn = 0
        self.last = -math.inf

    def add(self, name: str, total: int, steps_per_update: int) -> None:
        """A program's line, before it starts."""
        self.lines[name] = Progress(name, total, steps_per_update, self.stream, quiet=True)

    def update(self, name: str, done: int, eval_return: float = math.nan) -> None:
        """Program ``name`` has ``done`` updates; its latest evaluation."""
        self.lines[name].update(done, eval_return)
        now = time.perf_counter()
        if not self.quiet and now - self.last >= (self.redraw if self.live else self.every):
            self.last = now
            self._show([n for n in self.lines if n not in self.ended and self.lines[n].done])

    def end(self, name: str) -> None:
        """Program ``name`` finished: its last line is shown."""
        self.ended.add(name)
        if not self.quiet:
            self._show([name] if not self.live else list(self.lines))

    def _show(self, names: Sequence[str]) -> None:
        if self.live:  # redraw the whole block: up over the old lines, then each line
            self.stream.write(f"\x1b[{self.drawn}F" if self.drawn else "")
            shown = [n for n in self.lines if self.lines[n].done or n in self.ended]
            for n in shown:
                self.stream.write(self.lines[n].line() + "\x1b[K\n")
            self.drawn = len(shown)
        else:
            for n in names:
                self.stream.write(self.lines[n].line() + "\n")
        self.stream.flush()


def latest_eval(metrics: Mapping[str, np.ndarray], count: int) -> float:
    """The last update's evaluation return (normalized), mean over seeds; assembly's
    where there are two directions."""
    for name in ("assembly/eval/return_normalized", "disassembly/eval/return_normalized"):
        if name in metrics:
            return _mean(metrics[name][:, count - 1])
    return math.nan


class RunLog:
    """Everything a run logs per update: ``metrics.csv`` and any further sinks
    (:class:`Console`, :class:`TensorBoard`, :class:`WandB`). Made before anything
    compiles, so a missing package is refused first; the CSV's columns are fixed by
    the first chunk."""

    def __init__(
        self, run: Path, seeds: Sequence[int], tensorboard: bool, resumed_at: int | None,
        sinks: Sequence[Sink] = (), hparams: Mapping[str, Any] | None = None,
    ):  # fmt: skip
        self.path = run / "metrics.csv"
        self.seeds = list(seeds)
        self.resumed_at = resumed_at
        self.csv: MetricsCSV | None = None
        self.sinks = list(sinks)
        if tensorboard:
            self.sinks.append(TensorBoard(run / "tensorboard", seeds, hparams))

    def _csv(self, metrics: Mapping[str, np.ndarray]) -> MetricsCSV:
        if self.csv is None:
            self.csv = MetricsCSV(self.path, list(metrics))
            if self.resumed_at is not None:  # cut back before anything compiled
                self.csv.check_header()
        return self.csv

    def append(self, first: int, metrics: Mapping[str, np.ndarray], count: int) -> None:
        """Log updates ``first .. first + count - 1`` of every seed (metrics ``[S, >= count]``)."""
        self._csv(metrics).append(self.seeds, first, metrics, count)
        for sink in self.sinks:
            sink.append(first, metrics, count)

    def append_csv_only(self, first: int, metrics: Mapping[str, np.ndarray], count: int) -> None:
        """Log updates to ``metrics.csv`` alone: the rows of a chunk that is not kept."""
        self._csv(metrics).append(self.seeds, first, metrics, count)

    def close(self) -> None:
        """Finish the sinks that need it."""
        for sink in self.sinks:
            sink.close()
