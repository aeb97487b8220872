"""Where a zero-shot assembly fails: for each unseen structure of one size that the run's
greedy policy (seed 100, ``models/last``) does not build in 60 decisions, whether it
reached a dead end (a loose brick whose goal slot a placed brick now covers: under
``physical`` rules nothing slides in under a brick, and assembly never removes one) or
stalled with every loose brick still placeable, and the action it kept repeating.

    python stuck.py RUN BRICKS RULES      # python stuck.py runs/any-physical 15 physical
"""

import dataclasses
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
counts = {"built": 0, "dead end: a loose brick's slot is covered": 0, "stalled": 0}
folder = Path(__file__).parents[3] / "benchmarks" / "zero_shot"
for path in sorted(folder.glob(f"random-{bricks}-seed*.json")):
    structure = load(path, rules=rules)
    env, task = make("assembly", structure, rules=rules, mask="feasible", goal_in_obs=True)
    # A slot is covered for good when it is not free even with its target in place.
    unsupported = dataclasses.replace(env.rules, placement_needs_support=False)
    step = jax.jit(env.step)
    state, ts = env.reset(jax.random.key(0), task)
    action = None
    for t in range(60):
        action = policy(jax.random.key(t), ts.observation)
        state, ts = step(state, action, task)
        if ts.done:
            break
    if bool(ts.terminated):
        counts["built"] += 1
        continue
    loose = [b for b in range(1, bricks) if int(state.parent[b]) < 0]
    covered = [b for b in loose if not bool(R.slot_free(
        state, task, int(task.goal_parent[b]), int(task.goal_position[b]), unsupported,
    ))]  # fmt: skip
    counts["dead end: a loose brick's slot is covered" if covered else "stalled"] += 1
    b = int(np.asarray(action)[0])
    print(
        f"{path.name}: loose {len(loose)}, covered {covered}, repeats {np.asarray(action)}"
        f" (brick {b}'s goal slot {'covered' if b in covered else 'not covered'})"
    )
print(counts)
