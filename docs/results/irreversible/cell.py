"""Cells of ``rrl reproduce irreversible``, trained exactly as the study trains them (the
cell's job, the study's grouping of jobs into programs, the executor's ``run_program`` and
the folders it writes), printing each one's table row as one JSON line.

    python cell.py OUT METHOD SLIP DRAG [METHOD SLIP DRAG ...]

METHOD is one of ppo, bc, rrl (whose program also gives plan), rrl-finetune and rrl-blind
(at a cell with slips; elsewhere its row is rrl's); every cell gets the study's 8 seeds.
Cells that the study trains in one program train in one program here too. The folders land
in OUT/runs/, where ``rrl reproduce irreversible --out OUT`` reuses them.
"""

import json
import sys
import time
from pathlib import Path

from reverse_rl.studies.execute import group_jobs, run_program
from reverse_rl.studies.irreversible import Irreversible, cell_row

SEEDS = tuple(range(100, 900, 100))

out = Path(sys.argv[1])
args = sys.argv[2:]
study = Irreversible("fast", SEEDS)
cells = {}
for i in range(0, len(args), 3):
    method, slip, drag = args[i], float(args[i + 1]), float(args[i + 2])
    cells[study.job(method, slip, drag).name] = (method, slip, drag)
jobs = [study.job(*cell) for cell in cells.values()]
for group in group_jobs(jobs):
    start = time.perf_counter()
    run_program(group, str(out))
    wall = time.perf_counter() - start
    for job in group:
        method, slip, drag = cells[job.name]
        for m in [method, *job.derived]:
            row = {k: (v if not hasattr(v, "item") else v.item())
                   for k, v in cell_row(m, slip, drag, job, out).items()}  # fmt: skip
            print(json.dumps({"cell": m, "wall_s": round(wall, 1), "program_cells": len(group),
                              **row}), flush=True)  # fmt: skip
