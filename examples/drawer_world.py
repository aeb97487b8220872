"""A world of one's own for Reverse RL: a drawer that clicks as it slides.

The drawer's state is how far it is open, ``x`` in ``[0, 1]``; an action ``a`` in
``[-1, 1]`` slides it by ``speed * a`` (stopped at either end). It clicks past each of
``n_bricks - 1`` evenly spaced notches, and each click pays ``reward``. Opening it
fully is the disassembly; shutting it, the assembly. Reverse RL learns to shut the
drawer from experience of opening it: the reversal of a slide is the slide back.

The file uses only the interface of ``docs/reverse_rl_for_your_world.md``: the two
environments, their params and state, and a :class:`~reverse_rl.reversal.Reversal`.
Run it from the repository root: ``python examples/drawer_world.py`` trains Reverse RL
on it (two seeds, under a minute on a laptop CPU) and prints how the shutting policy,
which never acted in the assembly world, does there.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
from flax import struct

from reverse_rl.env.types import Observation, TimeStep
from reverse_rl.reversal import ReversedSteps, reverse_episodes

# -- the world ---------------------------------------------------------------------------------


@struct.dataclass
class DrawerState:
    """Where the drawer is."""

    x: jax.Array
    """float32 []: how far open, 0 (shut) to 1 (fully open)."""
    step_count: jax.Array
    """int32 []: steps taken in this episode (evaluations read it)."""


@struct.dataclass
class DrawerParams:
    """The numbers of the task (traced: one program serves every value)."""

    n_bricks: jax.Array
    """int32 []: the notches plus one. The package's name for "units of progress plus
    one": normalized returns divide by ``reward * (n_bricks - 1)``."""
    reward: jax.Array
    """float32 []: what one click pays."""
    max_steps: jax.Array
    """int32 []: steps after which an episode is truncated."""
    speed: jax.Array
    """float32 []: how far one step at ``|a| = 1`` slides the drawer."""


def make_params(notches: int = 3, max_steps: int = 12, speed: float = 0.25) -> DrawerParams:
    """The drawer's params (a click per notch, 0.1 each)."""
    return DrawerParams(jnp.int32(notches + 1), jnp.float32(0.1), jnp.int32(max_steps),
                        jnp.float32(speed))  # fmt: skip


def slide(state: DrawerState, action: jax.Array, params: DrawerParams) -> DrawerState:
    """The one rule of the world: the drawer slides by ``speed * a`` and stops at the ends
    (a non-finite action does nothing; the step count is left as it is)."""
    a = jnp.where(jnp.isfinite(action[0]), jnp.clip(action[0], -1.0, 1.0), 0.0)
    return state.replace(x=jnp.clip(state.x + params.speed * a, 0.0, 1.0))


@dataclasses.dataclass(frozen=True)
class DrawerEnv:
    """Opening or shutting the drawer (hashable config; all numbers are in the params)."""

    direction: ClassVar[str] = ""
    max_bricks: int = 1
    """The learners read it; a Gaussian policy's size does not depend on it."""

    @property
    def feature_size(self) -> int:
        """The observation: where the drawer is."""
        return 1

    @property
    def action_size(self) -> int:
        """The action: how hard to push (positive opens)."""
        return 1

    def clicks(self, x: jax.Array, params: DrawerParams) -> jax.Array:
        """int32 []: the notches this direction has passed at ``x``."""
        raise NotImplementedError

    def start(self, params: DrawerParams, key: jax.Array) -> DrawerState:
        """Where an episode starts: shut to open it, fully open to shut it."""
        return DrawerState(jnp.float32(0.0 if self.direction == "disassembly" else 1.0),
                           jnp.int32(0))  # fmt: skip

    def is_done_state(self, state: DrawerState, params: DrawerParams) -> jax.Array:
        """bool []: every notch passed."""
        return self.clicks(state.x, params) >= params.n_bricks - 1

    def deterministic(self, params: DrawerParams) -> jax.Array:
        """bool []: nothing happens by chance."""
        return jnp.bool_(True)

    def observe(self, state: DrawerState, params: DrawerParams) -> Observation:
        """The features and a one-entry mask (the action is continuous)."""
        return Observation(features=state.x[None], action_mask=jnp.ones((1,), bool))

    def reset(self, key: jax.Array, params: DrawerParams) -> tuple[DrawerState, TimeStep]:
        """Start an episode; the extras have the keys and shapes of every step's."""
        state = self.start(params, key)
        extras = {"effective": jnp.bool_(False), "augmented_action": jnp.zeros((1,))}
        no = jnp.bool_(False)
        return state, TimeStep(self.observe(state, params), jnp.float32(0.0), no, no, extras)

    def step(
        self, state: DrawerState, action: jax.Array, params: DrawerParams
    ) -> tuple[DrawerState, TimeStep]:
        """Slide; pay ``reward`` per click; end when every notch is passed (terminated) or
        at the time limit (truncated)."""
        nxt = slide(state, action, params).replace(step_count=state.step_count + 1)
        moved = nxt.x - state.x
        gain = self.clicks(nxt.x, params) - self.clicks(state.x, params)
        terminated = self.is_done_state(nxt, params)
        extras = {
            "effective": jnp.abs(moved) > 1e-6,
            "augmented_action": (moved / params.speed)[None],  # what the step really did
        }
        return nxt, TimeStep(
            observation=self.observe(nxt, params),
            reward=params.reward * gain.astype(jnp.float32),
            terminated=terminated,
            truncated=(nxt.step_count >= params.max_steps) & ~terminated,
            extras=extras,
        )


def passed(distance: jax.Array, params: DrawerParams) -> jax.Array:
    """int32 []: notches within ``distance`` of the start (the notches sit at every
    ``1 / (n_bricks - 1)``; a float's rounding error does not miss one)."""
    return jnp.floor(distance * (params.n_bricks - 1) + 1e-4).astype(jnp.int32)


class OpenDrawer(DrawerEnv):
    """The disassembly: open the drawer fully."""

    direction = "disassembly"

    def clicks(self, x: jax.Array, params: DrawerParams) -> jax.Array:
        """Notches passed opening."""
        return passed(x, params)


class ShutDrawer(DrawerEnv):
    """The assembly: shut the drawer."""

    direction = "assembly"

    def clicks(self, x: jax.Array, params: DrawerParams) -> jax.Array:
        """Notches passed shutting."""
        return passed(1.0 - x, params)


# -- its reversal ------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class DrawerReversal:
    """The drawer's :class:`~reverse_rl.reversal.Reversal`: a slide is undone by the slide
    back, ``-augmented_action``."""

    assembly: ShutDrawer = dataclasses.field(default_factory=ShutDrawer)
    disassembly: OpenDrawer = dataclasses.field(default_factory=OpenDrawer)

    def replays(self, before: Any, action: jax.Array, after: Any, params: Any) -> jax.Array:
        """bool []: sliding by ``action`` from ``before`` lands at ``after``."""
        return jnp.abs(slide(before, action, params).x - after.x) <= 1e-5

    def reverse(self, traj: Any, params: Any) -> ReversedSteps:
        """One column of an opening rollout as shutting experience. A step is a candidate
        where it moved the drawer and the drawer was not shut already (a shutting episode
        ends there); it is kept where its slide back replays."""
        before, after = traj.next_state, traj.state
        action = -traj.augmented_action
        shut = jax.vmap(self.assembly.is_done_state, in_axes=(0, None))
        candidate = traj.effective & ~shut(before, params)
        kept = candidate & jax.vmap(self.replays, in_axes=(0, 0, 0, None))(
            before, action, after, params
        )
        clicks = jax.vmap(self.assembly.clicks, in_axes=(0, None))
        gain = clicks(after.x, params) - clicks(before.x, params)
        return reverse_episodes(
            traj,
            obs=jax.vmap(self.assembly.observe, in_axes=(0, None))(before, params),
            action=jnp.where(kept[:, None], action, 0.0),
            reward=jnp.where(kept, params.reward * gain.astype(jnp.float32), 0.0),
            next_features=traj.features,
            terminated=candidate & shut(after, params),
            weight=kept.astype(jnp.float32),
            effective=candidate,
        )


# -- training it -------------------------------------------------------------------------------


def train(seeds: int = 2, total_timesteps: int = 8192) -> dict[str, Any]:
    """Reverse RL on the drawer: returns the final evaluations of both policies by
    direction (``success`` and ``return_normalized`` per seed and episode) and the
    metrics of every update."""
    from reverse_rl.agents.config import PPOConfig, RRLConfig
    from reverse_rl.agents.rrl import make_rrl_train

    ppo = PPOConfig(total_timesteps=total_timesteps, num_envs=16, num_steps=32,
                    minibatch_size=128, update_epochs=4, hidden=(32, 32), head="gaussian",
                    eval_episodes=2)  # fmt: skip
    config = RRLConfig(ppo=ppo, disassembly_head="gaussian", assembly_head="gaussian",
                       assembly_update="awr")  # fmt: skip
    trainer = make_rrl_train(config, DrawerReversal(), make_params())
    _, metrics, finals = trainer(jax.random.split(jax.random.key(0), seeds))
    return {"finals": finals, "metrics": metrics}


if __name__ == "__main__":
    out = train()
    for direction, stats in out["finals"].items():
        print(f"{direction}: success {float(stats.success.mean()):.2f}, "
              f"normalized return {float(stats.return_normalized.mean()):.2f}")  # fmt: skip
    kept = out["metrics"]["reversal/kept_fraction"]
    print(f"reversal/kept_fraction: {float(kept.min()):.3f} (the lowest of any update)")
