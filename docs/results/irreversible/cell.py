"""Cells of ``rrl reproduce irreversible``, trained exactly as the study trains them (the
cell's job, the executor's ``run_program`` and the folders it writes), printing each one's
table row as one JSON line.

    python cell.py OUT METHOD SLIP DRAG [METHOD SLIP DRAG ...]

METHOD is one of ppo, bc, rrl (whose program also gives plan) and rrl-finetune; every
cell gets the study's 8 seeds. The folders land in OUT/runs/, where ``rrl reproduce
irreversible --out OUT`` reuses them.
"""

import json
import sys
import time
from pathlib import Path

from reverse_rl.studies.execute import run_program
from reverse_rl.studies.irreversible import Irreversible, cell_row

SEEDS = tuple(range(100, 900, 100))

out = Path(sys.argv[1])
args = sys.argv[2:]
study = Irreversible("fast", SEEDS)
for i in range(0, len(args), 3):
    method, slip, drag = args[i], float(args[i + 1]), float(args[i + 2])
    job = study.job(method, slip, drag)
    start = time.perf_counter()
    run_program([job], str(out))
    wall = time.perf_counter() - start
    for m in [method, *job.derived]:
        row = {k: (v if not hasattr(v, "item") else v.item())
               for k, v in cell_row(m, slip, drag, job, out).items()}  # fmt: skip
        print(json.dumps({"cell": m, "wall_s": round(wall, 1), **row}), flush=True)
