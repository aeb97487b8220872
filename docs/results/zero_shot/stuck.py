"""Where a zero-shot assembly fails: for each unseen structure of one size that the run's
greedy policy (seed 100, ``models/last``) does not build in 60 decisions, whether some
correct placement was still possible when it stopped making progress (the policy repeats
an action that does nothing) or none was (it blocked itself: a dead end).

    python stuck.py RUN BRICKS RULES      # python stuck.py runs/any-physical 15 physical
"""

import sys
from pathlib import Path

import jax
import numpy as np

from reverse_rl.agents.ppo import greedy_policy
from reverse_rl.env import make
from reverse_rl.env import rules as R
from reverse_rl.experiments.checkpoint import load_policy
from reverse_rl.structures import load

run, bricks, rules = sys.argv[1], int(sys.argv[2]), sys.argv[3]
spec, params, _ = load_policy(Path(run) / "models" / "last" / "assembly.msgpack")
weights = jax.tree.map(lambda x: x[0], params)
network, head = spec.resized(bricks).build()
policy = jax.jit(greedy_policy(network, head, weights))
counts = {"built": 0, "a correct placement possible": 0, "dead end": 0}
folder = Path(__file__).parents[3] / "benchmarks" / "zero_shot"
for path in sorted(folder.glob(f"random-{bricks}-seed*.json")):
    structure = load(path, rules=rules)
    env, task = make("assembly", structure, rules=rules, mask="feasible", goal_in_obs=True)
    step = jax.jit(env.step)
    state, ts = env.reset(jax.random.key(0), task)
    for t in range(60):
        state, ts = step(state, policy(jax.random.key(t), ts.observation), task)
        if ts.done:
            break
    if bool(ts.terminated):
        counts["built"] += 1
        continue
    possible = [b for b in range(1, bricks) if bool(R.can_place(
        state, task, b, int(task.goal_parent[b]), int(task.goal_position[b]), env.rules))]  # fmt: skip
    counts["a correct placement possible" if possible else "dead end"] += 1
    print(f"{path.name}: loose {int((np.asarray(state.parent[1:bricks]) < 0).sum())}, "
          f"correct placements possible: {possible}")
print(counts)
