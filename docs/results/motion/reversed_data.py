"""What the checked reversal gives the assembly learner near a placed brick: one seed's
stochastic disassembly rollouts (64 x 800 steps) reversed, the kept steps' grip commands
by where they start, their AWR weights under the final assembly critic, the policy's
fit on them, the loop state's features against the data's, and the kept steps that
close the fingers there.

    python docs/results/motion/reversed_data.py RUN_FOLDER SEED_INDEX
"""

import sys

import jax
import jax.numpy as jnp
import numpy as np
from seed_policy import seed_policy

from reverse_rl import gripper
from reverse_rl.agents.config import PPOConfig
from reverse_rl.agents.networks import forward
from reverse_rl.agents.ppo import Learner
from reverse_rl.agents.rollout import collect_rollout, greedy_policy, reset_envs
from reverse_rl.agents.rrl import corrected
from reverse_rl.env.wrappers import AutoReset
from reverse_rl.reversal.gripper import GripperReversal

run, seed_i = sys.argv[1], int(sys.argv[2])
env, params = gripper.make("disassembly", "5")
_, p, net, head = seed_policy(run, "disassembly", seed_i)
# The reversal the page measured this on: before reversed releases were followed, loops
# spliced out and bricks renamed.
rev = GripperReversal.of(env, follow_releases=False, match_start=False, drop_loops=False)


@jax.jit
def go(key):
    key, st, obs = reset_envs(AutoReset(env), params, 64, key)
    _, _, traj = collect_rollout(p, st, obs, key, AutoReset(env), params, net, head, 800)
    steps = jax.vmap(rev.reverse, in_axes=(1, None), out_axes=1)(traj, params)
    return traj, steps


traj, steps = jax.device_get(go(jax.random.key(1)))
s = steps.state  # assembly state before each reversed step [T, E]
w = steps.weight > 0
open_empty = (~s.closed) & (s.held < 0)
# distance from tip to the grasp point of the nearest placed brick (status 1) other than base
gx, gz = s.gripper[..., 0], s.gripper[..., 1]
d = np.sqrt((s.x + 2 - gx[..., None]) ** 2 + (s.z + 1 - gz[..., None]) ** 2)
placed = s.status == 1
placed[..., 0] = False
dmin = np.where(placed, d, np.inf).min(-1)
grip = steps.action[..., 2]
intray = gx >= float(params.tray_x0)
for lo, hi in ((0, 0.05), (0.05, 0.5), (0.5, 1.0), (1.0, 2.0)):
    m = w & open_empty & (dmin >= lo) & (dmin < hi) & ~intray
    print(
        f"open+empty, nearest placed brick {lo}-{hi} studs: {m.sum()} kept steps, "
        f"close in {np.mean(grip[m] > 0) if m.sum() else float('nan'):.2f}"
    )
m = w & ~open_empty
print("closed or holding states:", m.sum(), "close commanded", np.mean(grip[m] > 0))
m = w & open_empty & intray
print("open+empty in tray zone:", m.sum(), "close", np.mean(grip[m] > 0))
# how often the disassembly moves with closed empty fingers
closed_empty = traj.state.closed & (traj.state.held < 0)
print("disassembly steps with closed empty fingers:", closed_empty.mean())

# AWR weights of these steps under the final assembly learner
aspec, ap, anet, ahead = seed_policy(run, "assembly", seed_i)
cfg = PPOConfig(
    head="gaussian",
    hidden=tuple(aspec.hidden),
    learning_rate=1e-3,
    num_envs=64,
    num_steps=800,
    minibatch_size=1024,
)
learner = Learner.of(cfg, rev.assembly)
batch, st2, _ = jax.jit(corrected.corrected_batch, static_argnums=(1, 3))(
    traj, learner, ap, rev, params
)
batch = jax.device_get(batch)
adv = np.asarray(batch.advantage)
wt = np.asarray(batch.weight) > 0
mu, sd = adv[wt].mean(), adv[wt].std()
coef = np.minimum(np.exp((adv - mu) / sd), 20.0)
cat = {
    "open+empty within 0.05 of a placed brick": w & open_empty & (dmin < 0.05) & ~intray,
    "open+empty 0.5-1.0 from a placed brick": w
    & open_empty
    & (dmin >= 0.5)
    & (dmin < 1.0)
    & ~intray,
    "closed or holding": w & ~open_empty,
    "open in the tray zone": w & open_empty & intray,
}
for k, m in cat.items():
    print(
        f"{k}: mean AWR weight {coef[m].mean():.3f} (median {np.median(coef[m]):.3f}), "
        f"share of all weight {coef[m].sum() / coef[wt].sum():.4f}"
    )

obs_f = np.asarray(steps.obs.features)
m = w & open_empty & (dmin < 0.05) & ~intray
mean = np.asarray(jax.vmap(lambda f: forward(anet, ap, f)[0])(jnp.asarray(obs_f[m])))
print(
    "policy grip mean on the 67 data states: mean",
    mean[:, 2].mean(),
    "fraction > 0",
    (mean[:, 2] > 0).mean(),
    "data close frac",
    (grip[m] > 0).mean(),
)
print("their tips:", np.round(s.gripper[m][:5], 2), "in tray:", s.status[m][:5])
m2 = w & ~open_empty
mean2 = np.asarray(jax.vmap(lambda f: forward(anet, ap, f)[0])(jnp.asarray(obs_f[m2][:2000])))
print(
    "closed/holding states: policy grip>0 frac",
    (mean2[:, 2] > 0).mean(),
    "data",
    (grip[m2][:2000] > 0).mean(),
)

# the loop state of a greedy assembly episode (step 28: open at (1, 2) after a release)
asm_env = rev.assembly
act = jax.jit(greedy_policy(anet, ahead, ap))
st, t = asm_env.reset(jax.random.key(3), params)
stepf = jax.jit(lambda s_, a_: asm_env.step(s_, a_, params))
for _k in range(29):
    st, t = stepf(st, act(jax.random.key(0), t.observation))
loop_f = np.asarray(t.observation.features)
print(
    "loop state tip",
    np.asarray(st.gripper),
    "closed",
    bool(st.closed),
    "status",
    np.asarray(st.status),
)
data_f = obs_f[m][0]
diff = np.flatnonzero(np.abs(loop_f - data_f) > 1e-4)
print(
    "features that differ (index: loop, data):",
    [(int(i), round(float(loop_f[i]), 3), round(float(data_f[i]), 3)) for i in diff],
)
print(
    "policy grip at loop",
    float(forward(anet, ap, jnp.asarray(loop_f))[0][2]),
    "at data",
    float(forward(anet, ap, jnp.asarray(data_f))[0][2]),
)

idx = np.argwhere(m & (grip > 0))
for t_, e_ in idx[:4]:
    src = int(steps.source[t_, e_])
    print(
        "kept close step: before tip",
        s.gripper[t_, e_],
        "closed",
        s.closed[t_, e_],
        "held",
        s.held[t_, e_],
        "status",
        s.status[t_, e_],
        "| after: tip",
        steps.next_state.gripper[t_, e_],
        "closed",
        steps.next_state.closed[t_, e_],
        "held",
        steps.next_state.held[t_, e_],
        "status",
        steps.next_state.status[t_, e_],
        "| action",
        np.round(steps.action[t_, e_], 2),
        "reward",
        steps.reward[t_, e_],
    )
    st_b = jax.tree.map(lambda x, t_=t_, e_=e_: x[t_, e_], steps.state)
    st_a = jax.tree.map(lambda x, t_=t_, e_=e_: x[t_, e_], steps.next_state)
    rep = asm_env.dynamics(st_b, jnp.asarray(steps.action[t_, e_]), params)
    print(
        "   replayed: tip",
        np.asarray(rep.gripper),
        "closed",
        bool(rep.closed),
        "held",
        int(rep.held),
        "status",
        np.asarray(rep.status),
        "check",
        bool(rev.replays(st_b, jnp.asarray(steps.action[t_, e_]), st_a, params)),
    )
