"""The config of every ``rrl`` command: frozen dataclasses, documented field by field.

Each class is the single source of truth of one command: tyro turns its fields,
their types and the docstring under each field into the command's options (see
:mod:`reverse_rl.cli`), and ``rrl train`` saves its resolved :class:`TrainConfig`
beside the run. A field ``X | None = None`` means "decided elsewhere" (by the
preset, the saved run or the structure); :func:`resolve` fills those in. Nothing
here imports JAX, so a command line is checked before anything compiles.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

from tyro.conf import Positional, arg

from reverse_rl.agents.config import PPOConfig
from reverse_rl.errors import UsageError
from reverse_rl.experiments import presets
from reverse_rl.structures import PRESETS as STRUCTURE_PRESETS
from reverse_rl.structures import default_max_steps, load

Algo = Literal["ppo", "rrl"]
Direction = Literal["assembly", "disassembly"]
Preset = Literal["paper", "fast"]
Rules = Literal["reference", "physical"]
Mask = Literal["none", "brick", "feasible"]
Head = Literal["factorized", "joint", "autoregressive", "brick", "brick-conditioned"]
Reversal = Literal["corrected", "reference"]
AssemblyUpdate = Literal["ppo", "awr", "bc"]
AssemblyHead = Literal["joint", "autoregressive", "factorized", "brick-conditioned"]
SideChannel = Literal["every_step", "removals"]
RewardMode = Literal["per_step", "completion"]
Target = Literal["all", "table1", "figure3", "updates", "irreversible", "scaling"]
# The names above are the options' choices; tests/test_config.py checks that they are
# exactly the names that the environment, the learners and the presets accept.

StructureSpec = Annotated[str, arg(metavar="STRUCTURE")]
OutputFile = Annotated[str | None, arg(aliases=("-o",), metavar="OUT")]


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Train PPO (on one direction) or Reverse RL on a structure, every seed side by side,
    into a run folder: config.json, metrics.csv, checkpoints, models and evaluation.csv.
    Options not given take the preset's values (the --ppo.* defaults shown are PPOConfig's,
    the paper preset's); the reversal, heads and assembly update of Reverse RL follow the
    preset too. Interrupt with Ctrl-C (a checkpoint is written; exit 130) and continue
    with --resume."""

    structure: StructureSpec = "5"
    """Target structure: a preset name (5, 10, 25) or a .json/.toml file."""
    structures: Annotated[str | None, arg(metavar="DISTRIBUTION")] = None
    """Train on a structure distribution instead, one structure drawn at every reset:
    random:MIN-MAX (generated), a comma-separated list of presets and files, or a folder
    of .json/.toml files. The fast preset then uses the entity network (any size)."""
    direction: Direction = "assembly"
    """Task PPO learns (algo ppo; Reverse RL always learns both)."""
    algo: Algo = "ppo"
    """ppo: PPO on the direction; rrl: Reverse RL (disassembly, reversed into assembly)."""
    preset: Preset = "paper"
    """Hyper-parameters and environment settings: paper (the reference's) or fast."""
    rules: Rules | None = None
    """Rule set of the environment; the preset's when not given."""
    mask: Mask | None = None
    """Action mask of the environment; the preset's when not given."""
    head: Head | None = None
    """Action head of the policy (same as --ppo.head); the preset's when not given."""
    total_timesteps: int | None = None
    """Environment steps per seed (same as --ppo.total-timesteps); the preset's when not given."""
    reversal: Reversal = "corrected"
    """Reverse RL's reversal: corrected, or reference (the published one, an ablation)."""
    assembly_update: AssemblyUpdate | None = None
    """How Reverse RL trains assembly: ppo (the paper's), awr or bc; the preset's if not given."""
    assembly_head: AssemblyHead | None = None
    """Reverse RL's assembly head: joint, autoregressive, brick-conditioned (the chain with
    positions per brick, for large structures) or factorized (the paper's three branches);
    the preset's if not given."""
    side_channel: SideChannel = "every_step"
    """Reference reversal only: what the side channel sent, every_step (the published runs)
    or removals (the committed simulator source)."""
    reward_mode: RewardMode = "per_step"
    """per_step: 0.1 per successful step (the reference's); completion: all on the last step."""
    finetune: int = 0
    """Reverse RL only: after its updates, the assembly learner acts in the assembly world
    for this many env steps (whole rollouts) with PPO on its own rollouts; counted in the
    run's steps. 0: no fine-tuning."""
    finetune_reversed: bool = True
    """With --finetune: follow each fine-tuning update by one on the last reversed
    disassembly rollout (the reversed data as an auxiliary loss)."""
    repairs: bool | None = None
    """Reverse RL, corrected reversal: also learn every kept reversed placement slipped
    and its repair (b, b, 0), as the assembly world's slip would make them; on where
    --slip is above 0 unless --no-repairs."""
    slip: float = 0.0
    """Chance (0..1) that a placement which would be correct lands one position off; with
    it, assembly can also take a brick off again with the action (b, b, 0). 0: no slips."""
    drag: float = 0.0
    """Chance (0..1) that pulling out a brick that others rest on takes it off with all of
    them (disassembly); 0: such a brick cannot be pulled."""
    seeds: int = 8
    """Number of seeds, trained side by side (vmapped)."""
    seed0: int = 100
    """Seed base: the seeds are seed0, 2 seed0, 3 seed0, ... (100, 200, ... like the reference)."""
    max_steps: int | None = None
    """Decisions per episode before truncation; 50 up to 5 bricks, else 1000, if not given."""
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
    """PPO hyper-parameters; the preset's, with every --ppo.* option given laid over them."""

    @property
    def seed_values(self) -> tuple[int, ...]:
        """The seeds: ``seed0 * (1, 2, ..., seeds)``."""
        return tuple(self.seed0 * (i + 1) for i in range(self.seeds))

    @property
    def run_dir(self) -> Path:
        """The run folder (``out``, or the default name)."""
        if self.out is not None:
            return Path(self.out)
        name = (
            Path(self.structure).stem if self.structure not in STRUCTURE_PRESETS else self.structure
        )
        if self.structures is not None:
            name = re.sub(r"[^A-Za-z0-9._-]+", "_", Path(self.structures.rstrip("/")).name)
        task = self.algo if self.algo == "rrl" else f"{self.algo}-{self.direction}"
        return Path("runs") / f"{task}-{name}-{self.preset}"


RUN_CONTROL = ("out", "checkpoint_every", "tensorboard", "force", "resume", "progress", "console",
               "quiet", "wandb", "wandb_project", "wandb_mode")  # fmt: skip
"""Fields of :class:`TrainConfig` that change how a run is carried out, not what it computes."""


@dataclasses.dataclass(frozen=True)
class EvaluateConfig:
    """Evaluate the policies of every seed saved in a run folder, a model file
    (models/last|best/<direction>.msgpack) or a checkpoint (checkpoints/latest.msgpack)
    with the greedy policy, on the task they were trained on or on any direction and
    structure of at most as many bricks (of any size for a policy trained on a
    distribution: its entity network fits every size)."""

    checkpoint: Annotated[str, arg(metavar="PATH")]
    """Run folder (uses models/last), model .msgpack or checkpoints/latest.msgpack."""
    structure: Annotated[str | None, arg(metavar="STRUCTURE")] = None
    """Preset name (5, 10, 25) or .json/.toml file; the trained one when not given."""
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
    """Also write the table to this CSV file."""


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
    or scaling (RRL on random structures of 5 to 100 bricks: steps and time against size)."""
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
    cache: bool = True
    """Keep compiled programs on disk between runs."""
    progress: bool | None = None
    """Show a progress line per program on stderr (steps/s, latest evaluation, ETA):
    rewritten in place on a terminal, a plain line every 10 s elsewhere; on unless
    --no-progress."""
    quiet: bool = False
    """No progress lines (same as --no-progress)."""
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
    """Output file: .png, .pdf, .svg, .ldr or .txt."""
    rules: Rules = "reference"
    """Rules to validate the structure under."""
    width: int = 640
    """Image width in pixels."""
    names: bool = True
    """Label the bricks with their numbers."""


@dataclasses.dataclass(frozen=True)
class PlayConfig:
    """Play the optimal assembly or disassembly of a structure in the core environment
    and draw every step. Without -o, print the steps as text."""

    structure: Positional[StructureSpec]
    """Preset name (5, 10, 25) or a .json/.toml file."""
    output: OutputFile = None
    """Output file: .gif, .png (a strip of frames), .txt or .ldr."""
    direction: Direction = "assembly"
    """Which task to play."""
    rules: Rules = "reference"
    """Rules to validate and play under."""
    width: int | None = None
    """Width of one frame in pixels; 480 for .gif, 320 for .png when not given."""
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


# --------------------------------------------------------------------------------------------
# Resolution: presets, shortcuts and checks
# --------------------------------------------------------------------------------------------


def option_name(dotted: str) -> str:
    """The option of a field path: ``ppo.learning_rate`` -> ``--ppo.learning-rate``."""
    return "--" + dotted.replace("_", "-")


def _choices(annotation: Any) -> tuple[Any, ...]:
    return typing.get_args(annotation)


def _check_choice(name: str, value: Any, allowed: tuple[Any, ...]) -> None:
    if value is not None and value not in allowed:
        raise UsageError(
            f"{option_name(name)}: invalid choice {value!r} "
            f"(choose from {', '.join(map(str, allowed))})"
        )


def _ppo_option(message: str) -> str:
    """``--ppo.<field>: message`` for a PPOConfig.validate message naming its field."""
    names = [f.name for f in dataclasses.fields(PPOConfig)]
    # The subject of the message first: "minibatch_size ... must divide num_envs * ...".
    named = [n for n in names if message.startswith(n)] or [
        n for n in names if f" {n} " in f" {message} "
    ]
    if named:
        return f"{option_name('ppo.' + named[0])}: {message}"
    return f"ppo options: {message}"


def _check_fields(cfg: TrainConfig) -> None:
    """The checks of :func:`resolve` that need nothing loaded: choices, counts, flags."""
    for name, annotation in (
        ("direction", Direction), ("algo", Algo), ("preset", Preset), ("rules", Rules),
        ("mask", Mask), ("head", Head), ("reversal", Reversal),
        ("assembly_update", AssemblyUpdate), ("assembly_head", AssemblyHead),
        ("side_channel", SideChannel), ("reward_mode", RewardMode),
    ):  # fmt: skip
        _check_choice(name, getattr(cfg, name), _choices(annotation))
    for name in ("seeds", "seed0", "checkpoint_every", "max_steps", "total_timesteps"):
        value = getattr(cfg, name)
        if value is not None and value < 1:
            raise UsageError(f"{option_name(name)}: must be at least 1, got {value}")
    if cfg.force and cfg.resume:
        raise UsageError("--force and --resume exclude each other")
    if cfg.finetune < 0:
        raise UsageError(f"--finetune: must be 0 (none) or positive, got {cfg.finetune}")
    if cfg.finetune and cfg.algo != "rrl":
        raise UsageError("--finetune: fine-tunes Reverse RL's assembly learner; needs --algo rrl")
    if cfg.finetune and cfg.reversal != "corrected":
        raise UsageError("--finetune: needs the corrected reversal (--reversal corrected)")
    if cfg.finetune and cfg.structures is not None:
        raise UsageError("--finetune: fine-tunes in one structure's world; not with --structures")
    if cfg.repairs and cfg.algo != "rrl":
        raise UsageError("--repairs: adds repairs to Reverse RL's reversal; needs --algo rrl")
    if cfg.repairs and cfg.reversal != "corrected":
        raise UsageError("--repairs: needs the corrected reversal (--reversal corrected)")
    check_chances(cfg)


def check_chances(cfg: Any) -> None:
    """``--slip`` and ``--drag`` of a config, where given, are chances: in [0, 1]."""
    for name in ("slip", "drag"):
        value = getattr(cfg, name)
        if value is not None and not 0.0 <= value <= 1.0:  # also refuses nan
            raise UsageError(f"{option_name(name)}: must be a chance between 0 and 1, got {value}")


def _shortcuts(cfg: TrainConfig) -> dict[str, Any]:
    """The PPOConfig fields that ``head`` and ``total_timesteps`` set, where given."""
    given = {"head": cfg.head, "total_timesteps": cfg.total_timesteps}
    return {k: v for k, v in given.items() if v is not None}


def _preset_ppo(cfg: TrainConfig) -> PPOConfig:
    """The preset's PPOConfig for the structure (or distribution), algo and direction of
    ``cfg``."""
    if cfg.structures is not None:
        try:
            return presets.distribution_ppo_config(cfg.preset, cfg.algo)
        except ValueError as exc:
            raise UsageError(f"--structures: {exc}") from None
    structure = load(cfg.structure, rules=cfg.rules or presets.env_settings(cfg.preset)["rules"])
    ppo = presets.ppo_config(cfg.preset, structure.n_bricks, cfg.algo, cfg.direction,
                             slips=cfg.slip > 0)  # fmt: skip
    if cfg.slip or cfg.drag:
        # A random world: one greedy episode no longer says all about a policy.
        episodes = max(ppo.eval_episodes, presets.RANDOM_WORLD_EVAL_EPISODES)
        ppo = dataclasses.replace(ppo, eval_episodes=episodes)
    return ppo


def resolve(cfg: TrainConfig, ppo_overrides: Mapping[str, Any] | None = None) -> TrainConfig:
    """``cfg`` with every field decided, checked: the run it describes.

    The PPO config is ``cfg.ppo`` or, when None, the preset's for this
    structure, algo and direction, with ``head`` and ``total_timesteps`` (the
    shortcuts) applied; then ``ppo_overrides`` (PPOConfig fields by name, as
    :func:`to_dict` writes them). A shortcut given beside ``cfg.ppo`` must agree
    with it. Rules, mask and episode limit default to the preset's and the
    reference's. Raises :class:`UsageError` (or ``StructureError``) in one line
    naming the option. Resolving a resolved config changes nothing.
    """
    _check_fields(cfg)
    env_defaults = presets.env_settings(cfg.preset)
    rules = cfg.rules if cfg.rules is not None else env_defaults["rules"]
    mask = cfg.mask if cfg.mask is not None else env_defaults["mask"]
    structure = load(cfg.structure, rules=rules)
    if cfg.ppo is None:
        ppo = dataclasses.replace(_preset_ppo(cfg), **_shortcuts(cfg))
    else:
        ppo = cfg.ppo
        for name, value in _shortcuts(cfg).items():
            if getattr(ppo, name) != value:
                raise UsageError(
                    f"{option_name(name)} {value} and {option_name('ppo.' + name)} "
                    f"{getattr(ppo, name)} disagree; give one of them"
                )
    ppo = from_dict(PPOConfig, dict(ppo_overrides or {}), base=ppo, prefix="ppo.")
    try:
        ppo.validate()
    except ValueError as exc:
        raise UsageError(_ppo_option(str(exc))) from None
    steps: int | None = cfg.max_steps
    if steps is None:
        steps = default_max_steps(structure.n_bricks)
    if cfg.structures is not None:
        _check_distribution(cfg, ppo, rules)
        steps = cfg.max_steps  # None: each structure of the distribution keeps its own limit
    repairs = cfg.repairs
    if repairs is None:
        repairs = cfg.algo == "rrl" and cfg.reversal == "corrected" and cfg.slip > 0
    return dataclasses.replace(
        cfg,
        repairs=repairs,
        rules=typing.cast(Rules, rules),  # a preset's, or checked above
        mask=typing.cast(Mask, mask),
        head=typing.cast(Head, ppo.head),  # PPOConfig.validate checked it
        total_timesteps=ppo.total_timesteps,
        max_steps=steps,
        out=str(cfg.run_dir),
        ppo=ppo,
    )


def _check_distribution(cfg: TrainConfig, ppo: PPOConfig, rules: str) -> None:
    """The checks of a run on a structure distribution: its structures load and validate,
    and its learners can read any of them (an entity network, the corrected reversal)."""
    from reverse_rl.distributions import parse

    parse(cfg.structures or "", rules=rules)
    if ppo.network == "mlp":
        raise UsageError(
            "--structures: the mlp network is built for one size; use --ppo.network entity"
        )
    if cfg.algo == "rrl" and cfg.reversal != "corrected":
        raise UsageError("--structures: needs the corrected reversal (--reversal corrected)")


def command_line_base(given: TrainConfig) -> TrainConfig:
    """What ``rrl train``'s command line is laid over, from the options ``given`` (over
    the defaults): the run being resumed (with ``--resume``, when it saved a config),
    else the preset's config for the structure, algo and direction; either with the
    shortcuts ``--head`` and ``--total-timesteps`` applied to its ``ppo``. Options not
    given keep the base's values; ``--ppo.*`` options given override its ``ppo``."""
    _check_fields(given)
    base, ppo = given, None
    if given.resume:
        saved = saved_config(given.run_dir)
        if saved is not None:
            # A resumed run keeps its own config; options given again must agree with it
            # (the checkpoint's config hash decides), run-control options may change.
            base = dataclasses.replace(saved, force=False, resume=False, progress=None)
            ppo = saved.ppo
    ppo = dataclasses.replace(ppo or _preset_ppo(base), **_shortcuts(given))
    return dataclasses.replace(base, ppo=ppo, head=None, total_timesteps=None)


def saved_config(run_dir: str | Path) -> TrainConfig | None:
    """The config saved in a run folder's ``config.json``; None if there is none."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        return from_dict(TrainConfig, data["config"])
    except (OSError, ValueError, KeyError, TypeError, UsageError) as exc:
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UsageError(f"cannot read {path}: {text}") from None


# --------------------------------------------------------------------------------------------
# JSON
# --------------------------------------------------------------------------------------------


def to_dict(config: Any) -> dict[str, Any]:
    """A config as plain JSON data: nested configs as dicts, tuples as lists."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            value = to_dict(value)
        elif isinstance(value, tuple):
            value = list(value)
        elif isinstance(value, float) and not math.isfinite(value):
            value = str(value)  # JSON has no inf or nan; from_dict reads them back
        out[f.name] = value
    return out


def from_dict(cls: type, data: Mapping[str, Any], base: Any = None, prefix: str = "") -> Any:
    """A ``cls`` from :func:`to_dict`-shaped data, every value type-checked.

    Keys missing from ``data`` keep ``base``'s values (or the defaults when
    ``base`` is None). A wrong key or value raises :class:`UsageError` naming
    the option.
    """
    if not isinstance(data, Mapping):
        where = option_name(prefix.rstrip(".")) if prefix else "config"
        raise UsageError(f"{where}: expected a table of options, got {data!r}")
    hints = typing.get_type_hints(cls)
    unknown = sorted(set(data) - {f.name for f in dataclasses.fields(cls)})
    if unknown:
        raise UsageError(f"unknown option {option_name(prefix + unknown[0])}")
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name in data:
            values[f.name] = _value(hints[f.name], data[f.name], prefix + f.name, base)
        elif base is not None:
            values[f.name] = getattr(base, f.name)
        elif f.default is not dataclasses.MISSING:
            values[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            values[f.name] = f.default_factory()
        else:
            raise UsageError(f"{option_name(prefix + f.name)}: a value is required")
    return cls(**values)


_EXPECTED = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def _value(annotation: Any, value: Any, dotted: str, base: Any) -> Any:
    """``value`` as the type ``annotation``, or :class:`UsageError` naming the option."""
    where = option_name(dotted)
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (annotation,) = [a for a in args if a is not type(None)]
        args = typing.get_args(annotation)
    if value is None:
        raise UsageError(f"{where}: a value is required, got null")
    if dataclasses.is_dataclass(annotation):
        inner = getattr(base, dotted.rsplit(".", 1)[-1]) if base is not None else None
        return from_dict(annotation, value, inner, dotted + ".")  # type: ignore[arg-type]
    if typing.get_origin(annotation) is Literal:
        if value not in args:
            raise UsageError(
                f"{where}: invalid choice {value!r} (choose from {', '.join(map(str, args))})"
            )
        return value
    if typing.get_origin(annotation) is tuple:
        ok = isinstance(value, list | tuple) and all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        )
        fixed = args[-1] is not Ellipsis
        if not ok or (len(value) != len(args) if fixed else len(value) < 1):
            raise UsageError(f"{where}: expected a list of integers, got {value!r}")
        return tuple(value)
    if annotation is float and value in ("inf", "-inf", "nan"):
        return float(value)
    if annotation is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if not isinstance(value, annotation) or (annotation is int and isinstance(value, bool)):
        raise UsageError(f"{where}: expected {_EXPECTED[annotation]}, got {value!r}")
    return value
