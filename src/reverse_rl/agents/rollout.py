"""Experience: what one rollout step stores, collecting a rollout, and its statistics.

A :class:`Transition` keeps the environment states on both sides of the step
(the state acted in and the true state the step led to, also at an episode's
end), so that a reversal reads the states it swaps instead of decoding them
from observation features. Every learner collects with :func:`collect_rollout`
and reports :func:`rollout_metrics` over an :class:`EpisodeWindow`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from reverse_rl.agents.heads import ActionHead
from reverse_rl.agents.losses import weighted_mean
from reverse_rl.agents.networks import ActorCritic, forward
from reverse_rl.env.bank import Tasks
from reverse_rl.env.types import EnvParams, Observation, State, TimeStep
from reverse_rl.env.wrappers import AutoReset, AutoResetState
from reverse_rl.evaluation import DeterministicPolicy, normalized

# --------------------------------------------------------------------------------------------
# One step
# --------------------------------------------------------------------------------------------


@struct.dataclass
class Transition:
    """One rollout step of every environment; fields have leading shape ``[E]``
    (``[T, E]`` once stacked by the rollout scan)."""

    state: State
    """[E]: the environment state the action was chosen in."""
    features: jax.Array
    """float32 [E, F]: its observation."""
    mask: jax.Array
    """bool [E, ...]: its action mask, compressed for the acting head (``head.compress``)."""
    action: jax.Array
    """int32 [E, 3]"""
    log_prob: jax.Array
    """float32 [E]"""
    value: jax.Array
    """float32 [E]"""
    reward: jax.Array
    """float32 [E]"""
    terminated: jax.Array
    """bool [E]"""
    truncated: jax.Array
    """bool [E]"""
    next_state: State
    """[E]: the state the step really led to (at an episode's end, the final state, not
    the next episode's first)."""
    next_features: jax.Array
    """float32 [E, F]: its observation's features."""
    effective: jax.Array
    """bool [E]: the action changed the structure."""
    augmented_action: jax.Array
    """int32 [E, 3]: the connection made or removed; -1 where nothing happened."""
    episode_return: jax.Array
    """float32 [E]: a finished episode's normalized return on its last step, else 0."""
    episode_length: jax.Array
    """int32 [E]: a finished episode's length on its last step, else 0."""
    restarted: jax.Array
    """bool [E]: an evaluation on the training environment reset it after this step
    (``PPOConfig.eval_on_train_env``); the next step acts on this step's observation."""
    task: EnvParams | None = None
    """[E]: the task of each step's episode where the environments draw their structures
    from a :class:`~reverse_rl.env.bank.StructureBank`; None where all share one."""


def make_transition(
    state: State,
    obs: Observation,
    mask: jax.Array,
    action: jax.Array,
    log_prob: jax.Array,
    value: jax.Array,
    ts: TimeStep,
    env_params: Tasks,
    restarted: jax.Array,
) -> Transition:
    """The stored step: the state acted in and its observation ``obs``, with ``mask``
    (as the head reads it), and what the auto-reset environment's timestep ``ts``
    says the action did and where it really led. Where the environments draw their
    structures from a bank, ``ts.extras["env_params"]`` is each step's own task."""
    task = ts.extras.get("env_params")
    episode_params: EnvParams = task if task is not None else env_params  # type: ignore[assignment]
    return Transition(
        state=state,
        features=obs.features,
        mask=mask,
        action=action,
        log_prob=log_prob,
        value=value,
        reward=ts.reward,
        terminated=ts.terminated,
        truncated=ts.truncated,
        next_state=ts.extras["final_state"],
        next_features=ts.extras["final_observation"].features,
        effective=ts.extras["effective"],
        augmented_action=ts.extras["augmented_action"],
        episode_return=jnp.where(
            ts.done, normalized(ts.extras["episode_return"], episode_params), 0.0
        ),
        episode_length=ts.extras["episode_length"],
        restarted=restarted,
        task=task,
    )


# --------------------------------------------------------------------------------------------
# Rollouts
# --------------------------------------------------------------------------------------------


def reset_envs(
    env: AutoReset, env_params: Tasks, num_envs: int, key: jax.Array
) -> tuple[jax.Array, AutoResetState, Observation]:
    """``num_envs`` fresh environments: ``(key, states [E], observations [E])``, where
    ``key`` is what remains of ``key`` after the resets took theirs."""
    key, reset_key = jax.random.split(key)
    reset_keys = jax.random.split(reset_key, num_envs)
    env_state, ts = jax.vmap(env.reset, in_axes=(0, None))(reset_keys, env_params)
    return key, env_state, ts.observation


def restart(
    env: AutoReset, env_params: Tasks, state: AutoResetState, where: jax.Array
) -> AutoResetState:
    """The environments ``[E]`` with a fresh episode where ``where`` [E] holds, as an
    evaluation run on them leaves them; the cut episodes are not counted as finished."""

    def one(state: AutoResetState, hit: jax.Array) -> AutoResetState:
        # The fresh episode starts as the wrapper's own auto-reset would start it (under
        # its episode's own task where structures are drawn from a bank), so that a world
        # with effects draws new chances; the key advances per episode.
        task: Any = env_params if state.params is None else state.params
        fresh = dataclasses.replace(
            state, env_state=env.env.start(task, state.key),
            episode_return=jnp.float32(0.0), episode_length=jnp.int32(0),
            key=jax.random.split(state.key)[0],
        )  # fmt: skip
        return jax.tree.map(lambda a, b: jnp.where(hit, a, b), fresh, state)

    return jax.vmap(one)(state, where)


def collect_rollout(
    params: Any,
    env_state: AutoResetState,
    obs: Observation,
    key: jax.Array,
    env: AutoReset,
    env_params: Tasks,
    network: ActorCritic,
    head: ActionHead,
    num_steps: int,
    restart_every: int = 0,
    first_step: jax.Array | int = 0,
) -> tuple[AutoResetState, Observation, Transition]:
    """``num_steps`` steps of every environment with the sampling policy.

    With ``restart_every``, the environments are reset after every step whose count
    (``first_step`` steps came before this rollout) is a multiple of it, while the
    observation acted on next stays the step's own: what the reference's evaluations
    on its training environment did. Returns the environments' states and
    observations after the last step and the transitions ``[num_steps, E]``."""
    step_env = jax.vmap(env.step, in_axes=(0, 0, None))

    def one_step(carry: tuple[Any, ...], xs: tuple[jax.Array, ...]) -> tuple[tuple[Any, ...], Any]:
        env_state, obs = carry
        step_key, step = xs
        logits, value = forward(network, params, obs.features)
        keys = jax.random.split(step_key, obs.features.shape[0])
        action = jax.vmap(head.sample)(keys, logits, obs.action_mask)
        log_prob = jax.vmap(head.log_prob)(logits, obs.action_mask, action)
        before = env_state.env_state
        env_state, ts = step_env(env_state, action, env_params)
        restarted = jnp.zeros(action.shape[0], bool)
        if restart_every:
            restarted = jnp.full(action.shape[0], (step + 1) % restart_every == 0)
            env_state = restart(env, env_params, env_state, restarted)
        mask = jax.vmap(head.compress)(obs.action_mask)
        transition = make_transition(before, obs, mask, action, log_prob, value, ts, env_params,
                                     restarted)  # fmt: skip
        return (env_state, ts.observation), transition

    steps = first_step + jnp.arange(num_steps)
    (env_state, obs), traj = jax.lax.scan(
        one_step, (env_state, obs), (jax.random.split(key, num_steps), steps)
    )
    return env_state, obs, traj


def greedy_policy(
    network: ActorCritic, head: ActionHead, params: Any
) -> Callable[[jax.Array, Observation], jax.Array]:
    """The deterministic policy: the mode of the masked action distribution."""

    def act(key: jax.Array, obs: Observation) -> jax.Array:
        del key
        logits, _ = forward(network, params, obs.features)
        return head.mode(logits, obs.action_mask)

    return DeterministicPolicy(act)


def sampled_policy(
    network: ActorCritic, head: ActionHead, params: Any
) -> Callable[[jax.Array, Observation], jax.Array]:
    """The stochastic policy: an action drawn from the masked action distribution, as the
    learner acts in training."""

    def act(key: jax.Array, obs: Observation) -> jax.Array:
        logits, _ = forward(network, params, obs.features)
        return head.sample(key, logits, obs.action_mask)

    return act


# --------------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------------

WINDOW = 100
"""Episodes in the rolling window of rollout statistics, as SB3's ``ep_info_buffer``."""


@struct.dataclass
class EpisodeWindow:
    """The last :data:`WINDOW` finished episodes of training, for rollout metrics."""

    returns: jax.Array
    """float32 [WINDOW]: normalized returns."""
    lengths: jax.Array
    """float32 [WINDOW]"""
    count: jax.Array
    """int32 []: episodes finished so far (the ring buffer's write position)."""

    @classmethod
    def empty(cls) -> EpisodeWindow:
        """No episode yet."""
        return cls(jnp.zeros(WINDOW), jnp.zeros(WINDOW), jnp.int32(0))

    def add(self, done: jax.Array, returns: jax.Array, lengths: jax.Array) -> EpisodeWindow:
        """Append the episodes that ended (``done`` [K], in time order)."""
        rank = jnp.cumsum(done) - 1
        # Only the newest WINDOW episodes are written, so no two writes share a slot
        # (XLA leaves the winner of colliding scatter writes unspecified).
        newest = rank >= jnp.sum(done) - WINDOW
        slot = jnp.where(done & newest, (self.count + rank) % WINDOW, WINDOW)  # WINDOW: dropped
        return EpisodeWindow(
            returns=self.returns.at[slot].set(returns, mode="drop"),
            lengths=self.lengths.at[slot].set(lengths.astype(jnp.float32), mode="drop"),
            count=self.count + jnp.sum(done).astype(jnp.int32),
        )

    def add_rollout(self, traj: Transition) -> EpisodeWindow:
        """Append the episodes that ended in a rollout ``[T, E]``, time-major."""
        return self.add(
            (traj.terminated | traj.truncated).reshape(-1),
            traj.episode_return.reshape(-1),
            traj.episode_length.reshape(-1),
        )

    def means(self) -> tuple[jax.Array, jax.Array]:
        """Mean normalized return and length over the window (NaN before any episode)."""
        filled = jnp.arange(WINDOW) < self.count
        n = jnp.sum(filled)
        safe = jnp.maximum(n, 1)
        ret = jnp.where(n > 0, jnp.sum(jnp.where(filled, self.returns, 0.0)) / safe, jnp.nan)
        length = jnp.where(n > 0, jnp.sum(jnp.where(filled, self.lengths, 0.0)) / safe, jnp.nan)
        return ret, length


def rollout_metrics(traj: Transition, window: EpisodeWindow) -> dict[str, jax.Array]:
    """Rollout statistics: the SB3-style window means (``window`` already holds this
    rollout's episodes) and this rollout's own episodes."""
    return episode_metrics(traj.terminated, traj.truncated, window)


def episode_metrics(
    terminated: jax.Array, truncated: jax.Array, window: EpisodeWindow
) -> dict[str, jax.Array]:
    """:func:`rollout_metrics` of steps ``[T, E]`` known by their ends alone (a learner that
    keeps no :class:`Transition`, SAC's)."""
    done = terminated | truncated
    ret, length = window.means()
    return {
        "rollout/ep_return_mean": ret,
        "rollout/ep_length_mean": length,
        "rollout/episodes": jnp.sum(done).astype(jnp.float32),
        "rollout/success_rate": weighted_mean(
            terminated.astype(jnp.float32), done.astype(jnp.float32)
        ),
    }
