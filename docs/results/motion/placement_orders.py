"""In which orders the reversed data places the bricks, and where the greedy assembly
policy takes the brick after its first placement: one seed's stochastic disassembly
rollouts (64 x 800 steps) reversed by the package's reversal, the goal slots in the
order each reversed episode fills them, the next slot after each first one, and a
greedy assembly episode's tip while it holds its second brick.

    python docs/results/motion/placement_orders.py RUN_FOLDER SEED_INDEX
"""

import collections
import sys

import jax
import numpy as np
from seed_policy import seed_policy

from reverse_rl import gripper
from reverse_rl.agents.rollout import collect_rollout, greedy_policy, reset_envs
from reverse_rl.env.wrappers import AutoReset
from reverse_rl.gripper import physics
from reverse_rl.reversal.gripper import GripperReversal

run, seed_i = sys.argv[1], int(sys.argv[2])
env, params = gripper.make("disassembly", "5")
rev = GripperReversal.of(env)
_, p, net, head = seed_policy(run, "disassembly", seed_i)


@jax.jit
def go(key):
    key, st, obs = reset_envs(AutoReset(env), params, 64, key)
    _, _, traj = collect_rollout(p, st, obs, key, AutoReset(env), params, net, head, 800)
    steps = jax.vmap(rev.reverse, in_axes=(1, None), out_axes=1)(traj, params)
    filled = jax.vmap(jax.vmap(physics.filled_slots, in_axes=(0, None)), in_axes=(0, None))
    return steps, filled(steps.state, params), filled(steps.next_state, params)


steps, before, after = jax.device_get(go(jax.random.key(1)))
kept = np.asarray(steps.weight) > 0
ends = np.asarray(steps.terminated | steps.cut)
orders = []
for e in range(kept.shape[1]):
    order = []
    for t in range(kept.shape[0]):
        if kept[t, e]:
            new = np.flatnonzero(after[t, e] & ~before[t, e])
            gone = np.flatnonzero(before[t, e] & ~after[t, e])
            order += [int(i) for i in new] + [-int(i) for i in gone]
        if ends[t, e]:
            if order:
                orders.append(tuple(order))
            order = []
complete = [o for o in orders if len(o) == 4 and min(o) > 0]
print(
    f"reversed episodes with a placement: {len(orders)}; filling all 4 slots in 4 "
    f"placements: {len(complete)}"
)
print("orders of those:", collections.Counter(complete).most_common())
second = collections.Counter((o[0], o[1]) for o in orders if len(o) >= 2 and min(o[:2]) > 0)
print(
    "first slot -> next slot (reversed episodes with two placements):", dict(sorted(second.items()))
)

asm, _ = gripper.make("assembly", "5")
_, ap, anet, ahead = seed_policy(run, "assembly", seed_i)
act = jax.jit(greedy_policy(anet, ahead, ap))
step = jax.jit(lambda s, a: asm.step(s, a, params))
s, t = asm.reset(jax.random.key(3), params)
goal = [(float(params.goal_x[i]) + physics.HALF, float(params.goal_z[i]) + 1.0)
        for i in range(1, 5)]  # fmt: skip
print("goal slots' grasp points (slots 1-4):", goal)
placed = 0
for k in range(400):
    s, t = step(s, act(jax.random.key(0), t.observation))
    now = int(asm.progress(s, params))
    if now != placed:
        print(f"step {k}: {now} slot(s) filled:", np.flatnonzero(np.asarray(
            physics.filled_slots(s, params))).tolist())  # fmt: skip
        placed = now
    if bool(t.terminated) or bool(t.truncated):
        break
print(
    f"episode end at step {k}: tip {np.round(np.asarray(s.gripper), 2).tolist()}, "
    f"holding {int(s.held)}, {placed} filled"
)
