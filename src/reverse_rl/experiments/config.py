"""The config of every ``rrl`` command: frozen dataclasses, documented field by field.

Each class is the single source of truth of one command: tyro turns its fields,
their types and the docstring under each field into the command's options (see
:mod:`reverse_rl.cli`), and ``rrl train`` saves its resolved :class:`TrainConfig`
beside the run. A run's config nests its values: the :class:`~reverse_rl.world.World`
(whose options carry no prefix: ``--structure``, ``--slip``), the PPO config
(``--ppo.*``), Reverse RL's settings (``--rrl.*``) and the SAC config (``--sac.*``).
:func:`~reverse_rl.experiments.resolve.train_config` makes the one resolved value of a
run from the options given. Nothing here imports JAX,
so a command line is checked before anything compiles.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Any, Literal

from tyro.conf import OmitArgPrefixes, Positional, arg

from reverse_rl.agents.config import PPOConfig, RRLConfig, RRLSettings, SACConfig, assembly_sac
from reverse_rl.world import Mask, Rules, World, WorldKind

__all__ = [
    "ADDED_LATER",
    "RUN_CONTROL",
    "Algo",
    "Direction",
    "EvaluateConfig",
    "Mask",
    "PlayConfig",
    "Preset",
    "RenderConfig",
    "ReproduceConfig",
    "Rules",
    "StructureConfig",
    "SweepConfig",
    "Target",
    "TrainConfig",
    "WorldKind",
    "computed",
]

Algo = Literal["ppo", "rrl", "sac"]
Direction = Literal["assembly", "disassembly"]
Preset = Literal["paper", "fast"]
"""The names of :data:`reverse_rl.experiments.presets.PRESETS`."""
Target = Literal["all", "table1", "figure3", "updates", "irreversible", "scaling", "motion"]
"""The studies of ``rrl reproduce`` (:data:`reverse_rl.studies.STUDIES`)."""
# tests/test_config.py checks that these are exactly the names that the environment, the
# presets and the studies accept.

StructureSpec = Annotated[str, arg(metavar="STRUCTURE")]
OutputFile = Annotated[str | None, arg(aliases=("-o",), metavar="OUT")]


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Train PPO (on one direction) or Reverse RL on a structure, or SAC (on one direction,
    in the gripper world), every seed side by side, into a run folder: config.json,
    metrics.csv, checkpoints, models and evaluation.csv. Options not given take the
    preset's values (the --ppo.*, --rrl.* and --sac.* defaults shown are PPOConfig's,
    RRLSettings' and SACConfig's own; the preset decides the budget, heads, assembly update
    and the rest for the world). Shortcuts: --head and --total-timesteps for --ppo.head and
    --ppo.total-timesteps (with --algo sac, --total-timesteps is --sac.total-timesteps);
    --reversal, --assembly-update, --assembly-head, --side-channel, --finetune,
    --[no-]finetune-reversed, --[no-]repairs and --[no-]own-repairs for the --rrl.* options
    (--no-repairs in a world with slips: Reverse RL told nothing about the effects).
    Interrupt with Ctrl-C (a checkpoint is written; exit 130) and continue with --resume."""

    world: Annotated[World, OmitArgPrefixes] = dataclasses.field(default_factory=World)
    """The world the learners act in (structure, rules, effects, mask, time limit)."""
    direction: Direction = "assembly"
    """Task PPO or SAC learns (algo ppo or sac; Reverse RL always learns both)."""
    algo: Algo = "ppo"
    """ppo: PPO on the direction; rrl: Reverse RL (disassembly, reversed into assembly);
    sac: SAC on the direction (off-policy; the gripper world's continuous actions)."""
    preset: Preset = "paper"
    """Hyper-parameters and environment settings: paper (SB3 PPO defaults, no mask, the
    paper's budgets and protocol) or fast (16 envs, feasible mask, joint head, small
    budgets); see reverse_rl.experiments.presets."""
    seeds: int = 8
    """Number of seeds, trained side by side (vmapped)."""
    seed0: int = 100
    """Seed base: the seeds are seed0, 2 seed0, 3 seed0, ... (100, 200, ... like the reference)."""
    out: Annotated[str | None, arg(metavar="FOLDER")] = None
    """Run folder; runs/<algo>-<direction>-<structure>-<preset> when not given."""
    checkpoint_every: int = 10
    """Updates per chunk: metrics, models and a checkpoint are written after each chunk."""
    tensorboard: bool = False
    """Also write TensorBoard event files (needs tensorboardX or torch)."""
    force: bool = False
    """Replace the outputs of an existing run in the folder."""
    resume: bool = False
    """Continue the run in the folder from its latest checkpoint."""
    progress: bool | None = None
    """Show the progress line on stderr (steps/s, latest evaluation, ETA): rewritten in
    place on a terminal, a plain line every 10 s elsewhere; on unless --no-progress."""
    console: bool | None = None
    """Print a line per chunk with the main metrics (returns, losses, steps/s) on stdout;
    by default only when stdout is not a terminal (log files, CI)."""
    quiet: bool = False
    """Neither progress nor console lines (errors and the final summary still print)."""
    wandb: bool = False
    """Also log to Weights & Biases, one run per seed (needs reverse-rl[wandb])."""
    wandb_project: str = "reverse-rl"
    """W&B project of --wandb."""
    wandb_mode: Literal["offline", "online"] = "offline"
    """W&B mode of --wandb: offline writes <run>/wandb without a network (upload later with
    wandb sync); online sends as it goes."""
    ppo: PPOConfig | None = None
    """PPO hyper-parameters of every learner; the preset's, with every --ppo.* option given
    laid over them."""
    rrl: RRLSettings | None = None
    """Reverse RL's settings (algo rrl only); the preset's for the reversal, with every
    --rrl.* option given laid over them."""
    sac: SACConfig | None = None
    """SAC hyper-parameters (algo sac, which has no PPO config, or Reverse RL's assembly
    learner with --rrl.assembly-update sac); the preset's, with every --sac.* option
    given laid over them."""

    @property
    def seed_values(self) -> tuple[int, ...]:
        """The seeds: ``seed0 * (1, 2, ..., seeds)``."""
        return tuple(self.seed0 * (i + 1) for i in range(self.seeds))

    @property
    def steps_per_update(self) -> int:
        """Environment steps of one seed in one update: a PPO rollout of every environment,
        or a SAC evaluation period (resolved)."""
        if self.sac is not None and self.ppo is None:
            return self.sac.steps_per_update
        assert self.ppo is not None  # resolved
        if self.sac is not None:  # Reverse RL's SAC assembly learner acts beside PPO
            own = assembly_sac(self.sac, self.ppo.num_updates)
            return self.ppo.batch_size + own.steps_per_update
        return self.ppo.batch_size

    @property
    def num_updates(self) -> int:
        """Updates of the run (resolved): PPO's where PPO acts (Reverse RL's SAC assembly
        learner runs one period in each; fine-tuning's rollouts follow the reversed
        ones), else SAC's evaluation periods."""
        if self.ppo is None:
            assert self.sac is not None  # resolved
            return self.sac.num_updates
        if self.algo == "rrl" and self.rrl is not None:
            return RRLConfig.of(self.rrl, self.ppo).num_updates
        return self.ppo.num_updates

    @property
    def trained_on(self) -> Direction:
        """The environment its learner acts in: Reverse RL's is disassembly."""
        return "disassembly" if self.algo == "rrl" else self.direction

    @property
    def evaluated_on(self) -> tuple[Direction, ...]:
        """The directions of its policies: both for Reverse RL."""
        return ("disassembly", "assembly") if self.algo == "rrl" else (self.direction,)

    @property
    def run_dir(self) -> Path:
        """The run folder (``out``, or the default name)."""
        import re

        if self.out is not None:
            return Path(self.out)
        name = re.sub(r"[^A-Za-z0-9._-]+", "_", self.world.name)
        task = self.algo if self.algo == "rrl" else f"{self.algo}-{self.direction}"
        return Path("runs") / f"{task}-{name}-{self.preset}"


RUN_CONTROL = ("out", "checkpoint_every", "tensorboard", "force", "resume", "progress", "console",
               "quiet", "wandb", "wandb_project", "wandb_mode")  # fmt: skip
"""Fields of :class:`TrainConfig` that change how a run is carried out, not what it computes."""

ADDED_LATER: dict[str, Any] = {
    "world.kind": "bricks",
    "world.reach_shaping": 0.0,
    "world.carry_shaping": 0.0,
    "sac": None,
    "sac.prior_fraction": 0.5,
    "rrl.own_repairs": False,
    # The TR-DRL-style options, off at their defaults.
    **{f"rrl.{name}": getattr(RRLSettings(), name) for name in (
        "potential_shaping", "potential_steps", "potential_buffer", "prior_filter",
        "filter_threshold", "model_steps")},
}  # fmt: skip
"""Fields, by path, that runs and studies saved before them lack, with the value that leaves
a run as it was. :func:`computed` leaves them out at that value, so a run saved before them
keeps its fingerprint (``rrl evaluate``, ``--resume`` and a study's reuse still know it)."""


def computed(cfg: TrainConfig) -> dict[str, Any]:
    """What a run of ``cfg`` computes, as JSON data (:func:`~reverse_rl.experiments.codec.to_dict`):
    every field but :data:`RUN_CONTROL`, and none of :data:`ADDED_LATER` at its old value."""
    from reverse_rl.experiments.codec import to_dict

    data = {k: v for k, v in to_dict(cfg).items() if k not in RUN_CONTROL}
    for path, old in ADDED_LATER.items():
        *groups, leaf = path.split(".")
        table: Any = data
        for group in groups:
            table = table.get(group) if isinstance(table, dict) else None
        if isinstance(table, dict) and leaf in table and table[leaf] == old:
            del table[leaf]
    return data


@dataclasses.dataclass(frozen=True)
class EvaluateConfig:
    """Evaluate the policies of every seed saved in a run folder, a model file
    (models/last|best/<direction>.msgpack) or a checkpoint (checkpoints/latest.msgpack)
    with the greedy policy (or its sampled actions: --sample), on the task they were
    trained on or on any direction and structure of at most as many bricks (of any size for
    a policy trained on a distribution: its entity network fits every size)."""

    checkpoint: Annotated[str, arg(metavar="PATH")]
    """Run folder (uses models/last), model .msgpack or checkpoints/latest.msgpack."""
    structure: Annotated[str | None, arg(metavar="STRUCTURE")] = None
    """Preset name (5, 10, 25) or .json/.toml file; the trained one when not given."""
    world: WorldKind | None = None
    """The world to evaluate in (bricks or gripper): the policy's own, which is the one
    where its actions mean anything; when not given, the trained one."""
    direction: Direction | None = None
    """Task to evaluate on; the trained one when not given."""
    rules: Rules | None = None
    """Rule set; the trained one when not given."""
    mask: Mask | None = None
    """Action mask; the trained one when not given."""
    slip: float | None = None
    """Chance (0..1) that a correct placement lands one position off; the trained one when
    not given."""
    drag: float | None = None
    """Chance (0..1) that pulling a brick others rest on takes them all off; the trained one
    when not given."""
    episodes: int = 10
    """Episodes per seed."""
    seed: int | None = None
    """Evaluate only the policy of this training seed."""
    out: Annotated[str | None, arg(metavar="CSV")] = None
    """Also write the table to this CSV file (a new one, unless --force)."""
    force: bool = False
    """Replace the --out file where it exists."""
    sample: bool = False
    """Act with actions drawn from the policy's distribution, as in training, instead of
    its mode (the greedy policy): a Gaussian policy can build from its samples where its
    mean stalls (docs/results/motion.md)."""


@dataclasses.dataclass(frozen=True)
class ReproduceConfig:
    """Train direct PPO and Reverse RL (corrected and as published) on the 5- and 10-brick
    structures, every seed, and write Table 1 (CSV, Markdown, JSON) and Figure 3 (PNG,
    PDF) beside the paper's numbers; or, with scaling, corrected Reverse RL on random
    structures of 5 to 100 bricks, a table and a figure against the size. Finished
    experiments on disk are reused; results made with other settings are never
    overwritten without --force."""

    what: Positional[Target] = "all"
    """all (Table 1 and figures), table1, figure3, updates (RRL with ppo, awr and bc),
    irreversible (10 bricks with slips and drag: every method, irreversible.csv and .png),
    scaling (RRL on random structures of 5 to 100 bricks: steps and time against size), or
    motion (the gripper world, 2, 3 and 5 bricks: PPO, SAC, RRL, BC and the inverted plan,
    motion.csv and .png)."""
    preset: Preset = "fast"
    """fast: our quick setup; paper: the paper's exact setup."""
    seeds: int | None = None
    """Seeds per experiment: 100, 200, ...; 8 (as the paper) when not given, 4 per
    structure for scaling."""
    out: Annotated[str | None, arg(metavar="DIR")] = None
    """Results folder; results/<preset> (results/smoke-<preset> with --smoke) when not given."""
    smoke: bool = False
    """Tiny budgets: exercises the pipeline, results are meaningless."""
    force: bool = False
    """Replace experiments on disk that were made with other settings."""
    workers: int = 2
    """Worker processes, one core each."""
    address: str | None = None
    """Run the programs as Ray tasks on the cluster there (as ray.init(address=...) takes
    it; local: a local Ray) instead of on the local worker processes."""
    cache: bool = True
    """Keep compiled programs on disk between runs."""
    progress: bool | None = None
    """Show a progress line per program on stderr (steps/s, latest evaluation, ETA):
    rewritten in place on a terminal, a plain line every 10 s elsewhere; on unless
    --no-progress."""
    quiet: bool = False
    """No progress lines (same as --no-progress)."""
    sizes: Annotated[tuple[int, ...], arg(metavar="BRICKS")] = ()
    """motion only: the structures to run, by bricks (2, 3, 5); every one when not given.
    The report covers the sizes run."""
    policy: Annotated[str | None, arg(metavar="RUN")] = None
    """scaling only: a goal-conditioned run folder (rrl train --algo rrl --structures ...)
    whose assembly policy is also evaluated zero-shot on the scaling structures."""

    @property
    def folder(self) -> Path:
        """The results folder (``out``, or the default name)."""
        if self.out is not None:
            return Path(self.out)
        return Path(f"results/smoke-{self.preset}" if self.smoke else f"results/{self.preset}")


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """Train a grid of runs (any rrl train options x structures x seeds) described by a
    TOML spec, one Ray task per cell, into OUT/cells/; merge their final evaluations into
    OUT/sweep.csv with a figure. A rerun skips finished cells and resumes interrupted
    ones; a failed cell is tried once more, then reported while the others go on. Needs
    Ray (pip install 'reverse-rl[sweep]'); see docs/sweeps.md."""

    spec: Positional[Annotated[str, arg(metavar="SPEC.toml")]]
    """The sweep's spec: fixed rrl train fields at the top, the swept ones under [grid]."""
    address: str | None = None
    """Ray cluster to join (as ray.init(address=...) takes it); a local Ray when not given."""
    out: Annotated[str | None, arg(metavar="DIR")] = None
    """Results folder; sweeps/<spec file name> when not given."""
    cpus: int | None = None
    """CPUs of the local Ray (one cell per CPU); every CPU of this machine when not given."""
    cache: bool = True
    """Keep compiled programs on disk, shared by the cells (and reruns) of one shape."""

    @property
    def folder(self) -> Path:
        """The results folder (``out``, or the default name)."""
        return Path(self.out) if self.out is not None else Path("sweeps") / Path(self.spec).stem


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """Draw a structure as 2x4 bricks. Without -o, print its text picture."""

    structure: Positional[StructureSpec]
    """Preset name (5, 10, 25) or a .json/.toml file."""
    output: OutputFile = None
    """Output file: .png, .pdf, .svg, .ldr or .txt; in the gripper world .png (the built
    structure with the gripper above it) or .xml (the scene as a MuJoCo MJCF model)."""
    world: WorldKind = "bricks"
    """Which world to draw the structure in: bricks (connections only) or gripper (the
    world with motion: a table, a tray and a gripper)."""
    rules: Rules | None = None
    """Rules to validate the structure under; reference when not given (the gripper
    world's are physical)."""
    width: int = 640
    """Image width in pixels."""
    names: bool = True
    """Label the bricks with their numbers."""


@dataclasses.dataclass(frozen=True)
class PlayConfig:
    """Play the optimal assembly or disassembly of a structure in the core environment,
    or with --checkpoint one greedy episode of a trained policy (brick or gripper world),
    and draw every step. Without -o, print the steps as text (brick world)."""

    structure: Positional[Annotated[str | None, arg(metavar="STRUCTURE")]] = None
    """Preset name (5, 10, 25) or a .json/.toml file; with --checkpoint, the trained one
    when not given."""
    output: OutputFile = None
    """Output file: .gif, .png (a strip of frames), .txt or .ldr; .gif or .png for a
    gripper policy."""
    checkpoint: Annotated[str | None, arg(metavar="PATH")] = None
    """Play the greedy policy saved here: a run folder (uses models/last), a model .msgpack
    or checkpoints/latest.msgpack."""
    world: WorldKind | None = None
    """The world to play in: bricks, or gripper (a trained policy only: it has no optimal
    sequence); with --checkpoint, the policy's own when not given."""
    seed: int | None = None
    """With --checkpoint: play the policy of this training seed; the first when not given."""
    direction: Direction | None = None
    """Which task to play; assembly, or with --checkpoint the trained one, when not given."""
    rules: Rules | None = None
    """Rules to validate and play under; reference, or with --checkpoint the trained ones,
    when not given."""
    width: int | None = None
    """Width of one frame in pixels; 480 for .gif, 320 for .png when not given (brick
    world; a gripper frame's width follows from its workspace)."""
    names: bool = True
    """Label the bricks with their numbers."""


@dataclasses.dataclass(frozen=True)
class StructureConfig:
    """Validate a structure and print a one-line summary; write it as JSON or TOML with
    --to. With --random N, generate a random structure of N bricks instead (printed as
    JSON without --to)."""

    structure: Positional[Annotated[str | None, arg(metavar="STRUCTURE")]] = None
    """Preset name (5, 10, 25) or a .json/.toml file."""
    to: Annotated[str | None, arg(metavar="OUT")] = None
    """Write the structure to this .json or .toml file."""
    random: int | None = None
    """Generate a random structure of this many bricks."""
    seed: int | None = None
    """Seed of --random; 0 when not given."""
    rules: Rules = "reference"
    """Rules to validate the structure under."""
