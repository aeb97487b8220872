"""Per update of a fine-tuning run, the mean over seeds of the greedy evaluation's success
and of what the learner's own rollouts showed of slips and repairs, from its
``metrics.csv``.

    python repairs_seen.py RUN_DIR

Columns: env steps, assembly evaluation success, and the fractions of the own rollout's
effective steps that landed elsewhere, were repairs of a brick off its goal, and took a
brick at its goal off again (``finetune/rollout/*``; empty in the reversed updates and
where a run predates a metric).
"""

import csv
import sys
from collections import defaultdict
from pathlib import Path

COLUMNS = ("assembly/eval/success_rate", "finetune/rollout/landed_elsewhere",
           "finetune/rollout/repairs_taken", "finetune/rollout/goal_bricks_taken_off")  # fmt: skip

by_step = defaultdict(list)
with (Path(sys.argv[1]) / "metrics.csv").open() as f:
    for row in csv.DictReader(f):
        by_step[int(row["charts/global_step"])].append(row)


def mean(rows, key):
    values = [float(r[key]) for r in rows if r.get(key) not in (None, "", "nan")]
    return f"{sum(values) / len(values):.3f}" if values else ""


print("env_steps," + ",".join(COLUMNS))
for step in sorted(by_step):
    print(f"{step}," + ",".join(mean(by_step[step], k) for k in COLUMNS))
