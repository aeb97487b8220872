"""The inverted plan: one disassembly, reversed, replayed open-loop."""

from __future__ import annotations

import jax
import numpy as np

from reverse_rl.agents.plan import disassembly_plan, evaluate_plan
from reverse_rl.agents.rrl.corrected import first_allowed
from reverse_rl.env import AssemblyEnv, make


def first_removal(key, obs):
    del key
    return first_allowed(obs.action_mask)


def test_an_inverted_disassembly_builds_the_structure_in_an_exact_world():
    env, params = make("disassembly", "10", rules="physical", mask="feasible")
    asm = AssemblyEnv(max_bricks=env.max_bricks, rules=env.rules, mask=env.mask)

    def run(key):
        plan = disassembly_plan(env, asm, params, first_removal, key, length=20, tries=2)
        return plan, evaluate_plan(asm, params, plan, key, 3)

    plan, stats = jax.jit(run)(jax.random.key(0))
    assert bool(plan.found)
    np.testing.assert_array_equal(plan.valid, [True] * 9 + [False] * 11)
    # The last removal is the first placement: a brick that goes straight onto the base.
    assert int(plan.action[0, 1]) == 0
    np.testing.assert_array_equal(stats.success, True)
    np.testing.assert_array_equal(stats.length, 9)
    np.testing.assert_allclose(stats.return_normalized, 1.0, rtol=1e-6)
