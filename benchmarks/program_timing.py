"""Each program of ``rrl reproduce``: seconds to set up, lower, compile and run, apart.

For every group of experiments that shares a compiled program (as ``rrl reproduce``
groups them), the trainers are built and their parameters initialized (``setup``),
the program is lowered to StableHLO (``lower``) and compiled by XLA (``compile``),
then run to the end with the final evaluations (``run``), whose outputs are hashed
(``digest``: equal digests, equal bits, so that a setting can be checked not to change
the results). Each phase is reported in
wall seconds and in this process's CPU seconds: on a machine that other jobs share,
wall times grow with their load while CPU seconds mostly do not. Programs run one
after another in this one process, on one core (``--core``), with no compilation
cache; the StableHLO text's line count says how big each program is::

    python benchmarks/program_timing.py --preset fast
    python benchmarks/program_timing.py --preset paper --only ppo-10
    XLA_FLAGS=--xla_backend_optimization_level=1 python benchmarks/program_timing.py

(the last with LLVM's level 1 for XLA's kernels instead of XLA's 3: see ``reverse_rl._xla``).

``rrl reproduce`` prints the same phases per program as it trains (on two workers).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import reverse_rl  # noqa: F401  (the safe XLA flag before any JAX import)

TARGETS = ("table1", "updates")


def _clock() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def time_group(group: list[Any]) -> dict[str, Any]:
    """The phases of one group's program, in wall and CPU seconds."""
    import jax

    from reverse_rl.agents.trainer import _run_batched
    from reverse_rl.experiments import driver
    from reverse_rl.experiments.factory import build_trainer

    marks = [_clock()]
    trainers = [build_trainer(job.config, max_bricks=job.max_bricks) for job in group]
    batched, runner = driver.start_runs(trainers, group[0].seeds)
    jax.block_until_ready(runner)
    marks.append(_clock())
    lowered = _run_batched.lower(batched, runner, int(trainers[0].config.num_updates))
    marks.append(_clock())
    program = lowered.compile()
    marks.append(_clock())
    out = jax.block_until_ready(program(batched, runner))
    marks.append(_clock())
    phases = ("setup", "lower", "compile", "run")
    return {
        "experiments": [exp.name for exp in group],
        "runs": len(group) * len(group[0].seeds),
        "updates": int(trainers[0].config.num_updates),
        "wall_seconds": {p: round(marks[i + 1][0] - marks[i][0], 2) for i, p in enumerate(phases)},
        "cpu_seconds": {p: round(marks[i + 1][1] - marks[i][1], 2) for i, p in enumerate(phases)},
        "stablehlo_lines": lowered.as_text().count("\n"),
        "digest": digest(out),
    }


def digest(tree: Any) -> str:
    """A short hash of every array in ``tree`` (keys as their data): two settings that
    give the same digest computed the same bits."""
    import hashlib

    import jax
    import numpy as np

    h = hashlib.sha256()
    for leaf in jax.tree.leaves(tree):
        if jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            leaf = jax.random.key_data(leaf)
        h.update(np.asarray(leaf).tobytes())
    return h.hexdigest()[:12]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="fast", choices=["fast", "paper"])
    parser.add_argument("--what", default="table1", choices=TARGETS)
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--only", default="", help="only groups with an experiment of this name")
    parser.add_argument("--core", type=int, default=0, help="the core to pin to (-1: none)")
    parser.add_argument("--out", default=None, help="also write the rows to this JSON file")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds must be at least 1, got {args.seeds}")
    from reverse_rl.studies.execute import group_jobs
    from reverse_rl.studies.table1 import Table1, seed_values

    study = Table1(args.preset, seed_values(args.seeds), what=args.what)
    groups = group_jobs(study.jobs(Path(".")))
    groups = [g for g in groups if not args.only or any(e.name == args.only for e in g)]
    if not groups:
        parser.error(f"--only {args.only}: no experiment of that name")
    if args.core >= 0 and hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cores[args.core % len(cores)]})
    rows = []
    for group in groups:
        row = time_group(group)
        rows.append(row)
        w, c = row["wall_seconds"], row["cpu_seconds"]
        print(f"{', '.join(row['experiments'])}: compile {w['compile']:.1f} s "
              f"(cpu {c['lower'] + c['compile']:.1f} s with lowering), run {w['run']:.1f} s "
              f"(cpu {c['run']:.1f} s), setup {w['setup']:.1f} s; "
              f"{row['stablehlo_lines']} StableHLO lines; results {row['digest']}",
              flush=True)  # fmt: skip
    if args.out:
        write_summary(args.out, "program_timing.py", argv, programs=rows)
    return 0


def write_summary(out: str, script: str, argv: list[str] | None, **fields: Any) -> None:
    """``fields`` as one JSON file at ``out`` (atomically), after the command that made
    it and the load average at its end, before the versions."""
    from reverse_rl.io import atomic_write_text
    from reverse_rl.studies.store import versions

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    args = " ".join(sys.argv[1:] if argv is None else argv)
    summary = {
        "command": f"python benchmarks/{script} {args}",
        "load_average_at_end": load,
        **fields,
        "versions": versions(),
    }
    atomic_write_text(Path(out), json.dumps(summary, indent=1) + "\n")


if __name__ == "__main__":
    sys.exit(main())
