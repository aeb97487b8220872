"""``rrl train`` with, beside every kept reversed release, the step a release really
leaves: from the tip where the assembly world's release leaves it (on the grasp point:
a grip event does not move the tip), the move back to where the disassembly's grasp
began, fingers open, as a one-step segment bootstrapped from there (weight 1 where the
world's own rule replays it exactly). A patch of the corrected batch for one experiment,
not an option of the package. It patches the reversal the page measured it on, which
took the disassembly's states for reversed releases and kept its brick labels and
loops (``follow_releases``, ``match_start`` and ``drop_loops`` all False), as the
package's reversal then did.

    python docs/results/motion/release_then_move.py train --world gripper --algo rrl ...
"""

import dataclasses
import sys

import jax
import jax.numpy as jnp

from reverse_rl.agents.rrl import corrected, trainer
from reverse_rl.reversal.gripper import GripperReversal, close_to
from reverse_rl.reversal.protocol import ReversedSteps

original = corrected.corrected_batch


def moves_back(steps: ReversedSteps, reversal: GripperReversal, params) -> ReversedSteps:
    env = reversal.assembly

    def one(state, action, nxt, weight):
        real = env.dynamics(state, action, params)
        is_release = (weight > 0) & state.closed & ~nxt.closed
        shift = nxt.gripper - real.gripper
        per_move = jnp.where(params.max_move > 0, shift / params.max_move, 0.0)
        back = jnp.concatenate([per_move, jnp.array([-1.0])])
        moved = env.dynamics(real, back, params)
        exact = close_to(moved, nxt, jnp.float32(1e-4))
        far = jnp.abs(shift).max() > 1e-6
        ok = is_release & exact & far & (jnp.abs(per_move).max() <= 1.0)
        return real, jnp.where(ok, back, 0.0), ok

    real, back, ok = jax.vmap(jax.vmap(one))(
        steps.state, steps.action, steps.next_state, steps.weight
    )
    observe = jax.vmap(jax.vmap(env.observe, in_axes=(0, None)), in_axes=(0, None))
    return ReversedSteps(
        state=real,
        obs=observe(real, params),
        action=back,
        reward=jnp.zeros_like(steps.reward),
        next_state=steps.next_state,
        next_features=observe(steps.next_state, params).features,
        terminated=jnp.zeros_like(ok),
        cut=jnp.ones_like(ok),
        weight=ok.astype(jnp.float32),
        source=steps.source,
        effective=steps.effective,
    )


def patched(traj, learner, params, reversal, env_params, repair_key=None, extra=None):
    reversal = dataclasses.replace(
        reversal, follow_releases=False, match_start=False, drop_loops=False
    )
    steps = jax.vmap(reversal.reverse, in_axes=(1, None), out_axes=1)(traj, env_params)
    more = moves_back(steps, reversal, env_params)
    if extra is not None:
        more = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), more, extra)
    batch, steps2, fixed = original(traj, learner, params, reversal, env_params, repair_key, more)
    return batch, steps2, fixed


trainer.corrected_batch = patched
from reverse_rl.cli import main  # noqa: E402  (after the patch)

sys.exit(main(sys.argv[1:]))
