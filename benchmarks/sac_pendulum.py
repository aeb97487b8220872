"""Our SAC against Stable-Baselines3's SAC on Pendulum-v1, side by side.

Both learners get the same task and the same hyper-parameters: SB3's SAC defaults
(networks of 256 x 256 unless ``--hidden`` says otherwise, batch 256, tau 0.005, gamma
0.99, 100 random steps, one gradient step per step, a learned temperature aiming at entropy
-1) with rl-zoo's step size for Pendulum (1e-3), and the same number of steps. SB3 trains
on Gymnasium's ``Pendulum-v1``; ours on :class:`Pendulum`, the same task as a functional
JAX world (its dynamics, reward, limits, start states and 200-step episodes;
``tests/test_sac.py`` checks it step by step against Gymnasium's). Each learner's final
policy is evaluated greedily on 10 episodes per seed; the script reports both learners'
returns as mean ± std over seeds and Welch's t-test of the difference.

SB3 runs its seeds one after another in one process, ours every seed in one vmapped
program in another; each process has one core of its own (``torch`` on one thread), both
spawned (a child forked after JAX or torch started can hang)::

    python benchmarks/sac_pendulum.py --steps 20000 --seeds 4

The results in ``docs/sac.md`` were made with ``--steps 8000 --seeds 4``: on a shared
2-core CPU SB3 made 24 to 46 steps per second with networks of 256 x 256 (``--hidden 64,64``
is about twice as fast for both).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, ClassVar

import reverse_rl  # noqa: F401  (the safe XLA flag before any JAX import)

# isort: split
import jax
import jax.numpy as jnp
from flax import struct

from reverse_rl.env.types import Observation, TimeStep

SEEDS = [100 * (i + 1) for i in range(64)]
SPAWN = multiprocessing.get_context("spawn")
EVAL_EPISODES = 10
HYPERPARAMETERS: dict[str, Any] = {
    "learning_rate": 1e-3,  # rl-zoo's Pendulum-v1 setting; every other value is SB3's default
    "buffer_size": 1_000_000,
    "learning_starts": 100,
    "batch_size": 256,
    "tau": 0.005,
    "gamma": 0.99,
    "train_freq": 1,
    "gradient_steps": 1,
    "ent_coef": "auto",
}
"""What both learners train with, by SB3's names (the networks: SB3's default 256 x 256)."""

# --------------------------------------------------------------------------------------------
# Pendulum-v1 as a functional JAX world
# --------------------------------------------------------------------------------------------


@struct.dataclass
class PendulumState:
    """The pendulum's angle (0: upright) and angular velocity, and the steps taken."""

    theta: jax.Array
    theta_dot: jax.Array
    step_count: jax.Array


@struct.dataclass
class PendulumParams:
    """Gymnasium's constants, and what the trainers and the evaluation read of a world: its
    step limit, and a ``reward`` of 1 over ``n_bricks - 1 = 1``, so that a normalized
    return is the return itself."""

    max_steps: jax.Array
    reward: jax.Array
    n_bricks: jax.Array
    max_speed: jax.Array
    max_torque: jax.Array
    dt: jax.Array
    g: jax.Array
    m: jax.Array
    length: jax.Array


def pendulum_params() -> Any:
    """Pendulum-v1's numbers (``g = 10``) and its 200-step limit."""
    return PendulumParams(
        max_steps=jnp.int32(200), reward=jnp.float32(1.0), n_bricks=jnp.int32(2),
        max_speed=jnp.float32(8.0), max_torque=jnp.float32(2.0), dt=jnp.float32(0.05),
        g=jnp.float32(10.0), m=jnp.float32(1.0), length=jnp.float32(1.0),
    )  # fmt: skip


def angle_normalize(x: Any) -> Any:
    """The angle in ``[-pi, pi)``."""
    return ((x + math.pi) % (2 * math.pi)) - math.pi


def dynamics(theta: Any, theta_dot: Any, torque: Any, params: Any) -> tuple[Any, Any, Any]:
    """Gymnasium's step of the state under a torque: ``(theta', theta_dot', reward)``,
    the torque clipped to ``max_torque``, the speed to ``max_speed``."""
    p = params
    u = jnp.clip(torque, -p.max_torque, p.max_torque)
    cost = angle_normalize(theta) ** 2 + 0.1 * theta_dot**2 + 0.001 * u**2
    accel = 3 * p.g / (2 * p.length) * jnp.sin(theta) + 3.0 / (p.m * p.length**2) * u
    new_dot = jnp.clip(theta_dot + accel * p.dt, -p.max_speed, p.max_speed)
    return theta + new_dot * p.dt, new_dot, -cost


@dataclasses.dataclass(frozen=True)
class Pendulum:
    """Pendulum-v1 as a world of this package: ``reset`` / ``step`` / ``start`` /
    ``observe`` as the gripper world has them, actions in ``[-1, 1]`` scaled to the torque
    range (what SB3 does with the Box ``[-2, 2]`` of Gymnasium's), truncated after
    ``max_steps`` steps, never terminated."""

    direction: ClassVar[str] = "swingup"
    max_bricks: ClassVar[int] = 0
    feature_size: ClassVar[int] = 3
    action_size: ClassVar[int] = 1

    def start(self, params: Any, key: Any) -> Any:
        """A start state: angle uniform in ``[-pi, pi]``, velocity in ``[-1, 1]``."""
        high = jnp.array([math.pi, 1.0], jnp.float32)
        state = jax.random.uniform(key, (2,), jnp.float32, -high, high)
        return PendulumState(state[0], state[1], jnp.int32(0))

    def observe(self, state: Any, params: Any) -> Any:
        """``[cos theta, sin theta, theta_dot]``, and a one-entry action mask."""
        features = jnp.stack([jnp.cos(state.theta), jnp.sin(state.theta), state.theta_dot])
        return Observation(features.astype(jnp.float32), jnp.ones((1,), bool))

    def deterministic(self, params: Any) -> Any:
        """False: a greedy episode is always played to its limit."""
        return jnp.bool_(False)

    def _timestep(self, state: Any, params: Any, reward: Any, action: Any, done: Any) -> Any:
        extras = {"effective": jnp.bool_(True), "augmented_action": action}
        return TimeStep(self.observe(state, params), jnp.float32(reward), jnp.bool_(False),
                        done, extras)  # fmt: skip

    def reset(self, key: Any, params: Any) -> tuple[Any, Any]:
        """A fresh episode."""
        state = self.start(params, key)
        return state, self._timestep(state, params, 0.0, jnp.zeros((1,), jnp.float32), False)

    def step(self, state: Any, action: Any, params: Any) -> tuple[Any, Any]:
        """One step under the torque ``max_torque * clip(action, -1, 1)``."""
        a = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        theta, theta_dot, reward = dynamics(state.theta, state.theta_dot,
                                            params.max_torque * a[0], params)  # fmt: skip
        new = PendulumState(theta, theta_dot, state.step_count + 1)
        return new, self._timestep(new, params, reward, a, new.step_count >= params.max_steps)


# --------------------------------------------------------------------------------------------
# The two learners
# --------------------------------------------------------------------------------------------


def _pin(core: int | None) -> None:
    if core is not None and hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cores[core % len(cores)]})


def run_sb3(
    steps: int, seeds: list[int], hidden: tuple[int, ...], core: int | None
) -> list[dict[str, Any]]:
    """SB3's SAC on Gymnasium's Pendulum-v1, one seed after another, and each final
    policy's greedy evaluation."""
    _pin(core)
    import gymnasium as gym
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    torch.set_num_threads(1)
    out = []
    for seed in seeds:
        env = gym.make("Pendulum-v1")
        start = time.perf_counter()
        model = SAC("MlpPolicy", env, seed=seed, device="cpu", verbose=0,
                    policy_kwargs={"net_arch": list(hidden)}, **HYPERPARAMETERS)  # fmt: skip
        model.learn(total_timesteps=steps)
        wall = time.perf_counter() - start
        eval_env = Monitor(gym.make("Pendulum-v1"))
        eval_env.reset(seed=seed + 1)
        returns, _ = evaluate_policy(model, eval_env, n_eval_episodes=EVAL_EPISODES,
                                     deterministic=True, return_episode_rewards=True)  # fmt: skip
        out.append({"seed": seed, "wall_seconds": wall, "returns": [float(r) for r in returns]})
    return out


def sac_config(steps: int, **overrides: Any) -> Any:
    """Our SACConfig of :data:`HYPERPARAMETERS` for ``steps`` steps, evaluated greedily on
    :data:`EVAL_EPISODES` episodes every 1000 steps."""
    from reverse_rl.agents.config import SACConfig

    values = {**HYPERPARAMETERS, "eval_freq": 1000, "eval_episodes": EVAL_EPISODES, **overrides}
    return SACConfig(total_timesteps=steps, **values)


def run_ours(
    steps: int, seeds: list[int], hidden: tuple[int, ...], core: int | None
) -> dict[str, Any]:
    """Our SAC on :class:`Pendulum`, every seed in one jitted, vmapped program; the
    seconds to compile and to run reported apart."""
    _pin(core)
    import numpy as np

    from reverse_rl.agents.sac import make_sac_train
    from reverse_rl.agents.trainer import batch_trainer, compile_batched
    from reverse_rl.experiments.driver import seed_keys

    start = time.perf_counter()
    cfg = sac_config(steps, hidden=hidden)
    trainer = make_sac_train(cfg, Pendulum(), pendulum_params())
    runner = trainer.init(seed_keys(seeds))
    trainers = batch_trainer(trainer, len(seeds))
    program = compile_batched(trainers, runner, cfg.num_updates)
    compiled = time.perf_counter()
    _, metrics, finals = jax.block_until_ready(program(trainers, runner))
    done = time.perf_counter()
    returns = np.asarray(finals["swingup"].return_normalized)
    curve = np.asarray(metrics["swingup/eval/return_normalized"])
    return {
        "compile_seconds": compiled - start,
        "run_seconds": done - compiled,
        "per_seed": [
            {
                "seed": s,
                "returns": [float(r) for r in returns[i]],
                "eval_curve": [float(r) for r in curve[i]],
            }
            for i, s in enumerate(seeds)
        ],
    }


# --------------------------------------------------------------------------------------------
# The comparison
# --------------------------------------------------------------------------------------------


def welch(a: list[float], b: list[float]) -> dict[str, float]:
    """Welch's two-sided t-test of two samples' means."""
    from scipy import stats

    result = stats.ttest_ind(a, b, equal_var=False)
    return {"t": float(result.statistic), "p": float(result.pvalue)}


def summarize(values: list[float]) -> dict[str, float]:
    """Mean and sample standard deviation."""
    import numpy as np

    x = np.asarray(values, float)
    return {"mean": float(x.mean()), "std": float(x.std(ddof=1)) if len(x) > 1 else 0.0}


def _versions() -> dict[str, str]:
    from importlib.metadata import version

    names = ("reverse-rl", "jax", "flax", "optax", "stable-baselines3", "torch", "gymnasium")
    return {name: version(name) for name in names}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument(
        "--hidden",
        default="256,256",
        help="hidden widths of every network, both learners (SB3's: 256,256)",
    )
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/sac_pendulum.json"))
    args = parser.parse_args(argv)
    try:
        hidden = tuple(int(h) for h in args.hidden.split(","))
    except ValueError:
        hidden = ()
    if not hidden or min(hidden) < 1:
        parser.error(f"--hidden must be positive widths such as 256,256, got {args.hidden!r}")
    if args.steps < 1:
        parser.error(f"--steps must be at least 1, got {args.steps}")
    if not 2 <= args.seeds <= len(SEEDS):
        parser.error(f"--seeds must be from 2 to {len(SEEDS)}, got {args.seeds}")
    seeds = SEEDS[: args.seeds]
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=2, mp_context=SPAWN) as pool:
        sb3_job = pool.submit(run_sb3, args.steps, seeds, hidden, 0)
        ours_job = pool.submit(run_ours, args.steps, seeds, hidden, 1)
        sb3, ours = sb3_job.result(), ours_job.result()
    ours_final = [sum(s["returns"]) / len(s["returns"]) for s in ours["per_seed"]]
    sb3_final = [sum(s["returns"]) / len(s["returns"]) for s in sb3]
    from reverse_rl.experiments.provenance import machine

    data = {
        "command": "python benchmarks/sac_pendulum.py " + " ".join(argv or sys.argv[1:]),
        "steps": args.steps,
        "seeds": seeds,
        "hyperparameters": {**HYPERPARAMETERS, "hidden": list(hidden)},
        "eval_episodes": EVAL_EPISODES,
        "ours": {**ours, "final_return": summarize(ours_final)},
        "sb3": {
            "per_seed": sb3,
            "final_return": summarize(sb3_final),
            "wall_seconds": sum(s["wall_seconds"] for s in sb3),
        },
        "welch": welch(ours_final, sb3_final),
        "wall_seconds": time.perf_counter() - start,
        "versions": _versions(),
        "machine": machine(),
    }
    from reverse_rl.io import atomic_write_text

    atomic_write_text(args.out, json.dumps(data, indent=1) + "\n")
    o, s, w = data["ours"]["final_return"], data["sb3"]["final_return"], data["welch"]
    print(
        f"ours {o['mean']:.1f} ± {o['std']:.1f}, SB3 {s['mean']:.1f} ± {s['std']:.1f} "
        f"over {len(seeds)} seeds at {args.steps} steps; Welch t {w['t']:.2f}, p {w['p']:.3f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
