"""Environment steps per second of the gripper world beside the brick world, in one run.

Core: ``AutoReset`` environments vmapped over ``--envs`` copies (4096), stepped under
one jitted ``lax.scan`` (256 steps a call at 4096 copies), with uniform random actions
made from an integer hash of (step, copy) inside the scan (a random number generator
would cost more than either world's step, see benchmarks/env_throughput.py): three
numbers in ``[-1, 1]`` for the gripper, ``(brick, target, position)`` for the brick
world. Each step's observation is carried to the next, so XLA must materialize it, as a
learner would. Compilation is timed apart; the best of ``--repeats`` warm calls counts.

Vector: the native vector env of each world (``gymnasium.make_vec(...,
vectorization_mode="vector_entry_point")``, ``--envs`` copies), stepped from Python
with numpy actions drawn before the clock starts, every returned array on the host.

Both worlds run the same preset (``--structure``, 5 bricks), the brick world under its
reference rules without a mask; its rows come from its own benchmarks' functions
(env_throughput.time_core, vector_env.time_vector), so they are comparable with theirs.

    python benchmarks/gripper_throughput.py --out benchmarks/results/gripper_throughput.json
"""

from __future__ import annotations

import argparse
import os
import subprocess
import time
from pathlib import Path
from typing import Any

# isort: off
import reverse_rl  # noqa: F401  (sets XLA_FLAGS, which JAX reads once, on import)
import jax
import jax.numpy as jnp

# isort: on
import gymnasium
import numpy as np

import env_throughput
import vector_env
from env_throughput import hashed_actions
from reverse_rl import gripper
from reverse_rl.env import AutoReset

DEFAULT_OUT = Path(__file__).parent / "results" / "gripper_throughput.json"
WORLDS = ("gripper", "brick")
IDS = {
    "assembly": "reverse_rl/GripperAssembly-v0",
    "disassembly": "reverse_rl/GripperDisassembly-v0",
}
TARGETS = {"core": 10_000_000, "vector": 1_000_000}
"""Steps per second each face of the gripper world should reach at 4096 copies."""


def uniform_actions(t: jax.Array, n_envs: int) -> jax.Array:
    """float32 [n_envs, 3] uniform in [-1, 1], from the brick world's hash of (t, copy)."""
    h = hashed_actions(t, n_envs, (256, 256, 256)).astype(jnp.float32)
    return h / 127.5 - 1.0


def gripper_runner(direction: str, structure: str, n_envs: int, steps: int):
    """A jitted ``key -> (state, observation, reward sum)`` of ``n_envs x steps`` steps."""
    core, params = gripper.make(direction, structure)
    env = AutoReset(core)  # type: ignore[arg-type]  # duck-typed: start, step, observe

    def run(key):
        state, ts = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, n_envs), params)

        def body(carry, t):
            state, _, total = carry
            actions = uniform_actions(t, n_envs)
            state, ts = jax.vmap(env.step, in_axes=(0, 0, None))(state, actions, params)
            return (state, ts.observation, total + ts.reward.sum()), None

        return jax.lax.scan(body, (state, ts.observation, jnp.float32(0.0)), jnp.arange(steps))[0]

    return jax.jit(run)


def time_gripper_core(direction: str, structure: str, n_envs: int, repeats: int) -> dict:
    """The brick world's :func:`env_throughput.time_core`, for the gripper: its runner
    compiled and timed the same way (as many steps per call)."""
    steps = max(64, env_throughput.WORK // n_envs)
    run = gripper_runner(direction, structure, n_envs, steps)
    key = jax.random.key(0)
    start = time.perf_counter()
    compiled = run.lower(key).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(key))  # warm-up
    times = [timed(compiled, jax.random.key(i + 1)) for i in range(repeats)]
    return {
        "direction": direction, "structure": structure, "n_envs": n_envs, "scan_steps": steps,
        "env_steps": n_envs * steps, "compile_s": round(compile_s, 3),
        "best_s": round(min(times), 4), "steps_per_s": round(n_envs * steps / min(times)),
    }  # fmt: skip


def timed(compiled: Any, key: jax.Array) -> float:
    start = time.perf_counter()
    jax.block_until_ready(compiled(key))
    return time.perf_counter() - start


def time_gripper_vector(direction: str, structure: str, n_envs: int, steps: int, repeats: int):
    """The native vector env stepped from Python with numpy actions drawn beforehand."""
    env = gymnasium.make_vec(
        IDS[direction], num_envs=n_envs, vectorization_mode="vector_entry_point",
        structure=structure,
    )  # fmt: skip
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, n_envs, 3)).astype(np.float32)
    env.reset(seed=0)
    env.step(actions[0])  # compiles
    times, episodes = [], 0
    for _ in range(repeats):
        env.reset(seed=0)
        start = time.perf_counter()
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            episodes += int((terminated | truncated).sum())
        times.append(time.perf_counter() - start)
    env.close()
    return {
        "direction": direction, "structure": structure, "n_envs": n_envs, "steps": steps,
        "env_steps": n_envs * steps, "episodes_per_loop": episodes // repeats,
        "best_s": round(min(times), 4), "steps_per_s": round(n_envs * steps / min(times)),
    }  # fmt: skip


def table(rows: list[dict]) -> str:
    """The rows side by side: one line per face and direction, one column per world."""
    lines = [f"{'face':<7} {'direction':<12}" + "".join(f"{w:>14}" for w in WORLDS) + "  target"]
    for face in ("core", "vector"):
        for direction in ("assembly", "disassembly"):
            cells = {r["world"]: r["steps_per_s"] for r in rows
                     if r["face"] == face and r["direction"] == direction}  # fmt: skip
            lines.append(
                f"{face:<7} {direction:<12}"
                + "".join(f"{cells[w]:>14,}" for w in WORLDS)
                + f"  {TARGETS[face]:,}"
            )
    return "\n".join(lines) + "\n(environment steps per second)"


def measure(face: str, world: str, direction: str, args: argparse.Namespace) -> dict:
    """One row: the gripper's by this file, the brick world's by its own benchmarks."""
    n, steps, repeats = args.envs, args.vector_steps, args.repeats
    if face == "core" and world == "gripper":
        return time_gripper_core(direction, args.structure, n, repeats)
    if face == "core":
        return env_throughput.time_core(
            direction, args.structure, "reference", "none", "uniform", n, repeats
        )
    if world == "gripper":
        return time_gripper_vector(direction, args.structure, n, steps, repeats)
    return vector_env.time_vector(
        "vector_entry_point", direction, args.structure, "none", n, steps, False, repeats
    )


def source() -> dict:
    """The commit of the checkout, and whether the gripper core that ran (the files
    imported) is that commit's."""

    def git(*args: str) -> str:
        done = subprocess.run(
            ["git", "-C", str(Path(__file__).parent), *args],
            capture_output=True, text=True, check=False,
        )  # fmt: skip
        return done.stdout

    package = Path(gripper.__file__).parent
    files = ("__init__.py", "types.py", "physics.py", "core.py")
    same = all(
        (package / name).read_text() == git("show", f"HEAD:src/reverse_rl/gripper/{name}")
        for name in files
    )
    return {"commit": git("rev-parse", "HEAD").strip(), "gripper_core_as_committed": same}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON file to write")
    parser.add_argument("--structure", default="5", help="preset of both worlds (5, 10, 25)")
    parser.add_argument("--envs", type=int, default=4096, help="copies of each environment")
    parser.add_argument("--vector-steps", type=int, default=100, help="steps per timed loop")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    load_at_start = os.getloadavg()[0]
    rows = []
    for direction in ("assembly", "disassembly"):
        for face in ("core", "vector"):
            for world in WORLDS:
                row = {"face": face, "world": world, **measure(face, world, direction, args)}
                rows.append(row)
                print(
                    f"{face:>6} {world:>8} {direction:>11} envs={args.envs:>5} "
                    f"{row['steps_per_s']:>12,} steps/s",
                    flush=True,
                )
    print(table(rows))
    env_throughput.write_result(args.out, "gripper_throughput", rows, load_at_start,
                                source=source(), targets_steps_per_s=TARGETS)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
