"""A run's configuration, made once: the options given, laid over the preset's values for
their world (or over the saved run's, with ``--resume``), checked, as one frozen
:class:`~reverse_rl.experiments.config.TrainConfig`.

Every face that starts a run gives its options the same way, by field path:
``rrl train``'s command line (:func:`given_paths` says which options it named), a
sweep's spec and the studies. :func:`train_config` is the one place where presets,
shortcuts and checks meet; the factory and the run folder take its value as it is.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from reverse_rl.agents.config import (
    CONTINUOUS_HEADS,
    REVERSALS,
    PPOConfig,
    RRLConfig,
    RRLSettings,
    SACConfig,
)
from reverse_rl.errors import UsageError
from reverse_rl.experiments import presets
from reverse_rl.experiments.codec import WORLD, from_dict, option_name, to_dict
from reverse_rl.experiments.config import Algo, Direction, Preset, TrainConfig
from reverse_rl.world import World, field_of_option

__all__ = [
    "ALIASES",
    "expand_aliases",
    "field_path",
    "given_paths",
    "leaf_paths",
    "resolve",
    "saved_config",
    "train_config",
    "value_at",
]

ALIASES = {
    "head": "ppo.head",
    "total_timesteps": "ppo.total_timesteps",
    "reversal": "rrl.reversal",
    "assembly_update": "rrl.assembly_update",
    "assembly_head": "rrl.assembly_head",
    "side_channel": "rrl.side_channel",
    "finetune": "rrl.finetune",
    "finetune_reversed": "rrl.finetune_reversed",
    "repairs": "rrl.repairs",
    "own_repairs": "rrl.own_repairs",
}
"""Short names of nested fields, for the command line and sweep specs: ``--head`` is
``--ppo.head``, ``--reversal`` is ``--rrl.reversal``."""

WORLD_FIELDS = tuple(f.name for f in dataclasses.fields(World))
"""The world's fields, which options and specs name without ``world.``."""


def field_path(name: str) -> str:
    """The field path of an option's name (``_`` for ``-``): aliases expanded and the
    world's fields prefixed: ``slip`` -> ``world.slip``, ``head`` -> ``ppo.head``."""
    name = field_of_option(ALIASES.get(name, name))
    return WORLD + name if name in WORLD_FIELDS else name


def expand_aliases(argv: Sequence[str]) -> list[str]:
    """A command line with the :data:`ALIASES` spelt out (``--no-repairs`` ->
    ``--rrl.no-repairs``), for tyro, which knows the nested names only."""
    out = []
    for token in argv:
        name, eq, value = token.partition("=")
        if name.startswith("--"):
            negated = name.startswith("--no-")
            bare = name[5:] if negated else name[2:]
            target = ALIASES.get(bare.replace("-", "_"))
            if target is not None:
                group, _, leaf = target.partition(".")
                name = f"--{group}.{'no-' if negated else ''}{leaf.replace('_', '-')}"
        out.append(name + eq + value)
    return out


def given_paths(argv: Sequence[str]) -> list[str]:
    """The field paths that a command line (aliases expanded) gives values to, in order."""
    known = leaf_paths(TrainConfig)
    out = []
    for token in argv:
        if not token.startswith("--"):
            continue
        name = token[2:].partition("=")[0]
        group, dot, leaf = name.rpartition(".")
        leaf = leaf.removeprefix("no-")
        path = (
            field_path(leaf.replace("-", "_")) if not dot else f"{group}.{leaf}".replace("-", "_")
        )
        if path in known and path not in out:
            out.append(path)
    return out


def leaf_paths(cls: type, prefix: str = "") -> set[str]:
    """Every field path of a config class down to its plain values (``ppo.gamma``)."""
    hints = typing.get_type_hints(cls, include_extras=False)
    out = set()
    for f in dataclasses.fields(cls):
        inner = [a for a in (hints[f.name], *typing.get_args(hints[f.name])) if
                 dataclasses.is_dataclass(a)]  # fmt: skip
        if inner:
            out |= leaf_paths(inner[0], prefix + f.name + ".")  # type: ignore[arg-type]
        else:
            out.add(prefix + f.name)
    return out


def value_at(config: Any, path: str) -> Any:
    """The value of ``config`` at a field path (``ppo.learning_rate``)."""
    for part in path.split("."):
        config = getattr(config, part)
    return config


def _nested(values: Mapping[str, Any]) -> dict[str, Any]:
    """Values by field path as nested tables: ``{"ppo.gamma": 1}`` -> ``{"ppo": {"gamma": 1}}``."""
    out: dict[str, Any] = {}
    for path, value in values.items():
        *groups, leaf = path.split(".")
        table = out
        for group in groups:
            inner = table.setdefault(group, {})
            if not isinstance(inner, dict):
                raise UsageError(f"{option_name(group)}: a table of options, not a value")
            table = inner
        table[leaf] = value
    return out


# --------------------------------------------------------------------------------------------
# The one resolution
# --------------------------------------------------------------------------------------------


def train_config(values: Mapping[str, Any]) -> TrainConfig:
    """The resolved config of the run that ``values`` (option values by field path or
    short name: ``{"structure": "10", "algo": "rrl", "ppo.learning_rate": 1e-3}``)
    describe, every field decided and checked.

    Fields not given take the preset's values for the world (the saved run's with
    ``resume``, where it has a config): rule set and mask, the PPO config (budget and
    head by the world) and, for Reverse RL, its settings for the reversal; for SAC, the SAC
    config instead of the PPO one. Raises :class:`UsageError` (or ``StructureError``) in one
    line naming the option.
    """
    paths = {field_path(k): v for k, v in values.items()}
    given = _nested(paths)
    learners = {k: given.pop(k, {}) for k in ("ppo", "rrl", "sac")}
    cfg = from_dict(TrainConfig, given)
    _check_run(cfg, paths)
    saved = _resumed(cfg)
    if saved is not None:
        # A resumed run keeps its own config; options given again must agree with it
        # (the checkpoint's config hash decides), run-control options may change.
        cfg = from_dict(TrainConfig, given, base=dataclasses.replace(
            saved, force=False, resume=False, progress=None))  # fmt: skip
    preset = presets.preset(cfg.preset)
    world = cfg.world.resolved(preset.rules, preset.mask)  # type: ignore[arg-type]
    if cfg.algo == "rrl" and saved is None:
        world = presets.disassembly_world(world, paths)
    sac = _sac(cfg, preset, world, saved, learners)
    if sac is not None:
        return _finished(dataclasses.replace(cfg, world=world, sac=sac))
    try:
        ppo = saved.ppo if saved is not None and saved.ppo else preset.ppo_config(world, cfg.algo)
    except ValueError as exc:
        raise UsageError(f"--structures: {exc}") from None
    ppo = from_dict(PPOConfig, learners["ppo"], base=ppo, prefix="ppo.")
    _validate(ppo.validate)
    rrl = None
    if cfg.algo == "rrl":
        base = saved.rrl if saved is not None and saved.rrl else _preset_rrl(
            preset, learners["rrl"], ppo, world)  # fmt: skip
        rrl = from_dict(RRLSettings, learners["rrl"], base=base, prefix="rrl.")
        _check_rrl(rrl, world)
        _validate(RRLConfig.of(rrl, ppo).validate)
    elif learners["rrl"]:
        first = next(iter(learners["rrl"]))
        raise UsageError(
            f"{option_name('rrl.' + first)}: an option of Reverse RL; needs --algo rrl"
        )
    sac = _assembly_sac(rrl, preset, world, saved, learners)
    _check_heads(world, ppo, rrl)
    if world.structures is not None and ppo.network == "mlp":
        raise UsageError(
            "--structures: the mlp network is built for one size; use --ppo.network entity"
        )
    return _finished(dataclasses.replace(cfg, world=world, ppo=ppo, rrl=rrl, sac=sac))


def _finished(cfg: TrainConfig) -> TrainConfig:
    """A run's config with its learners decided: refused where it cannot finish
    (:func:`~reverse_rl.experiments.limits.check_fits`), its folder named."""
    from reverse_rl.experiments.limits import check_fits

    check_fits(cfg)
    return dataclasses.replace(cfg, out=str(cfg.run_dir))


def _sac(
    cfg: TrainConfig, preset: presets.Preset, world: World, saved: TrainConfig | None,
    learners: dict[str, Any],
) -> SACConfig | None:  # fmt: skip
    """The SAC config of a run of ``--algo sac`` (the preset's for the world, or the saved
    run's, with every ``--sac.*`` option laid over it); None for another algo, which
    refuses ``--sac.*`` options. ``--total-timesteps`` (``ppo.total_timesteps`` by its
    alias) is SAC's budget; any other ``--ppo.*`` or ``--rrl.*`` option is refused."""
    if cfg.algo != "sac":
        wants = learners["rrl"].get("assembly_update") == "sac" or (
            saved is not None and saved.sac is not None)  # fmt: skip
        if learners["sac"] and not (cfg.algo == "rrl" and wants):
            first = next(iter(learners["sac"]))
            raise UsageError(f"{option_name('sac.' + first)}: an option of SAC; needs --algo "
                             "sac (or --algo rrl --rrl.assembly-update sac)")  # fmt: skip
        return None
    if world.kind != "gripper":
        raise UsageError(f"--algo sac: SAC acts on continuous actions (--world gripper); the "
                         f"{world.kind} world's actions are discrete")  # fmt: skip
    if "total_timesteps" in learners["ppo"]:
        budget = learners["ppo"].pop("total_timesteps")
        learners["sac"].setdefault("total_timesteps", budget)
    for group, what in (("ppo", "PPO"), ("rrl", "Reverse RL")):
        if learners[group]:
            first = next(iter(learners[group]))
            raise UsageError(f"{option_name(group + '.' + first)}: an option of {what}; not "
                             "with --algo sac (its options are --sac.*)")  # fmt: skip
    return _sac_options(
        learners, saved.sac if saved is not None and saved.sac else preset.sac(world)
    )


def _sac_options(learners: dict[str, Any], base: SACConfig) -> SACConfig:
    """``base`` with every ``--sac.*`` option laid over it, checked."""
    sac: SACConfig = from_dict(SACConfig, learners["sac"], base=base, prefix="sac.")
    _validate(sac.validate, (("sac", SACConfig),))
    return sac


def _assembly_sac(
    rrl: RRLSettings | None, preset: presets.Preset, world: World, saved: TrainConfig | None,
    learners: dict[str, Any],
) -> SACConfig | None:  # fmt: skip
    """Reverse RL's assembly SAC config (``--rrl.assembly-update sac``: the preset's for the
    world, or the saved run's, with every ``--sac.*`` option laid over it); None for any
    other assembly update."""
    if rrl is None or rrl.assembly_update != "sac":
        return None
    if world.kind != "gripper":
        raise UsageError(f"--rrl.assembly-update sac: SAC acts on continuous actions (--world "
                         f"gripper); the {world.kind} world's actions are discrete")  # fmt: skip
    base = saved.sac if saved is not None and saved.sac else preset.rrl_sac(world)
    return _sac_options(learners, base)


def resolve(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` (every field taken as given) resolved: :func:`train_config` of its values.
    Resolving a resolved config changes nothing."""
    return train_config(flat_values(cfg))


def flat_values(cfg: TrainConfig) -> dict[str, Any]:
    """Every field of ``cfg`` by field path, nested configs that are None left out."""
    out: dict[str, Any] = {}

    def walk(data: Mapping[str, Any], prefix: str) -> None:
        for key, value in data.items():
            if isinstance(value, dict):
                walk(value, prefix + key + ".")
            elif value is not None or key not in ("ppo", "rrl"):
                out[prefix + key] = value

    walk(to_dict(cfg), "")
    return {k: v for k, v in out.items() if v is not None}


def _preset_rrl(
    preset: presets.Preset, given: Mapping[str, Any], ppo: PPOConfig, world: World
) -> RRLSettings:
    """The preset's Reverse RL settings for the world and the ``--rrl.*`` options ``given``
    (before they are laid over them)."""
    reversal = given.get("reversal", "corrected")
    if reversal not in REVERSALS:
        raise UsageError(
            f"--rrl.reversal: invalid choice {reversal!r} (choose from {', '.join(REVERSALS)})"
        )
    settings = preset.rrl_settings(reversal, ppo)
    if world.kind == "gripper":
        settings = presets.gripper_rrl_defaults(settings, given, ppo)
    # Repairs teach what a slip does; the reversal can only make them where the world slips.
    slips = reversal == "corrected" and world.slip > 0
    if slips and given.get("repairs") is False:
        # Told nothing about the slips: the learner that sees what its placements did. Its
        # own repairs are learned in fine-tuning's reversed update, so they go with it.
        blind = presets.effect_blind(settings)
        learns = given.get("finetune", blind.finetune) and given.get("finetune_reversed", True)
        return dataclasses.replace(blind, own_repairs=bool(learns))
    return dataclasses.replace(settings, repairs=slips)


def _check_run(cfg: TrainConfig, paths: Mapping[str, Any]) -> None:
    """The checks that need nothing loaded: counts, flags, options given together."""
    for name in ("seeds", "seed0", "checkpoint_every"):
        value = getattr(cfg, name)
        if value < 1:
            raise UsageError(f"{option_name(name)}: must be at least 1, got {value}")
    if cfg.force and cfg.resume:
        raise UsageError("--force and --resume exclude each other")
    if cfg.out is not None and not cfg.out.strip():
        raise UsageError("--out: an empty folder name; give a folder or leave --out out")
    if "world.structure" in paths and "world.structures" in paths:
        raise UsageError("--structure and --structures exclude each other; give one of them")
    cfg.world.check()


def _check_rrl(rrl: RRLSettings, world: World) -> None:
    """Reverse RL's options against each other and the world, named as the options."""
    if rrl.finetune and rrl.reversal != "corrected":
        raise UsageError("--rrl.finetune: needs the corrected reversal (--rrl.reversal corrected)")
    if rrl.finetune and world.structures is not None:
        raise UsageError(
            "--rrl.finetune: fine-tunes in one structure's world; not with --structures"
        )
    if rrl.repairs and rrl.reversal != "corrected":
        raise UsageError("--rrl.repairs: needs the corrected reversal (--rrl.reversal corrected)")
    if world.structures is not None and rrl.reversal != "corrected":
        raise UsageError("--structures: needs the corrected reversal (--rrl.reversal corrected)")


def _check_heads(world: World, ppo: PPOConfig, rrl: RRLSettings | None) -> None:
    """The action heads against the world's actions: continuous in the gripper world (the
    gaussian or gaussian-mixture head, with the mlp network), triples in the brick world."""
    heads = {"ppo.head": ppo.head}
    if rrl is not None:
        heads = {"rrl.disassembly_head": rrl.disassembly_head,
                 "rrl.assembly_head": rrl.assembly_head}  # fmt: skip
    gripper = world.kind == "gripper"
    for path, head in heads.items():
        if (head in CONTINUOUS_HEADS) != gripper:
            need = "a continuous head (gaussian, gaussian-mixture)" if gripper else (
                "a head over brick triples")  # fmt: skip
            raise UsageError(
                f"{option_name(path)}: the {world.kind} world's actions need {need}, not {head}"
            )
    if gripper and ppo.network != "mlp":
        raise UsageError(f"--ppo.network: the gripper world needs the mlp network, not "
                         f"{ppo.network}")  # fmt: skip


def _validate(
    check: Any, groups: tuple[tuple[str, type], ...] = (("ppo", PPOConfig), ("rrl", RRLSettings))
) -> None:
    """A learner config's ``validate`` as a :class:`UsageError` naming its option, of the
    first of ``groups`` (option group, config class) whose class has the field."""
    try:
        check()
    except ValueError as exc:
        raise UsageError(_learner_option(str(exc), groups)) from None


def _learner_option(message: str, groups: tuple[tuple[str, type], ...]) -> str:
    """``--ppo.<field>: message`` (or ``--rrl.<field>``, ``--sac.<field>``) for a validate
    message naming its field."""
    for group, cls in groups:
        names = [f.name for f in dataclasses.fields(cls)]
        # The subject of the message first: "minibatch_size ... must divide num_envs * ...".
        named = [n for n in names if message.startswith(n)] or [
            n for n in names if f" {n} " in f" {message} "
        ]
        if named:
            return f"{option_name(group + '.' + named[0])}: {message}"
    return f"learner options: {message}"


def _resumed(cfg: TrainConfig) -> TrainConfig | None:
    return saved_config(cfg.run_dir) if cfg.resume else None


def saved_config(run_dir: str | Path) -> TrainConfig | None:
    """The config saved in a run folder's ``config.json``; None if there is none."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        return typing.cast(TrainConfig, from_dict(TrainConfig, data["config"]))
    except (OSError, ValueError, KeyError, TypeError, UsageError) as exc:
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UsageError(f"cannot read {path}: {text}") from None


def study_config(
    structure: str, algo: Algo, preset: Preset, seeds: Sequence[int],
    direction: Direction = "assembly", **values: Any,
) -> TrainConfig:  # fmt: skip
    """The resolved config of a study's run: ``structure`` by ``algo`` under ``preset`` for
    ``seeds`` (100, 200, ...: ``seed0`` and a count), other options by field path or short
    name in ``values``."""
    return train_config({"structure": structure, "algo": algo, "preset": preset,
                         "direction": direction, "seeds": len(seeds), "seed0": seeds[0],
                         **values})  # fmt: skip
