"""Cells of ``rrl reproduce irreversible``, trained exactly as the sweep trains them (the
cell's config, ``run_program`` and the folders it writes), printing each one's table row as
one JSON line.

    python cell.py OUT METHOD SLIP DRAG [METHOD SLIP DRAG ...]

METHOD is one of ppo, bc, rrl (whose program also gives plan) and rrl-finetune; every
cell gets the sweep's 8 seeds. The folders land in OUT/runs/, where ``rrl reproduce
irreversible --out OUT`` reuses them.
"""

import json
import sys
import time
from pathlib import Path

from reverse_rl.experiments.irreversible import Cell, cell_row, run_program

SEEDS = tuple(range(100, 900, 100))

out = Path(sys.argv[1])
args = sys.argv[2:]
for i in range(0, len(args), 3):
    method, slip, drag = args[i], float(args[i + 1]), float(args[i + 2])
    cell = Cell(method, slip, drag, "fast", SEEDS)
    group = [cell] + ([Cell("plan", slip, drag, "fast", SEEDS)] if method == "rrl" else [])
    start = time.perf_counter()
    run_program(group, str(out))
    wall = time.perf_counter() - start
    for c in group:
        row = {k: (v if not hasattr(v, "item") else v.item()) for k, v in cell_row(c, out).items()}
        print(json.dumps({"cell": c.name, "wall_s": round(wall, 1), **row}), flush=True)
