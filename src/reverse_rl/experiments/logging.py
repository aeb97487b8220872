"""A run's metrics log: ``metrics.csv`` always, TensorBoard event files on request.

:class:`RunLog` is the one interface the training loop writes through: after
each chunk it hands over the metrics of every seed (``[S, chunk]`` arrays by
name) and the log appends them to every output it keeps.
"""

from __future__ import annotations

import csv
import importlib.util
import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from reverse_rl.errors import UsageError
from reverse_rl.io import atomic_write_text


def csv_text(header: Sequence[Any], rows: Sequence[Sequence[Any]]) -> str:
    """A CSV file's text: ``header``, then ``rows``, ``\\n`` line ends."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return buf.getvalue()


def six_digits(x: Any) -> Any:
    """A float as text with 6 significant digits (the reproduction's files); else ``x``."""
    if isinstance(x, (float, np.floating)):
        return f"{float(x):.6g}"
    return x


def _text(value: Any) -> str:
    """A CSV cell: integers as integers, float32 by its shortest exact text."""
    value = np.asarray(value)
    if value.dtype.kind in "iub":
        return str(int(value))
    return str(np.float32(value)) if value.dtype == np.float32 else repr(float(value))


class MetricsCSV:
    """``metrics.csv``: ``seed, update, <metric names sorted>``, appended chunk by chunk."""

    def __init__(self, path: Path, names: Sequence[str]):
        self.path = path
        self.header = ["seed", "update", *sorted(names)]

    def truncate(self, updates: int) -> None:
        """Drop rows past ``updates`` (written after the checkpoint that a resume starts from)."""
        if not self.path.exists():
            return
        with self.path.open(newline="") as f:
            rows = list(csv.reader(f))
        if rows and rows[0] != self.header:
            raise UsageError(f"{self.path} has other columns than this run's metrics")
        kept = [r for r in rows[1:] if r and int(r[1]) <= updates]
        atomic_write_text(self.path, csv_text(self.header, kept))

    def append(
        self, seeds: Sequence[int], first: int, metrics: Mapping[str, np.ndarray], count: int
    ) -> None:
        """Add rows for updates ``first .. first + count - 1`` of every seed (metrics [S, L])."""
        if not self.path.exists():
            atomic_write_text(self.path, csv_text(self.header, []))
        names = self.header[2:]
        with self.path.open("a", newline="") as f:
            writer = csv.writer(f, lineterminator="\n")
            for i in range(count):
                for s, seed in enumerate(seeds):
                    writer.writerow([seed, first + i, *(_text(metrics[n][s, i]) for n in names)])
            f.flush()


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


class TensorBoard:
    """One event folder per seed, ``<folder>/seed_<seed>``; each metric is a scalar at
    ``charts/global_step`` (or the update number where there is none)."""

    def __init__(self, folder: Path, seeds: Sequence[int]):
        cls = tensorboard_writer_class()
        self.writers = [cls(str(folder / f"seed_{seed}")) for seed in seeds]

    def append(self, first: int, metrics: Mapping[str, np.ndarray], count: int) -> None:
        """Add the scalars of updates ``first .. first + count - 1`` (metrics [S, L])."""
        for s, writer in enumerate(self.writers):
            for i in range(count):
                step = (
                    int(metrics["charts/global_step"][s, i])
                    if "charts/global_step" in metrics
                    else first + i
                )
                for name, values in metrics.items():
                    writer.add_scalar(name, float(values[s, i]), step)
            writer.flush()

    def close(self) -> None:
        """Close every writer."""
        for writer in self.writers:
            writer.close()


class RunLog:
    """Everything a run logs per update: ``metrics.csv`` and, when ``tensorboard`` is on,
    event files under ``<run>/tensorboard``. Made before anything compiles, so a missing
    TensorBoard package is refused first; the CSV's columns are fixed by the first chunk."""

    def __init__(self, run: Path, seeds: Sequence[int], tensorboard: bool, resumed_at: int | None):
        self.path = run / "metrics.csv"
        self.seeds = list(seeds)
        self.resumed_at = resumed_at
        self.csv: MetricsCSV | None = None
        self.board = TensorBoard(run / "tensorboard", seeds) if tensorboard else None

    def _csv(self, metrics: Mapping[str, np.ndarray]) -> MetricsCSV:
        if self.csv is None:
            self.csv = MetricsCSV(self.path, list(metrics))
            if self.resumed_at is not None:
                self.csv.truncate(self.resumed_at)
        return self.csv

    def append(self, first: int, metrics: Mapping[str, np.ndarray], count: int) -> None:
        """Log updates ``first .. first + count - 1`` of every seed (metrics ``[S, >= count]``)."""
        self._csv(metrics).append(self.seeds, first, metrics, count)
        if self.board is not None:
            self.board.append(first, metrics, count)

    def append_csv_only(self, first: int, metrics: Mapping[str, np.ndarray], count: int) -> None:
        """Log updates to ``metrics.csv`` alone: the rows of a chunk that is not kept."""
        self._csv(metrics).append(self.seeds, first, metrics, count)

    def close(self) -> None:
        """Finish the outputs that need it."""
        if self.board is not None:
            self.board.close()
