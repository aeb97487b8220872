"""A job: one named training of a study, a fully resolved ``rrl train`` config.

A study is a list of jobs and a report made from their folders. The executor
(:mod:`reverse_rl.studies.execute`) runs jobs whose :func:`program_key` agree as one
compiled program; the store (:mod:`reverse_rl.studies.store`) keeps each one's folder
under its :func:`fingerprint`. Nothing here imports JAX.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Any

from reverse_rl.experiments.config import TrainConfig, computed

__all__ = ["SMOKE_PPO", "SMOKE_SAC", "Job", "fingerprint", "program_key", "settings", "smoke"]

TRACED_WORLD = ("structure", "max_steps", "slip", "drag", "reach_shaping", "carry_shaping")
"""World fields that are numbers of the environment's parameters, traced in the program:
jobs that differ only in these (and their seeds' structure files) share one program."""


@dataclasses.dataclass(frozen=True)
class Job:
    """One named training: a resolved config, the size its program is padded to, and what
    the program also computes from its trained policies."""

    name: str
    """Its folder under ``OUT/runs/`` and its name in tables and progress lines."""
    config: TrainConfig
    """The run, resolved (:func:`~reverse_rl.experiments.resolve.train_config`)."""
    max_bricks: int | None = None
    """The size its environment is padded to (its structure's when None), so that jobs on
    structures of several sizes can share one program."""
    derived: tuple[str, ...] = ()
    """Outputs its program computes from the trained policies, each written as a job
    folder of its own (:data:`reverse_rl.studies.derived.DERIVED`): ``plan``."""
    labels: tuple[tuple[str, str], ...] = ()
    """What its study calls it in tables and figures (``("variant", "corrected")``, ...);
    not part of what it computes."""

    def label(self, key: str, default: str = "") -> str:
        """One of its :attr:`labels`."""
        return dict(self.labels).get(key, default)

    @property
    def seeds(self) -> tuple[int, ...]:
        """Its seed values."""
        return self.config.seed_values

    @property
    def evaluated_on(self) -> tuple[str, ...]:
        """The directions its final evaluation covers."""
        return self.config.evaluated_on

    def derived_name(self, what: str) -> str:
        """The folder of one of its :attr:`derived` outputs: ``plan-...`` for ``rrl-...``."""
        head, _, rest = self.name.partition("-")
        return f"{what}-{rest}" if rest else f"{what}-{head}"


def settings(job: Job) -> dict[str, Any]:
    """Everything that changes a job's results: its config without run control, the
    structure's connections (an edited structure file counts), the padding and what it
    derives."""
    config = computed(job.config)
    goal = (
        job.config.world.load().to_dict()["goal"] if job.config.world.structures is None else None
    )
    return {"config": config, "goal": goal, "max_bricks": job.max_bricks,
            "derived": list(job.derived)}  # fmt: skip


def fingerprint(job: Job) -> str:
    """Hash of :func:`settings` and the package version: the store's mark of a job."""
    from reverse_rl import __version__

    text = json.dumps({"settings": settings(job), "version": __version__}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def program_key(job: Job) -> str:
    """Jobs with equal keys compile to the same program: everything but the traced
    numbers of their worlds (:data:`TRACED_WORLD`) and their structures' connections."""
    data = settings(job)
    data.pop("goal")
    world = data["config"]["world"]
    for name in TRACED_WORLD:
        world.pop(name, None)
    return json.dumps(data, sort_keys=True)


SMOKE_PPO: dict[str, Any] = {
    "num_steps": 32,
    "minibatch_size": 32,
    "update_epochs": 1,
    "eval_episodes": 2,
}
"""What a smoke run's PPO config is shrunk to (besides at most 2 environments and two
rollouts): it exercises the pipeline, its numbers mean nothing."""


SMOKE_SAC: dict[str, Any] = {
    "eval_freq": 32,
    "eval_episodes": 2,
    "learning_starts": 16,
    "batch_size": 32,
}
"""What a smoke run's SAC config is shrunk to (besides at most 2 environments, two
updates and a buffer that holds them)."""


def smoke(config: TrainConfig) -> TrainConfig:
    """``config`` with tiny budgets (:data:`SMOKE_PPO`, at most 2 environments, two
    rollouts; a fine-tuning phase of one rollout; a SAC learner, alone or Reverse RL's
    assembly learner, :data:`SMOKE_SAC` and two updates' steps); still valid, since every
    shrunk value divides the next."""
    sac = config.sac
    if sac is not None:
        sac = dataclasses.replace(sac, num_envs=min(sac.num_envs, 2), **SMOKE_SAC)
        steps = 2 * sac.steps_per_update
        sac = dataclasses.replace(sac, total_timesteps=steps, buffer_size=steps)
    if config.ppo is None:  # SAC alone
        return dataclasses.replace(config, sac=sac)
    envs = min(config.ppo.num_envs, 2)
    ppo = dataclasses.replace(config.ppo, num_envs=envs, total_timesteps=64 * envs, **SMOKE_PPO)
    rrl = config.rrl
    if rrl is not None and rrl.finetune:
        rrl = dataclasses.replace(rrl, finetune=64)
    return dataclasses.replace(config, ppo=ppo, rrl=rrl, sac=sac)
