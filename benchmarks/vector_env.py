"""Environment steps per second through Gymnasium's vector API: the native vector env
beside Gymnasium's ``SyncVectorEnv`` over the single env, in one run.

Native: ``gymnasium.make_vec(id, num_envs=K, vectorization_mode="vector_entry_point")``,
stepped from Python with numpy actions (uniform over the three branches, drawn
before the clock starts), every returned array on the host; once without masks
and once reading ``action_masks()`` before every step as ``MaskablePPO`` does.
Peer: ``vectorization_mode="sync"`` (the single env stepped K times per call),
the same actions and the same ``SAME_STEP`` autoreset. The best of ``--repeats``
timed loops is reported, after a warm-up step that compiles.

    python benchmarks/vector_env.py --out benchmarks/results/vector_env.json
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

# isort: off
import reverse_rl  # noqa: F401  (sets XLA_FLAGS, which JAX reads once, on import)

# isort: on
import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode

from env_throughput import write_result

DEFAULT_OUT = Path(__file__).parent / "results" / "vector_env.json"
IDS = {"assembly": "reverse_rl/BrickAssembly-v0", "disassembly": "reverse_rl/BrickDisassembly-v0"}


def time_vector(
    mode: str, direction: str, structure: str, mask: str, n_envs: int, steps: int,
    read_masks: bool, repeats: int,
) -> dict:  # fmt: skip
    kwargs = {} if mode == "vector_entry_point" else {
        "vector_kwargs": {"autoreset_mode": AutoresetMode.SAME_STEP}}  # fmt: skip
    env = gymnasium.make_vec(
        IDS[direction], num_envs=n_envs, vectorization_mode=mode, structure=structure,
        mask=mask, **kwargs,
    )  # fmt: skip
    n = int(env.single_action_space.nvec[0])
    actions = np.random.default_rng(0).integers(0, [n, n, 7], size=(steps, n_envs, 3))

    def masks() -> None:
        if mode == "vector_entry_point":
            env.action_masks()
        else:
            [e.unwrapped.action_masks() for e in env.envs]

    env.reset(seed=0)
    if read_masks:
        masks()
    env.step(actions[0])  # compiles
    times, episodes = [], 0
    for _ in range(repeats):
        env.reset(seed=0)
        start = time.perf_counter()
        for a in actions:
            if read_masks:
                masks()
            _, _, terminated, truncated, _ = env.step(a)
            episodes += int((terminated | truncated).sum())
        times.append(time.perf_counter() - start)
    env.close()
    best = min(times)
    return {
        "mode": mode, "direction": direction, "structure": structure, "mask": mask,
        "action_masks_each_step": read_masks, "n_envs": n_envs, "steps": steps,
        "env_steps": n_envs * steps, "episodes_per_loop": episodes // repeats,
        "best_s": round(best, 4), "steps_per_s": round(n_envs * steps / best),
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON file to write")
    parser.add_argument("--structure", default="10", help="preset (5, 10, 25)")
    parser.add_argument("--envs", type=int, nargs="+", default=[64, 4096])
    parser.add_argument("--steps", type=int, default=200, help="vector steps per timed loop")
    parser.add_argument("--sync-envs", type=int, default=64, help="copies of the sync peer")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    load_at_start = os.getloadavg()[0]
    rows = []
    for direction in ("assembly", "disassembly"):
        runs = [("vector_entry_point", k, mask, read)
                for k in args.envs
                for mask, read in (("none", False), ("feasible", True))]  # fmt: skip
        runs += [("sync", args.sync_envs, mask, read)
                 for mask, read in (("none", False), ("feasible", True))]  # fmt: skip
        for mode, k, mask, read in runs:
            steps = args.steps if mode != "sync" else max(10, args.steps // 10)
            row = time_vector(mode, direction, args.structure, mask, k, steps, read, args.repeats)
            rows.append(row)
            print(
                f"{mode:>18} {direction:>11} mask={mask:<8} masks_read={read!s:<5} "
                f"envs={k:>5} {row['steps_per_s']:>12,} steps/s",
                flush=True,
            )
    write_result(args.out, "vector_env", rows, load_at_start)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
