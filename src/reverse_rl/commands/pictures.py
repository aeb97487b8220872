"""``rrl render``, ``rrl play`` and ``rrl structure``: look at, play and convert structures.

The options are :class:`~reverse_rl.experiments.config.RenderConfig`,
``PlayConfig`` and ``StructureConfig``. Every argument, the structure and the
output file name are checked before the pictures module (and with it JAX,
which ``reverse_rl.env`` imports) is loaded, so bad input is refused in a
fraction of a second; ``rrl play --checkpoint`` also reads the saved policy's
description first, before anything compiles.

Both worlds are drawn here: the brick world (:mod:`reverse_rl.env.render`) and the
gripper world (:mod:`reverse_rl.gripper.render`, and its MuJoCo scene,
:mod:`reverse_rl.gripper.mjcf`).
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from reverse_rl.errors import UsageError
from reverse_rl.experiments.config import PlayConfig, RenderConfig, StructureConfig
from reverse_rl.geometry import BRICK_WIDTH
from reverse_rl.rulesets import RuleSet, rule_set
from reverse_rl.structures import Structure, load, random_structure, validate
from reverse_rl.world import World

RENDER_SUFFIXES = (".png", ".pdf", ".svg", ".ldr", ".txt")
"""Files ``rrl render`` writes."""
GRIPPER_RENDER_SUFFIXES = (".png", ".xml")
"""Files ``rrl render --world gripper`` writes: a picture, or the MuJoCo scene (MJCF)."""
PLAY_SUFFIXES = (".gif", ".png", ".txt", ".ldr")
"""Files ``rrl play`` writes."""
GRIPPER_PLAY_SUFFIXES = (".gif", ".png")
"""Files ``rrl play`` writes of a gripper-world policy."""
STRUCTURE_SUFFIXES = (".json", ".toml")
"""Files ``rrl structure`` writes."""
MIN_WIDTH = 64


# -- checks, all before anything heavy is imported -------------------------------------------


def check_output(path: str | None, allowed: Sequence[str], what: str) -> Path | None:
    """The output path, or :class:`UsageError` if its suffix is not one of ``allowed``."""
    if path is None:
        return None
    out = Path(path)
    if out.suffix.lower() not in allowed:
        raise UsageError(
            f"cannot write {what} to {path!r}: the file name must end in {', '.join(allowed)}"
        )
    if out.is_dir():
        raise UsageError(f"cannot write {what} to {path!r}: it is a folder")
    return out


def check_width(width: int | None) -> None:
    if width is not None and width < MIN_WIDTH:
        raise UsageError(f"--width must be at least {MIN_WIDTH} pixels, got {width}")


def load_structure(spec: str, rules: str) -> Structure:
    """The structure (one-line StructureError if bad), its overlap warnings on stderr."""
    structure = load(spec, rules=rules)
    for warning in validate(structure.parent, structure.position, rules=rules):
        print(f"rrl: warning: {warning}", file=sys.stderr)
    return structure


@contextlib.contextmanager
def writing(path: Path) -> Iterator[None]:
    """Around a write: a file system error becomes one line (exit 2); success is reported."""
    try:
        yield
    except OSError as exc:
        raise UsageError(f"cannot write {str(path)!r}: {exc.strerror or exc}") from None
    print(f"wrote {path}")


# -- render ----------------------------------------------------------------------------------


def render_command(args: RenderConfig, argv: Sequence[str] = ()) -> int:
    """``rrl render``: draw a structure to a file, or as text on stdout."""
    if args.world == "gripper":
        return _render_gripper(args)
    out = check_output(args.output, RENDER_SUFFIXES, "a picture")
    check_width(args.width)
    structure = load_structure(args.structure, args.rules or "reference")

    from reverse_rl.env import render as R

    if out is None:
        print(R.render_text(structure, names=args.names))
        return 0
    suffix = out.suffix.lower()
    if suffix == ".txt":
        from reverse_rl.io import atomic_write_text

        text = R.render_text(structure, names=args.names) + "\n"
        with writing(out):
            atomic_write_text(out, text)
    elif suffix == ".ldr":
        with writing(out):
            R.save_ldraw(structure, out)
    else:
        with writing(out):
            R.save_structure_image(structure, out, width=args.width, names=args.names)
    return 0


def _render_gripper(args: RenderConfig) -> int:
    """The built structure in the gripper world (as a disassembly starts): a ``.png``
    picture, or the MuJoCo scene, to ``.xml`` or, without -o, on stdout."""
    out = check_output(args.output, GRIPPER_RENDER_SUFFIXES, "a gripper-world scene")
    check_width(args.width)
    World(kind="gripper", structure=args.structure, rules=args.rules).check()
    structure = load_structure(args.structure, "physical")

    import jax

    from reverse_rl import gripper
    from reverse_rl.gripper import mjcf

    env, params = gripper.make("disassembly", structure)
    state = env.initial_state(params, jax.random.key(0))
    if out is None:
        sys.stdout.write(mjcf.scene_xml(state, params, name=structure.name or "scene"))
    elif out.suffix.lower() == ".xml":
        with writing(out):
            mjcf.save_scene(state, out, params)
    else:
        from reverse_rl.gripper import render as GR

        with writing(out):
            GR.save_picture(state, params, out, width=args.width, names=args.names)
    return 0


# -- play ------------------------------------------------------------------------------------


def optimal_actions(
    structure: Structure, direction: str, rules: str | RuleSet
) -> list[tuple[int, int, int]]:
    """The shortest episode of ``direction``: parents before children, or the reverse.

    Where the last removal does not end a disassembly (the rule set's
    ``disassembly_ends``; reference rules end it one decision later), one more
    action, which does nothing, completes the episode.
    """
    if direction == "assembly":
        return structure.assembly_actions()
    actions = structure.disassembly_actions()
    if not rule_set(rules).disassembly_ends(was_empty=False, is_empty=True):
        actions.append(actions[-1])
    return actions


def play_actions(
    structure: Structure, actions: Sequence[Any], direction: str, rules: str | RuleSet,
    output: Path | None, width: int | None = None, names: bool = True,
    steps: Sequence[Any] | None = None,
) -> list[Any]:  # fmt: skip
    """Replay ``actions`` in the core environment and write (or print) the episode.

    This is where any source of actions plugs in: the optimal sequence, or the
    actions of a trained policy, whose recorded ``steps`` skip the replay. Returns
    the replayed steps.
    """
    from reverse_rl.env import render as R

    if output is None:
        if steps is None:
            steps = R.replay(structure, actions, direction, rules=rules)
        frames = R.episode_frames(structure, (), direction, rules=rules, kind="text",
                                  names=names, steps=steps)  # fmt: skip
        print("\n\n".join(frames))
        return list(steps)
    with writing(output):
        return R.save_episode(
            structure, actions, direction, output, rules=rules, width=width, names=names,
            steps=steps,
        )  # fmt: skip


def play_optimal(args: PlayConfig) -> int:
    """``rrl play`` without ``--checkpoint``: play the optimal sequence and draw the
    episode (:func:`reverse_rl.commands.playback.play_command` dispatches)."""
    out = check_output(args.output, PLAY_SUFFIXES, "an episode")
    if args.world == "gripper":
        raise UsageError(
            "--world gripper: the gripper world has no optimal sequence to play; play a "
            "trained policy with --checkpoint RUN"
        )
    if args.seed is not None:
        raise UsageError("--seed only applies to --checkpoint")
    if args.structure is None:
        raise UsageError("give a STRUCTURE (preset or file) or --checkpoint RUN")
    rules = args.rules or "reference"
    direction = args.direction or "assembly"
    structure = load_structure(args.structure, rules)
    actions = optimal_actions(structure, direction, rules)
    play_actions(structure, actions, direction, rules, out, args.width, args.names)
    return 0


# -- structure -------------------------------------------------------------------------------


def summary(structure: Structure, label: str, rules: str | RuleSet = "reference") -> str:
    """One line: bricks, layers, width in studs and overlaps."""
    warnings = validate(structure.parent, structure.position, rules=rules)
    offsets = structure.offsets()
    width = int(offsets.max() - offsets.min()) + BRICK_WIDTH
    layers = int(structure.layers().max()) + 1
    overlaps = f"{len(warnings)} overlap{'s' * (len(warnings) != 1)}" if warnings else "no overlaps"
    return f"{label}: {structure.n_bricks} bricks, {layers} layers, {width} studs wide, {overlaps}"


def structure_command(args: StructureConfig, argv: Sequence[str] = ()) -> int:
    """``rrl structure``: validate, convert, or generate a structure."""
    out = check_output(args.to, STRUCTURE_SUFFIXES, "a structure")
    if args.structure is not None:
        if args.random is not None:
            raise UsageError("give a STRUCTURE or --random N, not both")
        if args.seed is not None:
            raise UsageError("--seed only applies to --random")
        structure = load_structure(args.structure, args.rules)
        label = args.structure
    elif args.random is None:
        raise UsageError("give a STRUCTURE (preset or file) or --random N")
    else:
        seed = 0 if args.seed is None else args.seed
        if seed < 0:
            raise UsageError(f"--seed must not be negative, got {seed}")
        structure = random_structure(args.random, seed=seed)
        structure = Structure(structure.parent, structure.position,
                              name=f"random {args.random} seed {seed}")  # fmt: skip
        label = structure.name
    print(summary(structure, label, args.rules))
    if out is not None:
        from reverse_rl.structures import save

        with writing(out):
            save(structure, out)
    elif args.random is not None:
        from reverse_rl.structures import dumps

        sys.stdout.write(dumps(structure, "json"))
    return 0


__all__ = [
    "GRIPPER_PLAY_SUFFIXES", "GRIPPER_RENDER_SUFFIXES", "PLAY_SUFFIXES", "RENDER_SUFFIXES",
    "STRUCTURE_SUFFIXES", "check_output", "check_width", "load_structure", "optimal_actions",
    "play_actions", "play_optimal", "render_command", "structure_command", "summary", "writing",
]  # fmt: skip
