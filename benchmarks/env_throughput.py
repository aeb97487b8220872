"""Environment steps per second: the vmapped functional core and the Gymnasium face.

Core: ``AutoReset`` environments vmapped over 1, 64 and 4096 copies, stepped
under one jitted ``lax.scan``. Actions are uniform over the three branches,
from an integer hash of (step, environment) computed in the scan: a table of
pre-drawn actions indexed by the step turned out to cost more than the
environment itself, and so would a random number generator. For ``policy =
masked`` they are instead drawn from each observation's action mask (Gumbel
noise over all ``N * N * 7`` actions), as a masked policy would; that row
times the sampling too. Each step's observation (features and mask) is carried
to the next step and returned, so XLA must materialize it, as a learner would.
Compilation is timed separately; the best of ``--repeats`` warm calls is
reported.

Face: ``gymnasium.make`` of one environment, stepped in a Stable-Baselines3-like
loop (step, reset when done), with uniform actions, and with ``action_masks()``
read before every step as ``MaskablePPO`` does. For comparison, the jitted core
step called once per step from Python, which the face avoids.

    python benchmarks/env_throughput.py --out benchmarks/results/env_throughput.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

# isort: off
import reverse_rl  # noqa: F401  (sets XLA_FLAGS, which JAX reads once, on import)
import jax
import jax.numpy as jnp

# isort: on
import gymnasium
import numpy as np

from reverse_rl.env import AutoReset, make
from reverse_rl.io import atomic_write_text

DEFAULT_OUT = Path(__file__).parent / "results" / "env_throughput.json"
WORK = 1 << 20
"""Environment steps per timed call of the core (at least 64 scan steps); a 16th for masked."""
GYM_IDS = {
    "assembly": "reverse_rl/BrickAssembly-v0",
    "disassembly": "reverse_rl/BrickDisassembly-v0",
}


def hashed_actions(t: jax.Array, n_envs: int, shape: tuple[int, int, int]) -> jax.Array:
    """int32 [n_envs, 3]: uniform-looking actions from a murmur3 finalizer of (t, env)."""
    h = t.astype(jnp.uint32) * jnp.uint32(n_envs) + jnp.arange(n_envs, dtype=jnp.uint32)
    h = (h ^ (h >> 16)) * jnp.uint32(0x85EBCA6B)
    h = (h ^ (h >> 13)) * jnp.uint32(0xC2B2AE35)
    h = h ^ (h >> 16)
    branches = [h % shape[0], (h >> 8) % shape[1], (h >> 16) % shape[2]]
    return jnp.stack(branches, axis=-1).astype(jnp.int32)


def core_runner(
    direction: str, structure: str, rules: str, mask: str, policy: str, n_envs: int, steps: int
):
    """A jitted ``key -> (state, observation, reward sum)`` of ``n_envs x steps`` steps."""
    core, params = make(direction, structure, rules=rules, mask=mask)
    env = AutoReset(core)
    shape = core.action_shape

    def run(key):
        state, ts = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, n_envs), params)

        def body(carry, t):
            state, obs, total, key = carry
            if policy == "masked":
                key, sample_key = jax.random.split(key)
                flat = obs.action_mask.reshape(n_envs, -1)
                index = jax.random.categorical(sample_key, jnp.where(flat, 0.0, -jnp.inf))
                action = jnp.stack(jnp.unravel_index(index, shape), axis=-1).astype(jnp.int32)
            else:
                action = hashed_actions(t, n_envs, shape)
            state, ts = jax.vmap(env.step, in_axes=(0, 0, None))(state, action, params)
            return (state, ts.observation, total + ts.reward.sum(), key), None

        carry = (state, ts.observation, jnp.float32(0.0), key)
        return jax.lax.scan(body, carry, jnp.arange(steps))[0][:3]

    return jax.jit(run)


def time_core(direction, structure, rules, mask, policy, n_envs, repeats):
    steps = max(64, (WORK // 16 if policy == "masked" else WORK) // n_envs)
    run = core_runner(direction, structure, rules, mask, policy, n_envs, steps)
    key = jax.random.key(0)
    start = time.perf_counter()
    compiled = run.lower(key).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(key))  # warm-up
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(compiled(jax.random.key(i + 1)))
        times.append(time.perf_counter() - start)
    best = min(times)
    return {
        "face": "core", "direction": direction, "structure": structure, "rules": rules,
        "mask": mask, "policy": policy, "n_envs": n_envs, "scan_steps": steps,
        "env_steps": n_envs * steps, "compile_s": round(compile_s, 3),
        "best_s": round(best, 4), "steps_per_s": round(n_envs * steps / best),
    }  # fmt: skip


def time_gym(direction, structure, mask, read_masks, steps, repeats):
    env = gymnasium.make(GYM_IDS[direction], structure=structure, mask=mask)
    n = env.unwrapped.structure.n_bricks
    actions = np.random.default_rng(0).integers(0, [n, n, 7], size=(steps, 3))
    env.reset(seed=0)
    times = []
    episodes = 0
    for _ in range(repeats):
        start = time.perf_counter()
        for action in actions:
            if read_masks:
                env.unwrapped.action_masks()
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
                episodes += 1
        times.append(time.perf_counter() - start)
    best = min(times)
    return {
        "face": "gymnasium", "direction": direction, "structure": structure,
        "rules": "reference", "mask": mask, "policy": "uniform", "n_envs": 1,
        "action_masks_each_step": read_masks, "env_steps": steps,
        "episodes": episodes // repeats, "best_s": round(best, 4),
        "steps_per_s": round(steps / best),
    }  # fmt: skip


def time_core_per_call(direction, structure, steps):
    """The jitted core step called from Python once per step, as a face could."""
    core, params = make(direction, structure)
    reset, step = jax.jit(core.reset), jax.jit(core.step)
    state, ts = reset(jax.random.key(0), params)
    n = core.max_bricks
    actions = np.random.default_rng(0).integers(0, [n, n, 7], size=(steps, 3)).astype(np.int32)
    jax.block_until_ready(step(state, actions[0], params))
    start = time.perf_counter()
    for action in actions:
        state, ts = step(state, action, params)
        np.asarray(ts.observation.features)
        if bool(ts.terminated) or bool(ts.truncated):
            state, ts = reset(jax.random.key(0), params)
    best = time.perf_counter() - start
    return {
        "face": "core step per Python call", "direction": direction, "structure": structure,
        "rules": "reference", "mask": "none", "policy": "uniform", "n_envs": 1,
        "env_steps": steps, "best_s": round(best, 4), "steps_per_s": round(steps / best),
    }  # fmt: skip


def machine(load_at_start: float) -> dict:
    import jaxlib

    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        # The machine may be shared: other processes' load lowers every number here.
        "load_average_1m_start": round(load_at_start, 2),
        "load_average_1m_end": round(os.getloadavg()[0], 2),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "numpy": np.__version__,
        "gymnasium": gymnasium.__version__,
        "device": str(jax.devices()[0]),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def write_result(
    out: Path, benchmark: str, rows: list, load_at_start: float, **extra: object
) -> None:
    """Write a benchmark's JSON atomically: its name, the command, the machine, ``extra``
    and its rows."""
    result = {
        "benchmark": benchmark,
        "command": " ".join(["python", *sys.argv]),
        "machine": machine(load_at_start),
        **extra,
        "results": rows,
    }
    atomic_write_text(out, json.dumps(result, indent=1) + "\n")
    print(f"wrote {out}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON file to write")
    parser.add_argument("--structure", default="10", help="preset (5, 10, 25)")
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 64, 4096])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--gym-steps", type=int, default=200_000)
    parser.add_argument("--skip-gym", action="store_true", help="time the core only")
    args = parser.parse_args(argv)

    load_at_start = os.getloadavg()[0]
    rows = []

    def report(row):
        rows.append(row)
        extra = f"  compile {row['compile_s']:.2f} s" if "compile_s" in row else ""
        print(
            f"{row['face']:>27} {row['direction']:>11} mask={row['mask']:<8} "
            f"policy={row['policy']:<7} envs={row['n_envs']:>5} "
            f"{row['steps_per_s']:>12,} steps/s{extra}",
            flush=True,
        )

    for direction in ("assembly", "disassembly"):
        for mask, policy in (("none", "uniform"), ("feasible", "uniform"), ("feasible", "masked")):
            for n_envs in args.envs:
                report(
                    time_core(
                        direction, args.structure, "reference", mask, policy, n_envs, args.repeats
                    )
                )
    if not args.skip_gym:
        for direction in ("assembly", "disassembly"):
            report(time_gym(direction, args.structure, "none", False, args.gym_steps, args.repeats))
            report(
                time_gym(direction, args.structure, "feasible", True, args.gym_steps, args.repeats)
            )
            report(time_core_per_call(direction, args.structure, 5000))

    write_result(args.out, "env_throughput", rows, load_at_start)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
