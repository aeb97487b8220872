"""``rrl play --checkpoint``: one greedy episode of a saved policy, drawn.

The policy is found as ``rrl evaluate`` finds it (a run folder, a model file or a
checkpoint; :mod:`reverse_rl.commands.evaluate`), and played on the task it was
trained on unless the options say otherwise, in its own world: a brick-world episode
is written as ``rrl play`` writes the optimal one (GIF, PNG strip, text, LDraw), a
gripper-world episode as a GIF or a PNG strip of its pictures. The output file, the
structure and the policy's description are checked before JAX is loaded.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from reverse_rl.commands import evaluate as E
from reverse_rl.commands.pictures import (
    GRIPPER_PLAY_SUFFIXES,
    PLAY_SUFFIXES,
    check_output,
    check_width,
    load_structure,
    play_actions,
    play_optimal,
    writing,
)
from reverse_rl.errors import UsageError
from reverse_rl.experiments.config import PlayConfig
from reverse_rl.experiments.integrity import check_described, read_sealed
from reverse_rl.experiments.resolve import saved_config
from reverse_rl.structures import Structure
from reverse_rl.world import World

__all__ = ["GRIPPER_FRAME_MS", "play_command", "play_policy"]

GRIPPER_FRAME_MS = 80
"""Milliseconds per frame of a gripper episode: a move is half a stud, so a brick's
journey takes tens of frames."""


def _described(source: Any) -> dict[str, Any]:
    """What is known of the policy at ``source`` before JAX is loaded: a model's
    description (checked against the model's bytes), or a checkpoint's world kind from
    its run's config."""
    if source.kind == "policy":
        sidecar = source.path.with_suffix(".json")
        info = read_sealed(sidecar, "policy description")
        check_described(source.path.read_bytes(), source.path, info, sidecar)
        return info
    run = source.path.parent.parent
    cfg = saved_config(run)
    if cfg is None:
        raise UsageError(f"--checkpoint: {run} has no config.json to rebuild the run from")
    return {"kind": cfg.world.kind}


def play_command(args: PlayConfig, argv: Sequence[str] = ()) -> int:
    """``rrl play``: play a saved policy (``--checkpoint``) or the optimal sequence, and draw
    the episode."""
    check_width(args.width)
    if args.checkpoint is not None:
        return play_policy(args)
    return play_optimal(args)


def play_policy(args: PlayConfig) -> int:
    """``rrl play --checkpoint``: play the saved policy greedily and draw the episode."""
    assert args.checkpoint is not None
    source = E.locate(args.checkpoint, args.direction)
    kind = E.world_kind(args.world, _described(source))
    gripper = kind == "gripper"
    out = check_output(
        args.output, GRIPPER_PLAY_SUFFIXES if gripper else PLAY_SUFFIXES,
        "a gripper-world episode" if gripper else "an episode",
    )  # fmt: skip
    if gripper and out is None:
        raise UsageError("-o: a gripper-world episode is drawn to a .gif or .png file")
    World(kind=kind, rules=args.rules).check()  # type: ignore[arg-type]  # the gripper's: physical
    asked = "physical" if gripper else args.rules
    given = None if args.structure is None else load_structure(args.structure, asked or "reference")

    from reverse_rl.experiments.checkpoint import load_policy

    if source.kind == "policy":
        spec, params, info = load_policy(source.path)
        trained_on, seeds = str(info["direction"]), [int(s) for s in info["seeds"]]
    else:
        spec, params, trained_on, seeds, info = E.from_checkpoint(source.path, args.direction)
    rules = asked or str(info.get("rules") or "reference")
    structure = given or E.saved_structure(
        None, info.get("structure"), rules, info.get("structures")
    )
    if structure.n_bricks > spec.max_bricks and not spec.any_size:
        raise UsageError(
            f"the policy was trained for {spec.max_bricks} bricks; the structure has "
            f"{structure.n_bricks}"
        )
    seed = seeds[0] if args.seed is None else args.seed
    if seed not in seeds:
        raise UsageError(f"--seed {seed}: the policy has seeds {', '.join(map(str, seeds))}")
    one = _one_seed(params, seeds.index(seed))
    direction = args.direction or trained_on
    # The task as the policy was trained on it; a structure given gets its own time limit.
    limit = info.get("max_steps") if given is None else None
    world = World(kind, rules=rules, mask=info.get("mask"), slip=float(info.get("slip", 0.0)),  # type: ignore[arg-type]
                  drag=float(info.get("drag", 0.0)), max_steps=limit)  # fmt: skip
    world.check()
    what = f"{source.path} (seed {seed}, {trained_on} policy) on {direction} of " + (
        structure.name or "the structure"
    )
    if gripper:
        assert out is not None
        return _play_gripper(spec, one, direction, world, structure, out, args, what)
    from reverse_rl.experiments.play import brick_policy_episode

    steps = brick_policy_episode(spec, one, direction, world, structure)
    total = sum(s.reward for s in steps)
    print(f"{what}: {_outcome(len(steps) - 1, steps[-1].terminated, steps[-1].truncated)}, "
          f"return {total:.3g}")  # fmt: skip
    play_actions(structure, (), direction, rules, out, args.width, args.names, steps=steps)
    return 0


def _outcome(k: int, terminated: bool, truncated: bool) -> str:
    end = "done" if terminated else "time limit" if truncated else "stuck (a step without effect)"
    return f"{k} step{'s' * (k != 1)}, {end}"


def _one_seed(params: Any, index: int) -> Any:
    import jax

    return jax.tree.map(lambda x: x[index], params)


def _play_gripper(
    spec: Any, params: Any, direction: str, world: World, structure: Structure, out: Path,
    args: PlayConfig, what: str,
) -> int:  # fmt: skip
    from reverse_rl.experiments.play import gripper_policy_episode
    from reverse_rl.gripper import render as GR

    episode = gripper_policy_episode(spec, params, direction, world, structure)
    last = episode.steps[-1]
    print(f"{what}: {_outcome(last.step, last.terminated, last.truncated)}, "
          f"task return {sum(s.task_reward for s in episode.steps):.3g}")  # fmt: skip
    with writing(out):
        GR.save_episode(
            [s.state for s in episode.steps], episode.params, out, episode.titles(),
            width=args.width or 480, frame_ms=GRIPPER_FRAME_MS, names=args.names,
        )  # fmt: skip
    return 0
