"""The greedy action at the state of the grasp-and-release loop (brick 1 placed, the tip
on its grasp point, fingers open, the other bricks in the tray), per seed of a run
folder; then with the tray bricks' grasp-point offsets set to the tray's middle instead
of 0, and with the tip 0.3 studs off.

    python docs/results/motion/loop_state.py RUN_FOLDER
"""

import dataclasses
import sys

import jax
import jax.numpy as jnp
import numpy as np

from reverse_rl import gripper
from reverse_rl.agents.networks import forward
from reverse_rl.experiments.checkpoint import load_policy
from reverse_rl.gripper import types as T

run = sys.argv[1]
env, params = gripper.make("assembly", "5")
spec, P, info = load_policy(f"{run}/models/last/assembly.msgpack")
net, head = spec.build()
s, t = env.reset(jax.random.key(3), params)
# the loop state: brick 1 placed at its slot, tip at its grasp point, open
gx, gz = float(params.goal_x[1]) + 2.0, float(params.goal_z[1]) + 1.0
st = dataclasses.replace(
    s,
    x=s.x.at[1].set(params.goal_x[1]),
    z=s.z.at[1].set(params.goal_z[1]),
    status=s.status.at[1].set(1),
    tray_rank=s.tray_rank.at[1].set(-1),
    gripper=jnp.array([gx, gz]),
    closed=jnp.bool_(False),
    held=jnp.int32(-1),
)
print("ranks", np.asarray(st.tray_rank), "status", np.asarray(st.status))
f = np.asarray(env.observe(st, params).features)
per = f[6:].reshape(5, 10)
print("per-brick features\n", np.round(per, 2))


def grip(feat):
    out = jax.vmap(lambda p: forward(net, p, jnp.asarray(feat))[0])(P)
    return np.round(np.asarray(out)[:, :3], 2)


print("action mean per seed (vx, vz, grip) at the loop state:\n", grip(f).T)
# tray bricks' offsets replaced by the offset to the tray's middle at the lowest tip height
g = f.copy().reshape(-1)
mid = (float(params.tray_x0) + float(params.x_hi)) / 2
for b in range(2, 5):
    g[6 + b * 10 + 5] = (mid - gx) / T.SCALE
    g[6 + b * 10 + 6] = (1.0 - gz) / T.SCALE
print("with tray bricks' offsets to the tray (not 0):\n", grip(g).T)
# and the placed brick's offset nudged as after a reversed release (0.3 studs away)
h = f.copy()
h[6 + 10 + 5] += 0.3 / T.SCALE
print("tip 0.3 studs off the grasp point:\n", grip(h).T)
