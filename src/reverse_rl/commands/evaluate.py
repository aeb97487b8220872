"""``rrl evaluate``: evaluate a saved policy.

The options are :class:`~reverse_rl.experiments.config.EvaluateConfig`. The
arguments, the saved policy's description and the structure are checked before
JAX is loaded.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from reverse_rl.errors import UsageError
from reverse_rl.experiments.config import EvaluateConfig
from reverse_rl.experiments.integrity import check_described, read_sealed
from reverse_rl.experiments.resolve import saved_config
from reverse_rl.io import check_writable
from reverse_rl.structures import Structure, load
from reverse_rl.world import World, check_chances


@dataclasses.dataclass(frozen=True)
class Source:
    """What ``--checkpoint`` points at."""

    kind: str
    """``policy`` (a model file with its JSON description) or ``checkpoint``."""
    path: Path
    """The ``.msgpack`` file."""


def locate(text: str, direction: str | None) -> Source:
    path = Path(text)
    if path.is_dir():
        models = sorted((path / "models" / "last").glob("*.msgpack"))
        if direction is not None and (path / "models" / "last" / f"{direction}.msgpack").is_file():
            return Source("policy", path / "models" / "last" / f"{direction}.msgpack")
        if len(models) == 1:
            return Source("policy", models[0])
        built = path / "models" / "last" / "assembly.msgpack"
        if direction is None and built.is_file() and _on_distribution(built):
            # A policy trained on a distribution is handed structures to build.
            return Source("policy", built)
        if len(models) > 1:
            names = ", ".join(m.stem for m in models)
            raise UsageError(f"{path} has policies for {names}; choose one with --direction")
        if (path / "checkpoints" / "latest.msgpack").is_file():
            return Source("checkpoint", path / "checkpoints" / "latest.msgpack")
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
        return Source("policy", path)
    if isinstance(info, dict) and "config_hash" in info:
        return Source("checkpoint", path)
    raise UsageError(f"--checkpoint: {path.with_suffix('.json')} describes no policy")


def _on_distribution(path: Path) -> bool:
    """Whether the policy at ``path`` was trained on a structure distribution."""
    try:
        return bool(json.loads(path.with_suffix(".json").read_text()).get("structures"))
    except (OSError, ValueError, AttributeError):
        return False


def saved_structure(
    spec: str | None, saved: Any, rules: str, distribution: Any = None
) -> Structure:
    if spec is not None:
        return load(spec, rules=rules)
    if distribution:
        raise UsageError(
            f"the policy was trained on the distribution {distribution}; give --structure"
        )
    if not isinstance(saved, dict) or "goal" not in saved:
        raise UsageError("the saved policy names no structure; give --structure")
    return dataclasses.replace(load(saved["goal"], rules=rules), name=str(saved.get("name", "")))


def evaluate_command(cfg: EvaluateConfig, argv: Sequence[str] = ()) -> int:
    """``rrl evaluate``: evaluate saved policies, print a table, optionally write a CSV."""
    if cfg.episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {cfg.episodes}")
    check_chances(cfg.slip, cfg.drag)
    out = _output(cfg.out, cfg.force)
    source = locate(cfg.checkpoint, cfg.direction)
    if source.kind == "policy":
        # A model's description is plain JSON, checked with the model's bytes against their
        # checksums, and then whether the task fits, all before loading JAX.
        sidecar = source.path.with_suffix(".json")
        info = read_sealed(sidecar, "policy description")
        check_described(source.path.read_bytes(), source.path, info, sidecar)
        rules = cfg.rules or str(info.get("rules", "reference"))
        structure = saved_structure(
            cfg.structure, info.get("structure"), rules, info.get("structures")
        )
        max_bricks = int(info.get("spec", {}).get("max_bricks", structure.n_bricks))
        any_size = str(info.get("spec", {}).get("network", "mlp")) != "mlp"
        if structure.n_bricks > max_bricks and not any_size:
            raise UsageError(
                f"the policy was trained for {max_bricks} bricks; the structure "
                f"has {structure.n_bricks}"
            )

    from reverse_rl.experiments import evaluate
    from reverse_rl.experiments.checkpoint import load_policy

    if source.kind == "policy":
        spec, params, info = load_policy(source.path)
        trained_on, seeds = str(info["direction"]), [int(s) for s in info["seeds"]]
    else:
        spec, params, trained_on, seeds, info = from_checkpoint(source.path, cfg.direction)
        rules = cfg.rules or str(info["rules"])
        structure = saved_structure(cfg.structure, info["structure"], rules, info.get("structures"))
    if cfg.seed is not None:
        if cfg.seed not in seeds:
            raise UsageError(
                f"--seed {cfg.seed}: the policy has seeds {', '.join(map(str, seeds))}"
            )
        params = _take(params, seeds.index(cfg.seed))
        seeds = [cfg.seed]
    direction = cfg.direction or trained_on
    mask = cfg.mask or str(info["mask"])
    # The saved episode limit belongs to the saved structure; another one gets its own.
    max_steps = info.get("max_steps") if cfg.structure is None else None
    # Policies saved before the effects existed were trained without them.
    slip = cfg.slip if cfg.slip is not None else float(info.get("slip", 0.0))
    drag = cfg.drag if cfg.drag is not None else float(info.get("drag", 0.0))
    world = World(world_kind(cfg.world, info), rules=rules, mask=mask, slip=slip,  # type: ignore[arg-type]
                  drag=drag, max_steps=max_steps)  # fmt: skip
    world.check()
    stats = evaluate.evaluate_policies(spec, params, seeds, direction, world, structure,
                                       cfg.episodes, sample=cfg.sample)  # fmt: skip
    rows = evaluate.evaluation_rows(seeds, {direction: stats})
    print(
        f"{source.path} ({trained_on} policy{', sampled actions' if cfg.sample else ''}) on "
        f"{direction} of {structure.name or 'the structure'}, rules {rules}, mask {mask}"
        + (f", slip {slip}, drag {drag}:" if slip or drag else ":")
    )
    print(evaluate.evaluation_table(rows))
    if out is not None:
        try:
            evaluate.write_evaluation_csv(out, rows)
        except OSError as exc:
            raise UsageError(f"cannot write {out}: {exc.strerror or exc}") from None
        print(f"wrote {out}")
    return 0


def world_kind(given: str | None, info: Any) -> str:
    """The world a saved policy acts in (policies saved before the gripper world existed
    are the brick world's); ``--world``, where given, must name it."""
    kind = str(info.get("kind", "bricks"))
    if given is not None and given != kind:
        raise UsageError(f"--world {given}: the policy was trained in the {kind} world")
    return kind


def _output(text: str | None, force: bool) -> Path | None:
    """The ``--out`` file, checked before anything is evaluated: a new file that can be
    written, or with ``force`` an existing one."""
    if text is None:
        return None
    out = Path(text)
    if not text.strip():
        raise UsageError("--out: an empty file name; give a file or leave --out out")
    if out.is_dir():
        raise UsageError(f"--out: {out} is a folder")
    if out.exists() and not force:
        raise UsageError(f"--out: {out} exists; use --force to replace it")
    try:
        check_writable(out)
    except OSError as exc:
        raise UsageError(f"--out: cannot write {out}: {exc.strerror or exc}") from None
    return out


def _take(params: Any, index: int) -> Any:
    import jax

    return jax.tree.map(lambda x: x[index : index + 1], params)


def from_checkpoint(path: Path, direction: str | None) -> tuple[Any, ...]:
    """Spec, parameters [S], trained direction, seeds and task (as a model's description
    has it) of the policy in a run's checkpoint."""
    from reverse_rl.experiments import driver, runs

    run = path.parent.parent
    cfg = saved_config(run)
    if cfg is None:
        raise UsageError(f"--checkpoint: {run} has no config.json to rebuild the run from")
    trainer = runs.build_trainer(cfg)
    runner, _, _ = runs.load_checkpoint(cfg, trainer, path)
    policies, specs = driver.policies_of(trainer, runner), trainer.policy_specs()
    if direction in policies:
        chosen = direction
    elif len(policies) == 1:
        chosen = next(iter(policies))
    else:
        raise UsageError(
            f"the checkpoint has policies for {', '.join(policies)}; choose one with --direction"
        )
    from reverse_rl.experiments.codec import to_dict

    task = {**to_dict(cfg.world), "structure": runs.load_structure(cfg).to_dict()}
    return specs[chosen], policies[chosen], chosen, list(cfg.seed_values), task
