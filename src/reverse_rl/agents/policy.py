"""What a saved policy is: its action head and network, and how to rebuild both.

:class:`PolicySpec` names the head kind and the network (the MLP actor-critic of
:mod:`~reverse_rl.agents.networks` or the entity network of
:mod:`~reverse_rl.agents.entity`) with their sizes; every learner describes its policy by
one, and a checkpoint stores it beside the parameters.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from reverse_rl.agents.config import CONTINUOUS_HEADS, PPOConfig
from reverse_rl.agents.entity import EntityActorCritic
from reverse_rl.agents.gaussian import GaussianHead
from reverse_rl.agents.heads import ActionHead, make_head
from reverse_rl.agents.mixture import GaussianMixtureHead
from reverse_rl.agents.networks import ActorCritic
from reverse_rl.agents.squashed import SquashedActor, TanhGaussianHead
from reverse_rl.env.base import BrickEnv
from reverse_rl.env.rules import GOAL_FEATURES

__all__ = ["BOX_HEADS", "PolicySpec", "check_fits", "world_shape"]

BOX_HEADS: dict[str, type[GaussianHead] | type[GaussianMixtureHead]] = {
    "gaussian": GaussianHead,
    "gaussian-mixture": GaussianMixtureHead,
}
"""The head class of each of PPO's heads over points of a box
(:data:`~reverse_rl.agents.config.CONTINUOUS_HEADS`)."""


def world_shape(env: Any) -> tuple[int | None, int]:
    """``(features, action_size)`` of a policy for ``env``: ``(None, 3)`` in the brick world
    (its observation follows from the bricks and the network, see
    :attr:`PolicySpec.feature_size`), the environment's own ``feature_size`` and
    ``action_size`` in any other world (the gripper world, a user's)."""
    if isinstance(env, BrickEnv):
        return None, 3
    return int(env.feature_size), int(env.action_size)


def check_fits(head: str, network: str, env: Any) -> None:
    """``ValueError`` in one line where a policy of ``head`` and ``network`` cannot act in
    ``env``: the brick world's actions are triples for the discrete heads, any other
    world's are points of a box for the ``gaussian`` and ``gaussian-mixture`` heads (with
    the mlp network); the entity networks read the brick world's goal-conditioned
    observation."""
    if not isinstance(env, BrickEnv):
        if head not in CONTINUOUS_HEADS or network != "mlp":
            raise ValueError(f"a world with continuous actions needs the gaussian head (or "
                             f"gaussian-mixture) and the mlp network, not {head} and "
                             f"{network}")  # fmt: skip
        return
    if head in CONTINUOUS_HEADS:
        raise ValueError(f"the {head} head is for continuous actions (--world gripper); the "
                         "brick world's actions are triples")  # fmt: skip
    if network != "mlp" and not env.goal_in_obs:
        raise ValueError(f"the {network} network reads the goal: the environment needs "
                         "goal_in_obs")  # fmt: skip


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """What it takes to rebuild a saved policy: its head and network shape."""

    head: str
    """Action head kind: one of PPO's (:data:`~reverse_rl.agents.config.HEADS`), or
    ``tanh-gaussian``, SAC's actor (:mod:`reverse_rl.agents.squashed`)."""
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
    features: int | None = None
    """Length of the observation where the world fixes it (the gripper world, a user's
    world); None in the brick world, where it follows from ``max_bricks`` and the network."""
    action_size: int = 3
    """The action's length: the Gaussian heads' dimensions (the brick heads' triples: 3)."""

    @classmethod
    def of(
        cls, config: PPOConfig, max_bricks: int, features: int | None = None, action_size: int = 3
    ) -> PolicySpec:
        """The spec of a learner trained with ``config`` on ``max_bricks`` bricks, in a
        world of ``features`` observations and ``action_size`` actions (:func:`world_shape`)."""
        return cls(config.head, max_bricks, tuple(config.hidden), config.activation,
                   config.network, features, action_size)  # fmt: skip

    @property
    def any_size(self) -> bool:
        """Whether the parameters fit every number of bricks (the entity networks')."""
        return self.network != "mlp"

    @property
    def feature_size(self) -> int:
        """Length of the observation the network reads: 3 numbers per brick, 6 with the
        goal (the entity networks read the goal-conditioned observation); the world's own
        where it fixes one (:attr:`features`)."""
        if self.features is not None:
            return self.features
        return (GOAL_FEATURES if self.any_size else 3) * self.max_bricks

    def resized(self, max_bricks: int) -> PolicySpec:
        """The same policy at another size (for networks of :attr:`any_size`)."""
        if not self.any_size and max_bricks != self.max_bricks:
            raise ValueError(f"an {self.network} policy is built for {self.max_bricks} bricks")
        return dataclasses.replace(self, max_bricks=max_bricks)

    def build(self) -> tuple[ActorCritic, ActionHead]:
        """The network and head."""
        if self.head in (*BOX_HEADS, "tanh-gaussian") and self.network != "mlp":
            raise ValueError(f"the {self.head} head needs the mlp network, not {self.network}")
        if self.head in BOX_HEADS:
            box = BOX_HEADS[self.head](action_size=self.action_size)
            return ActorCritic(box.num_logits, self.hidden, self.activation,
                               free_logits=box.free_logits), box  # fmt: skip
        if self.head == "tanh-gaussian":  # SAC's actor (reverse_rl.agents.sac)
            squashed = TanhGaussianHead(action_size=self.action_size)
            return SquashedActor(squashed.num_logits, self.hidden, self.activation), squashed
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
