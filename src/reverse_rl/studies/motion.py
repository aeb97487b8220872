"""``rrl reproduce motion``: learning the gripper world's motions, by every learner.

Structures of :data:`SIZES` (random ones of 2 and 3 bricks with fixed seeds, and preset
``5``) in the gripper world (``docs/gripper.md``), 8 seeds, every method of
:data:`METHODS` (direct PPO and SAC on assembly, with and without shaping; Reverse RL with
the AWR, BC and SAC updates, and AWR followed by fine-tuning on the assembly learner's own
rollouts in the same budget; a TR-DRL-style SAC with a learned filter and potential
shaping; the inverted plan), :data:`EVAL_EPISODES` final evaluation
episodes per seed. Each method at one size is a job of the study core
(:mod:`reverse_rl.studies.execute`), so a rerun reuses every finished one; the inverted
plan is derived in the program of Reverse RL (``awr``), from its trained disassembly
policies (:mod:`reverse_rl.studies.derived`, :mod:`reverse_rl.studies.motion_plan`).

The report (:mod:`reverse_rl.studies.motion_report`): ``motion.csv`` and ``motion.md``,
one row per method and size naming the learner and the reward each of its learners saw,
sparse-reward rows first; ``motion.png``, success against environment steps per size;
``motion.json``, what was run.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from reverse_rl.experiments.config import Preset, TrainConfig
from reverse_rl.experiments.resolve import study_config
from reverse_rl.io import atomic_write_text
from reverse_rl.studies.job import Job, smoke
from reverse_rl.studies.motion_cells import (
    PPO_BUDGETS,
    PPO_SETTINGS,
    SAC_BUDGETS,
    SAC_SETTINGS,
    SHAPING,
    Method,
    Size,
)
from reverse_rl.studies.motion_report import figure, job_name, rows_of, write_table

__all__ = [
    "EVAL_EPISODES",
    "METHODS",
    "PPO_BUDGETS",
    "SAC_BUDGETS",
    "SHAPING",
    "SIZES",
    "SMOKE_PAD",
    "Method",
    "Motion",
    "Size",
    "job_name",
    "methods",
]

EVAL_EPISODES = 20
"""Final evaluation episodes per seed: the tip starts at a drawn place."""

SIZES = (Size(2, seed=1), Size(3, seed=1), Size(5, seed=None))
"""The structures: random ones of 2 and 3 bricks (seed 1: its second brick stands on the
first, so the 3-brick structure is a stack of two layers, and the order of removals
matters) and the 5-brick preset."""

SMOKE_PAD = 5
"""With ``--smoke`` every size is padded to this many bricks, so that the sizes of one
method share one compiled program (their tiny budgets are equal)."""


SHAPED = f"shaped (reach {SHAPING:g}, carry {SHAPING:g})"
REVERSED = f"disassembly: {SHAPED}; assembly: sparse (reversed task reward)"
FINETUNED = (f"disassembly: {SHAPED}; assembly: sparse (reversed task reward, then its own "
             "rollouts' task reward)")  # fmt: skip
FINETUNE_SHARE = 0.25
"""``rrl-ft``: the share of the budget its assembly learner fine-tunes on its own rollouts."""

METHODS: tuple[Method, ...] = (
    Method("ppo", "direct PPO on assembly, the task's reward", "PPO", "sparse", "ppo"),
    Method("sac", "direct SAC on assembly, the task's reward", "SAC", "sparse", "sac",
           algo="sac"),
    Method("ppo-shaped", "direct PPO on assembly, shaped", "PPO", SHAPED, "ppo",
           shaping=SHAPING),
    Method("sac-shaped", "direct SAC on assembly, shaped", "SAC", SHAPED, "sac", algo="sac",
           shaping=SHAPING),
    Method("rrl", "Reverse RL: a shaped disassembly learner's rollouts, reversed, train "
           "assembly by AWR", "Reverse RL", REVERSED, "awr (reversed data)", algo="rrl",
           shaping=SHAPING, rrl=(("assembly_update", "awr"),)),
    Method("rrl-ft", "Reverse RL (AWR), then its assembly learner fine-tuned by PPO on its "
           "own rollouts with the task's reward, the reversed data kept as an auxiliary "
           "loss", "Reverse RL", FINETUNED, "awr (reversed data), then ppo + awr (own "
           "rollouts, reversed data)", algo="rrl", shaping=SHAPING,
           rrl=(("assembly_update", "awr"),), finetune_share=FINETUNE_SHARE),
    Method("bc", "Reverse RL whose assembly learner clones the reversed disassemblies",
           "Reverse RL", REVERSED, "bc (reversed data)", algo="rrl", shaping=SHAPING,
           rrl=(("assembly_update", "bc"),)),
    Method("rrl-sac", "Reverse RL whose assembly learner is SAC on the reversed "
           "disassemblies", "Reverse RL", REVERSED, "sac (reversed data)", algo="rrl",
           shaping=SHAPING, rrl=(("assembly_update", "sac"),)),
    Method("trdrl", "TR-DRL-style: SAC with the reversed disassemblies in its replay, kept "
           "by a learned forward model, and potential shaping from reversed successes",
           "Reverse RL (TR-DRL-style)", f"{REVERSED}; potential shaping from reversed "
           "successes", "sac (reversed data, learned filter, potential 1)", algo="rrl",
           shaping=SHAPING, rrl=(("assembly_update", "sac"), ("potential_shaping", SHAPING),
                                 ("prior_filter", "learned"))),
    Method("plan", "one successful greedy disassembly of rrl's policy, reversed and "
           "replayed open-loop from assembly resets", "inverted plan",
           f"disassembly: {SHAPED}; assembly: none (open-loop)", "open-loop inverted plan",
           algo="rrl", shaping=SHAPING, derived_from="rrl"),
)  # fmt: skip
"""Every method, one row each: its name, description, learner and reward labels, and
how its jobs' configs are built (algo, world shaping, ``--rrl.*`` options). Table order is
this order, sparse-reward rows first; :func:`methods` lists the ones this install has."""


def methods() -> tuple[Method, ...]:
    """The methods of :data:`METHODS` that the installed learners provide: ``rrl-sac``
    and ``trdrl`` only where SAC is one of Reverse RL's assembly updates."""
    from reverse_rl.agents.config import ASSEMBLY_UPDATES

    def available(m: Method) -> bool:
        return all(v in ASSEMBLY_UPDATES for k, v in m.rrl if k == "assembly_update")

    return tuple(sorted((m for m in METHODS if available(m)), key=lambda m: not m.sparse))


@dataclasses.dataclass(frozen=True)
class Motion:
    """Every method of :func:`methods` on every structure of :data:`SIZES`."""

    preset: Preset = "fast"
    seeds: tuple[int, ...] = tuple(range(100, 900, 100))
    smoke: bool = False
    """Tiny budgets that only exercise the pipeline (every size padded to
    :data:`SMOKE_PAD` bricks)."""
    sizes: tuple[Size, ...] = SIZES
    name: str = "motion"

    def config(self, method: Method, size: Size, out: Path) -> TrainConfig:
        """The resolved ``rrl train`` config of ``method`` on ``size``."""
        reversed_steps, finetune, sac = method.split(size.bricks)
        values: dict[str, Any] = {
            "world": "gripper",
            "reach_shaping": method.shaping,
            "carry_shaping": method.shaping,
            **{f"rrl.{k}": v for k, v in method.rrl},
        }
        if sac:
            values.update({f"sac.{k}": v for k, v in SAC_SETTINGS})
            values.update({"sac.total_timesteps": sac, "sac.buffer_size": sac,
                           "sac.eval_episodes": EVAL_EPISODES})  # fmt: skip
        if method.algo != "sac":
            values.update({f"ppo.{k}": v for k, v in PPO_SETTINGS})
            values.update({"ppo.total_timesteps": reversed_steps,
                           "ppo.eval_episodes": EVAL_EPISODES})  # fmt: skip
        if method.algo == "rrl":  # given: the preset fine-tunes the AWR update by default
            values["rrl.finetune"] = finetune
        config = study_config(size.structure(out), method.algo, self.preset, self.seeds,
                              **values)  # fmt: skip
        return smoke(config) if self.smoke else config

    def job(self, method: Method, size: Size, out: Path) -> Job:
        """One method's training on one structure; ``rrl``'s program also derives the
        inverted plan of every method that names it."""
        derived = tuple(m.name for m in methods() if m.derived_from == method.name)
        labels = (("method", method.name), ("bricks", str(size.bricks)),
                  ("structure", size.label))  # fmt: skip
        return Job(job_name(method.name, size), self.config(method, size, out),
                   max_bricks=SMOKE_PAD if self.smoke else None, derived=derived,
                   labels=labels)  # fmt: skip

    def jobs(self, out: Path) -> list[Job]:
        # Smaller structures first: a run cut short has finished whole sizes.
        return [self.job(m, s, out) for s in self.sizes for m in methods()
                if m.derived_from is None]  # fmt: skip

    def report(
        self, jobs: Sequence[Job], out: Path, meta: dict[str, Any], log: Callable[[str], None]
    ) -> None:
        rows = rows_of(methods(), self.sizes, jobs, out)
        csv_path, md_path = write_table(rows, out)
        fig_path = figure(rows, self.sizes, out)
        meta = {
            "preset": self.preset, "seeds": list(self.seeds), "smoke": self.smoke,
            "eval_episodes": EVAL_EPISODES,
            "sizes": [{"bricks": s.bricks, "structure": s.label, "seed": s.seed}
                      for s in self.sizes],
            "methods": {m.name: m.description for m in methods()},
            **meta,
        }  # fmt: skip
        atomic_write_text(out / "motion.json", json.dumps(meta, indent=1) + "\n")
        log(md_path.read_text())
        log(f"{csv_path}, {md_path}, {fig_path}")
