"""The learners' hyper-parameters: plain frozen dataclasses, importable without JAX.

The command line, run folders and presets build and save these; the trainers in
:mod:`reverse_rl.agents.ppo`, :mod:`reverse_rl.agents.rrl` and :mod:`reverse_rl.agents.sac`
read them.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Literal

# SAC's config is defined in its own module and re-exported, so that every learner's
# config is imported from this one.
from reverse_rl.agents.sac_config import SACConfig as SACConfig
from reverse_rl.agents.sac_config import assembly_sac as assembly_sac
from reverse_rl.agents.sac_config import parse_ent_coef as parse_ent_coef

# The choices of each field, declared once beside it: the command line shows them, a saved
# config is checked against them (``from_dict``) and ``validate`` reads them from here.
Head = Literal["factorized", "joint", "autoregressive", "brick", "brick-conditioned", "gaussian",
               "gaussian-mixture"]  # fmt: skip
"""Action heads (see :mod:`reverse_rl.agents.heads`; for continuous actions, ``gaussian``:
:mod:`reverse_rl.agents.gaussian`, ``gaussian-mixture``: :mod:`reverse_rl.agents.mixture`)."""
AssemblyHead = Literal["joint", "autoregressive", "factorized", "brick-conditioned", "gaussian",
                       "gaussian-mixture"]  # fmt: skip
"""Heads that give all three branches of an assembly action."""
DisassemblyHead = Literal["factorized", "brick", "joint", "autoregressive", "gaussian",
                          "gaussian-mixture"]  # fmt: skip
"""Heads a disassembly learner may use."""
AssemblyUpdate = Literal["ppo", "awr", "bc", "sac"]
"""How Reverse RL trains assembly on reversed experience."""
Reversal = Literal["corrected", "reference"]
"""Reverse RL's reversal: the corrected one, or the published one (an ablation)."""
SideChannel = Literal["every_step", "removals", "every_step_reset"]
"""What the published reversal's side channel reported (:attr:`RRLSettings.side_channel`)."""
Network = Literal["mlp", "entity", "entity-studs", "entity-state"]
"""Actor-critic networks (see :class:`reverse_rl.agents.policy.PolicySpec`)."""
Timeouts = Literal["bootstrap", "terminal"]
"""What a learner makes of an episode cut by the step limit (:attr:`PPOConfig.timeouts`)."""
Activation = Literal["tanh", "relu"]
"""Hidden activations."""
PriorFilter = Literal["check", "learned"]
"""Which reversed steps a SAC assembly learner's prior buffer takes
(:attr:`RRLSettings.prior_filter`)."""

HEADS: tuple[str, ...] = typing.get_args(Head)
ASSEMBLY_HEADS: tuple[str, ...] = typing.get_args(AssemblyHead)
DISASSEMBLY_HEADS: tuple[str, ...] = typing.get_args(DisassemblyHead)
ASSEMBLY_UPDATES: tuple[str, ...] = typing.get_args(AssemblyUpdate)
REVERSALS: tuple[str, ...] = typing.get_args(Reversal)
SIDE_CHANNELS: tuple[str, ...] = typing.get_args(SideChannel)
NETWORKS: tuple[str, ...] = typing.get_args(Network)
TIMEOUTS: tuple[str, ...] = typing.get_args(Timeouts)
ACTIVATIONS: tuple[str, ...] = typing.get_args(Activation)
PRIOR_FILTERS: tuple[str, ...] = typing.get_args(PriorFilter)

CONTINUOUS_HEADS: tuple[str, ...] = ("gaussian", "gaussian-mixture")
"""The heads over points of a box (a world with continuous actions: the gripper world);
every other head is over the brick world's triples."""
MIXTURE_COMPONENTS = 4
"""Gaussians in the ``gaussian-mixture`` head (:mod:`reverse_rl.agents.mixture`)."""


def _check_choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Hyper-parameters of one PPO learner. Defaults are Stable-Baselines3's."""

    total_timesteps: int = 100_000
    """Environment steps to train for; rounded up to whole rollouts, as SB3 does."""
    num_envs: int = 1
    """Environments stepped in parallel per rollout."""
    num_steps: int = 2048
    """Steps per environment per rollout (SB3's ``n_steps``)."""
    minibatch_size: int = 64
    """Samples per gradient step (SB3's ``batch_size``); must divide the rollout."""
    update_epochs: int = 10
    """Passes over each rollout (SB3's ``n_epochs``)."""
    learning_rate: float = 3e-4
    """Adam step size."""
    anneal_lr: bool = False
    """Decay the step size linearly to 0 over the run."""
    adam_eps: float = 1e-5
    """Adam's epsilon (SB3 sets 1e-5, not Adam's usual 1e-8)."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE's lambda."""
    clip_eps: float = 0.2
    """PPO's ratio clipping range."""
    ent_coef: float = 0.0
    """Weight of the entropy bonus."""
    vf_coef: float = 0.5
    """Weight of the value loss."""
    max_grad_norm: float = 0.5
    """Clip the global gradient norm (actor and critic together) to this."""
    normalize_advantages: bool = True
    """Standardize advantages within each minibatch."""
    timeouts: Timeouts = "bootstrap"
    """An episode cut by the step limit: ``bootstrap`` (its last step is bootstrapped
    with the value of its true final observation) or ``terminal`` (the limit is treated
    as a termination, as the published runs did: SB3 1.6.2 never saw a time limit
    through gym_unity). Only a learner's own rollouts have time limits; Reverse RL's
    reversed assembly segments never end at one, so its assembly learner is unaffected."""
    eval_on_train_env: int = 0
    """Every this many steps of each training environment, reset it as an evaluation on it
    would (0: never). The published runs evaluated on their training environment
    (``EvalCallback(env)``, every 1000 steps; reference README, detail 2): each evaluation
    left it at a fresh episode while the learner acted next on the observation from
    before, and under the published reversal it also moved the side channel's last
    removal (see :func:`reverse_rl.agents.rrl.published.stale_augmentation`)."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the actor and of the critic (separate networks)."""
    activation: Activation = "tanh"
    """Hidden activation: ``tanh`` or ``relu``."""
    head: Head = "factorized"
    """Action head: ``factorized`` (SB3 MultiDiscrete), ``joint``, ``autoregressive``, ``brick``
    or ``brick-conditioned`` (autoregressive, positions read per brick: for large ``N``);
    ``gaussian`` or ``gaussian-mixture`` (several Gaussians, for data of several modes) for
    a world with continuous actions (the gripper world)."""
    network: Network = "mlp"
    """Actor-critic: ``mlp`` (SB3's layout, over the flat observation) or ``entity`` (a
    graph network over one token per brick with pointer heads, reading the goal in the
    observation, for any number of bricks; heads ``autoregressive`` or ``brick``).
    ``entity-studs`` also relates bricks that cover each other's studs in the goal (what
    the order of placements hangs on under ``physical`` rules); ``entity-state`` is the
    entity network blind to the goal."""
    eval_episodes: int = 10
    """Deterministic episodes of the final evaluation."""

    @property
    def batch_size(self) -> int:
        """Samples per rollout: ``num_envs * num_steps``."""
        return self.num_envs * self.num_steps

    @property
    def num_minibatches(self) -> int:
        """Gradient steps per epoch."""
        return self.batch_size // self.minibatch_size

    @property
    def num_updates(self) -> int:
        """Rollouts (and updates) in the run."""
        return max(1, math.ceil(self.total_timesteps / self.batch_size))

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field whose value cannot work."""
        positive = ("total_timesteps", "num_envs", "num_steps", "minibatch_size", "update_epochs",
                    "eval_episodes")  # fmt: skip
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.batch_size % self.minibatch_size:
            raise ValueError(
                f"minibatch_size {self.minibatch_size} must divide num_envs * num_steps "
                f"= {self.batch_size}"
            )
        for name in ("learning_rate", "adam_eps", "clip_eps", "max_grad_norm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("gamma", "gae_lambda"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.ent_coef < 0 or self.vf_coef < 0:
            raise ValueError("ent_coef and vf_coef must be non-negative")
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ValueError(f"hidden must be positive widths, got {self.hidden}")
        _check_choice("activation", self.activation, ACTIVATIONS)
        _check_choice("head", self.head, HEADS)
        _check_choice("network", self.network, NETWORKS)
        _check_choice("timeouts", self.timeouts, TIMEOUTS)
        if self.network != "mlp" and self.head not in ("autoregressive", "brick"):
            raise ValueError(
                f"the {self.network} network's pointer heads are autoregressive or brick, "
                f"got head {self.head!r}"
            )
        if self.eval_on_train_env < 0:
            raise ValueError(
                f"eval_on_train_env must be 0 (never) or positive, got {self.eval_on_train_env}"
            )


@dataclasses.dataclass(frozen=True)
class RRLSettings:
    """Reverse RL's own settings: how the reversal trains assembly, beside the PPO config
    both learners share (a run's ``--rrl.*`` options; :class:`RRLConfig` adds the PPO one)."""

    disassembly_head: DisassemblyHead = "factorized"
    """Disassembly action head: ``factorized`` (the paper's three branches) or ``brick``;
    ``gaussian`` or ``gaussian-mixture`` in a world with continuous actions."""
    assembly_head: AssemblyHead = "joint"
    """Assembly action head: ``joint`` (the corrected method's: one categorical over every
    ``(brick, target, position)``), ``autoregressive``, ``brick-conditioned`` (the chain with
    positions read per brick, 7x fewer output weights: the fast preset's above
    :data:`~reverse_rl.experiments.presets.FAST_JOINT_MAX_BRICKS` bricks) or ``factorized``
    (the paper's three independent branches, which mix the branches of different correct
    placements); in a world with continuous actions ``gaussian`` or ``gaussian-mixture``
    (a mixture of Gaussians, for reversed data of several modes)."""
    assembly_update: AssemblyUpdate = "awr"
    """How reversed experience trains assembly: ``awr`` (advantage-weighted regression,
    the corrected method's), ``ppo`` (the paper's clipped surrogate on GAE advantages),
    ``bc`` (cloning) or ``sac`` (a world with continuous actions: a SAC learner, the run's
    ``--sac.*`` config, acting in the assembly world, with the reversed transitions in a
    second replay buffer beside its own: :mod:`reverse_rl.agents.rrl.offpolicy`)."""
    reversal: Reversal = "corrected"
    """``corrected`` (per episode, sanitized, own log-probabilities) or ``reference``
    (the published update, kept as an ablation)."""
    side_channel: SideChannel = "every_step"
    """Under the ``reference`` reversal, what the simulator's side channel reported, whose
    last values the published code wrote into branches 1 and 2 of every stored action:
    ``every_step`` (each action's own target and position, then a removal's connection,
    so a failed removal keeps its sampled branches: what the published runs' saved
    buffers show) or ``removals`` (only removals, so a failed removal gets the last
    removal's values: what the committed ``RLAgent.cs`` does), or ``every_step_reset``
    (``every_step``, and the reset after an episode's end, at completion or at the time
    limit, sends ``(0, 0)`` before that last step is stored, so it stores ``(0, 0)``: what
    the 10-brick published runs' buffers show, ``benchmarks/published_buffers.py``)."""
    awr_beta: float = 1.0
    """AWR temperature on standardized advantages."""
    awr_max_weight: float = 20.0
    """AWR's clip on ``exp(advantage / beta)``."""
    repairs: bool = False
    """Corrected reversal only: beside every kept reversed placement, learn the same
    placement slipped (where the assembly world's slip would land it) and its repair
    ``(b, b, 0)`` back to the state before it
    (:func:`~reverse_rl.agents.rrl.corrected.repair_rollout`).
    A reversed disassembly never contains a slip or a repair; these steps are assembly
    transitions the assembly world's rules produce and the reversal checks. Only a world
    with slips allows a repair: with ``slip = 0`` every repair step carries weight 0."""
    finetune: int = 0
    """Environment steps of forward fine-tuning (0: none). After the reversed updates, the
    assembly learner acts in the assembly world for this many steps (rounded up to whole
    rollouts of ``ppo.batch_size``) and takes a PPO update on each of its own rollouts
    (:mod:`reverse_rl.agents.rrl.finetune`); the disassembly learner rests."""
    finetune_episode_steps: int = 50
    """Decisions after which a fine-tuning training episode is cut (bootstrapped) and the
    environment reset, where the world's own limit is longer (0: the world's). A policy
    stuck at a brick that slipped would otherwise spend most of a rollout repeating
    placements that do nothing; evaluations keep the world's limit."""
    finetune_reversed: bool = True
    """During fine-tuning, follow each PPO update of assembly by an update on the last
    disassembly rollout, reversed again under the current assembly critic, with the loss
    ``assembly_update`` names (the reversed data kept as an auxiliary loss)."""
    own_repairs: bool = False
    """During fine-tuning (with ``finetune_reversed``), learn, beside the reversed data, the
    repair ``(b, b, 0)`` of every placement of the learner's own rollout that did not land
    where the world's rules without effects put it
    (:func:`~reverse_rl.agents.rrl.corrected.observed_repairs`). It is told nothing about
    the world's effects: it sees where its placements really landed. The effect-blind
    counterpart of ``repairs``, which makes the slips from the effect model instead."""
    potential_shaping: float = 0.0
    """With ``assembly_update`` ``sac``: the weight ``w`` of a learned potential's shaping
    of the assembly learner's rewards, TR-DRL-style (:mod:`reverse_rl.agents.rrl.potential`;
    0: none). A sigmoid MLP ``phi`` is regressed to the progress along every reversed
    episode that reaches the assembled state, and every transition of every SAC batch (own
    and reversed) is paid ``w * (gamma * phi(s') - phi(s))`` beside its reward, with
    ``phi`` 0 after a termination."""
    potential_steps: int = 10
    """Adam steps of the potential's regression per update, each on ``sac.batch_size``
    states drawn from its ring (none while the ring is empty)."""
    potential_buffer: int = 100_000
    """States of reversed successes, with their progress targets, that the potential's
    ring holds (the oldest are overwritten); at least one rollout, ``ppo.batch_size``."""
    prior_filter: PriorFilter = "check"
    """With ``assembly_update`` ``sac``: which reversed steps enter the prior buffer.
    ``check``: those the reversal's own check replays in the assembly world. ``learned``:
    TR-DRL's dynamics-consistency filter instead, world-free: the check is skipped and a
    forward model trained on the assembly learner's own transitions keeps a reversed step
    where its predicted next observation is within ``filter_threshold`` of the reversed one
    (:mod:`reverse_rl.agents.rrl.consistency`); needs a world whose reversal can skip its
    check (the gripper world's)."""
    filter_threshold: float = 0.01
    """``prior_filter`` ``learned``: the largest error of the forward model's prediction,
    per feature as a fraction of that feature's range in the learner's own buffer, at which
    a reversed step is still kept (TR-DRL's default)."""
    model_steps: int = 10
    """``prior_filter`` ``learned``: Adam steps of the forward model per update, each on
    ``sac.batch_size`` of the assembly learner's own transitions."""

    def validate_settings(self) -> None:
        """Raise ``ValueError`` naming the first field whose value cannot work."""
        _check_choice("disassembly_head", self.disassembly_head, DISASSEMBLY_HEADS)
        if self.assembly_head not in ASSEMBLY_HEADS:
            raise ValueError(
                f"assembly_head must be one of {', '.join(ASSEMBLY_HEADS)} (an assembly "
                f"action needs all three branches), got {self.assembly_head!r}"
            )
        _check_choice("assembly_update", self.assembly_update, ASSEMBLY_UPDATES)
        _check_choice("reversal", self.reversal, REVERSALS)
        _check_choice("side_channel", self.side_channel, SIDE_CHANNELS)
        if not self.awr_beta > 0 or not self.awr_max_weight > 0:
            raise ValueError("awr_beta and awr_max_weight must be positive")
        if self.finetune < 0:
            raise ValueError(f"finetune must be 0 (none) or positive, got {self.finetune}")
        if self.finetune_episode_steps < 0:
            raise ValueError(
                f"finetune_episode_steps must be 0 (the world's) or positive, "
                f"got {self.finetune_episode_steps}"
            )
        if self.repairs and self.reversal != "corrected":
            raise ValueError("repairs need the corrected reversal")
        if self.finetune and self.reversal != "corrected":
            raise ValueError("finetune needs the corrected reversal")
        if self.own_repairs and not (self.finetune and self.finetune_reversed):
            raise ValueError("own_repairs learns from fine-tuning's rollouts: it needs "
                             "finetune > 0 and finetune_reversed")  # fmt: skip
        self._validate_trdrl()

    def _validate_trdrl(self) -> None:
        """The TR-DRL-style options (shaping and learned filter of the SAC assembly learner)."""
        _check_choice("prior_filter", self.prior_filter, PRIOR_FILTERS)
        if not (self.potential_shaping >= 0 and math.isfinite(self.potential_shaping)):
            raise ValueError(f"potential_shaping must be 0 (none) or a positive number, "
                             f"got {self.potential_shaping}")  # fmt: skip
        for name in ("potential_steps", "potential_buffer", "model_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if not (self.filter_threshold > 0 and math.isfinite(self.filter_threshold)):
            raise ValueError(f"filter_threshold must be a positive number, "
                             f"got {self.filter_threshold}")  # fmt: skip
        used = [
            name
            for name, on in (
                ("potential_shaping", self.potential_shaping > 0),
                ("prior_filter", self.prior_filter != "check"),
            )
            if on
        ]
        if used and self.assembly_update != "sac":
            raise ValueError(
                f"{used[0]} shapes or filters the SAC assembly learner's replay: "
                f"it needs assembly_update 'sac', got {self.assembly_update!r}"
            )


@dataclasses.dataclass(frozen=True)
class RRLConfig(RRLSettings):
    """Reverse RL: one PPO config for both learners, and how the reversal trains assembly."""

    ppo: PPOConfig = dataclasses.field(default_factory=lambda: PPOConfig(total_timesteps=50_000))
    """Rollouts and optimization of both learners (the paper uses one set for both)."""

    @classmethod
    def of(cls, settings: RRLSettings, ppo: PPOConfig) -> RRLConfig:
        """Reverse RL with ``settings`` and ``ppo`` as both learners' PPO config."""
        fields = {f.name: getattr(settings, f.name) for f in dataclasses.fields(RRLSettings)}
        return cls(ppo=ppo, **fields)

    @property
    def settings(self) -> RRLSettings:
        """Its :class:`RRLSettings` (everything but ``ppo``)."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(RRLSettings)}
        return RRLSettings(**fields)

    @property
    def reverse_updates(self) -> int:
        """Rollouts of disassembly, each reversed into an update of assembly."""
        return self.ppo.num_updates

    @property
    def finetune_updates(self) -> int:
        """Rollouts of the assembly learner in the assembly world (0 without fine-tuning)."""
        return math.ceil(self.finetune / self.ppo.batch_size) if self.finetune else 0

    @property
    def num_updates(self) -> int:
        """Updates in the run: the reversed ones, then the fine-tuning ones; each collects
        one rollout of ``ppo.batch_size`` environment steps."""
        return self.reverse_updates + self.finetune_updates

    @property
    def eval_episodes(self) -> int:
        """Deterministic episodes of each final evaluation."""
        return self.ppo.eval_episodes

    def learner_config(self, direction: str) -> PPOConfig:
        """The PPO config of one learner: the shared one with its head."""
        head = self.disassembly_head if direction == "disassembly" else self.assembly_head
        network = self.ppo.network
        if network in ("entity", "entity-studs") and direction == "disassembly":
            network = "entity-state"  # taking apart needs no target: the same encoder, blind
        return dataclasses.replace(self.ppo, head=head, network=network)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field whose value cannot work."""
        self.ppo.validate()
        if self.ppo.network != "mlp":
            for direction in ("disassembly", "assembly"):
                self.learner_config(direction).validate()
        self.validate_settings()
        if self.potential_shaping > 0 and self.potential_buffer < self.ppo.batch_size:
            raise ValueError(f"potential_buffer {self.potential_buffer} must hold one rollout "
                             f"(ppo.batch_size = {self.ppo.batch_size})")  # fmt: skip
