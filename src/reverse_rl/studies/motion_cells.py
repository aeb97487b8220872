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

__all__ = [
    "PPO_BUDGETS",
    "PPO_SETTINGS",
    "SAC_BUDGETS",
    "SAC_SETTINGS",
    "SHAPING",
    "Method",
    "Size",
]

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


PPO_BUDGETS = {2: 500_000, 3: 1_500_000, 5: 4_000_000}
"""Environment steps by size of the on-policy learners and of Reverse RL: PPO, and Reverse
RL, which counts its disassembly learner's steps and its assembly learner's own (they
share the budget: :attr:`Method.finetune_share`, :data:`SAC_BUDGETS`)."""
SAC_BUDGETS = {2: 50_000, 3: 100_000, 5: 150_000}
"""Environment steps by size of SAC's own acting (direct SAC's whole budget; in Reverse RL
with the SAC update, its assembly learner's share of :data:`PPO_BUDGETS`). Smaller than
PPO's because each costs a gradient step: SB3's defaults (256 x 256 networks, one step per
env step) ran more than 10 minutes for 20k steps of 8 seeds on this 2-core CPU, and 64 x 64
networks 234 s for 4k (``docs/results/motion.md``)."""
SAC_SETTINGS: tuple[tuple[str, Any], ...] = (
    ("hidden", (64, 64)),
    ("num_envs", 8),
    ("learning_starts", 1000),
)
"""``--sac.*`` of every SAC learner of the study, direct or Reverse RL's: 64 x 64 networks
and 8 environments per gradient step (an update-to-data ratio of 1/8), the price of
:data:`SAC_BUDGETS` in minutes rather than hours."""
PPO_SETTINGS: tuple[tuple[str, Any], ...] = (("ent_coef", 0.01),)
"""``--ppo.*`` of every PPO learner of the study: the entropy bonus with which the 5-brick
preset was built (``docs/results/motion.md``)."""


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

    def split(self, bricks: int) -> tuple[int, int, int]:
        """``(reversed, finetune, sac)`` environment steps at ``bricks``: the disassembly
        learner's (Reverse RL) or the direct PPO learner's, the fine-tuning's, and SAC's
        own acting (direct SAC, or Reverse RL's SAC assembly learner)."""
        if self.algo == "sac":
            return 0, 0, SAC_BUDGETS[bricks]
        budget = PPO_BUDGETS[bricks]
        sac = SAC_BUDGETS[bricks] if self.off_policy else 0
        finetune = round(budget * self.finetune_share)
        return budget - finetune - sac, finetune, sac

    @property
    def off_policy(self) -> bool:
        """Whether Reverse RL's assembly learner is SAC."""
        return ("assembly_update", "sac") in self.rrl

    @property
    def sparse(self) -> bool:
        """Whether no learner of it saw a shaped reward."""
        return self.shaping == 0
