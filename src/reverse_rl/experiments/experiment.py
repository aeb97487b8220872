"""What ``rrl reproduce`` runs: the experiments of Table 1 and of the assembly-update
comparison, each an ``rrl train`` config, and their grouping into shared programs."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import typing
from collections.abc import Sequence
from typing import Any

from reverse_rl.agents.config import PPOConfig
from reverse_rl.experiments import presets
from reverse_rl.experiments.config import (
    Algo,
    AssemblyHead,
    AssemblyUpdate,
    Direction,
    Preset,
    Reversal,
    TrainConfig,
    resolve,
)

SEED_VALUES = tuple(range(100, 900, 100))
"""The reference's seeds: 100, 200, ..., 800."""


def seed_values(count: int) -> tuple[int, ...]:
    """The first ``count`` seeds of 100, 200, 300, ..."""
    return tuple(100 * (i + 1) for i in range(count))


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One row group of Table 1: an algorithm on one structure, all seeds."""

    method: Algo
    """``ppo`` (direct assembly) or ``rrl``."""
    reversal: str
    """For ``rrl``: ``corrected`` or ``reference``; empty for ``ppo``."""
    bricks: str
    """Preset structure: ``5`` or ``10``."""
    preset: Preset
    """Training preset: ``paper`` or ``fast``."""
    seeds: tuple[int, ...]
    """Seed values."""
    smoke: bool = False
    """Tiny budgets that only exercise the pipeline."""
    update: str = ""
    """For ``rrl``: the assembly update (``ppo``, ``awr``, ``bc``); empty for the preset's."""
    head: str = ""
    """For ``rrl``: the assembly head (``joint``, ``factorized``, ...); empty for the preset's."""

    @property
    def name(self) -> str:
        """Folder name, e.g. ``ppo-5``, ``rrl-reference-10``, ``rrl-corrected-bc-5`` or
        ``rrl-corrected-ppo-factorized-5``."""
        parts = [self.method, self.reversal, self.update, self.head, self.bricks]
        return "-".join(p for p in parts if p)

    @property
    def trained_on(self) -> Direction:
        """The environment the agent acts in."""
        return "assembly" if self.method == "ppo" else "disassembly"

    @property
    def evaluated_on(self) -> tuple[str, ...]:
        """Directions of the final evaluation, as in Table 1."""
        return ("assembly",) if self.method == "ppo" else ("disassembly", "assembly")

    @property
    def max_bricks(self) -> int:
        """The size the structure is padded to (see :func:`presets.padded_bricks`)."""
        return presets.padded_bricks(self.preset, int(self.bricks))

    def ppo_config(self) -> PPOConfig:
        """The preset's PPO hyper-parameters, shrunk to tiny budgets for a smoke run."""
        ppo = presets.ppo_config(self.preset, int(self.bricks), self.method, self.trained_on)
        if not self.smoke:
            return ppo
        return dataclasses.replace(
            ppo,
            num_envs=min(ppo.num_envs, 2),
            num_steps=32,
            minibatch_size=32,
            update_epochs=1,
            total_timesteps=64 * min(ppo.num_envs, 2),
            eval_episodes=2,
        )

    @property
    def structure_spec(self) -> str:
        """What ``rrl train --structure`` is given: the preset's name here."""
        return self.bricks

    def train_config(self) -> TrainConfig:
        """The experiment as the (resolved) config of an ``rrl train`` run."""
        return resolve(
            TrainConfig(
                structure=self.structure_spec,
                direction=self.trained_on,
                algo=self.method,
                preset=self.preset,
                reversal=typing.cast(Reversal, self.reversal or "corrected"),
                assembly_update=typing.cast(AssemblyUpdate | None, self.update or None),
                assembly_head=typing.cast(AssemblyHead | None, self.head or None),
                seeds=len(self.seeds),
                seed0=self.seeds[0],
                ppo=self.ppo_config(),
            )
        )

    def settings(self) -> dict[str, Any]:
        """The resolved configuration: everything that changes the results."""
        ppo = self.ppo_config()
        out: dict[str, Any] = {
            "method": self.method,
            "structure": self.bricks,
            "max_bricks": self.max_bricks,
            **presets.env_settings(self.preset),
            "seeds": list(self.seeds),
        }
        if self.method == "ppo":
            out["ppo"] = dataclasses.asdict(ppo)
        else:
            rrl = presets.rrl_config(self.preset, self.reversal, ppo, self.update or None,
                                     self.head or None)  # fmt: skip
            out["rrl"] = dataclasses.asdict(rrl)
        return out

    def fingerprint(self) -> str:
        """Hash of :meth:`settings` and the package version."""
        from reverse_rl import __version__

        text = json.dumps({"settings": self.settings(), "version": __version__}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def table1_experiments(
    preset: Preset, seeds: Sequence[int] = SEED_VALUES, smoke: bool = False
) -> list[Experiment]:
    """Table 1's runs: direct PPO on 5 and 10 bricks, and RRL on both with the
    corrected reversal (the preset's assembly learner, then the paper's Algorithm 1 with
    correct data: PPO update, three-branch head) and the published (``reference``) one."""
    out = [Experiment("ppo", "", b, preset, tuple(seeds), smoke) for b in ("5", "10")]
    out += [Experiment("rrl", "corrected", b, preset, tuple(seeds), smoke) for b in ("5", "10")]
    out += [algorithm1(b, preset, seeds, smoke) for b in ("5", "10")]
    out += [Experiment("rrl", "reference", b, preset, tuple(seeds), smoke) for b in ("5", "10")]
    return out


def algorithm1(
    bricks: str, preset: Preset, seeds: Sequence[int] = SEED_VALUES, smoke: bool = False
) -> Experiment:
    """The paper's Algorithm 1 taken literally with correct data: the corrected reversal,
    PPO's clipped update and the three-branch (factorized) assembly head."""
    return Experiment("rrl", "corrected", bricks, preset, tuple(seeds), smoke, update="ppo",
                      head="factorized")  # fmt: skip


def update_experiments(
    preset: Preset, seeds: Sequence[int] = SEED_VALUES, smoke: bool = False
) -> list[Experiment]:
    """The assembly learner's comparison: corrected RRL with each update, ``ppo`` (the
    paper's), ``awr`` and ``bc``, and each head, ``joint`` and ``factorized`` (the
    paper's), on 5 and 10 bricks."""
    default = presets.rrl_config(preset, "corrected", presets.ppo_config(preset, 5, "rrl"))
    # The preset's own update and head make Table 1's experiment, and the paper's make
    # Algorithm 1's: same names, so they are reused.
    return [
        Experiment(
            "rrl",
            "corrected",
            b,
            preset,
            tuple(seeds),
            smoke,
            update="" if (u, h) == (default.assembly_update, default.assembly_head) else u,
            head="" if h == default.assembly_head else h,
        )
        for h in ("joint", "factorized")
        for u in ("ppo", "awr", "bc")
        for b in ("5", "10")
    ]


def program_key(exp: Experiment) -> str:
    """Experiments with equal keys compile to the same program (shapes and statics)."""
    s = exp.settings()
    s.pop("structure")
    return json.dumps(s, sort_keys=True)


def group_experiments(experiments: Sequence[Experiment]) -> list[list[Experiment]]:
    """Experiments grouped by :func:`program_key`, in first-seen order."""
    groups: dict[str, list[Experiment]] = {}
    for exp in experiments:
        groups.setdefault(program_key(exp), []).append(exp)
    return list(groups.values())
