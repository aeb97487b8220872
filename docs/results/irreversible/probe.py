"""Can the policy tell a slipped brick from a placed one? Trains Reverse RL with repairs
(one seed, 10 bricks, physical rules, slip 0.2, the exact world's fast preset with the
given network) and prints its most likely actions after brick 2 is placed and brick 4 is
put on it at its goal (position 5) or one position off (4, 6).

    python probe.py NETWORK STEPS      # python probe.py mlp 10240
"""

import dataclasses
import sys

import jax
import jax.numpy as jnp
import numpy as np

from reverse_rl.agents.networks import forward
from reverse_rl.agents.rrl.trainer import make_rrl_train
from reverse_rl.env import make
from reverse_rl.env import rules as R
from reverse_rl.experiments import driver, presets

network, steps = sys.argv[1], int(sys.argv[2])
ppo = dataclasses.replace(presets.ppo_config("fast", 10, "rrl"), total_timesteps=steps)
if network == "entity":
    ppo = dataclasses.replace(ppo, **presets.FAST_SLIP)
env, params = make("disassembly", "10", rules="physical", mask="feasible", slip=0.2,
                   goal_in_obs=network == "entity")  # fmt: skip
rrl = dataclasses.replace(presets.rrl_config("fast", "corrected", ppo), repairs=True)
trainer = make_rrl_train(rrl, env, params)
batched, runner = driver.start_runs([trainer], (100,))
runner, _, _ = driver.run_to_end(batched, runner, int(trainer.config.num_updates))
learner = trainer.learner("assembly")
weights = jax.tree.map(lambda x: x[0], driver.policies_of(trainer, runner)["assembly"])
assembly = trainer.assembly_env
base = R.place(assembly.initial_state(params), 2, 0, 6)  # brick 2 at its goal
for position in (5, 4, 6):
    obs = assembly.observe(R.place(base, 4, 2, position), params)
    logits, _ = forward(learner.network, weights, obs.features[None])
    if learner.config.head == "joint":
        probs = jax.nn.softmax(jnp.where(obs.action_mask.reshape(-1), logits[0], -jnp.inf))
        top = np.argsort(-np.asarray(probs))[:3]
        shown = [(np.unravel_index(i, obs.action_mask.shape), round(float(probs[i]), 3))
                 for i in top]  # fmt: skip
    else:  # the chain: the probability of the repair (4, 4, 0) itself
        lp = learner.head.log_prob(logits[0], learner.head.compress(obs.action_mask),
                                   jnp.array([4, 4, 0]))  # fmt: skip
        shown = [((4, 4, 0), round(float(jnp.exp(lp)), 3))]
    print(f"brick 4 at {position} (goal 5):", [(tuple(int(x) for x in a), p) for a, p in shown])
