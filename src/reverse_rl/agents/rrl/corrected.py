"""Reverse RL: an assembly policy trained from reversed disassembly experience.

PPO learns to take the structure apart. Every disassembly rollout, reversed
in time per episode, with each removal's augmented action ``(brick, parent,
position)`` as the assembly action, is assembly experience: the assembly
transition of disassembly step ``t`` goes from ``s_{t+1}`` to ``s_t``. A second
actor-critic learns from it in the same iteration (the paper's Algorithm 1).

:func:`reverse_rollout` is the corrected reversal; :func:`reverse_rollout_reference`
reproduces the published update (whole-buffer flip, stale augmentation,
log-probabilities and values borrowed from the wrong state-action pairs) so that
the two can be compared on the same code. Both read the states they swap from
the rollout's transitions.

The trainer is composed of PPO's parts: the disassembly learner is PPO's
:meth:`~reverse_rl.agents.ppo.Learner.learn` on its own rollout; the assembly
learner is the same :func:`~reverse_rl.agents.ppo.update_learner` on the reversed
batch, with the loss ``assembly_update`` names.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
from flax import struct

from reverse_rl.agents.config import RRLConfig
from reverse_rl.agents.losses import (
    Batch,
    LossFn,
    action_terms,
    compute_gae,
    ppo_loss,
    regression_loss,
)
from reverse_rl.agents.networks import PolicySpec, forward
from reverse_rl.agents.ppo import Learner, LearnerState
from reverse_rl.agents.rollout import EpisodeWindow, Transition, reset_envs
from reverse_rl.agents.trainer import LearnerInit, RunnerBase, TrainerBase
from reverse_rl.env import rules as R
from reverse_rl.env.assembly import AssemblyEnv
from reverse_rl.env.bank import StructureBank, Tasks
from reverse_rl.env.base import BrickEnv
from reverse_rl.env.disassembly import DisassemblyEnv
from reverse_rl.env.types import EnvParams, Observation, State
from reverse_rl.env.wrappers import AutoReset
from reverse_rl.evaluation import EpisodeStats, bucket_metrics, eval_metrics, run_episode

# --------------------------------------------------------------------------------------------
# The reversal (pure, one environment column; vmap over columns)
# --------------------------------------------------------------------------------------------


@struct.dataclass
class ReversedSteps:
    """Assembly experience made from one column of a disassembly rollout; fields ``[T, ...]``.

    Within every episode segment, position ``i`` holds the assembly transition of
    disassembly step ``start + end - i``, so each segment runs forward in
    assembly time.
    """

    state: State
    """[T]: the assembly state before the placement (the disassembly step's next state)."""
    obs: Observation
    """Its assembly observation (and assembly mask)."""
    action: jax.Array
    """int32 [T, 3]: the augmented action; an allowed placeholder where ``weight`` is 0."""
    reward: jax.Array
    """float32 [T]: the assembly reward of the transition."""
    next_state: State
    """[T]: the state the placement leads to (the disassembly step's state)."""
    next_features: jax.Array
    """float32 [T, F]: its features."""
    terminated: jax.Array
    """bool [T]: the placement completes the structure."""
    cut: jax.Array
    """bool [T]: the segment ends here without completing (the rollout boundary cut the
    disassembly episode): bootstrap from ``next_features``."""
    weight: jax.Array
    """float32 [T]: 1 for a real placement, 0 for sanitized no-op steps and for steps whose
    replay in the assembly world does not reproduce them (:func:`replays`)."""
    source: jax.Array
    """int32 [T]: the disassembly step each position came from."""


def segment_permutation(done: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The within-segment time reversal of one column.

    ``done`` [T] marks the last step of each episode; the rollout's end closes
    the last segment. Returns ``(perm, starts)``: position ``i`` of the reversed
    column takes step ``perm[i]``, and ``starts[t]`` says step ``t`` opens its segment.
    """
    size = done.shape[0]
    idx = jnp.arange(size)
    starts = jnp.concatenate([jnp.ones((1,), bool), done[:-1]])
    ends = done.at[-1].set(True)
    first = jax.lax.cummax(jnp.where(starts, idx, 0))
    last = jax.lax.cummin(jnp.where(ends, idx, size - 1), reverse=True)
    return first + last - idx, starts


def first_allowed(mask: jax.Array) -> jax.Array:
    """int32 [3]: some action the mask allows (a harmless placeholder)."""
    flat = jnp.argmax(mask.reshape(-1))
    return jnp.stack(jnp.unravel_index(flat, mask.shape)).astype(jnp.int32)


def placeholders(obs: Observation, assembly_env: AssemblyEnv) -> jax.Array:
    """int32 [T, 3]: an allowed action for each of the observations ``[T]``, for the steps
    that carry no weight."""
    if assembly_env.mask == "none":
        # Everything is allowed. (Searching the constant all-True mask instead makes
        # XLA constant-fold an argmax over [T, N, N, P] for seconds.)
        return jnp.zeros((obs.features.shape[0], 3), jnp.int32)
    return jax.vmap(first_allowed)(obs.action_mask)


def replays(
    before: State, action: jax.Array, after: State, assembly_env: AssemblyEnv, params: EnvParams
) -> jax.Array:
    """bool []: the placement ``action`` in ``before`` is allowed by the assembly mask,
    succeeds by the assembly world's deterministic rules and leads exactly to ``after``.

    This is the reversal's self-check. In an exactly reversible world every effective
    removal passes it; a removal that freed more than its own brick (drag) does not,
    because one placement puts back one brick."""
    allowed = assembly_env.action_mask(before, params)[action[0], action[1], action[2]]
    placed = assembly_env.act(before, action, params)[0]  # no draws: the effects are off
    same = (placed.parent == after.parent).all() & (placed.position == after.position).all()
    return allowed & assembly_env.can_act(before, action, params) & same


def slipped_repair(
    before: State, action: jax.Array, kept: jax.Array, assembly_env: AssemblyEnv,
    params: EnvParams, draw: jax.Array,
) -> tuple[State, jax.Array, jax.Array]:  # fmt: skip
    """The kept placement ``action`` in ``before`` as a slip lands it, and its repair.

    Where placements slip, a reversed disassembly only shows placements that landed:
    the assembly policy never sees a brick one position off, nor the repair ``(b, b, 0)``
    it then needs. The assembly world's own rule (:func:`rules.slip_outcome`, made to
    slip, ``draw`` choosing the side where both are free) says where the brick would
    land; taking it off again from there leads back to ``before``. Returns ``(slipped,
    repair, ok)``: ``ok`` where the placement was kept, the slip lands the brick on a
    slot (not loose) and the repair replays (:func:`replays`: allowed by the mask, a
    repair in this world, back to exactly ``before``)."""
    brick, target, position = action[0], action[1], action[2]
    forced = jnp.stack([jnp.float32(-1.0), draw])  # below any slip chance: it slips
    lands, where = R.slip_outcome(before, params, target, position, forced, assembly_env.rules)
    slipped = R.place(before, brick, target, where)
    repair = jnp.stack([brick, brick, jnp.zeros_like(brick)]).astype(jnp.int32)
    ok = kept & lands & replays(slipped, repair, before, assembly_env, params)
    return slipped, repair, ok


def repair_rollout(
    traj: Transition, rev: ReversedSteps, assembly_env: AssemblyEnv, params: Tasks,
    key: jax.Array,
) -> ReversedSteps:  # fmt: skip
    """For one column ``[T]``: the repair of every kept placement of the reversed steps
    ``rev`` (of the rollout column ``traj``), slipped (:func:`slipped_repair`).

    Each repair is a one-step segment ``slipped -> before`` with the repair's reward (0:
    the brick was not at its goal), bootstrapped from ``before`` (``cut``), so its
    advantage is ``gamma V(before) - V(slipped)``; a placement whose slip would leave
    the brick loose, or one that was not kept, gives a step of weight 0."""
    task: Any = params if traj.task is None else jax.tree.map(lambda x: x[rev.source], traj.task)
    axis = None if traj.task is None else 0
    draws = jax.random.uniform(key, rev.weight.shape)
    check = jax.vmap(slipped_repair, in_axes=(0, 0, 0, None, axis, 0))
    slipped, repair, ok = check(rev.state, rev.action, rev.weight > 0, assembly_env, task, draws)
    obs = jax.vmap(assembly_env.observe, in_axes=(0, axis))(slipped, task)
    no_gain = jnp.zeros_like(rev.source)
    reward = jax.vmap(R.step_reward, in_axes=(0, 0, axis, 0))(ok, jnp.zeros_like(ok), task, no_gain)
    return ReversedSteps(
        state=slipped,
        obs=obs,
        action=jnp.where(ok[:, None], repair, placeholders(obs, assembly_env)),
        reward=reward,
        next_state=rev.state,
        next_features=rev.obs.features,  # the reversed step's own observation of ``before``
        terminated=jnp.zeros_like(ok),
        cut=jnp.ones_like(ok),
        weight=ok.astype(jnp.float32),
        source=rev.source,
    )


def reverse_rollout(traj: Transition, assembly_env: AssemblyEnv, params: Tasks) -> ReversedSteps:
    """Assembly experience from one column ``[T]`` of a disassembly rollout.

    Each episode segment is reversed in time on its own. A removal that took
    effect becomes the placement ``s_{t+1} -> s_t`` with its augmented action;
    a step that did nothing becomes a no-op of weight 0 with a placeholder
    action (never a stale one). Reaching the complete structure terminates;
    the segment whose disassembly episode began before the rollout ends open
    (``cut``) and must be bootstrapped. Rewards follow the environment's reward
    mode: per placement, or all of it on completion. The reference rules' extra
    final disassembly step did nothing and so carries no weight. The states are
    the transitions' own (``next_state`` before the placement, ``state`` after).
    Every effective step is replayed from its start state (:func:`replays`); one
    that does not reproduce its end state is dropped like a no-op (weight 0,
    reward 0, a placeholder action), while the segment keeps its states, so GAE
    runs through it and a segment that reaches the complete structure still
    terminates there. In an exactly reversible world nothing is dropped.

    Where the rollout stored each step's task (structures drawn from a bank), each
    step is read under it and ``params`` is unused.
    """
    before, after = traj.next_state, traj.state
    # Structures drawn from a bank: each step is read under its own episode's task.
    task: Any = params if traj.task is None else traj.task
    axis = None if traj.task is None else 0
    obs = jax.vmap(assembly_env.observe, in_axes=(0, axis))(before, task)
    reached = traj.effective & jax.vmap(R.is_complete, in_axes=(0, axis))(after, task)
    check = jax.vmap(replays, in_axes=(0, 0, 0, None, axis))
    effective = traj.effective & check(before, traj.augmented_action, after, assembly_env, task)
    completes = effective & reached
    placeholder = placeholders(obs, assembly_env)
    perm, starts = segment_permutation(traj.terminated | traj.truncated)
    steps = ReversedSteps(
        state=before,
        obs=obs,
        action=jnp.where(effective[:, None], traj.augmented_action, placeholder),
        reward=jax.vmap(R.step_reward, in_axes=(0, 0, axis))(effective, completes, task),
        next_state=after,
        next_features=traj.features,
        terminated=reached,
        cut=starts & ~reached,
        weight=effective.astype(jnp.float32),
        source=jnp.arange(perm.shape[0], dtype=jnp.int32),
    )
    return jax.tree.map(lambda x: x[perm], steps)


def stale_augmentation(
    traj: Transition, channel: jax.Array, evaluation: jax.Array, every_step: bool = False
) -> tuple[jax.Array, jax.Array]:
    """The published augmentation of one column: ``(actions int32 [T, 3], channel [2])``.

    The reference's side channel holds the last ``(parent, position)`` it was sent;
    after every step, branches 1 and 2 of the stored action are overwritten with it.
    A successful removal sends its connection. With ``every_step`` every step first
    sends the action's own target and position (so a failed removal keeps its
    sampled branches); without it a failed removal sends nothing and leaves the
    previous values. ``channel`` [2] is its value before the column's first step
    (zeros at the start of training). An evaluation on the training environment
    after a step (``traj.restarted``) leaves the last removal of its episodes,
    ``evaluation`` ``(brick, parent, position)`` (-1s where it removed nothing, which
    leaves the channel as it was). Returns the stored actions and the channel after
    the column."""
    moved = evaluation[0] >= 0

    def step(last: jax.Array, xs: tuple[jax.Array, ...]) -> tuple[jax.Array, jax.Array]:
        action, augmented, effective, restarted = xs
        if every_step:
            last = action[1:]
        last = jnp.where(effective, augmented[1:], last)
        stored = jnp.concatenate([action[:1], last])
        return jnp.where(restarted & moved, evaluation[1:], last), stored

    xs = (traj.action, traj.augmented_action, traj.effective, traj.restarted)
    channel, actions = jax.lax.scan(step, channel, xs)
    return actions, channel


def reverse_rollout_reference(
    traj: Transition,
    actions: jax.Array,
    assembly_env: AssemblyEnv,
    params: EnvParams,
    reset_state: State,
) -> ReversedSteps:
    """The published reversal of one column: the whole buffer flipped at once.

    ``actions`` [T, 3] are the stored, augmented actions (:func:`stale_augmentation`).
    The second buffer stored each step's *returned* observation, which at an
    episode's end is already the next episode's first, ``reset_state`` (the
    disassembly start), not the state the episode ended in.
    Episode boundaries are ignored (a ``done`` only stops GAE, at a flipped
    position), failed removals keep weight 1 and a stale augmented action,
    and the extra final disassembly step enters the data. The borrowed
    log-probabilities and values are added by the trainer, which owns the
    assembly network.
    """
    done = traj.terminated | traj.truncated
    stored = jax.tree.map(lambda r, s: jnp.where(done.reshape((-1,) + (1,) * r.ndim), r, s),
                          reset_state, traj.next_state)  # fmt: skip
    obs = jax.vmap(assembly_env.observe, in_axes=(0, None))(stored, params)
    # The second buffer stores each step's own ``done`` as the episode start of the
    # entry before it (and of the last entry), so after the flip SB3's GAE, which
    # cuts where the next entry starts an episode, cuts flipped position i at the
    # done of original step T-1-i; at the last position it reads the rollout's
    # last ``done`` (reference README, detail 5).
    next_start = jnp.concatenate([done[::-1][:-1], done[-1:]])
    steps = ReversedSteps(
        state=stored,
        obs=obs,
        action=actions,
        reward=traj.reward,
        next_state=traj.state,
        next_features=traj.features,
        terminated=jnp.zeros_like(done),
        cut=jnp.zeros_like(done),
        weight=jnp.ones_like(traj.reward),
        source=jnp.arange(done.shape[0], dtype=jnp.int32),
    )
    flipped = jax.tree.map(lambda x: x[::-1], steps)
    return flipped.replace(terminated=next_start)


# --------------------------------------------------------------------------------------------
# The assembly learner's batch
# --------------------------------------------------------------------------------------------


def corrected_batch(
    traj: Transition, learner: Learner, params: Any, env: AssemblyEnv, env_params: Tasks,
    repair_key: jax.Array | None = None,
) -> tuple[Batch, jax.Array, jax.Array]:  # fmt: skip
    """The assembly batch of a disassembly rollout ``[T, E]``, reversed per episode
    (:func:`reverse_rollout`), with the assembly learner's own log-probabilities and
    values of the stored ``(s_{t+1}, a^_t)`` pairs and GAE per reversed segment (a
    segment cut by the rollout boundary bootstraps from its open end). Given a
    ``repair_key``, the repair of every kept placement slipped (:func:`repair_rollout`)
    follows the reversed steps in time: ``[2 T, E]`` (each repair is a segment of its own,
    and every reversed segment ends terminated or cut, so GAE never crosses between them).

    Returns the batch ``[T, E]`` (or ``[2 T, E]``, not flattened), the reversed steps'
    weights ``[T, E]`` and the repairs' (zeros ``[0, E]`` without them)."""
    cfg = learner.config
    network, head = learner.network, learner.head
    rev = jax.vmap(reverse_rollout, in_axes=(1, None, None), out_axes=1)(traj, env, env_params)
    weight = rev.weight
    fixed = jnp.zeros((0, weight.shape[1]), weight.dtype)
    if repair_key is not None:
        keys = jax.random.split(repair_key, weight.shape[1])
        fix = jax.vmap(repair_rollout, in_axes=(1, 1, None, None, 0), out_axes=1)(
            traj, rev, env, env_params, keys
        )
        fixed = fix.weight
        rev = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), rev, fix)
    # Only the log-probabilities are kept: the logits along each stored action suffice.
    log_prob, _, values = jax.vmap(
        lambda f, m, a: action_terms(network, head, params, f, m, a, exact_entropy=False)
    )(rev.obs.features, rev.obs.action_mask, rev.action)
    _, next_values = forward(network, params, rev.next_features)
    advantages, targets = compute_gae(
        rev.reward, values, next_values, rev.terminated, rev.cut, cfg.gamma, cfg.gae_lambda
    )
    return _batch(rev, learner, log_prob, values, advantages, targets), weight, fixed


def reference_batch(
    traj: Transition,
    actions: jax.Array,
    learner: Learner,
    params: Any,
    env: AssemblyEnv,
    env_params: EnvParams,
    key: jax.Array,
    last_value: jax.Array,
) -> tuple[Batch, jax.Array]:
    """The published assembly batch of a disassembly rollout ``[T, E]`` with its stored
    actions ``[T, E, 3]``: the whole buffer flipped (:func:`reverse_rollout_reference`),
    with the borrowed numbers.

    The assembly policy is queried at ``s_t`` (the disassembly observation, under
    the assembly mask), samples its own action there with ``key`` and keeps that
    action's log-probability and the value of ``s_t``, stored beside
    ``(s_{t+1}, a^_t)``; GAE runs over the flipped buffer, bootstrapped at its end
    with ``last_value`` [E], the *disassembly* critic's value of the rollout's last
    next state, as the published code passed it. Returns the batch ``[T, E]`` and the
    weights (all 1)."""
    cfg = learner.config
    network, head = learner.network, learner.head
    reset_state = DisassemblyEnv(env.max_bricks, env.rules, env.mask).initial_state(env_params)
    rev = jax.vmap(reverse_rollout_reference, in_axes=(1, 1, None, None, None), out_axes=1)(
        traj, actions, env, env_params, reset_state
    )
    logits_t, values_t = forward(network, params, traj.features)
    observe = jax.vmap(jax.vmap(env.observe, in_axes=(0, None)), in_axes=(0, None))
    asm_mask_t = observe(traj.state, env_params).action_mask
    sample_keys = jax.random.split(key, traj.reward.size)
    own = jax.vmap(head.sample)(
        sample_keys, logits_t.reshape(-1, logits_t.shape[-1]),
        asm_mask_t.reshape(-1, *asm_mask_t.shape[2:]),
    ).reshape((*traj.reward.shape, 3))  # fmt: skip
    own_log_prob = jax.vmap(jax.vmap(head.log_prob))(logits_t, asm_mask_t, own)
    log_prob = own_log_prob[::-1]
    values = values_t[::-1]
    next_values = jnp.concatenate([values[1:], last_value[None]], axis=0)
    advantages, targets = compute_gae(
        rev.reward, values, next_values, rev.terminated, jnp.zeros_like(rev.terminated),
        cfg.gamma, cfg.gae_lambda,
    )  # fmt: skip
    return _batch(rev, learner, log_prob, values, advantages, targets), rev.weight


def _batch(
    rev: ReversedSteps,
    learner: Learner,
    log_prob: jax.Array,
    values: jax.Array,
    advantages: jax.Array,
    targets: jax.Array,
) -> Batch:
    # What the reversal gives, then what the assembly networks made of it.
    return Batch(
        features=rev.obs.features,
        mask=jax.vmap(jax.vmap(learner.head.compress))(rev.obs.action_mask),
        action=rev.action,
        weight=rev.weight,
        log_prob=log_prob,
        value=values,
        advantage=advantages,
        target=targets,
    )


def kept_fraction(traj: Transition, weighted: jax.Array) -> jax.Array:
    """float32 []: the fraction of a rollout's effective removals that the self-checking
    reversal kept, from the fraction ``weighted`` of its steps that carry weight (1 where
    no removal took effect: nothing was dropped)."""
    effective = jnp.mean(traj.effective.astype(jnp.float32))
    return jnp.where(effective > 0, weighted / jnp.maximum(effective, 1e-9), 1.0)


def assembly_loss(config: RRLConfig) -> LossFn:
    """The assembly learner's loss: PPO's clipped surrogate, or the regression loss as
    advantage-weighted regression (``awr``) or cloning (``bc``)."""
    if config.assembly_update == "ppo":
        return ppo_loss
    beta = config.awr_beta if config.assembly_update == "awr" else None
    return functools.partial(regression_loss, beta=beta, max_weight=config.awr_max_weight)


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------

DIRECTIONS = ("disassembly", "assembly")
"""Reverse RL's two learners, in the order their keys are split."""


@struct.dataclass
class RRLRunner(RunnerBase):
    """What an RRL run carries between updates (one seed): both learners, and the
    disassembly environments (the disassembly learner acts, the assembly one only learns)."""

    disassembly: LearnerState
    assembly: LearnerState
    channel: jax.Array
    """int32 [E, 2]: the published side channel's last ``(parent, position)`` per
    environment, which the ``reference`` reversal writes into the stored actions
    (zeros at the start, as the reference's; unused by the corrected reversal)."""


RRLRunnerT = TypeVar("RRLRunnerT", bound=RRLRunner)


@struct.dataclass
class RRLTrainer(TrainerBase):
    """Reverse RL on one structure: two of PPO's learners, one learning disassembly on
    its own rollouts and one learning assembly from them, reversed."""

    config: RRLConfig = struct.field(pytree_node=False)
    disassembly_env: DisassemblyEnv = struct.field(pytree_node=False)
    assembly_env: AssemblyEnv = struct.field(pytree_node=False)
    env_params: Tasks
    """Shared by both directions: the same structure and limits, or the same bank of
    structures (each episode's drawn at its reset, the reversal reading it back)."""

    def learner(self, direction: str) -> Learner:
        """The learner of ``direction``: the shared PPO config with its head."""
        return Learner(self.config.learner_config(direction), self.env(direction).max_bricks)

    def env(self, direction: str) -> BrickEnv:
        """The task of ``direction``."""
        return self.disassembly_env if direction == "disassembly" else self.assembly_env

    def learners_to_init(self) -> tuple[LearnerInit, ...]:
        """Disassembly's learner, then assembly's."""
        return tuple(self.learner(d) for d in DIRECTIONS)

    def start(self, learners: tuple[Any, ...], key: jax.Array) -> RRLRunner:
        """A seed's runner: both learners and ``num_envs`` fresh disassembly environments."""
        disassembly, assembly = learners
        env = AutoReset(self.disassembly_env)
        key, env_state, obs = reset_envs(env, self.env_params, self.config.ppo.num_envs, key)
        channel = jnp.zeros((self.config.ppo.num_envs, 2), jnp.int32)
        return RRLRunner(env_state, obs, EpisodeWindow.empty(), key, jnp.int32(0), disassembly,
                         assembly, channel)  # fmt: skip

    def policy_specs(self) -> dict[str, PolicySpec]:
        """How to rebuild each policy's network, by direction."""
        return {d: self.learner(d).spec for d in DIRECTIONS}

    def states(self, runner: RRLRunner) -> dict[str, LearnerState]:
        """Both learners' states by direction (one seed)."""
        return {"disassembly": runner.disassembly, "assembly": runner.assembly}

    def policies(self, runner: RRLRunner) -> dict[str, Any]:
        """Trained parameters by direction (one seed)."""
        return {d: state.params for d, state in self.states(runner).items()}

    def assembly_batch(
        self, traj: Transition, runner: RRLRunner, key: jax.Array, evaluation: jax.Array
    ) -> tuple[Batch, jax.Array, dict[str, jax.Array]]:
        """The assembly learner's batch from a disassembly rollout ``[T, E]`` collected
        by ``runner`` (as it was before the rollout), by the configured reversal; ``key``
        draws the sides of the repairs' slips (``config.repairs``) and the published
        reversal's own actions; ``evaluation`` (the last removal of the disassembly
        policy's evaluation, see :func:`stale_augmentation`) is only used by the published
        one.

        Returns the flattened batch, the fraction of reversed steps that carry weight,
        and the reversal's metrics (``reversal/*``, corrected reversal only)."""
        learner = self.learner("assembly")
        params = runner.assembly.params
        if self.config.reversal == "corrected":
            repair_key = key if self.config.repairs else None
            batch, weight, fixed = corrected_batch(traj, learner, params, self.assembly_env,
                                                   self.env_params, repair_key)  # fmt: skip
            used = jnp.mean(weight)
            stats = {"reversal/kept_fraction": kept_fraction(traj, used)}
            if self.config.repairs:
                # Of the kept placements, those whose slip lands on a slot and is repaired.
                stats["reversal/repair_fraction"] = jnp.sum(fixed) / jnp.maximum(
                    jnp.sum(weight), 1.0
                )
            return batch.flatten(), used, stats
        else:
            actions, _ = self.stored_actions(traj, runner.channel, evaluation)
            dis = self.learner("disassembly")
            _, last_value = forward(dis.network, runner.disassembly.params,
                                    traj.next_features[-1])  # fmt: skip
            assert isinstance(self.env_params, EnvParams)  # make_rrl_train refuses a bank
            batch, weight = reference_batch(traj, actions, learner, params, self.assembly_env,
                                            self.env_params, key, last_value)  # fmt: skip
        return batch.flatten(), jnp.mean(weight), {}

    def stored_actions(
        self, traj: Transition, channel: jax.Array, evaluation: jax.Array
    ) -> tuple[jax.Array, jax.Array]:
        """The published code's stored actions of a rollout ``[T, E]`` and the side
        channel after it ``[E, 2]`` (:func:`stale_augmentation`, per column)."""
        every_step = self.config.side_channel == "every_step"
        per_column = jax.vmap(
            functools.partial(stale_augmentation, every_step=every_step),
            in_axes=(1, 0, None), out_axes=(1, 0),
        )  # fmt: skip
        actions, channel = per_column(traj, channel, evaluation)
        return actions, channel

    def update(self, runner: RRLRunner) -> tuple[RRLRunner, dict[str, jax.Array]]:
        """One disassembly rollout; a PPO update of disassembly; the reversal; an
        update of assembly on it (one seed)."""
        runner, metrics, _ = self.reverse_step(runner)
        return runner, metrics

    def reverse_step(
        self, runner: RRLRunnerT
    ) -> tuple[RRLRunnerT, dict[str, jax.Array], Transition]:
        """:meth:`update`, also returning the disassembly rollout ``[T, E]`` it reversed."""
        cfg = self.config
        key, rollout_key, dis_key, asm_key, rev_key, eval_key = jax.random.split(runner.key, 6)
        metrics: dict[str, jax.Array] = {
            "charts/global_step": (runner.update + 1) * cfg.ppo.batch_size,
        }
        # Both policies as this update finds them, as PPOTrainer.update evaluates its own.
        evaluation = {}
        for direction, state in self.states(runner).items():
            eval_key, sub = jax.random.split(eval_key)
            policy = self.learner(direction).policy(state.params)
            stats = run_episode(self.env(direction), self.env_params, policy, sub)
            metrics.update(eval_metrics(stats, prefix=f"{direction}/eval"))
            if direction == "assembly":  # by size, where the structures are drawn
                eval_key, sub = jax.random.split(eval_key)
                metrics.update(bucket_metrics(self.env(direction), self.env_params, policy, sub,
                                              prefix=f"{direction}/eval"))  # fmt: skip
            evaluation[direction] = stats.last_effect
        removal = evaluation["disassembly"]

        # -- disassembly: PPO on its own rollout --------------------------------------------
        # The published code wrote the augmentation into the action array that the
        # disassembly buffer stores too.
        relabel = None
        if cfg.reversal == "reference":
            channel = runner.channel

            def relabel(traj: Transition) -> jax.Array:
                return self.stored_actions(traj, channel, removal)[0]

        before = runner
        disassembly, runner, traj, dis_metrics = self.learner("disassembly").learn(
            runner.disassembly, runner, AutoReset(self.disassembly_env), self.env_params,
            rollout_key, dis_key, relabel,
        )  # fmt: skip
        metrics.update({f"disassembly/{k}": v for k, v in dis_metrics.items()})
        if cfg.reversal == "reference":
            channel = self.stored_actions(traj, before.channel, removal)[1]
            runner = dataclasses.replace(runner, channel=channel)

        # -- assembly: the same update on the same experience, reversed ---------------------
        asm_batch, used, reversal = self.assembly_batch(traj, before, rev_key, removal)
        assembly, asm_losses = self.learner("assembly").update(
            runner.assembly, asm_batch, asm_key, assembly_loss(cfg)
        )
        metrics.update({f"assembly/{k}": v for k, v in asm_losses.items()})
        metrics["assembly/rollout/weighted_fraction"] = used
        metrics.update(reversal)

        runner = dataclasses.replace(runner, disassembly=disassembly, assembly=assembly,
                                     key=key, update=runner.update + 1)  # fmt: skip
        return runner, metrics, traj

    def final_evaluations(self, runner: RRLRunner) -> dict[str, EpisodeStats]:
        """Deterministic final evaluation of both policies on their own tasks (one seed)."""
        return {
            d: self.learner(d).evaluate(state.params, self.env(d), self.env_params, runner.key,
                                        self.config.eval_episodes)
            for d, state in self.states(runner).items()
        }  # fmt: skip


def make_rrl_train(config: RRLConfig, env: BrickEnv, env_params: Tasks) -> RRLTrainer:
    """Reverse RL on the disassembly task ``env`` with ``env_params`` (one task or a bank):
    call the result with a key. The assembly learner's environment has the same size,
    rules, mask and observation."""
    config.validate()
    if not isinstance(env, DisassemblyEnv):
        raise ValueError(f"Reverse RL learns from disassembly; got a {env.direction} environment")
    if config.ppo.network != "mlp" and not env.goal_in_obs:
        raise ValueError(f"the {config.ppo.network} network reads the goal: the environment "
                         "needs goal_in_obs")  # fmt: skip
    if isinstance(env_params, StructureBank) and config.reversal != "corrected":
        raise ValueError(
            "a structure distribution needs the corrected reversal (the published one flips "
            "whole buffers across episodes of different structures)"
        )
    asm_env = AssemblyEnv(max_bricks=env.max_bricks, rules=env.rules, mask=env.mask,
                          goal_in_obs=env.goal_in_obs)  # fmt: skip
    return RRLTrainer(config, env, asm_env, env_params)
