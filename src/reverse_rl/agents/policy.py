"""What a saved policy is: its action head and network, and how to rebuild both.

:class:`PolicySpec` names the head kind and the network (the MLP actor-critic of
:mod:`~reverse_rl.agents.networks` or the entity network of
:mod:`~reverse_rl.agents.entity`) with their sizes; every learner describes its policy by
one, and a checkpoint stores it beside the parameters.
"""

from __future__ import annotations

import dataclasses

from reverse_rl.agents.config import PPOConfig
from reverse_rl.agents.entity import EntityActorCritic
from reverse_rl.agents.heads import ActionHead, make_head
from reverse_rl.agents.networks import ActorCritic
from reverse_rl.env.rules import GOAL_FEATURES

__all__ = ["PolicySpec"]


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """What it takes to rebuild a saved policy: its head and network shape."""

    head: str
    """Action head kind."""
    max_bricks: int
    """``N`` the policy was built for (fixes its input and output sizes)."""
    hidden: tuple[int, ...]
    """Hidden widths."""
    activation: str
    """Hidden activation."""
    network: str = "mlp"
    """``mlp`` (:class:`ActorCritic`), ``entity`` (the per-brick graph network of
    :mod:`reverse_rl.agents.entity`, reading the goal-conditioned observation) or
    ``entity-studs`` (the same, relating bricks that cover each other's studs in the
    goal) or ``entity-state`` (the entity network blind to the goal columns)."""

    @classmethod
    def of(cls, config: PPOConfig, max_bricks: int) -> PolicySpec:
        """The spec of a learner trained with ``config`` on ``max_bricks`` bricks."""
        return cls(config.head, max_bricks, tuple(config.hidden), config.activation,
                   config.network)  # fmt: skip

    @property
    def any_size(self) -> bool:
        """Whether the parameters fit every number of bricks (the entity networks')."""
        return self.network != "mlp"

    @property
    def feature_size(self) -> int:
        """Length of the observation the network reads: 3 numbers per brick, 6 with the
        goal (the entity networks read the goal-conditioned observation)."""
        return (GOAL_FEATURES if self.any_size else 3) * self.max_bricks

    def resized(self, max_bricks: int) -> PolicySpec:
        """The same policy at another size (for networks of :attr:`any_size`)."""
        if not self.any_size and max_bricks != self.max_bricks:
            raise ValueError(f"an {self.network} policy is built for {self.max_bricks} bricks")
        return dataclasses.replace(self, max_bricks=max_bricks)

    def build(self) -> tuple[ActorCritic, ActionHead]:
        """The network and head."""
        head = make_head(self.head, self.max_bricks)
        if self.network in ("entity", "entity-studs", "entity-state"):
            entity = EntityActorCritic(
                head.num_logits, self.hidden, self.activation, head=self.head,
                use_goal=self.network != "entity-state", studs=self.network == "entity-studs",
            )  # fmt: skip
            return entity, head
        if self.network != "mlp":
            raise ValueError(f"unknown network {self.network!r}; choose mlp, entity, "
                             "entity-studs or entity-state")  # fmt: skip
        return ActorCritic(head.num_logits, self.hidden, self.activation), head
