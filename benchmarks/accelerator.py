"""The learners and the gripper world on whatever device JAX sees, in one JSON.

Three measurements, each by an existing benchmark's function, so their numbers compare
with those benchmarks' on the CPU:

- the ``paper`` preset's PPO (SB3's defaults, factorized head, no mask) on 5 bricks at
  8, 64 and 512 seeds in one vmapped program (``sb3_compare.run_ours``: setup,
  compilation and run timed apart);
- the ``fast`` preset's PPO on the same structure (``sb3_compare.run_fast``, compilation
  included);
- the gripper world's vmapped core, both directions, uniform actions
  (``gripper_throughput.time_gripper_core``, best of ``--repeats`` warm calls).

The JSON (``env_throughput.write_result``) names the device (``device``, its platform
and kind) beside the machine. On a GPU the defaults are the measurement; on a CPU a
small configuration shows that it works, for example::

    python benchmarks/accelerator.py
    python benchmarks/accelerator.py --seeds 2 8 --steps 2048 --n-steps 512 \\
        --fast-steps 2048 --gripper-envs 64 --out benchmarks/results/accelerator_cpu.json
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

# isort: off
import reverse_rl  # noqa: F401  (sets XLA_FLAGS, which JAX reads once, on import)
import jax

# isort: on
import env_throughput
import gripper_throughput
import sb3_compare
from reverse_rl.agents.config import PPOConfig

DEFAULT_OUT = Path(__file__).parent / "results" / "accelerator.json"


def device() -> dict[str, Any]:
    """The device the programs ran on, as JAX names it."""
    first = jax.devices()[0]
    return {"platform": first.platform, "kind": first.device_kind, "count": jax.device_count()}


def paper_row(bricks: str, steps: int, n_steps: int, n_seeds: int) -> dict[str, Any]:
    """The paper preset's PPO with ``n_seeds`` seeds in one program."""
    result = sb3_compare.run_ours(bricks, steps, sb3_compare.SEEDS[:n_seeds], n_steps)
    cfg = PPOConfig(total_timesteps=steps, num_steps=n_steps)
    env_steps = cfg.num_updates * cfg.batch_size * n_seeds
    returns = [sum(s["return_normalized"]) / len(s["return_normalized"])
               for s in result["per_seed"]]  # fmt: skip
    return {
        "what": "paper", "bricks": bricks, "seeds": n_seeds, "steps_per_seed": steps,
        "env_steps": env_steps, "setup_s": round(result["setup_seconds"], 2),
        "compile_s": round(result["compile_seconds"], 2),
        "run_s": round(result["run_seconds"], 2), "wall_s": round(result["wall_seconds"], 2),
        "run_steps_per_s": round(env_steps / result["run_seconds"]),
        "seconds_per_seed_run": round(result["wall_seconds"] / n_seeds, 3),
        "mean_return_normalized": round(sum(returns) / len(returns), 3),
    }  # fmt: skip


def fast_row(bricks: str, n_seeds: int, steps: int | None) -> dict[str, Any]:
    """The fast preset's PPO, compilation included."""
    result = sb3_compare.run_fast(bricks, sb3_compare.SEEDS[:n_seeds], steps)
    return {
        "what": "fast", "bricks": bricks, "seeds": n_seeds, "env_steps": result["env_steps"],
        "wall_s": round(result["wall_seconds"], 2),
        "steps_per_s": round(result["env_steps_per_second"]),
        "solved_seeds": result["solved_seeds"],
    }  # fmt: skip


def gripper_row(direction: str, bricks: str, n_envs: int, repeats: int) -> dict[str, Any]:
    """The gripper world's vmapped core."""
    row = gripper_throughput.time_gripper_core(direction, bricks, n_envs, repeats)
    return {"what": "gripper core", **row}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON file to write")
    parser.add_argument("--bricks", default="5", choices=["5", "10"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[8, 64, 512],
                        help="seeds of the paper preset, one program each")  # fmt: skip
    parser.add_argument("--steps", type=int, default=100_000, help="paper preset budget a seed")
    parser.add_argument("--n-steps", type=int, default=2048, help="paper preset rollout")
    parser.add_argument("--fast-seeds", type=int, default=8)
    parser.add_argument("--fast-steps", type=int, default=None,
                        help="fast preset budget a seed (default: the preset's)")  # fmt: skip
    parser.add_argument("--gripper-envs", type=int, default=4096)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    limit = len(sb3_compare.SEEDS)
    if not all(1 <= n <= limit for n in [*args.seeds, args.fast_seeds]):
        parser.error(f"--seeds and --fast-seeds must be 1..{limit}")
    if args.steps < 1 or args.n_steps < 64 or args.n_steps % 64:
        parser.error("--steps must be positive, --n-steps a multiple of 64")
    if (args.fast_steps is not None and args.fast_steps < 1) or args.gripper_envs < 1:
        parser.error("--fast-steps and --gripper-envs must be positive")
    if args.repeats < 1:
        parser.error("--repeats must be positive")

    load_at_start = os.getloadavg()[0]
    start = time.perf_counter()
    rows = [paper_row(args.bricks, args.steps, args.n_steps, n) for n in args.seeds]
    rows.append(fast_row(args.bricks, args.fast_seeds, args.fast_steps))
    rows += [gripper_row(d, args.bricks, args.gripper_envs, args.repeats)
             for d in ("assembly", "disassembly")]  # fmt: skip
    for row in rows:
        print({k: v for k, v in row.items() if k not in ("scan_steps", "best_s")}, flush=True)
    env_throughput.write_result(args.out, "accelerator", rows, load_at_start, device=device(),
                                wall_s=round(time.perf_counter() - start, 1))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
