"""One greedy assembly episode of one seed of a run folder, step by step (the tip, the
fingers, the held brick, every brick's status, the slots filled and the action).

    python docs/results/motion/greedy_trace.py RUN_FOLDER SEED_INDEX
"""

import sys

import jax
import numpy as np
from seed_policy import seed_policy

from reverse_rl import gripper
from reverse_rl.agents.rollout import greedy_policy

run, seed_i = sys.argv[1], int(sys.argv[2])
asm_env, params = gripper.make("assembly", "5")
_, ap, net, head = seed_policy(run, "assembly", seed_i)
act = jax.jit(greedy_policy(net, head, ap))
step = jax.jit(lambda s, a: asm_env.step(s, a, params))
s, t = asm_env.reset(jax.random.key(3), params)
print(
    "tray x0",
    float(params.tray_x0),
    "goal x",
    np.asarray(params.goal_x),
    "goal z",
    np.asarray(params.goal_z),
)
prev = None
for k in range(400):
    a = act(jax.random.key(0), t.observation)
    s, t = step(s, a)
    row = (
        tuple(np.round(np.asarray(s.gripper), 2)),
        bool(s.closed),
        int(s.held),
        tuple(np.asarray(s.status)),
        int(asm_env.progress(s, params)),
    )
    if k < 200 and (k % 5 == 0 or (prev and (row[1] != prev[1] or row[4] != prev[4]))):
        print(
            k,
            "tip",
            row[0],
            "closed",
            row[1],
            "held",
            row[2],
            "status",
            row[3],
            "filled",
            row[4],
            "act",
            np.round(np.asarray(a), 2),
        )
    prev = row
    if bool(t.terminated):
        print("done", k)
        break
