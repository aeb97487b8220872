"""Rule sets: the named switches that make one brick world differ from another.

A rule set is a value, never a branch on a name: every switch is a field that
the rule functions (``reverse_rl.env.rules``), the structure validator and the
pictures read, each in one place. A new rule is a new field with one
implementation; a new rule set is a new value, e.g.
``dataclasses.replace(PHYSICAL, name="lenient", forbid_overlaps=False)``.

A leaf module, free of JAX, so structures and the command line can check rule
sets before anything heavy is imported. ``reverse_rl.env.rules`` re-exports it.
"""

from __future__ import annotations

import dataclasses
from typing import Any


@dataclasses.dataclass(frozen=True)
class RuleSet:
    """The switches of one rule set; frozen and hashable, so an environment that
    holds one stays a valid static argument of ``jax.jit``."""

    name: str
    """What runs, configs and the command line call it."""
    placement_needs_support: bool
    """A brick can only be placed on a brick already in the structure (the base or
    a connected brick). Without it, a brick may also go onto a brick that is still
    loose, as in the published environment."""
    forbid_overlaps: bool
    """Two bricks may not share studs in a layer: a target structure with
    overlapping bricks is invalid, and the feasible mask refuses a placement that
    would overlap a brick already in the new brick's layer. Without it overlaps
    are a validation warning and bricks pass through each other."""
    disassembly_extra_step: bool
    """A disassembly episode ends one decision after its last removal (the agent
    acts once more at the empty structure, for no reward), as in the published
    environment. Without it, the last removal terminates the episode, so the
    terminal state is recorded in the transition."""
    held_by_studs: bool = False
    """A brick is held by every brick of the layer below whose studs it covers, not
    only by its parent: a removal needs no brick resting on it (any brick of the
    layer above over its footprint), a placement needs nothing above its footprint
    (a brick cannot slide in under an overhang), and a dragged removal takes off
    everything resting on the brick, transitively. Without it only a brick's
    children rest on it, as in the published environment."""

    def disassembly_ends(self, was_empty: Any, is_empty: Any) -> Any:
        """Whether a disassembly step ends the episode, from whether nothing was
        connected before it (``was_empty``) and after it (``is_empty``): the one
        place that decides when a disassembly is over. Booleans of any kind
        (Python, numpy, traced JAX)."""
        return was_empty if self.disassembly_extra_step else is_empty


REFERENCE = RuleSet(
    name="reference",
    placement_needs_support=False,
    forbid_overlaps=False,
    disassembly_extra_step=True,
)
"""Exactly the published environment (used to reproduce the paper)."""

PHYSICAL = RuleSet(
    name="physical",
    placement_needs_support=True,
    forbid_overlaps=True,
    disassembly_extra_step=False,
    held_by_studs=True,
)
"""The same world with what a real assembly has."""

_BY_NAME = {rules.name: rules for rules in (REFERENCE, PHYSICAL)}

RULE_SETS: tuple[str, ...] = tuple(_BY_NAME)
"""Names of the predefined rule sets, for command-line choices."""


def rule_set(rules: str | RuleSet) -> RuleSet:
    """The rule set named ``rules``; a :class:`RuleSet` is returned as it is.

    Raises ``ValueError`` in one line for an unknown name."""
    if isinstance(rules, RuleSet):
        return rules
    if isinstance(rules, str) and rules in _BY_NAME:
        return _BY_NAME[rules]
    raise ValueError(f"unknown rules {rules!r}; choose one of {', '.join(RULE_SETS)}")
