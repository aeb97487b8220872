"""Does the 5-brick assembly policy stall because the tray hands out bricks in another
order than its disassemblies left them? For each seed of a run folder: the greedy
disassembly's tray ranks at its successful ends, and the slots the greedy assembly fills
from the world's start and from the same start with the disassembly's tray order
(20 resets each).

    python docs/results/motion/tray_order.py RUN_FOLDER [last|best]
"""

import dataclasses
import sys

import jax
import jax.numpy as jnp

from reverse_rl import gripper
from reverse_rl.agents.rollout import greedy_policy
from reverse_rl.experiments.checkpoint import load_policy

run = sys.argv[1]
which = sys.argv[2] if len(sys.argv) > 2 else "last"
dis_env, params = gripper.make("disassembly", "5")
asm_env, _ = gripper.make("assembly", "5")
dspec, dparams, info = load_policy(f"{run}/models/{which}/disassembly.msgpack")
aspec, aparams, _ = load_policy(f"{run}/models/{which}/assembly.msgpack")
T = int(params.max_steps)


def episode(env, act, state, ts):
    def step(c, _):
        s, t, done = c
        a = act(jax.random.key(0), t.observation)
        s2, t2 = env.step(s, a, params)
        s = jax.tree.map(lambda x, y: jnp.where(done, x, y), s, s2)
        t = jax.tree.map(lambda x, y: jnp.where(done, x, y), t, t2)
        return (s, t, done | t2.terminated | t2.truncated), None

    (s, _t, _), _ = jax.lax.scan(step, (state, ts, jnp.bool_(False)), None, T)
    return s


def one_seed(dp, ap, keys):
    dnet, dhead = dspec.build()
    anet, ahead = aspec.build()
    dact = greedy_policy(dnet, dhead, dp)
    aact = greedy_policy(anet, ahead, ap)

    def per_key(k):
        k1, k2 = jax.random.split(k)
        s0, t0 = dis_env.reset(k1, params)
        end = episode(dis_env, dact, s0, t0)
        dis_ok = dis_env.is_done_state(end, params)
        # assembly from its own reset
        a0, at0 = asm_env.reset(k2, params)
        a_end = episode(asm_env, aact, a0, at0)
        # assembly from the same reset with the disassembly's tray order
        b0 = dataclasses.replace(a0, tray_rank=jnp.where(a0.tray_rank >= 0, end.tray_rank, -1))
        bt0 = dataclasses.replace(at0, observation=asm_env.observe(b0, params))
        b_end = episode(asm_env, aact, b0, bt0)
        return (
            dis_ok,
            end.tray_rank,
            asm_env.progress(a_end, params),
            asm_env.progress(b_end, params),
            asm_env.progress(b0, params),
        )

    return jax.vmap(per_key)(keys)


keys = jax.random.split(jax.random.key(7), 20)
f = jax.jit(jax.vmap(one_seed, in_axes=(0, 0, None)))
dis_ok, ranks, a_prog, b_prog, b0p = jax.device_get(f(dparams, aparams, keys))
for i, seed in enumerate(info["seeds"]):
    ok = dis_ok[i]
    orders = {tuple(r[1:]) for r, o in zip(ranks[i], ok, strict=True) if o}
    print(
        seed,
        "dis success",
        ok.mean(),
        "tray ranks of bricks 1-4 at its ends",
        orders,
        "| assembly slots filled: default tray",
        a_prog[i].mean(),
        "; disassembly's tray (where it succeeded)",
        b_prog[i][ok].mean() if ok.any() else None,
        "start prog",
        b0p[i].max(),
    )
