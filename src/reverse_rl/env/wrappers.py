"""Wrappers over the functional environments: auto-reset with episode statistics."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from reverse_rl.env.bank import StructureBank, Tasks
from reverse_rl.env.base import BrickEnv
from reverse_rl.env.types import EnvParams, State, TimeStep


@struct.dataclass
class AutoResetState:
    """An environment state with the running statistics of its episode."""

    env_state: State
    episode_return: jax.Array
    """float32 []: reward summed so far in this episode."""
    episode_length: jax.Array
    """int32 []: steps taken so far in this episode."""
    key: jax.Array
    """The key the next reset uses."""
    params: EnvParams | None = None
    """The task of the current episode when the wrapper is given a
    :class:`~reverse_rl.env.bank.StructureBank` (drawn at its reset); None otherwise."""


@dataclasses.dataclass(frozen=True)
class AutoReset:
    """Starts a new episode inside ``step`` when one ends, keeping what ended.

    On the step that ends an episode the returned observation is the new
    episode's first, while ``extras`` keep the truth needed to bootstrap a
    truncation and to reverse a trajectory:

    - ``final_observation`` and ``final_state``: where the step really led;
    - ``episode_return`` (float32 []) and ``episode_length`` (int32 []): the
      finished episode's totals on its last step, zero elsewhere.

    ``terminated``, ``truncated`` and ``reward`` are the finished step's.

    Given a :class:`~reverse_rl.env.bank.StructureBank` as ``params``, every
    reset draws the episode's task from it (kept in :attr:`AutoResetState.params`)
    and ``extras["env_params"]`` is the task of the step's episode.
    """

    env: BrickEnv

    def __getattr__(self, name: str) -> Any:
        # Only called for names the wrapper lacks; ``env`` itself may be missing while
        # copy or pickle rebuild the object, and must not recurse.
        if name == "env" or name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.env, name)

    def reset(self, key: jax.Array, params: Tasks) -> tuple[AutoResetState, TimeStep]:
        """Reset the inner environment; the timestep's extras gain the wrapper's keys."""
        key, reset_key = jax.random.split(key)
        task = None
        if isinstance(params, StructureBank):
            reset_key, draw_key = jax.random.split(reset_key)
            task = params = params.draw(draw_key)
        env_state, ts = self.env.reset(reset_key, params)
        extras = {
            **ts.extras,
            "final_observation": ts.observation,
            "final_state": env_state,
            "episode_return": jnp.float32(0.0),
            "episode_length": jnp.int32(0),
        }
        if task is not None:
            extras["env_params"] = task
        state = AutoResetState(env_state, jnp.float32(0.0), jnp.int32(0), key, task)
        return state, dataclasses.replace(ts, extras=extras)

    def step(
        self, state: AutoResetState, action: jax.Array, params: Tasks
    ) -> tuple[AutoResetState, TimeStep]:
        """Step, and reset where the episode ended."""
        bank = isinstance(params, StructureBank)
        task = state.params if isinstance(params, StructureBank) else params
        assert task is not None  # a bank's state always holds its episode's task
        env_state, ts = self.env.step(state.env_state, action, task)
        ep_return = state.episode_return + ts.task_reward
        ep_length = state.episode_length + 1
        done = ts.done
        # The new episode starts as ``reset`` with this key would start it (its effects
        # draw from it); the key advances per episode.
        keys = jax.random.split(state.key)
        key = keys[0]

        def pick(new: Any, old: Any) -> Any:
            return jax.tree.map(lambda a, b: jnp.where(done, a, b), new, old)

        next_task = pick(params.draw(keys[1]), task) if isinstance(params, StructureBank) else task
        reset_state = self.env.start(next_task, state.key)
        next_state = AutoResetState(
            env_state=pick(reset_state, env_state),
            episode_return=jnp.where(done, 0.0, ep_return),
            episode_length=jnp.where(done, 0, ep_length),
            key=jnp.where(done, key, state.key),
            params=next_task if bank else None,
        )
        extras = {
            **ts.extras,
            "final_observation": ts.observation,
            "final_state": env_state,
            "episode_return": jnp.where(done, ep_return, 0.0),
            "episode_length": jnp.where(done, ep_length, 0),
        }
        if bank:
            extras["env_params"] = task
        # Observing the chosen state once is cheaper than observing the reset state
        # too and selecting between two observations (masks are [N, N, P] each).
        observation = self.env.observe(next_state.env_state, next_task)
        return next_state, dataclasses.replace(ts, observation=observation, extras=extras)
