"""``metrics.csv``, the record of a run's updates: appended chunk by chunk, and cut back on
resume to exactly what the checkpoint it starts from recorded.

Each checkpoint's sidecar records the size and sha256 of ``metrics.csv`` as it was
when the checkpoint was written (:func:`~reverse_rl.experiments.checkpoint.metrics_record`).
Rows are only ever appended, so on resume the file's first bytes must be those
bytes: they are checked and kept, and whatever a stopped run appended after them is
dropped (:func:`restore`). A file that lost or changed any of them is refused in
one line, never cut silently.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from reverse_rl.errors import UsageError
from reverse_rl.experiments.integrity import DamagedFile, sha256
from reverse_rl.io import atomic_write_bytes, atomic_write_text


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

    def check_header(self) -> None:
        """:class:`UsageError` if the file there (a resumed run's) has other columns."""
        if not self.path.is_file() or not self.path.stat().st_size:
            return
        with self.path.open(newline="", encoding="utf-8", errors="replace") as f:
            first = next(csv.reader(f), [])
        if first != self.header:
            raise UsageError(f"{self.path} has other columns than this run's metrics")

    def append(
        self, seeds: Sequence[int], first: int, metrics: Mapping[str, np.ndarray], count: int
    ) -> None:
        """Add rows for updates ``first .. first + count - 1`` of every seed (metrics [S, L])."""
        if not self.path.is_file() or not self.path.stat().st_size:
            atomic_write_text(self.path, csv_text(self.header, []))
        names = self.header[2:]
        with self.path.open("a", newline="") as f:
            writer = csv.writer(f, lineterminator="\n")
            for i in range(count):
                for s, seed in enumerate(seeds):
                    writer.writerow([seed, first + i, *(_text(metrics[n][s, i]) for n in names)])
            f.flush()


def restore(path: Path, updates: int, record: Mapping[str, Any] | None) -> None:
    """Make ``path`` (``metrics.csv``) what it was when the checkpoint after ``updates``
    updates was written, before anything compiles.

    With the checkpoint's ``record`` (``{"bytes", "sha256"}``), the file's first
    ``bytes`` bytes are checked against it and kept, any rows after them dropped; a
    missing file or other bytes raise :class:`DamagedFile` naming it. Without one
    (checkpoints written before records), rows past ``updates`` are dropped, and a
    file that cannot be read as rows is refused.
    """
    if record is None:
        _drop_rows_past(path, updates)
        return
    size, digest = int(record["bytes"]), str(record["sha256"])
    restart = "restore it, or start the run again with --force"
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        if size == 0:
            return
        raise DamagedFile(
            f"{path} is missing; the checkpoint at update {updates} recorded {size} bytes "
            f"of it ({restart})"
        ) from None
    if len(data) < size or sha256(data[:size]) != digest:
        raise DamagedFile(
            f"{path} is damaged: its first {size} bytes are not those the checkpoint at "
            f"update {updates} recorded ({restart})"
        )
    if size == 0:
        path.unlink()
    elif len(data) > size:
        atomic_write_bytes(path, data[:size])


def _drop_rows_past(path: Path, updates: int) -> None:
    if not path.is_file():
        return
    try:
        rows = list(csv.reader(io.StringIO(path.read_bytes().decode("utf-8"))))
        kept = [r for r in rows[1:] if r and int(r[1]) <= updates]
    except (UnicodeDecodeError, ValueError, IndexError, csv.Error):
        raise DamagedFile(f"{path} is damaged: its rows cannot be read") from None
    if rows:
        atomic_write_text(path, csv_text(rows[0], kept))
