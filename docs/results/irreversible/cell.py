"""One cell of the irreversible sweep, 8 seeds, trained as `rrl reproduce irreversible` trains
a cell (one program through the driver's run_to_end), printing one JSON line.

    python cell.py SLIP DRAG FINETUNE AUX METHOD     # METHOD: rrl, bc or ppo; AUX: 1 or 0
"""
import sys, time, dataclasses, json
import jax, numpy as np
from reverse_rl.experiments.config import TrainConfig, resolve
from reverse_rl.experiments.factory import build_trainer

from reverse_rl.experiments import driver
slip, drag, ft, aux, method = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), sys.argv[4] == "1", sys.argv[5]
cfg = TrainConfig(structure="10", algo="ppo" if method == "ppo" else "rrl", preset="fast", rules="physical", seeds=8, slip=slip, drag=drag, finetune=ft, finetune_reversed=aux,
                  assembly_update="bc" if method == "bc" else None)
cfg = resolve(cfg)
cfg = resolve(dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, eval_episodes=20), head=None, total_timesteps=None))
t = build_trainer(cfg)
t0 = time.time()
b, r = driver.start_runs([t], cfg.seed_values)
r, m, f = driver.run_to_end(b, r, int(t.config.num_updates))
el = time.time() - t0
key = "eval/success_rate" if method == "ppo" else "assembly/eval/success_rate"
curve = np.nan_to_num(m[key]).mean(0)
steps = m["charts/global_step"][0]
out = {"args": sys.argv[1:], "wall": round(el, 1), "final_success_per_seed": f["assembly"].success.mean(-1).round(2).tolist(),
       "mean": float(f["assembly"].success.mean()), "curve": [(int(s), round(float(c), 2)) for s, c in zip(steps, curve)]}
if "reversal/kept_fraction" in m: out["kept"] = float(np.nanmean(m["reversal/kept_fraction"]))
if "disassembly" in f: out["dis_success"] = float(f["disassembly"].success.mean())
print(json.dumps(out))
