"""``rrl reproduce`` (table1, figure3, updates): the paper's Table 1 and Figure 3 beside
the published numbers, and corrected Reverse RL with each assembly update and head.

Table 1's jobs: direct PPO on the 5- and 10-brick structures, and Reverse RL on both
with the corrected reversal (the preset's assembly learner, then the paper's Algorithm
1 with correct data: PPO update, three-branch head) and the published one (``reference``).
Every seed of every job, as ``rrl train`` would run it under the preset.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

from reverse_rl.experiments import presets
from reverse_rl.experiments.config import Preset
from reverse_rl.experiments.resolve import study_config
from reverse_rl.io import atomic_write_text
from reverse_rl.studies.job import Job, smoke

__all__ = ["BRICKS", "SEED_VALUES", "Table1", "seed_values"]

SEED_VALUES = tuple(range(100, 900, 100))
"""The reference's seeds: 100, 200, ..., 800."""
BRICKS = ("5", "10")
"""Table 1's structures."""
ALGORITHM1 = ("ppo", "factorized")
"""The paper's Algorithm 1 taken literally with correct data: the corrected reversal,
PPO's clipped update and the three-branch (factorized) assembly head."""


def seed_values(count: int) -> tuple[int, ...]:
    """The first ``count`` seeds of 100, 200, 300, ..."""
    return tuple(100 * (i + 1) for i in range(count))


@dataclasses.dataclass(frozen=True)
class Table1:
    """Table 1 and its figures (``what``: all, table1, figure3), or the assembly-update
    comparison (``updates``), under one preset."""

    preset: Preset = "fast"
    seeds: tuple[int, ...] = SEED_VALUES
    smoke: bool = False
    """Tiny budgets that only exercise the pipeline."""
    what: Literal["all", "table1", "figure3", "updates"] = "all"

    @property
    def name(self) -> str:
        return "updates" if self.what == "updates" else "table1"

    def job(self, algo: str, bricks: str, reversal: str = "", update: str = "",
            head: str = "") -> Job:  # fmt: skip
        """One job: ``ppo-5``, ``rrl-corrected-5``, ``rrl-reference-10`` or, with an
        assembly update or head other than the preset's, ``rrl-corrected-bc-5``."""
        values: dict[str, Any] = {}
        if reversal:
            values["rrl.reversal"] = reversal
        if update:
            values["rrl.assembly_update"] = update
        if head:
            values["rrl.assembly_head"] = head
        config = study_config(bricks, algo, self.preset, self.seeds,  # type: ignore[arg-type]
                              **values)  # fmt: skip
        if self.smoke:
            config = smoke(config)
        name = "-".join(p for p in (algo, reversal, update, head, bricks) if p)
        if algo == "ppo":
            kind = "ppo"
        elif not update and not head:
            kind = reversal
        else:
            kind = "algorithm1" if (update, head) == ALGORITHM1 else name
        labels = (("variant", kind), ("bricks", bricks), ("reversal", reversal),
                  ("update", update), ("head", head))  # fmt: skip
        pad = presets.preset(self.preset).pad(int(bricks))
        return Job(name, config, max_bricks=pad, labels=labels)

    def jobs(self, out: Path) -> list[Job]:
        if self.what == "updates":
            return self._update_jobs()
        out_ = [self.job("ppo", b) for b in BRICKS]
        out_ += [self.job("rrl", b, "corrected") for b in BRICKS]
        out_ += [self.job("rrl", b, "corrected", *ALGORITHM1) for b in BRICKS]
        out_ += [self.job("rrl", b, "reference") for b in BRICKS]
        return out_

    def _update_jobs(self) -> list[Job]:
        """Corrected RRL with each update, ``ppo`` (the paper's), ``awr`` and ``bc``, and
        each head, ``joint`` and ``factorized`` (the paper's), on 5 and 10 bricks. The
        preset's own update and head make Table 1's job, and the paper's make Algorithm
        1's: same names, so they are reused."""
        default = self.job("rrl", "5", "corrected").config.rrl
        assert default is not None
        jobs = []
        for h in ("joint", "factorized"):
            for u in ("ppo", "awr", "bc"):
                for b in BRICKS:
                    same = (u, h) == (default.assembly_update, default.assembly_head)
                    jobs.append(self.job("rrl", b, "corrected", "" if same else u,
                                         "" if h == default.assembly_head else h))  # fmt: skip
        return jobs

    def report(
        self, jobs: Sequence[Job], out: Path, meta: dict[str, Any], log: Callable[[str], None]
    ) -> None:
        from reverse_rl.studies.tables import (
            format_table,
            markdown_table,
            table1_rows,
            write_table1,
        )

        meta = {"preset": self.preset, "seeds": list(self.seeds), "smoke": self.smoke, **meta}
        if self.what in ("all", "table1"):
            rows = table1_rows(jobs, out)
            write_table1(rows, out, meta)
            log(format_table(rows))
        if self.what == "updates":
            rows = table1_rows(jobs, out)
            atomic_write_text(out / "assembly_updates.md", markdown_table(rows))
            atomic_write_text(out / "assembly_updates.json",
                              json.dumps({**meta, "rows": rows}, indent=1))  # fmt: skip
            log(format_table(rows))
        if self.what in ("all", "figure3"):
            from reverse_rl.studies.figures import assembly_curves, figure3

            paths = figure3(jobs, out)
            curve_paths, _ = assembly_curves(jobs, out)
            log("figures: " + ", ".join(str(p) for p in [*paths, *curve_paths]))
