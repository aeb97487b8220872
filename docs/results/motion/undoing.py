"""Reverse RL in the gripper world with and without the reversed steps that empty a goal
slot (``GripperReversal.drop_undoing``), side by side in one process, on one structure.

    python undoing.py OUT [BRICKS INDEX STEPS]

Trains ``rrl train --world gripper --algo rrl --structure OUT/structures/random-B-I.json
--preset fast --seeds 8 --total-timesteps STEPS --reach-shaping 1 --carry-shaping 1`` (2
bricks, structure 1, 300k steps by default) twice, the second time with the reversal
dropping those steps, and prints one JSON line per variant: per-seed assembly success over
20 greedy episodes, the mean return, the kept fraction and the wall time.
"""

import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from reverse_rl.experiments import driver
from reverse_rl.experiments.factory import build_trainer
from reverse_rl.experiments.resolve import train_config
from reverse_rl.studies.scaling import structure_file

out = Path(sys.argv[1])
bricks, index, steps = (int(a) for a in (sys.argv[2:] or ["2", "1", "300000"]))
path = structure_file(out, bricks, index)
cfg = train_config({"world.kind": "gripper", "structure": str(path), "algo": "rrl",
                    "preset": "fast", "seeds": 8, "total_timesteps": steps,
                    "reach_shaping": 1.0, "carry_shaping": 1.0})  # fmt: skip
for drop in (False, True):
    trainer = build_trainer(cfg)
    trainer = dataclasses.replace(
        trainer, reversal=dataclasses.replace(trainer.reversal, drop_undoing=drop)
    )
    start = time.perf_counter()
    batched, runner = driver.start_runs([trainer], cfg.seed_values)
    _, metrics, finals = driver.run_to_end(batched, runner, int(trainer.config.num_updates))
    success = np.asarray(finals["assembly"].success).mean(axis=1)
    ret = np.asarray(finals["assembly"].return_normalized).mean(axis=1)
    kept = np.nanmean(metrics["reversal/kept_fraction"])
    print(json.dumps({
        "drop_undoing": drop, "structure": path.stem, "env_steps": steps,
        "success_per_seed": [round(float(x), 3) for x in success],
        "success_mean": round(float(success.mean()), 3),
        "seeds_solved": int((success == 1.0).sum()), "return_mean": round(float(ret.mean()), 3),
        "kept_fraction": round(float(kept), 4), "wall_s": round(time.perf_counter() - start, 1),
    }), flush=True)  # fmt: skip
