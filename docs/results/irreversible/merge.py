"""The sweep's table with cells trained after it: ``irreversible.csv``/``.md``/``.png`` of
``sweep/`` rebuilt from its own rows and the rows ``cell.py`` printed for the new cells.

    python merge.py CELLS.jsonl [CELLS.jsonl ...]

The sweep's rows keep their numbers; each gets the columns added since, computed as the
study computes them (``knows_effect_model``). A method without a row of its own at a cell
whose row is another method's (``rrl-blind`` where nothing slips is ``rrl``) gets that
row, relabelled with the study's ``learner`` columns for it. Rows are ordered as the
study orders them.
"""

import csv
import json
import sys
from pathlib import Path

from reverse_rl.studies.irreversible import (
    CELLS,
    METHODS,
    Irreversible,
    figure,
    knows_effect_model,
    learner,
    trained_by,
    write_table,
)

SWEEP = Path(__file__).parent / "sweep"
NUMBERS = ("slip", "drag", "success_mean", "success_std", "return_mean",
           "steps_to_first_success", "steps_to_best")  # fmt: skip
COUNTS = ("bricks", "seeds", "env_steps", "seeds_solved")

study = Irreversible("fast", tuple(range(100, 900, 100)))
rows = {}
with (SWEEP / "irreversible.csv").open() as f:
    for row in csv.DictReader(f):
        rows[(row["method"], float(row["slip"]), float(row["drag"]))] = dict(row)
for path in sys.argv[1:]:
    for line in Path(path).read_text().splitlines():
        row = json.loads(line)
        rows[(row["method"], float(row["slip"]), float(row["drag"]))] = row
table = []
for method in METHODS:
    for slip, drag in CELLS:
        own = rows.get((method, slip, drag))  # plan's rows are its own, derived from rrl's
        source = own if own is not None else rows.get((trained_by(method, slip), slip, drag))
        if source is None:
            continue
        row = {**source, "method": method}
        if own is None:
            row.update(learner(method, study.job(trained_by(method, slip), slip, drag)))
        row["knows_effect_model"] = knows_effect_model(method, slip)
        row.update({k: float(row[k]) if row[k] != "" else float("nan") for k in NUMBERS})
        row.update({k: int(row[k]) for k in COUNTS})
        table.append(row)
csv_path, md_path = write_table(table, SWEEP)
print(md_path.read_text())
print(csv_path, md_path, figure(table, SWEEP))
