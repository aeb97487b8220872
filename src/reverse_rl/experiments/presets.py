"""Named training presets, as data: one :class:`Preset` value each, in :data:`PRESETS`.

A preset says what a run trains with when its options do not: the environment's rule
set and mask, the PPO hyper-parameters, the step budgets and Reverse RL's learners.
Where that depends on the world (the structure's size, slips, a distribution), the rule
is one function of the :class:`~reverse_rl.world.World`, stated once here.

``paper`` is the reference's training exactly (see ``reference/README.md``):
Stable-Baselines3 PPO defaults, which are :class:`PPOConfig`'s defaults, no
action mask, the reference rules, the paper's step budgets, and its protocol
(:data:`PAPER_PROTOCOL`: time limits as terminations, evaluations on the training
environment). ``fast`` trades
fidelity for wall-clock time: many environments, larger minibatches, a
feasible-action mask and an autoregressive head.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

from reverse_rl.agents.config import CONTINUOUS_HEADS, PPOConfig, RRLSettings, SACConfig
from reverse_rl.world import WORLD, World

PAPER_BUDGETS = {("ppo", 5): 100_000, ("ppo", None): 250_000, ("rrl", None): 50_000}
"""The paper's environment steps per run: direct PPO 100k on 5 bricks and 250k on
larger structures; Reverse RL 50k on every structure."""

PAPER_PROTOCOL: dict[str, Any] = {"timeouts": "terminal", "eval_on_train_env": 1000}
"""How the published runs treated time limits and evaluations (reference README,
details 1 and 2): gym_unity reported a cut episode as done, so SB3 1.6.2 never
bootstrapped it, and the ``EvalCallback`` evaluated on the training environment every
1000 steps, resetting it under the learner."""

FAST_FIELDS: dict[str, Any] = {
    "num_envs": 16,
    "num_steps": 128,
    "minibatch_size": 512,
    "update_epochs": 4,
    "learning_rate": 1e-3,
    "head": "joint",
}
"""The ``fast`` preset's :class:`PPOConfig` fields (its environment: the reference rules
and the feasible mask); fields not named keep PPOConfig's defaults. Tuned on 10-brick assembly (8
seeds): the joint head over feasible actions solved every seed by 55k steps, where the
factorized head (whose per-branch masks still allow infeasible triples) solved none by
50k and the autoregressive head was as good but 40% slower."""

FAST_BUDGETS = {"ppo": 60_000, "rrl": 10_000}
"""The fast preset's environment steps per run (Reverse RL's: the least, see
:func:`fast_rrl_budget`). Reverse RL's assembly policy is solved after its first update
there: a masked disassembly policy removes a brick every step, so every reversed step is
a correct placement."""

FAST_RRL_STEPS_PER_BRICK = 1_000
"""Reverse RL's fast budget per brick of the structure (:func:`fast_rrl_budget`)."""

FAST_JOINT_MAX_BRICKS = 25
"""The largest structure the fast preset gives the joint head; larger ones get the
``brick-conditioned`` chain, whose output layer has ``N + N * N + 7 N`` logits instead of
``7 N * N`` (70,000 at 100 bricks, where one run of 2 updates and 1 seed with the joint
head took 183 s on a shared 2-core CPU). Up to 25 bricks the joint head is kept: with it
every run of ``rrl reproduce scaling`` at 5, 10 and 25 bricks was built."""


def fast_rrl_budget(bricks: int) -> int:
    """The fast preset's Reverse RL steps for a structure of ``bricks`` bricks:
    ``FAST_RRL_STEPS_PER_BRICK`` per brick, at least ``FAST_BUDGETS["rrl"]``.

    A larger structure has more partial assemblies for the assembly policy to get right:
    its first full assembly comes after one update at every size, but it then often falls
    a brick short for a while, and the steps until it stays built grew from 3k (median,
    5 bricks) to 7k (10) and 19k (25, at most 21k; ``rrl reproduce scaling``, 12 runs
    each). At the flat 10k a random 15-brick structure was built in 2 of 8 seeds, at 40k
    random 15- and 40-brick ones in 8 of 8. Structures of up to 10 bricks keep the flat
    budget (Table 1's fast runs are unchanged)."""
    return max(FAST_BUDGETS["rrl"], FAST_RRL_STEPS_PER_BRICK * bricks)


def fast_head(bricks: int) -> str:
    """The fast preset's action head for a structure of ``bricks`` bricks (see
    :data:`FAST_JOINT_MAX_BRICKS`)."""
    return FAST_FIELDS["head"] if bricks <= FAST_JOINT_MAX_BRICKS else "brick-conditioned"


FAST_SLIP_RRL_STEPS_PER_BRICK = 2_000
"""Reverse RL's fast budget per brick in a world with slips (at least twice
``FAST_BUDGETS["rrl"]``): the assembly policy learns, beside the reversed placements, to
tell a brick one position off from one at its goal and to repair it. With the entity
network and the repairs on 10 bricks under slip 0.2, 10k steps built nothing (2 seeds) and
from about 18k on every evaluation was a full assembly."""

FAST_SLIP: dict[str, Any] = {"network": "entity", "head": "autoregressive", "hidden": (32, 32)}
"""What the ``fast`` preset changes in a world with slips (``--slip`` above 0): the entity
network, which reads each brick's goal beside its state, one-hot. A brick that slipped is
one position off its goal, and the assembly policy must take it off again, but not one at
its goal: the MLP on the reference's raw numbers gave the repair of the brick just placed
the same probability whether it was at its goal or one off (0.66 and 0.65 after 10k
steps, 10 bricks, slip 0.2) and built nothing, after 40k steps too (2 seeds); the entity
network built every structure (``docs/results/irreversible.md``)."""


def fast_slip_rrl_budget(bricks: int) -> int:
    """The fast preset's Reverse RL steps in a world with slips:
    ``FAST_SLIP_RRL_STEPS_PER_BRICK`` per brick, at least twice ``FAST_BUDGETS["rrl"]``."""
    return max(2 * FAST_BUDGETS["rrl"], FAST_SLIP_RRL_STEPS_PER_BRICK * bricks)


EFFECT_BLIND_FINETUNE = 20_000
"""Steps of fine-tuning of the effect-blind learner (``--no-repairs`` in a world with
slips): Reverse RL's reversed updates, then the assembly learner acting in the assembly
world and learning, beside the reversed data, the repair of every own placement that did
not land as the rules without effects say (``RRLSettings.own_repairs``)."""


def effect_blind(settings: RRLSettings) -> RRLSettings:
    """``settings`` told nothing about the world's effects: no repairs made from the effect
    model; fine-tuning (:data:`EFFECT_BLIND_FINETUNE` steps) with the repairs the learner
    sees its own placements need."""
    return dataclasses.replace(settings, repairs=False, own_repairs=True,
                               finetune=EFFECT_BLIND_FINETUNE, finetune_reversed=True)  # fmt: skip


RANDOM_WORLD_EVAL_EPISODES = 20
"""Final evaluation episodes per seed of every preset where slips or drag make the world
random (``--slip``, ``--drag``); a deterministic world needs one."""

FAST_DISTRIBUTION: dict[str, Any] = {
    "network": "entity-studs",
    "head": "autoregressive",
    "hidden": (32, 32),
}
"""What the ``fast`` preset changes when it trains on a structure distribution
(``--structures``): the entity network (one token per brick, pointer heads; its
weights fit every size) with the autoregressive head, whose factors it produces, and
with the goal's stud relations (``entity-studs``): without them, under ``physical``
rules, the policy placed bricks over the footprint of bricks still loose (9 and 3 of 20
unseen 15- and 20-brick structures built, against 20 and 20 with them; one seed, 100k
steps each, docs/results/zero_shot.md)."""

FAST_DISTRIBUTION_BUDGETS = {"ppo": 1_000_000, "rrl": 60_000}
"""The fast preset's environment steps per run on a structure distribution. Reverse RL's
60k (30 updates) is where 8 seeds on random:5-16 train in under 10 minutes on a 2-core
CPU and build 99-100% of unseen 15- to 40-brick structures under either rule set; at
100k they built as many (docs/results/zero_shot.md)."""

GRIPPER_FAST_FIELDS: dict[str, Any] = {
    "num_envs": 64,
    "num_steps": 64,
    "minibatch_size": 1024,
    "update_epochs": 4,
    "learning_rate": 1e-3,
    "ent_coef": 0.01,
    "head": "gaussian",
}
"""The ``fast`` preset's :class:`PPOConfig` fields in the gripper world: many environments
(a step of the gripper world is cheap, an episode long) and the Gaussian head over its
continuous actions. The step size: taking the 5-brick preset apart with shaping (reach 1,
carry 1), 1.5M steps, seeds 100 and 200, 3e-4 left both seeds at 2 and 3 bricks of 4
(approximate KL about 0.005 an update), 1e-3 solved seed 200 (seed 100 none); at 2M
steps 1e-3 solved 4 of 8 seeds. The entropy bonus: without it Reverse RL's disassembly
learner took the preset apart in 90% or more of its episodes in 4 of 8 seeds at 2M steps,
with 0.01 in 5 and 7 of 8 at 3M (two runs), and the Gaussian of its assembly learner kept
the spread that fine-tuning explores with (``docs/results/motion.md``)."""

GRIPPER_BUDGETS = {"ppo": 2_000_000, "rrl": 3_000_000, "sac": 100_000}
"""Environment steps per run in the gripper world, under every preset: PPO took about
1M steps to take the 5-brick preset apart where it did (with shaping; 2M at 8 seeds).
Reverse RL's are its disassembly learner's; fine-tuning adds
:data:`GRIPPER_FINETUNE_SHARE` of them (3M + 1M: the 5-brick cell of ``rrl reproduce
motion``)."""

GRIPPER_FINETUNE_SHARE = 1 / 3
"""Reverse RL in the gripper world with the preset's AWR update: forward fine-tuning's
environment steps (``--rrl.finetune``) as a share of the disassembly learner's
(``--total-timesteps``), so that a short run fine-tunes briefly. Without fine-tuning the
5-brick preset was built in no seed of 8, at 3M steps or 4M; with 3M + 1M in 3, 4 and 1
of 8 (three runs, ``docs/results/motion.md``). The other updates keep ``--rrl.finetune 0``: SAC's
assembly learner refuses it, and cloning was measured without it."""

GRIPPER_DISASSEMBLY_SHAPING = 1.0
"""Reverse RL in the gripper world: the weight of both shaping terms (``--reach-shaping``,
``--carry-shaping``) of the world its disassembly learner acts in, each where not given.
Sparse, that learner took no brick to the tray in any training episode of 3M steps (8
seeds, the 5-brick preset: ``docs/results/motion.md``), and Reverse RL had no data; taking
apart is the task whose reward is easy to write, and the assembly learner is paid the
reversed task reward alone either way."""

GRIPPER_EVAL_EPISODES = 20
"""Final evaluation episodes per seed in the gripper world: its episodes start from drawn
gripper positions, so one episode does not say all about a policy."""

GRIPPER_RRL = RRLSettings(
    assembly_update="awr", disassembly_head="gaussian", assembly_head="gaussian"
)
"""Reverse RL's learners in the gripper world, under every preset: both heads Gaussian."""


def gripper_rrl_defaults(
    settings: RRLSettings, given: Mapping[str, Any], ppo: PPOConfig
) -> RRLSettings:
    """The preset's Reverse RL ``settings`` in the gripper world with fine-tuning decided
    for the ``--rrl.*`` options ``given`` (before they are laid over them): with the
    preset's AWR update and the corrected reversal, :data:`GRIPPER_FINETUNE_SHARE` of
    ``ppo``'s budget where ``--rrl.finetune`` is not given. Where it fine-tunes, its
    episodes keep the world's time limit: a gripper episode is hundreds of small moves, and
    the brick world's cut would end most of them before a placement."""
    update = given.get("assembly_update", settings.assembly_update)
    corrected = given.get("reversal", settings.reversal) == "corrected"
    finetune = given.get("finetune")
    if finetune is None and update == GRIPPER_RRL.assembly_update and corrected:
        finetune = round(ppo.total_timesteps * GRIPPER_FINETUNE_SHARE)
        settings = dataclasses.replace(settings, finetune=finetune)
    if finetune:  # runs saved without fine-tuning keep their fingerprint
        settings = dataclasses.replace(settings, finetune_episode_steps=0)
    return settings


def disassembly_world(world: World, given: Mapping[str, Any]) -> World:
    """Reverse RL's ``world`` with the disassembly learner's shaping decided: in the gripper
    world :data:`GRIPPER_DISASSEMBLY_SHAPING` for each weight not among the field paths
    ``given``; another world as it is."""
    if world.kind != "gripper":
        return world

    def weight(name: str) -> float:
        given_weight: float = getattr(world, name)
        return given_weight if WORLD + name in given else GRIPPER_DISASSEMBLY_SHAPING

    return dataclasses.replace(
        world, reach_shaping=weight("reach_shaping"), carry_shaping=weight("carry_shaping")
    )


def gripper_sac(world: World) -> SACConfig:
    """SAC's config in the gripper world, under every preset: SB3's SAC defaults with the
    world's budget (a replay buffer that holds all of it) and evaluation episodes."""
    budget = GRIPPER_BUDGETS["sac"]
    return SACConfig(total_timesteps=budget, buffer_size=budget,
                     eval_episodes=GRIPPER_EVAL_EPISODES)  # fmt: skip


GRIPPER_RRL_SAC = SACConfig(total_timesteps=100_000, num_envs=4, buffer_size=50_000,
                            learning_starts=1_000, ent_coef="auto_0.01",
                            eval_episodes=GRIPPER_EVAL_EPISODES)  # fmt: skip
"""Reverse RL's SAC assembly learner in the gripper world (``--rrl.assembly-update sac``),
under every preset: SB3's SAC with 100k steps of its own acting over the run, four
assembly environments, rings of 50k transitions (its own, and as many reversed ones: the
two are a run's largest memory, 8 seeds of 50k each take about 0.4 GB), and a temperature
starting at 0.01: the assembly learner sees the task's reward alone, 0.1 a slot, which
SB3's starting temperature of 1 would swamp."""


def gripper_rrl_sac(world: World) -> SACConfig:
    """Reverse RL's SAC assembly learner in ``world``: :data:`GRIPPER_RRL_SAC`."""
    return GRIPPER_RRL_SAC


def _gripper_ppo(base: PPOConfig, algo: str) -> PPOConfig:
    """A preset's PPO config in the gripper world: its budget, the Gaussian head, the
    gripper world's evaluation episodes."""
    episodes = max(base.eval_episodes, GRIPPER_EVAL_EPISODES)
    return dataclasses.replace(
        base, head="gaussian", total_timesteps=GRIPPER_BUDGETS[algo], eval_episodes=episodes
    )


PUBLISHED_RRL = RRLSettings(
    reversal="reference", assembly_update="ppo", disassembly_head="factorized",
    assembly_head="factorized",
)  # fmt: skip
"""Reverse RL as published (``--rrl.reversal reference``), under every preset: the paper's
PPO update and three-branch heads."""


@dataclasses.dataclass(frozen=True)
class Preset:
    """What a run trains with where its options do not say: one value per preset."""

    name: str
    """Its name on the command line."""
    summary: str
    """One line for ``rrl train --help``."""
    rules: str
    """The environment's rule set."""
    mask: str
    """The environment's action mask."""
    ppo: Callable[[World, str], PPOConfig]
    """``ppo(world, algo)``: the PPO config of ``algo`` (``ppo`` or ``rrl``) in ``world``
    (resolved), budget included."""
    rrl: Callable[[PPOConfig], RRLSettings]
    """``rrl(ppo)``: the corrected Reverse RL's learners, given the preset's PPO config."""
    pad: Callable[[int], int] = lambda bricks: bricks
    """``pad(bricks)``: the size a structure's programs are padded to, so that runs on
    structures of several sizes can share one compiled program."""
    sac: Callable[[World], SACConfig] = gripper_sac
    """``sac(world)``: the SAC config in ``world`` (resolved; one with continuous actions),
    budget included."""
    rrl_sac: Callable[[World], SACConfig] = gripper_rrl_sac
    """``rrl_sac(world)``: Reverse RL's SAC assembly learner in ``world``
    (``--rrl.assembly-update sac``), its own acting budget included."""

    def ppo_config(self, world: World, algo: str = "ppo") -> PPOConfig:
        """The PPO config of ``algo`` in ``world``; a random world (slips, drag) is evaluated
        on at least :data:`RANDOM_WORLD_EVAL_EPISODES` episodes per seed."""
        if algo not in ("ppo", "rrl"):
            raise ValueError(f"unknown algo {algo!r}; choose ppo or rrl")
        ppo = self.ppo(world, algo)
        if world.random:
            episodes = max(ppo.eval_episodes, RANDOM_WORLD_EVAL_EPISODES)
            ppo = dataclasses.replace(ppo, eval_episodes=episodes)
        return ppo

    def rrl_settings(self, reversal: str, ppo: PPOConfig) -> RRLSettings:
        """Reverse RL's settings for ``reversal``: the preset's corrected learners, or the
        published ones (:data:`PUBLISHED_RRL`); with continuous actions (a Gaussian head:
        the gripper world) :data:`GRIPPER_RRL`, its assembly learner with the PPO head (as
        the fast preset's in the brick world: ``--ppo.head gaussian-mixture`` gives the
        mixture to assembly)."""
        if ppo.head in CONTINUOUS_HEADS:
            settings = dataclasses.replace(GRIPPER_RRL, reversal=reversal)  # type: ignore[arg-type]
            return dataclasses.replace(settings, assembly_head=ppo.head)  # type: ignore[arg-type]
        return PUBLISHED_RRL if reversal == "reference" else self.rrl(ppo)


def _bricks(world: World) -> int:
    return world.load().n_bricks


def _paper_ppo(world: World, algo: str) -> PPOConfig:
    if world.kind == "gripper":  # SB3's defaults; the published protocol was the brick world's
        return _gripper_ppo(PPOConfig(), algo)
    if world.structures is not None:
        raise ValueError("a structure distribution trains with the fast preset (--preset fast)")
    bricks = _bricks(world)
    budget = PAPER_BUDGETS.get((algo, bricks), PAPER_BUDGETS[(algo, None)])
    return dataclasses.replace(PPOConfig(), total_timesteps=budget, **PAPER_PROTOCOL)


def _fast_ppo(world: World, algo: str) -> PPOConfig:
    if world.kind == "gripper":
        return _gripper_ppo(PPOConfig(**GRIPPER_FAST_FIELDS), algo)
    if world.structures is not None:
        fields = {**FAST_FIELDS, **FAST_DISTRIBUTION}
        return PPOConfig(**fields, total_timesteps=FAST_DISTRIBUTION_BUDGETS[algo])
    bricks = _bricks(world)
    fields = {**FAST_FIELDS, "head": fast_head(bricks)}
    budget = fast_rrl_budget(bricks) if algo == "rrl" else FAST_BUDGETS[algo]
    if world.slip > 0:
        fields.update(FAST_SLIP)
        budget = fast_slip_rrl_budget(bricks) if algo == "rrl" else budget
    return PPOConfig(**fields, total_timesteps=budget)


PAPER = Preset(
    name="paper",
    summary="the reference's training: SB3 PPO defaults, no mask, the paper's budgets and protocol",
    rules="reference",
    mask="none",
    ppo=_paper_ppo,
    rrl=lambda ppo: RRLSettings(
        assembly_update="awr", disassembly_head="factorized", assembly_head="joint"
    ),
)
"""The paper's setup. Its corrected Reverse RL trains assembly by advantage-weighted
regression (every weighted reversed action is a correct placement) with a joint head over
``(brick, target, position)``: a state often has several correct placements, and three
independent branches fitted to them pick each branch's favourite, which can be no correct
placement at all (the factorized head solved 4 of 8 seeds on 10 bricks, the joint head 8
of 8, at 50k steps). Each structure keeps its own size (its observation and action space
are exactly the reference's)."""

FAST = Preset(
    name="fast",
    summary="quick: 16 envs, feasible mask, joint head, small budgets",
    rules="reference",
    mask="feasible",
    ppo=_fast_ppo,
    rrl=lambda ppo: RRLSettings(
        assembly_update="awr",
        disassembly_head="brick",
        assembly_head=ppo.head,  # type: ignore[arg-type]  # a joint or autoregressive head
    ),
    pad=lambda bricks: max(bricks, 10),
)
"""The fast setup (:data:`FAST_FIELDS`). It masks infeasible actions, so padding bricks
are never chosen and 5- and 10-brick runs share one compiled program at size 10; its
corrected Reverse RL's assembly learner uses the PPO head and its disassembly learner the
brick head."""

PRESETS: Mapping[str, Preset] = {p.name: p for p in (PAPER, FAST)}
"""The presets by name, the first the default."""


def preset(name: str) -> Preset:
    """The preset of ``name``; ``ValueError`` naming the choices for another name."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[name]
