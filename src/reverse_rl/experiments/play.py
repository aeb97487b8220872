"""One greedy episode of a saved policy, recorded state by state for ``rrl play``.

Where :mod:`reverse_rl.experiments.evaluate` scores many episodes in one compiled
program, this plays one and keeps every state, to be drawn. The step and the policy
are compiled separately and called from Python, so the episode can stop where a
greedy policy is stuck: in a world without chances a step that changes nothing leaves
the observation, and so the greedy action, as they were, and every later step would
repeat it up to the time limit (the same reason :func:`reverse_rl.evaluation.run_episode`
stops there). That step is kept, so the picture shows where the policy stopped.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

import jax
import numpy as np

from reverse_rl.structures import Structure

if TYPE_CHECKING:
    from reverse_rl.agents.policy import PolicySpec
    from reverse_rl.env.render import EpisodeStep
    from reverse_rl.world import World

T = TypeVar("T")


def greedy_steps(
    env: Any, env_params: Any, spec: PolicySpec, params: Any, record: Callable[..., T],
    deterministic: bool = True, key: jax.Array | None = None,
) -> list[T]:  # fmt: skip
    """Play the greedy policy of ``spec`` with ``params`` (one seed's, no leading axis) in
    ``env`` until the episode ends, or, where ``deterministic``, until a step changes
    nothing; ``record(k, action, state, ts)`` makes each state's entry, the initial
    state's first."""
    from reverse_rl.agents.rollout import greedy_policy
    from reverse_rl.env.render import play_steps

    network, head = spec.build()
    act = jax.jit(greedy_policy(network, head, params))
    policy_key = jax.random.key(0)  # a greedy policy ignores its key

    def choose(k: int, state: Any, ts: Any) -> Any:
        if deterministic and k > 1 and not bool(ts.extras["effective"]):
            return None  # stuck: the next action would be the same one
        return act(policy_key, ts.observation)

    return play_steps(env, env_params, choose, record, key=key)


def policy_env(
    spec: PolicySpec, direction: str, world: World, structure: Structure
) -> tuple[PolicySpec, Any, Any]:
    """The spec (resized for an entity network), environment and parameters a saved policy
    plays ``direction`` of ``structure`` in: the world's, built as evaluation builds it
    (:func:`reverse_rl.experiments.factory.make_env`), padded to the policy's bricks."""
    from reverse_rl.experiments.factory import make_env

    if spec.any_size:
        spec = spec.resized(structure.n_bricks)
    env, env_params = make_env(direction, world, spec.max_bricks, goal_in_obs=spec.any_size,
                               structure=structure)  # fmt: skip
    return spec, env, env_params


def brick_policy_episode(
    spec: PolicySpec, params: Any, direction: str, world: World, structure: Structure
) -> list[EpisodeStep]:
    """The greedy episode of a brick-world policy (one seed's ``params``) on ``direction``
    of ``structure`` in ``world`` (its rules, mask and effects), as the steps that
    :func:`reverse_rl.env.render.save_episode` draws."""
    from reverse_rl.env.render import episode_step

    spec, env, env_params = policy_env(spec, direction, world, structure)

    def record(k: int, action: Any, state: Any, ts: Any) -> EpisodeStep:
        triple = None if action is None else tuple(int(v) for v in np.asarray(action))
        return episode_step(k, triple, state, ts)  # type: ignore[arg-type]

    return greedy_steps(env, env_params, spec, params, record, deterministic=not world.random)


@dataclasses.dataclass(frozen=True)
class GripperStep:
    """One state of a gripper-world episode: the state after decision ``step``."""

    step: int
    """Decisions taken so far (0 for the initial state)."""
    state: Any
    """The :class:`~reverse_rl.gripper.types.GripperState`, as numpy arrays."""
    task_reward: float
    """The step's reward without shaping (0 for the initial state)."""
    effective: bool
    terminated: bool
    truncated: bool
    progress: int
    """Goal slots filled (assembly) or bricks in the tray (disassembly) after the step."""


@dataclasses.dataclass(frozen=True)
class GripperEpisode:
    """A recorded gripper-world episode and the task it was played in."""

    direction: str
    params: Any
    """The task's :class:`~reverse_rl.gripper.types.GripperParams`."""
    steps: list[GripperStep]

    def titles(self) -> list[str]:
        """One line per state: the step, what is done of the task, and how it ended."""
        total = int(self.params.n_bricks) - 1
        done = "filled" if self.direction == "assembly" else "in the tray"
        out = []
        for s in self.steps:
            held = int(s.state.held)
            grip = f"holding {held}" if held >= 0 else "closed" if bool(s.state.closed) else "open"
            end = ", done" if s.terminated else ", time limit" if s.truncated else ""
            out.append(f"{self.direction} step {s.step}: {s.progress}/{total} {done}, {grip}{end}")
        return out


def gripper_policy_episode(
    spec: PolicySpec, params: Any, direction: str, world: World, structure: Structure
) -> GripperEpisode:
    """The greedy episode of a gripper-world policy (one seed's ``params``, a Gaussian
    head whose mode is its mean) on ``direction`` of ``structure`` in ``world``; it stops
    where a step changes nothing (the world has no chances)."""
    spec, env, env_params = policy_env(spec, direction, world, structure)
    progress = jax.jit(env.progress)

    def record(k: int, action: Any, state: Any, ts: Any) -> GripperStep:
        return GripperStep(
            step=k, state=jax.device_get(state),
            task_reward=float(ts.extras["task_reward"]) if k else 0.0,
            effective=bool(ts.extras["effective"]), terminated=bool(ts.terminated),
            truncated=bool(ts.truncated), progress=int(progress(state, env_params)),
        )  # fmt: skip

    steps = greedy_steps(env, env_params, spec, params, record)
    return GripperEpisode(direction, jax.device_get(env_params), steps)


__all__ = [
    "GripperEpisode", "GripperStep", "brick_policy_episode", "greedy_steps",
    "gripper_policy_episode", "policy_env",
]  # fmt: skip
