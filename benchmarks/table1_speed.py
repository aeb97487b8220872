"""Wall time of the whole Table 1 with the paper's hyper-parameters, against SB3.

Runs ``rrl reproduce table1 --preset paper`` from scratch (a fresh results folder,
no compilation cache: compilation included), then sets it beside what SB3 PPO on our
Gymnasium face needs for the same 32 runs, from the per-step wall time that
``benchmarks/sb3_compare.py`` measured (its JSON files). The RRL runs are counted at
SB3's PPO rate, a lower bound for SB3: the authors' RPPO also trains a second policy.

    python benchmarks/table1_speed.py --workers 2
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import reverse_rl  # noqa: F401  (the safe XLA flag before any JAX import)
from reverse_rl.io import atomic_write_text
from reverse_rl.studies.execute import Execution
from reverse_rl.studies.store import versions
from reverse_rl.studies.study import run_study
from reverse_rl.studies.table1 import Table1


def sb3_seconds_per_step(results: Path, bricks: str) -> float | None:
    """SB3's mean wall seconds per environment step on ``bricks``, if measured."""
    path = results / f"sb3_compare_{bricks}.json"
    if not path.is_file():
        return None
    data = json.loads(path.read_text())
    runs = list(data["sb3"].values())
    if not runs:
        return None
    return sum(r["wall_seconds"] for r in runs) / (len(runs) * data["config"]["steps"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--results", default="benchmarks/results")
    parser.add_argument("--out", default="benchmarks/results/table1_speed.json")
    parser.add_argument("--keep", metavar="DIR", help="a new folder to keep the results in")
    args = parser.parse_args(argv)
    results = Path(args.results)
    if args.keep and Path(args.keep).exists():
        parser.error(f"--keep {args.keep} exists: the timing must start from nothing")
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        study = Table1("paper", what="table1")
        meta = run_study(study, Path(args.keep or tmp), Execution(workers=args.workers))
        wall = time.perf_counter() - start
    steps = {"5": 0, "10": 0}
    experiments = study.jobs(Path("."))
    for exp in experiments:
        assert exp.config.ppo is not None
        steps[exp.label("bricks")] += len(exp.seeds) * exp.config.ppo.total_timesteps
    rates = {b: sb3_seconds_per_step(results, b) for b in steps}
    sb3 = sum(steps[b] * rates[b] for b in steps) if all(rates.values()) else None
    summary = {
        "command": "python benchmarks/table1_speed.py " + " ".join(sys.argv[1:]),
        # Table 1's 32 runs, plus 16 of the published RRL update (the ablation).
        "runs": sum(len(e.seeds) for e in experiments),
        "env_steps": sum(steps.values()),
        "ours_wall_seconds": round(wall, 1),
        "ours_group_wall_seconds": meta["group_wall_seconds"],
        "sb3_seconds_per_step": rates,
        "sb3_estimated_seconds_one_core": round(sb3, 1) if sb3 else None,
        # Ours uses --workers cores; SB3's runs are independent, so on as many cores they
        # would take sb3 / workers at best.
        "ratio_vs_sb3_same_cores": round(sb3 / args.workers / wall, 1) if sb3 else None,
        "versions": versions(),
    }
    atomic_write_text(Path(args.out), json.dumps(summary, indent=1))
    print(json.dumps({k: v for k, v in summary.items() if k != "versions"}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
