"""Stable-Baselines3 PPO on our Gymnasium face against our ``paper`` preset, side by side.

Both learners get the same task (reference rules, no mask, the paper's budgets)
and the same hyper-parameters (SB3's PPO defaults, which the ``paper`` preset
copies). For each seed the script records the wall time and the final
deterministic evaluation (10 episodes), then reports the wall-time ratio for
all seeds and both learners' outcomes per seed. A third peer,
``benchmarks/purejaxrl_ppo.py`` (a one-file PureJaxRL-style PPO with SB3's defaults
on our functional core), learns the same task on the same budget.

Each peer runs alone: one process at a time, a fresh spawned interpreter pinned to
one core, with nothing else of this script running beside it (a second process on the
other core would share the memory bus and the caches). In it ``torch`` runs on one
thread and XLA on one thread (its Eigen pool off, the core's affinity set before JAX
starts). SB3 runs one seed per process, the seeds one after another; ours and the
PureJaxRL peer run every seed in one vmapped program, with compilation timed apart
from the run. ``--many K`` also trains K seeds of ours in one program, for the ratio
per seed-run (SB3's mean seconds per seed over ours' seconds per seed at K seeds).
Per-seed SB3 results are written as they finish, so an interrupted run resumes where
it stopped::

    python benchmarks/sb3_compare.py --bricks 5 --steps 100000 --seeds 8 --many 64
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import reverse_rl  # noqa: F401  (the safe XLA flag before any JAX import; registers the ids)

SEEDS = [100 * (i + 1) for i in range(256)]
SPAWN = multiprocessing.get_context("spawn")
"""Every pool starts fresh interpreters: a child forked after JAX or torch started can hang
forever in XLA compilation."""


CORE = 0
"""The one core every peer runs on, in turn."""
SINGLE_THREADED = "--xla_cpu_multi_thread_eigen=false"
"""XLA's CPU client on one thread (its thread pool follows the pinned affinity)."""


def _alone(core: int | None) -> None:
    """Pin this fresh process to one core and keep every library on one thread: called
    before torch or JAX starts, which size their thread pools when they start."""
    if core is not None and hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cores[core % len(cores)]})
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[name] = "1"
    if SINGLE_THREADED not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {SINGLE_THREADED}".strip()


def alone(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` in a fresh spawned interpreter made :func:`_alone` on :data:`CORE`,
    the only one this script runs: nothing compiled or warmed by one peer helps the next."""
    with ProcessPoolExecutor(max_workers=1, mp_context=SPAWN, initializer=_alone,
                             initargs=(CORE,)) as pool:  # fmt: skip
        return pool.submit(fn, *args).result()


def _seen() -> list[Any]:
    """What a process made :func:`_alone` sees: its cores, OpenMP's threads, XLA's flags."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return [cores, os.environ.get("OMP_NUM_THREADS"), os.environ.get("XLA_FLAGS", "")]


def run_sb3(bricks: str, steps: int, seed: int, n_steps: int = 2048) -> dict[str, Any]:
    """One SB3 PPO run (defaults = the paper's) and its final deterministic evaluation."""
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy

    torch.set_num_threads(1)
    env = gym.make("reverse_rl/BrickAssembly-v0", structure=bricks)
    start = time.perf_counter()
    model = PPO("MlpPolicy", env, n_steps=n_steps, seed=seed, device="cpu", verbose=0)
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - start
    eval_env = gym.make("reverse_rl/BrickAssembly-v0", structure=bricks)
    rewards, lengths = evaluate_policy(model, eval_env, n_eval_episodes=10, deterministic=True,
                                       return_episode_rewards=True)  # fmt: skip
    assert isinstance(rewards, list) and isinstance(lengths, list)  # per episode, when asked
    best = 0.1 * (int(bricks) - 1)
    return {
        "seed": seed,
        "wall_seconds": wall,
        "return_normalized": [float(r) / best for r in rewards],
        "episode_length": [int(n) for n in lengths],
    }


def run_ours(bricks: str, steps: int, seeds: list[int], n_steps: int = 2048) -> dict[str, Any]:
    """Our ``paper`` preset's learner (SB3's defaults), every seed in one jitted, vmapped
    program; the seconds to set up, to compile and to run are reported apart."""
    import jax
    import numpy as np

    from reverse_rl.agents.config import PPOConfig
    from reverse_rl.agents.ppo import make_train
    from reverse_rl.agents.trainer import batch_trainer, compile_batched
    from reverse_rl.env import make

    start = time.perf_counter()
    env, params = make("assembly", bricks)
    trainer = make_train(PPOConfig(total_timesteps=steps, num_steps=n_steps), env, params)
    runner = trainer.init(jax.numpy.stack([jax.random.key(s) for s in seeds]))
    trainers = batch_trainer(trainer, len(seeds))
    jax.block_until_ready(runner)
    compiling = time.perf_counter()
    program = compile_batched(trainers, runner, trainer.config.num_updates)
    running = time.perf_counter()
    _, _, finals = program(trainers, runner)
    jax.block_until_ready(finals)
    done = time.perf_counter()
    stats = jax.device_get(finals["assembly"])
    return {
        "seeds": len(seeds),
        "wall_seconds": done - start,
        "setup_seconds": compiling - start,
        "compile_seconds": running - compiling,
        "run_seconds": done - running,
        "per_seed": [
            {"seed": s, "return_normalized": np.asarray(stats.return_normalized[i]).tolist(),
             "episode_length": np.asarray(stats.length[i]).astype(int).tolist()}
            for i, s in enumerate(seeds)
        ],
    }  # fmt: skip


def run_fast(bricks: str, seeds: list[int], steps: int | None = None) -> dict[str, Any]:
    """Our ``fast`` preset on the same structure: environment steps per second, all seeds
    (at the preset's budget, or ``steps`` of each seed)."""
    import jax
    import numpy as np

    from reverse_rl.experiments.factory import build_trainer
    from reverse_rl.experiments.resolve import train_config

    start = time.perf_counter()
    budget = {} if steps is None else {"ppo.total_timesteps": steps}
    run = train_config({"structure": bricks, "preset": "fast", "seeds": len(seeds), **budget})
    assert run.ppo is not None
    cfg = run.ppo
    trainer = build_trainer(run)
    _, _, finals = trainer(jax.numpy.stack([jax.random.key(s) for s in seeds]))
    jax.block_until_ready(finals)
    wall = time.perf_counter() - start
    total = cfg.num_updates * cfg.batch_size * len(seeds)
    return {
        "wall_seconds": wall,
        "env_steps": total,
        "env_steps_per_second": total / wall,
        "solved_seeds": int(np.sum(np.asarray(finals["assembly"].success).all(axis=1))),
    }


def run_purejaxrl(bricks: str, steps: int, seeds: list[int], n_steps: int = 2048
                  ) -> dict[str, Any]:  # fmt: skip
    """The PureJaxRL-style peer (``benchmarks/purejaxrl_ppo.py``), all seeds in one program."""
    import purejaxrl_ppo  # beside this file; imports JAX, so only here, once pinned

    return purejaxrl_ppo.run(bricks, steps, seeds, n_steps)


def machine() -> dict[str, Any]:
    """Machine and versions, SB3's stack included."""
    from reverse_rl.experiments import runs

    extra = ("torch", "stable-baselines3", "gymnasium")
    return {**runs.versions(extra), **runs.machine()}


def _mean(values: list[float]) -> float:
    return sum(values) / len(values)


def _ratio(sb3_per_seed: float | None, ours: dict[str, Any] | None) -> dict[str, Any] | None:
    """SB3's seconds per seed-run over ours', with and without our compilation."""
    if sb3_per_seed is None or ours is None:
        return None
    n = ours["seeds"]
    return {
        "seeds": n,
        "ours_wall_seconds": round(ours["wall_seconds"], 2),
        "ours_compile_seconds": round(ours["compile_seconds"], 2),
        "ours_run_seconds": round(ours["run_seconds"], 2),
        "sb3_seconds_for_as_many_seeds": round(sb3_per_seed * n, 1),
        "ratio": round(sb3_per_seed * n / ours["wall_seconds"], 1),
        "ratio_without_compilation": round(
            sb3_per_seed * n / (ours["wall_seconds"] - ours["compile_seconds"]), 1
        ),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bricks", default="5", choices=["5", "10"])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--seeds", type=int, default=8, help="seeds of SB3 and of ours")
    parser.add_argument(
        "--many",
        type=int,
        default=0,
        help="also train this many seeds of ours in one program (0: no)",
    )
    parser.add_argument(
        "--n-steps",
        type=int,
        default=2048,
        help="steps per rollout of both learners (SB3's n_steps)",
    )
    parser.add_argument("--out", default=None, help="JSON path (default benchmarks/results/)")
    parser.add_argument("--skip-sb3", action="store_true", help="reuse SB3 results in --out")
    parser.add_argument("--skip-fast", action="store_true", help="leave out the fast preset")
    parser.add_argument("--skip-purejaxrl", action="store_true",
                        help="leave out the PureJaxRL-style peer")  # fmt: skip
    args = parser.parse_args(argv)  # fmt: skip
    if not 1 <= args.seeds <= len(SEEDS) or not 0 <= args.many <= len(SEEDS):
        parser.error(f"--seeds must be 1..{len(SEEDS)} and --many 0..{len(SEEDS)}")
    if args.steps < 1 or args.n_steps < 64 or args.n_steps % 64:
        parser.error("--steps must be positive, --n-steps a multiple of 64")
    out = Path(args.out or f"benchmarks/results/sb3_compare_{args.bricks}.json")
    seeds = SEEDS[: args.seeds]
    from reverse_rl.io import atomic_write_text

    config = {"bricks": args.bricks, "steps": args.steps, "n_steps": args.n_steps}
    data: dict[str, Any] = json.loads(out.read_text()) if out.is_file() else {}
    if data.get("config") != config:
        data = {"config": config, "sb3": {}}
    data["command"] = "python benchmarks/sb3_compare.py " + " ".join(
        sys.argv[1:] if argv is None else argv
    )
    data["machine"] = machine()
    data["isolation"] = (
        f"one peer at a time, each in a fresh spawned process pinned to core {CORE}; torch on "
        f"one thread, XLA with {SINGLE_THREADED}; SB3's seeds one after another"
    )

    todo = [s for s in seeds if str(s) not in data["sb3"]]
    if todo and not args.skip_sb3:
        for seed in todo:
            data["sb3"][str(seed)] = alone(run_sb3, args.bricks, args.steps, seed, args.n_steps)
            atomic_write_text(out, json.dumps(data, indent=1))
            print(f"sb3 seed {seed}: {data['sb3'][str(seed)]['wall_seconds']:.1f} s",
                  flush=True)  # fmt: skip
    ours_runs = [("ours", seeds)] + ([("ours_many", SEEDS[: args.many])] if args.many else [])
    for name, run_seeds in ours_runs:
        data[name] = alone(run_ours, args.bricks, args.steps, run_seeds, args.n_steps)
        ours = data[name]
        print(
            f"ours, {ours['seeds']} seeds: {ours['wall_seconds']:.1f} s (compile "
            f"{ours['compile_seconds']:.1f} s, run {ours['run_seconds']:.1f} s)",
            flush=True,
        )
    if not args.many:
        data.pop("ours_many", None)  # from an earlier run with other seeds
    if not args.skip_purejaxrl:
        data["purejaxrl"] = alone(run_purejaxrl, args.bricks, args.steps, seeds, args.n_steps)
        peer = data["purejaxrl"]
        print(
            f"purejaxrl, {peer['seeds']} seeds: {peer['wall_seconds']:.1f} s (compile "
            f"{peer['compile_seconds']:.1f} s, run {peer['run_seconds']:.1f} s)",
            flush=True,
        )
    if not args.skip_fast:
        data["fast"] = alone(run_fast, args.bricks, seeds)
    done = [s for s in seeds if str(s) in data["sb3"]]
    sb3_total = sum(data["sb3"][str(s)]["wall_seconds"] for s in done)
    per_seed = sb3_total / len(done) if done else None
    data["summary"] = {
        "sb3_seeds": len(done),
        "sb3_wall_seconds_one_core": round(sb3_total, 1),
        "sb3_seconds_per_seed": round(per_seed, 2) if per_seed else None,
        "at_seeds": _ratio(per_seed, data["ours"]),
        "at_many": _ratio(per_seed, data.get("ours_many")),
        "purejaxrl_at_seeds": _ratio(per_seed, data.get("purejaxrl")),
    }
    if "fast" in data and not args.skip_fast:
        data["summary"]["fast_env_steps_per_second"] = round(data["fast"]["env_steps_per_second"])
        data["summary"]["fast_solved_seeds"] = data["fast"]["solved_seeds"]
    atomic_write_text(out, json.dumps(data, indent=1))
    print(json.dumps(data["summary"], indent=1))
    for s in seeds:
        ours = next(p for p in data["ours"]["per_seed"] if p["seed"] == s)
        theirs = data["sb3"].get(str(s))
        sb3_ret = f"{_mean(theirs['return_normalized']):.2f}" if theirs else "-"
        peer = next((p for p in data.get("purejaxrl", {}).get("per_seed", []) if p["seed"] == s),
                    None)  # fmt: skip
        peer_ret = f"{_mean(peer['return_normalized']):.2f}" if peer else "-"
        print(
            f"seed {s}: sb3 {sb3_ret}  ours {_mean(ours['return_normalized']):.2f}  "
            f"purejaxrl {peer_ret}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
