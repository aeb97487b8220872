"""Training throughput of continuous PPO in the gripper world, beside the brick world's PPO.

Each learner is one compiled program of ``rrl train`` (all seeds vmapped), built from the
``fast`` preset on the 5-brick structure, and timed in phases by
``benchmarks/program_timing.py`` (setup, lowering, compilation, the run): env steps per
second are the seeds' environment steps over the run's wall seconds, compilation apart.
The learners run one after another in this one process, on both cores, so they are
compared on the same machine in the same minutes::

    python benchmarks/training_speed.py --out benchmarks/results/training_speed.json

Rows: gripper PPO on assembly (the Gaussian head, 64 environments of 64 steps, the
preset's learning rate), gripper Reverse RL (a disassembly PPO learner and the AWR
update of its assembly learner on each reversed rollout: both counted as the
disassembly learner's environment steps), and the brick world's PPO (the fast preset's
joint head and feasible mask) on the same number of environment steps.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

import reverse_rl  # noqa: F401  (the safe XLA flag before any JAX import)
from program_timing import time_group, write_summary

TARGET_STEPS_PER_S = 100_000
"""The gripper world's target for continuous PPO training, aggregate over seeds."""

LEARNERS = (
    ("gripper-ppo", "ppo", {"world": "gripper"}),
    ("gripper-rrl", "rrl", {"world": "gripper", "reach_shaping": 1.0, "carry_shaping": 1.0}),
    ("brick-ppo", "ppo", {}),
)
"""Each row: its name, ``--algo`` and the options beside the preset's."""


def job(name: str, algo: str, values: dict[str, Any], seeds: int, steps: int) -> Any:
    """The study job of one learner: the 5-brick structure, the fast preset."""
    from reverse_rl.experiments.resolve import study_config
    from reverse_rl.studies.job import Job

    seed_values = tuple(100 * (i + 1) for i in range(seeds))
    config = study_config("5", algo, "fast", seed_values,  # type: ignore[arg-type]
                          **{"ppo.total_timesteps": steps, **values})  # fmt: skip
    return Job(name, config)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument(
        "--steps",
        type=int,
        default=262_144,
        help="environment steps per seed (whole rollouts of each learner)",
    )
    parser.add_argument("--out", default=None, help="also write the rows to this JSON file")
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.steps < 1:
        parser.error("--seeds and --steps must be at least 1")
    rows = []
    for name, algo, values in LEARNERS:
        group = [job(name, algo, values, args.seeds, args.steps)]
        row = time_group(group)
        ppo = group[0].config.ppo
        assert ppo is not None  # resolved
        env_steps = ppo.num_updates * ppo.batch_size * args.seeds
        run = row["wall_seconds"]["run"]
        row.update(learner=name, env_steps=env_steps, steps_per_s=round(env_steps / run))
        rows.append(row)
        print(f"{name}: {env_steps} env steps in {run:.1f} s: {env_steps / run / 1e3:.1f}k "
              f"steps/s (compile {row['wall_seconds']['compile']:.1f} s)", flush=True)  # fmt: skip
    if args.out:
        write_summary(args.out, "training_speed.py", argv, cpu_count=os.cpu_count(),
                      target_steps_per_s=TARGET_STEPS_PER_S, rows=rows)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
