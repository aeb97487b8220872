"""The world a policy acts in, as one value: :class:`World`.

Which structure (or distribution of structures), under which rule set, with which
non-reversible effects, action mask and time limit: every face that builds an
environment (``rrl train`` and ``rrl evaluate``, the studies, the factory of
trainers, :func:`reverse_rl.env.from_world`) takes this one value, and a run folder
saves it whole. Nothing here imports JAX, so a world is checked before anything
compiles.

A field left ``None`` is decided elsewhere: the rule set and mask by the training
preset (:mod:`reverse_rl.experiments.presets`), the time limit by the structure's size
(:func:`~reverse_rl.structures.default_max_steps`). :meth:`World.resolved` fills them
in.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Annotated, Literal

from tyro.conf import arg

from reverse_rl.errors import UsageError
from reverse_rl.structures import PRESETS as STRUCTURE_PRESETS
from reverse_rl.structures import Structure, default_max_steps, load

WorldKind = Literal["bricks", "gripper"]
"""Worlds: the paper's bricks (an action names brick, target and position, and the brick is
there) or the gripper world (a gripper moves the bricks with continuous actions)."""
Rules = Literal["reference", "physical"]
"""Rule sets (:mod:`reverse_rl.rulesets`)."""
Mask = Literal["none", "brick", "feasible"]
"""Action masks, computed from the state (see ``docs/environment.md``)."""
RewardMode = Literal["per_step", "completion"]
"""Where the reward of a structure's steps is paid."""

MAX_STEPS_LIMIT = 2**31 - 1
"""The largest time limit: the environment counts steps in int32."""


@dataclasses.dataclass(frozen=True)
class World:
    """What a policy acts in: a structure or a distribution of them, the rules, the
    non-reversible effects, the action mask and the time limit."""

    kind: Annotated[WorldKind, arg(name="world")] = "bricks"
    """Which world: bricks (the paper's, where an action names brick, target and position)
    or gripper (a gripper moves the bricks with continuous actions: docs/gripper.md; physical
    rules, the gaussian head)."""
    structure: Annotated[str, arg(metavar="STRUCTURE")] = "5"
    """Target structure: a preset name (5, 10, 25) or a .json/.toml file."""
    structures: Annotated[str | None, arg(metavar="DISTRIBUTION")] = None
    """Train on a structure distribution instead, one structure drawn at every reset:
    random:MIN-MAX (generated), a comma-separated list of presets and files, or a folder
    of .json/.toml files. The fast preset then uses the entity network (any size)."""
    rules: Rules | None = None
    """Rule set of the environment; the preset's when not given."""
    mask: Mask | None = None
    """Action mask of the environment; the preset's when not given."""
    slip: float = 0.0
    """Chance (0..1) that a placement which would be correct lands one position off; with
    it, assembly can also take a brick off again with the action (b, b, 0). 0: no slips."""
    drag: float = 0.0
    """Chance (0..1) that pulling out a brick that others rest on takes it off with all of
    them (disassembly); 0: such a brick cannot be pulled."""
    max_steps: int | None = None
    """Decisions per episode before truncation; 50 up to 5 bricks, else 1000, if not given
    (each structure of a distribution keeps its own)."""
    reward_mode: RewardMode = "per_step"
    """per_step: 0.1 per successful step (the reference's); completion: all on the last step."""
    reach_shaping: float = 0.0
    """Gripper world: weight of the shaping term for the empty gripper's distance to what it
    should grasp next (a removable brick; the tray in assembly); 0: none (docs/gripper.md)."""
    carry_shaping: float = 0.0
    """Gripper world: weight of the shaping term for a held brick (disassembly: how far it is
    lifted clear of the structure; assembly: its distance to the nearest open goal slot);
    0: none."""

    @property
    def random(self) -> bool:
        """Whether chances decide outcomes (slips or drag): one greedy episode no longer
        says all about a policy."""
        return self.slip > 0 or self.drag > 0

    @property
    def name(self) -> str:
        """A short name: the structure preset, the file's stem or the distribution's."""
        from pathlib import Path

        if self.structures is not None:
            return Path(self.structures.rstrip("/")).name
        if self.structure in STRUCTURE_PRESETS:
            return self.structure
        return Path(self.structure).stem

    def check(self) -> None:
        """The checks that need nothing loaded; :class:`UsageError` naming the option."""
        for name, annotation in (
            ("kind", WorldKind),
            ("rules", Rules),
            ("mask", Mask),
            ("reward_mode", RewardMode),
        ):
            value = getattr(self, name)
            allowed = typing.get_args(annotation)
            if value is not None and value not in allowed:
                raise UsageError(
                    f"{option(name)}: invalid choice {value!r} (choose from {', '.join(allowed)})"
                )
        check_chances(self.slip, self.drag)
        if self.max_steps is not None and not 1 <= self.max_steps <= MAX_STEPS_LIMIT:
            raise UsageError(
                f"--max-steps: must be between 1 and {MAX_STEPS_LIMIT}, got {self.max_steps}"
            )
        if self.kind == "gripper":
            self._check_gripper()
        elif self.reach_shaping or self.carry_shaping:
            name = "reach_shaping" if self.reach_shaping else "carry_shaping"
            raise UsageError(f"{option(name)}: a shaping term of the gripper world (--world "
                             "gripper)")  # fmt: skip

    def _check_gripper(self) -> None:
        """What the gripper world does not have (yet): one line naming the option."""
        refused = (
            ("rules", self.rules not in (None, "physical"), "has physical rules only"),
            ("mask", self.mask not in (None, "none"), "has no action mask"),
            ("slip", self.slip > 0, "has no slips"),
            ("drag", self.drag > 0, "has no drag"),
            ("reward_mode", self.reward_mode != "per_step", "pays per step only"),
            ("structures", self.structures is not None, "trains on one structure"),
        )
        for name in ("reach_shaping", "carry_shaping"):
            value = getattr(self, name)
            if not 0.0 <= value < float("inf"):  # also refuses nan
                raise UsageError(f"{option(name)}: must be a weight of at least 0, got {value}")
        for name, bad, what in refused:
            if bad:
                raise UsageError(f"{option(name)}: the gripper world {what}")

    def load(self) -> Structure:
        """The structure (validated under the rules; the reference's when not yet decided)."""
        return load(self.structure, rules=self.rules or "reference")

    def resolved(self, rules: Rules, mask: Mask) -> World:
        """The world with every field decided: ``rules`` and ``mask`` where not given, the
        structure's time limit where not given (a distribution's structures keep their own),
        the structure or distribution loaded and validated."""
        self.check()
        if self.kind == "gripper":  # its rules and mask are the world's, not a preset's
            rules, mask = "physical", "none"
        world = dataclasses.replace(self, rules=self.rules or rules, mask=self.mask or mask)
        structure = world.load()
        steps = world.max_steps
        if world.structures is not None:
            from reverse_rl.distributions import parse

            parse(world.structures, rules=world.rules or "reference")
        elif steps is None:
            steps = self.default_max_steps(structure.n_bricks)
        return dataclasses.replace(world, max_steps=steps)

    def default_max_steps(self, n_bricks: int) -> int:
        """The time limit of a structure of ``n_bricks`` bricks in this world: the brick
        world's (:func:`~reverse_rl.structures.default_max_steps`), or the gripper world's,
        whose every brick takes tens of moves."""
        if self.kind == "gripper":
            from reverse_rl.gripper.types import default_max_steps as gripper_max_steps

            return gripper_max_steps(n_bricks)
        return default_max_steps(n_bricks)


WORLD = "world."
"""The prefix of the world's field paths in a run's config, which their options do not
carry."""


OPTION_NAMES = {"kind": "world"}
"""The world's fields whose option has another name (``World.kind`` is ``--world``)."""


def option(dotted: str) -> str:
    """The option of a field path: ``ppo.learning_rate`` -> ``--ppo.learning-rate``,
    ``world.slip`` (or ``slip``) -> ``--slip``, ``world.kind`` -> ``--world``."""
    name = dotted.removeprefix(WORLD)
    return "--" + OPTION_NAMES.get(name, name).replace("_", "-")


def field_of_option(name: str) -> str:
    """The world's field that an option's name (``_`` for ``-``) names: ``world`` ->
    ``kind``; other names are their fields'."""
    return {v: k for k, v in OPTION_NAMES.items()}.get(name, name)


def check_chances(slip: float | None, drag: float | None) -> None:
    """``--slip`` and ``--drag``, where given, are chances: in [0, 1]."""
    for name, value in (("slip", slip), ("drag", drag)):
        if value is not None and not 0.0 <= value <= 1.0:  # also refuses nan
            raise UsageError(f"{option(name)}: must be a chance between 0 and 1, got {value}")
