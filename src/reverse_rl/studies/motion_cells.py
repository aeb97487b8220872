"""The cells of ``rrl reproduce motion``: a structure (:class:`Size`), a method
(:class:`Method`), their budgets and the shaping weight; what the study
(:mod:`reverse_rl.studies.motion`) lists and its report
(:mod:`reverse_rl.studies.motion_report`) reads."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from reverse_rl.experiments.config import Algo
from reverse_rl.studies.scaling import structure_file

__all__ = ["PPO_BUDGETS", "SAC_BUDGETS", "SHAPING", "Method", "Size"]

SHAPING = 1.0
"""The weight of both shaping terms (``reach_shaping`` and ``carry_shaping``) where a
method shapes its world."""


@dataclasses.dataclass(frozen=True)
class Size:
    """One structure of the study."""

    bricks: int
    """Its bricks, the base included."""
    seed: int | None
    """The seed of :func:`~reverse_rl.structures.random_structure` (physical rules); None:
    the preset structure named by :attr:`bricks`."""

    def structure(self, out: Path) -> str:
        """What ``--structure`` names: the preset, or the random structure's file under
        ``OUT/structures/`` (written there if it is not)."""
        if self.seed is None:
            return str(self.bricks)
        return str(structure_file(out, self.bricks, self.seed))

    @property
    def label(self) -> str:
        """How tables name it: ``random-3-1`` (seed 1) or the preset's name."""
        return str(self.bricks) if self.seed is None else f"random-{self.bricks}-{self.seed}"


PPO_BUDGETS = {2: 300_000, 3: 600_000, 5: 2_000_000}
"""Environment steps by size of the on-policy learners: PPO, and Reverse RL, which counts
its disassembly learner's steps and, where it fine-tunes, its assembly learner's own (they
share the budget: :attr:`Method.finetune_share`)."""
SAC_BUDGETS = {2: 100_000, 3: 200_000, 5: 300_000}
"""Environment steps by size of SAC (its replay buffer holds all of them)."""


@dataclasses.dataclass(frozen=True)
class Method:
    """One row of :data:`METHODS`: how its jobs are configured and how its rows read."""

    name: str
    """Its name in tables, figures and job folders."""
    description: str
    """What it is, in one line."""
    learner: str
    """The learner column: what acts in the assembly world."""
    reward: str
    """The reward column: what each of its learners was paid."""
    update: str
    """The update column: how the assembly policy is trained."""
    algo: Algo = "ppo"
    """``rrl train --algo``."""
    shaping: float = 0.0
    """``reach_shaping`` and ``carry_shaping`` of the world it trains in (for Reverse RL
    the disassembly learner's: its assembly learner is paid the reversed task reward)."""
    rrl: tuple[tuple[str, Any], ...] = ()
    """``--rrl.*`` options (field, value)."""
    derived_from: str | None = None
    """A derived method (the inverted plan): the method whose program computes it."""
    finetune_share: float = 0.0
    """Reverse RL: the share of its budget spent fine-tuning the assembly learner on its
    own rollouts in the assembly world (``--rrl.finetune``), the rest on the reversed
    updates; the budget is the same as the direct learners'."""

    def split(self, budget: int) -> tuple[int, int]:
        """``(reversed, finetune)`` environment steps of ``budget``."""
        finetune = round(budget * self.finetune_share)
        return budget - finetune, finetune

    @property
    def sparse(self) -> bool:
        """Whether no learner of it saw a shaped reward."""
        return self.shaping == 0

    @property
    def budgets(self) -> dict[int, int]:
        """Its environment steps by size."""
        return SAC_BUDGETS if self.algo == "sac" else PPO_BUDGETS
