"""A new study in one module: corrected Reverse RL's AWR temperature, swept on 5 bricks.

    python examples/new_study.py [OUT]    # results/awr_beta (tiny budgets: add --full)
"""

import dataclasses
import sys
from pathlib import Path

import numpy as np

from reverse_rl.experiments.resolve import study_config
from reverse_rl.io import atomic_write_text
from reverse_rl.studies.execute import Execution
from reverse_rl.studies.job import Job, smoke
from reverse_rl.studies.store import read_episodes
from reverse_rl.studies.study import run_study


@dataclasses.dataclass(frozen=True)
class AwrBeta:
    betas: tuple[float, ...] = (0.3, 1.0, 3.0)
    seeds: tuple[int, ...] = (100, 200)
    tiny: bool = True
    name: str = "awr_beta"

    def jobs(self, out: Path) -> list[Job]:
        configs = [study_config("5", "rrl", "fast", self.seeds, **{"rrl.awr_beta": b})
                   for b in self.betas]  # fmt: skip
        return [Job(f"beta-{b:g}", smoke(c) if self.tiny else c, max_bricks=10)
                for b, c in zip(self.betas, configs, strict=True)]  # fmt: skip

    def report(self, jobs, out, meta, log) -> None:
        lines = ["| learner (update + head) | awr_beta | assembly return |", "|---|---|---|"]
        for job in jobs:
            ret = read_episodes(out, job.name, "assembly")["return_normalized"]
            rrl = job.config.rrl
            lines.append(f"| RRL corrected: {rrl.assembly_update} + {rrl.assembly_head} head "
                         f"| {rrl.awr_beta:g} | {np.mean(ret):.2f} ± {np.std(ret):.2f} |")
        atomic_write_text(out / "awr_beta.md", "\n".join(lines) + "\n")
        log("\n".join(lines))


if __name__ == "__main__":
    folder = Path(next((a for a in sys.argv[1:] if not a.startswith("-")), "results/awr_beta"))
    run_study(AwrBeta(tiny="--full" not in sys.argv), folder, Execution(workers=2))
