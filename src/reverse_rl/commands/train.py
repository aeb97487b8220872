"""``rrl train`` and ``rrl evaluate``: train into a run folder, evaluate a saved policy.

The options of ``rrl train`` are generated from
:class:`~reverse_rl.experiments.runs.TrainConfig`, whose module imports JAX;
they are added only when ``rrl train`` itself is parsed, so importing this
module (as every ``rrl`` command does) does not import JAX. ``rrl evaluate``
checks its arguments, the saved policy's description and the structure before
JAX is loaded.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

from reverse_rl import config as C
from reverse_rl.cli import UsageError
from reverse_rl.structures import RULES, Structure, load

DIRECTIONS = ("assembly", "disassembly")


def register(subparsers: Any) -> None:
    """Add the ``train`` and ``evaluate`` subcommands."""
    train = C.deferred_parser(
        subparsers,
        "train",
        _train_options,
        help="train PPO or Reverse RL into a run folder",
        description="Train PPO (on one direction) or Reverse RL on a structure, every seed "
        "side by side, into a run folder: config.json, metrics.csv, checkpoints, models and "
        "evaluation.csv. Options not given take the preset's values. Interrupt with Ctrl-C "
        "(a checkpoint is written; exit 130) and continue with --resume.",
    )
    train.set_defaults(handler=train_command)

    evaluate = subparsers.add_parser(
        "evaluate",
        help="evaluate a saved policy on a direction and structure",
        description="Evaluate the policies of every seed saved in a run folder, a model file "
        "(models/last|best/<direction>.msgpack) or a checkpoint "
        "(checkpoints/latest.msgpack) with the greedy policy, on the task they were trained "
        "on or on any direction and structure of at most as many bricks.",
    )
    evaluate.add_argument(
        "--checkpoint",
        required=True,
        metavar="PATH",
        help="run folder (uses models/last), model .msgpack or checkpoints/latest.msgpack",
    )
    evaluate.add_argument(
        "--structure",
        metavar="STRUCTURE",
        help="preset name (5, 10, 25) or .json/.toml file (default: the trained one)",
    )
    evaluate.add_argument(
        "--direction", choices=DIRECTIONS, help="task to evaluate on (default: the trained one)"
    )
    evaluate.add_argument("--rules", choices=RULES, help="rule set (default: the trained one)")
    evaluate.add_argument(
        "--mask", metavar="MASK", help="none, brick or feasible (default: the trained one)"
    )
    evaluate.add_argument(
        "--episodes", type=int, default=10, metavar="N", help="episodes per seed (default: 10)"
    )
    evaluate.add_argument(
        "--seed", type=int, metavar="S", help="evaluate only the policy of this training seed"
    )
    evaluate.add_argument("--out", metavar="CSV", help="also write the table to this CSV file")
    evaluate.set_defaults(handler=evaluate_command)


def _train_options(parser: argparse.ArgumentParser) -> None:
    from reverse_rl.experiments.runs import TrainConfig

    C.add_arguments(parser, TrainConfig)


# -- train -----------------------------------------------------------------------------------


def train_command(args: argparse.Namespace) -> int:
    """``rrl train``: resolve the options over the preset (or the run being resumed), train."""
    from reverse_rl.experiments import runs

    given = C.overrides(args, runs.TrainConfig)
    ppo_given = given.pop("ppo", {})
    base = runs.TrainConfig()
    if given.get("resume"):
        # A resumed run keeps its own config; options given again must agree with it
        # (the checkpoint's config hash decides), run-control options may change.
        saved = runs.saved_config(C.from_dict(runs.TrainConfig, given).run_dir)
        if saved is not None:
            base = dataclasses.replace(saved, force=False, resume=False, progress=None)
    cfg = runs.resolve(C.from_dict(runs.TrainConfig, given, base=base), ppo_given)
    return runs.train(cfg)


# -- evaluate --------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Source:
    """What ``--checkpoint`` points at."""

    kind: str
    """``policy`` (a model file with its JSON description) or ``checkpoint``."""
    path: Path
    """The ``.msgpack`` file."""


def _locate(text: str, direction: str | None) -> _Source:
    path = Path(text)
    if path.is_dir():
        models = sorted((path / "models" / "last").glob("*.msgpack"))
        if direction is not None and (path / "models" / "last" / f"{direction}.msgpack").is_file():
            return _Source("policy", path / "models" / "last" / f"{direction}.msgpack")
        if len(models) == 1:
            return _Source("policy", models[0])
        if len(models) > 1:
            names = ", ".join(m.stem for m in models)
            raise UsageError(f"{path} has policies for {names}; choose one with --direction")
        if (path / "checkpoints" / "latest.msgpack").is_file():
            return _Source("checkpoint", path / "checkpoints" / "latest.msgpack")
        raise UsageError(f"--checkpoint: no saved policy or checkpoint in {path}")
    if not path.is_file():
        raise UsageError(f"--checkpoint: no such file or folder: {path}")
    if path.suffix != ".msgpack":
        raise UsageError(f"--checkpoint: {path} is not a .msgpack file nor a run folder")
    try:
        info = json.loads(path.with_suffix(".json").read_text())
    except (OSError, ValueError):
        raise UsageError(
            f"--checkpoint: {path} has no readable {path.stem}.json beside it"
        ) from None
    if isinstance(info, dict) and "spec" in info:
        return _Source("policy", path)
    if isinstance(info, dict) and "config_hash" in info:
        return _Source("checkpoint", path)
    raise UsageError(f"--checkpoint: {path.with_suffix('.json')} describes no policy")


def _structure(spec: str | None, saved: Any, rules: str) -> Structure:
    if spec is not None:
        return load(spec, rules=rules)
    if not isinstance(saved, dict) or "goal" not in saved:
        raise UsageError("the saved policy names no structure; give --structure")
    return dataclasses.replace(load(saved["goal"], rules=rules), name=str(saved.get("name", "")))


def evaluate_command(args: argparse.Namespace) -> int:
    """``rrl evaluate``: evaluate saved policies, print a table, optionally write a CSV."""
    if args.episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {args.episodes}")
    out = Path(args.out) if args.out else None
    if out is not None and out.is_dir():
        raise UsageError(f"--out: {out} is a folder")
    source = _locate(args.checkpoint, args.direction)
    if source.kind == "policy":
        # A model's description is plain JSON: check the task fits before loading JAX.
        info = json.loads(source.path.with_suffix(".json").read_text())
        rules = args.rules or str(info.get("rules", "reference"))
        structure = _structure(args.structure, info.get("structure"), rules)
        max_bricks = int(info.get("spec", {}).get("max_bricks", structure.n_bricks))
        if structure.n_bricks > max_bricks:
            raise UsageError(
                f"the policy was trained for {max_bricks} bricks; the structure "
                f"has {structure.n_bricks}"
            )

    from reverse_rl.experiments import runs

    if source.kind == "policy":
        spec, params, info = runs.load_policy(source.path)
        trained_on, seeds = str(info["direction"]), [int(s) for s in info["seeds"]]
    else:
        spec, params, trained_on, seeds, info = _from_checkpoint(runs, source.path, args.direction)
        rules = args.rules or str(info["rules"])
        structure = _structure(args.structure, info["structure"], rules)
    if args.seed is not None:
        if args.seed not in seeds:
            raise UsageError(
                f"--seed {args.seed}: the policy has seeds {', '.join(map(str, seeds))}"
            )
        params = _take(params, seeds.index(args.seed))
        seeds = [args.seed]
    direction = args.direction or trained_on
    mask = args.mask or str(info["mask"])
    # The saved episode limit belongs to the saved structure; another one gets its own.
    max_steps = info.get("max_steps") if args.structure is None else None
    stats = runs.evaluate_policies(
        spec, params, seeds, direction, structure, rules, mask, max_steps, args.episodes
    )
    rows = runs.evaluation_rows(seeds, {direction: stats})
    print(
        f"{source.path} ({trained_on} policy) on {direction} of "
        f"{structure.name or 'the structure'}, rules {rules}, mask {mask}:"
    )
    print(runs.evaluation_table(rows))
    if out is not None:
        try:
            runs.write_evaluation_csv(out, rows)
        except OSError as exc:
            raise UsageError(f"cannot write {out}: {exc.strerror or exc}") from None
        print(f"wrote {out}")
    return 0


def _take(params: Any, index: int) -> Any:
    import jax

    return jax.tree.map(lambda x: x[index : index + 1], params)


def _from_checkpoint(runs: Any, path: Path, direction: str | None) -> tuple[Any, ...]:
    """Spec, parameters [S], trained direction, seeds and task (as a model's description
    has it) of the policy in a run's checkpoint."""
    run = path.parent.parent
    cfg = runs.saved_config(run)
    if cfg is None:
        raise UsageError(f"--checkpoint: {run} has no config.json to rebuild the run from")
    trainer = runs.build_trainer(cfg)
    runner, _, _ = runs.load_checkpoint(cfg, trainer, path)
    policies, specs = runs.policies_of(trainer, runner), trainer.policy_specs()
    if direction in policies:
        chosen = direction
    elif len(policies) == 1:
        chosen = next(iter(policies))
    else:
        raise UsageError(
            f"the checkpoint has policies for {', '.join(policies)}; choose one with --direction"
        )
    task = {
        "structure": runs.load_structure(cfg).to_dict(),
        "rules": cfg.rules,
        "mask": cfg.mask,
        "max_steps": cfg.max_steps,
    }
    return specs[chosen], policies[chosen], chosen, list(cfg.seed_values), task
