"""The SAC learner's hyper-parameters (:class:`SACConfig`, re-exported by
:mod:`reverse_rl.agents.config` beside the other learners'), importable without JAX."""

from __future__ import annotations

import dataclasses
import math

__all__ = ["SACConfig", "assembly_sac", "parse_ent_coef"]


@dataclasses.dataclass(frozen=True)
class SACConfig:
    """Hyper-parameters of one SAC learner (:mod:`reverse_rl.agents.sac`). Defaults are
    Stable-Baselines3 SAC's, its ``MlpPolicy`` included (two hidden layers of 256, ReLU,
    twin critics); ``num_envs``, ``eval_freq`` and ``eval_episodes`` say how a run of it
    is carried out."""

    total_timesteps: int = 100_000
    """Environment steps to train for, all environments together; rounded up to whole
    updates (``num_envs * eval_freq`` steps each)."""
    num_envs: int = 1
    """Environments stepped in parallel; each step of all of them adds ``num_envs``
    transitions to the replay buffer."""
    learning_rate: float = 3e-4
    """Adam step size of the actor, the critics and the temperature (three optimizers)."""
    buffer_size: int = 1_000_000
    """Transitions the replay buffer holds (the oldest are overwritten once it is full);
    at least ``num_envs``. Its memory is taken at the start and it is part of every
    checkpoint: a buffer as large as the run's steps never overwrites anything."""
    learning_starts: int = 100
    """Environment steps (all environments together) of uniformly random actions before
    the first gradient step, as SB3: a step acts randomly while fewer than this many steps
    came before it, and training starts after the step that passes it."""
    batch_size: int = 256
    """Transitions per gradient step, drawn uniformly with replacement from the buffer."""
    tau: float = 0.005
    """Polyak coefficient of the target critics: ``target <- tau * critic + (1 - tau) *
    target`` every ``target_update_interval`` gradient steps."""
    gamma: float = 0.99
    """Discount factor."""
    train_freq: int = 1
    """Steps of every environment between trainings (SB3's ``train_freq`` in steps)."""
    gradient_steps: int = 1
    """Gradient steps per training; -1: as many as environment steps since the last one
    (``train_freq * num_envs``), as SB3's -1."""
    ent_coef: str = "auto"
    """The entropy temperature alpha: ``auto`` (learned, starting at 1.0, as SB3),
    ``auto_<x>`` (learned, starting at x: ``auto_0.1``) or a fixed number (``0.2``)."""
    target_entropy: float | None = None
    """The entropy a learned temperature steers the policy to; ``-dim(A)`` (SB3's
    ``auto``: -3 in the gripper world) when not given."""
    target_update_interval: int = 1
    """Gradient steps between updates of the target critics."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the actor and of each critic (ReLU between layers)."""
    eval_freq: int = 1000
    """Steps of every environment between greedy evaluations of the current policy (SB3
    ``EvalCallback``'s ``eval_freq``). Such a stretch is one update of the run: one row of
    metrics.csv per seed, a best policy considered, ``--checkpoint-every`` counts them."""
    eval_episodes: int = 10
    """Deterministic episodes of each evaluation, periodic and final."""
    prior_fraction: float = 0.5
    """Where the learner also has prior transitions (Reverse RL's reversed disassemblies,
    ``--rrl.assembly-update sac``): the fraction of every batch drawn from them, the rest
    from its own (RLPD's symmetric sampling is 0.5). Unused without them."""

    @property
    def steps_per_update(self) -> int:
        """Environment steps of one update: ``num_envs * eval_freq``."""
        return self.num_envs * self.eval_freq

    @property
    def num_updates(self) -> int:
        """Updates (evaluation periods) in the run."""
        return max(1, math.ceil(self.total_timesteps / self.steps_per_update))

    @property
    def steps_per_training(self) -> int:
        """Gradient steps of each training (``gradient_steps``, -1 spelt out)."""
        return self.gradient_steps if self.gradient_steps > 0 else self.train_freq * self.num_envs

    @property
    def learns_ent_coef(self) -> bool:
        """Whether the temperature is learned (``ent_coef`` ``auto`` or ``auto_<x>``)."""
        return parse_ent_coef(self.ent_coef)[0]

    @property
    def initial_ent_coef(self) -> float:
        """The temperature at the start (the fixed one where it is not learned)."""
        return parse_ent_coef(self.ent_coef)[1]

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field whose value cannot work."""
        positive = ("total_timesteps", "num_envs", "buffer_size", "batch_size", "train_freq",
                    "target_update_interval", "eval_freq", "eval_episodes")  # fmt: skip
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.buffer_size < self.num_envs:
            raise ValueError(f"buffer_size {self.buffer_size} must hold one step of every "
                             f"environment (num_envs = {self.num_envs})")  # fmt: skip
        if self.learning_starts < 0:
            raise ValueError(f"learning_starts must be 0 or more, got {self.learning_starts}")
        if self.gradient_steps < 1 and self.gradient_steps != -1:
            raise ValueError(f"gradient_steps must be at least 1, or -1 (as many as "
                             f"environment steps), got {self.gradient_steps}")  # fmt: skip
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be positive, got {self.learning_rate}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma}")
        parse_ent_coef(self.ent_coef)
        if self.target_entropy is not None and not math.isfinite(self.target_entropy):
            raise ValueError(f"target_entropy must be a finite number, got {self.target_entropy}")
        if not 0.0 <= self.prior_fraction <= 1.0:
            raise ValueError(f"prior_fraction must be in [0, 1], got {self.prior_fraction}")
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ValueError(f"hidden must be positive widths, got {self.hidden}")


def assembly_sac(sac: SACConfig, ppo_updates: int) -> SACConfig:
    """Reverse RL's assembly SAC config (``--rrl.assembly-update sac``) in a run of
    ``ppo_updates`` updates: its own acting, ``sac.total_timesteps``, spread evenly over
    them (``eval_freq``: steps of every assembly environment per update, rounded up)."""
    per_update = math.ceil(sac.total_timesteps / (ppo_updates * sac.num_envs))
    return dataclasses.replace(sac, eval_freq=max(1, per_update))


def parse_ent_coef(text: str) -> tuple[bool, float]:
    """``(learned, initial value)`` of an ``ent_coef`` (:attr:`SACConfig.ent_coef`):
    ``auto`` is ``(True, 1.0)``, ``auto_0.1`` ``(True, 0.1)``, ``0.2`` ``(False, 0.2)``;
    ``ValueError`` for anything else."""
    learned = text == "auto" or text.startswith("auto_")
    if text == "auto":
        return True, 1.0
    try:
        value = float(text.removeprefix("auto_"))
    except ValueError:
        raise ValueError(f"ent_coef must be auto, auto_<x> or a number, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise ValueError(f"ent_coef must be a positive number, got {text!r}")
    return learned, value
