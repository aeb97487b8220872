"""Stable-Baselines3 PPO on our Gymnasium face against our ``paper`` preset, side by side.

Both learners get the same task (reference rules, no mask, the paper's budgets)
and the same hyper-parameters (SB3's PPO defaults, which the ``paper`` preset
copies). For each seed the script records the wall time and the final
deterministic evaluation (10 episodes), then reports the wall-time ratio for
all seeds and both learners' outcomes per seed.

SB3 runs one seed per process (one core each, ``torch`` on one thread); ours
runs every seed in one vmapped program on one core. Per-seed SB3 results are
written as they finish, so an interrupted run resumes where it stopped::

    python benchmarks/sb3_compare.py --bricks 5 --steps 100000 --seeds 8 --workers 2
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import reverse_rl  # noqa: F401  (the safe XLA flag before any JAX import; registers the ids)

SEEDS = [100 * (i + 1) for i in range(16)]
SPAWN = multiprocessing.get_context("spawn")
"""Every pool starts fresh interpreters: a child forked after JAX or torch started can hang
forever in XLA compilation."""


def _pin(core: int | None) -> None:
    if core is not None and hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cores[core % len(cores)]})


def run_sb3(bricks: str, steps: int, seed: int, core: int | None) -> dict[str, Any]:
    """One SB3 PPO run (defaults = the paper's) and its final deterministic evaluation."""
    _pin(core)
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy

    torch.set_num_threads(1)
    env = gym.make("reverse_rl/BrickAssembly-v0", structure=bricks)
    start = time.perf_counter()
    model = PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0)
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - start
    eval_env = gym.make("reverse_rl/BrickAssembly-v0", structure=bricks)
    rewards, lengths = evaluate_policy(model, eval_env, n_eval_episodes=10, deterministic=True,
                                       return_episode_rewards=True)  # fmt: skip
    best = 0.1 * (int(bricks) - 1)
    return {
        "seed": seed,
        "wall_seconds": wall,
        "return_normalized": [float(r) / best for r in rewards],
        "episode_length": [int(n) for n in lengths],
    }


def run_ours(bricks: str, steps: int, seeds: list[int], core: int | None) -> dict[str, Any]:
    """Our ``paper`` preset, every seed in one jitted, vmapped program (compile included)."""
    _pin(core)
    import jax
    import numpy as np

    from reverse_rl.agents.config import PPOConfig
    from reverse_rl.agents.ppo import make_train
    from reverse_rl.env import make

    start = time.perf_counter()
    env, params = make("assembly", bricks)
    trainer = make_train(PPOConfig(total_timesteps=steps), env, params)
    keys = jax.numpy.stack([jax.random.key(s) for s in seeds])
    _, _, finals = trainer(keys)
    jax.block_until_ready(finals)
    wall = time.perf_counter() - start
    stats = jax.device_get(finals["assembly"])
    return {
        "wall_seconds": wall,
        "per_seed": [
            {"seed": s, "return_normalized": np.asarray(stats.return_normalized[i]).tolist(),
             "episode_length": np.asarray(stats.length[i]).astype(int).tolist()}
            for i, s in enumerate(seeds)
        ],
    }  # fmt: skip


def run_fast(bricks: str, seeds: list[int], core: int | None) -> dict[str, Any]:
    """Our ``fast`` preset on the same structure: environment steps per second, all seeds."""
    _pin(core)
    import jax
    import numpy as np

    from reverse_rl.agents.ppo import make_train
    from reverse_rl.env import make
    from reverse_rl.experiments import presets

    start = time.perf_counter()
    cfg = presets.ppo_config("fast", int(bricks), "ppo", "assembly")
    env, params = make("assembly", bricks, **presets.env_settings("fast"))
    trainer = make_train(cfg, env, params)
    _, _, finals = trainer(jax.numpy.stack([jax.random.key(s) for s in seeds]))
    jax.block_until_ready(finals)
    wall = time.perf_counter() - start
    steps = cfg.num_updates * cfg.batch_size * len(seeds)
    return {
        "wall_seconds": wall,
        "env_steps": steps,
        "env_steps_per_second": steps / wall,
        "solved_seeds": int(np.sum(np.asarray(finals["assembly"].success).all(axis=1))),
    }


def machine() -> dict[str, Any]:
    """Machine and versions, SB3's stack included."""
    from reverse_rl.experiments import runs

    extra = ("torch", "stable-baselines3", "gymnasium")
    return {**runs.versions(extra), **runs.machine()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bricks", default="5", choices=["5", "10"])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--workers", type=int, default=2, help="SB3 processes (one core each)")
    parser.add_argument("--out", default=None, help="JSON path (default benchmarks/results/)")
    parser.add_argument("--skip-sb3", action="store_true", help="reuse SB3 results in --out")
    args = parser.parse_args(argv)
    if not 1 <= args.seeds <= len(SEEDS):
        parser.error(f"--seeds must be 1..{len(SEEDS)}")
    out = Path(args.out or f"benchmarks/results/sb3_compare_{args.bricks}.json")
    seeds = SEEDS[: args.seeds]
    from reverse_rl.io import atomic_write_text

    data: dict[str, Any] = json.loads(out.read_text()) if out.is_file() else {}
    if data.get("config") != {"bricks": args.bricks, "steps": args.steps}:
        data = {"config": {"bricks": args.bricks, "steps": args.steps}, "sb3": {}}
    data["command"] = "python benchmarks/sb3_compare.py " + " ".join(sys.argv[1:])
    data["machine"] = machine()

    todo = [s for s in seeds if str(s) not in data["sb3"]]
    if todo and not args.skip_sb3:
        with ProcessPoolExecutor(max_workers=args.workers, mp_context=SPAWN) as pool:
            futures = {pool.submit(run_sb3, args.bricks, args.steps, s, i % args.workers): s
                       for i, s in enumerate(todo)}  # fmt: skip
            for fut, seed in futures.items():
                data["sb3"][str(seed)] = fut.result()
                atomic_write_text(out, json.dumps(data, indent=1))
                print(f"sb3 seed {seed}: {data['sb3'][str(seed)]['wall_seconds']:.1f} s",
                      flush=True)  # fmt: skip
    with ProcessPoolExecutor(max_workers=1, mp_context=SPAWN) as pool:
        data["ours"] = pool.submit(run_ours, args.bricks, args.steps, seeds, 0).result()
    with ProcessPoolExecutor(max_workers=1, mp_context=SPAWN) as pool:
        data["fast"] = pool.submit(run_fast, args.bricks, seeds, 0).result()
    sb3_total = sum(data["sb3"][str(s)]["wall_seconds"] for s in seeds if str(s) in data["sb3"])
    done = [s for s in seeds if str(s) in data["sb3"]]
    data["summary"] = {
        "seeds": len(done),
        "sb3_wall_seconds_one_core": round(sb3_total, 1),
        "ours_wall_seconds_one_core": round(data["ours"]["wall_seconds"], 1),
        "ratio": round(sb3_total / data["ours"]["wall_seconds"], 1) if done else None,
        "fast_env_steps_per_second": round(data["fast"]["env_steps_per_second"]),
        "fast_solved_seeds": data["fast"]["solved_seeds"],
    }
    atomic_write_text(out, json.dumps(data, indent=1))
    print(json.dumps(data["summary"]))
    for s in seeds:
        ours = next(p for p in data["ours"]["per_seed"] if p["seed"] == s)
        theirs = data["sb3"].get(str(s))
        sb3_ret = f"{sum(theirs['return_normalized']) / 10:.2f}" if theirs else "-"
        print(f"seed {s}: sb3 {sb3_ret}  ours {sum(ours['return_normalized']) / 10:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
