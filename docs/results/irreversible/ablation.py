"""What makes Reverse RL work under slips: the repairs and the network, one at a time.

Reverse RL (corrected reversal, AWR, fast preset) on 10 bricks under physical rules at
one slip, with or without the repairs, with the MLP (joint head over the reference's raw
numbers) or the entity network (autoregressive pointer head, widths 32), optionally
followed by forward fine-tuning; prints one line with each seed's success over 20 greedy
episodes.

    python ablation.py SLIP REPAIRS NETWORK STEPS FINETUNE SEEDS
    python ablation.py 0.2 1 entity 40960 0 2
"""

import dataclasses
import json
import sys
import time

from reverse_rl.agents.rrl.finetune import make_finetune_train
from reverse_rl.agents.rrl.trainer import make_rrl_train
from reverse_rl.env import make
from reverse_rl.experiments import driver, presets
from reverse_rl.experiments.config import TrainConfig, resolve

slip, repairs, network = float(sys.argv[1]), sys.argv[2] == "1", sys.argv[3]
steps, finetune, seeds = int(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6])
# The exact world's fast preset; only the network, the repairs and the budget change.
cfg = resolve(TrainConfig(structure="10", algo="rrl", preset="fast", rules="physical",
                          seeds=seeds, slip=slip, finetune=finetune))  # fmt: skip
ppo = dataclasses.replace(presets.ppo_config("fast", 10, "rrl"), total_timesteps=steps,
                          eval_episodes=presets.RANDOM_WORLD_EVAL_EPISODES)  # fmt: skip
if network == "entity":
    ppo = dataclasses.replace(ppo, **presets.FAST_SLIP)
env, params = make("disassembly", "10", rules="physical", mask="feasible",
                   max_steps=cfg.max_steps, slip=slip, goal_in_obs=network == "entity")  # fmt: skip
rrl = dataclasses.replace(presets.rrl_config("fast", "corrected", ppo), repairs=repairs,
                          finetune=finetune)  # fmt: skip
trainer = (make_finetune_train if finetune else make_rrl_train)(rrl, env, params)
start = time.perf_counter()
batched, runner = driver.start_runs([trainer], cfg.seed_values)
runner, metrics, finals = driver.run_to_end(batched, runner, int(trainer.config.num_updates))
success = finals["assembly"].success.mean(-1)
print(json.dumps({
    "args": sys.argv[1:], "wall_s": round(time.perf_counter() - start, 1),
    "learner": f"RRL corrected, AWR, {network} ({rrl.assembly_head} head), feasible, fast"
               + (", repairs" if repairs else "")
               + (f", then {finetune} fine-tuning" if finetune else ""),
    "success_per_seed": success.round(3).tolist(), "mean": float(success.mean()),
    "episode_length": finals["assembly"].length.mean(-1).round(1).tolist(),
}))  # fmt: skip
