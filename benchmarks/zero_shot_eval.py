"""Zero-shot assembly: a run trained on a structure distribution, on structures it never drew.

The evaluation set is ``benchmarks/zero_shot/``: random structures of 15, 20 and 40
bricks made by ``rrl structure --random N --seed S`` (seeds 1..20, streams apart from
the training bank's), and the 25-brick preset. Before evaluating, every file is checked
against the run's training bank: a structure the bank holds would not be unseen.

    rrl train --algo rrl --structures random:5-16 --preset fast --out RUN
    python benchmarks/zero_shot_eval.py RUN [--rules physical] [--out results/zero_shot.json]

Prints, per size, the fraction of structures built by the greedy policy of each seed,
and writes every row (``experiments.evaluate.zero_shot``'s) to the JSON file.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

import reverse_rl  # noqa: F401  (the safe XLA flag before any JAX import)
from reverse_rl.distributions import parse
from reverse_rl.experiments.evaluate import zero_shot
from reverse_rl.experiments.provenance import machine, versions
from reverse_rl.experiments.resolve import saved_config
from reverse_rl.io import atomic_write_text
from reverse_rl.structures import load

SET = Path(__file__).parent / "zero_shot"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", help="run folder of rrl train --structures")
    parser.add_argument("--rules", default=None, help="rules to evaluate under (the run's)")
    parser.add_argument("--which", default="last", choices=("last", "best"))
    parser.add_argument("--out", default=None, help="JSON file for every row")
    args = parser.parse_args(argv)
    cfg = saved_config(args.run)
    if cfg is None or cfg.world.structures is None:
        print(f"{args.run}: not a run trained on a structure distribution", file=sys.stderr)
        return 2
    rules = args.rules or cfg.world.rules or "reference"
    files = sorted(SET.glob("*.json"))
    structures = [load(f, rules=rules) for f in files] + [load("25", rules=rules)]
    bank = parse(cfg.world.structures, rules=cfg.world.rules or rules).structures
    seen = {(s.parent, s.position) for s in bank}
    drawn = [s.name for s in structures if (s.parent, s.position) in seen]
    if drawn:
        print(f"training drew {', '.join(drawn)}: not unseen", file=sys.stderr)
        return 2
    started = time.perf_counter()
    rows = zero_shot(args.run, structures, rules=rules, which=args.which)
    seconds = time.perf_counter() - started
    built: dict[tuple[str, int], list[float]] = defaultdict(list)
    for row in rows:
        kind = "preset" if row["structure"] == "25 bricks" else "random"
        built[(kind, row["n_bricks"])].append(row["success_rate"])
    print(f"{args.run} ({args.which}) under {rules} rules, {len(structures)} structures, "
          f"{seconds:.0f} s:")  # fmt: skip
    summary = []
    for (kind, n), values in sorted(built.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        frac = sum(values) / len(values)
        print(f"  {kind} {n:3d} bricks: {frac:.3f} built ({len(values)} structure-seed pairs)")
        summary.append({"kind": kind, "n_bricks": n, "built": frac, "pairs": len(values)})
    if args.out:
        data = {
            "run": str(args.run),
            "rules": rules,
            "which": args.which,
            "summary": summary,
            "rows": rows,
            "seconds": seconds,
            "versions": versions(),
            "machine": machine(),
        }
        atomic_write_text(Path(args.out), json.dumps(data, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
