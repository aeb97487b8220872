"""``rrl train`` with every reversed gripper step that empties a goal slot dropped (its
assembly reward is negative): a patch of ``GripperReversal.reverse`` for one experiment,
not an option of the package (it changed nothing measured). It patches the reversal
the page measured it on, which took the disassembly's states for reversed releases
and kept its brick labels and loops (``follow_releases``, ``match_start`` and
``drop_loops`` all False).

    python docs/results/motion/drop_undoing.py train --world gripper --algo rrl ...
"""

import dataclasses
import sys

import jax.numpy as jnp

from reverse_rl.reversal import gripper as G

orig = G.GripperReversal.reverse


def reverse(self, traj, params):
    steps = orig(
        dataclasses.replace(self, follow_releases=False, match_start=False, drop_loops=False),
        traj,
        params,
    )
    undo = steps.reward < 0
    return dataclasses.replace(
        steps,
        weight=jnp.where(undo, 0.0, steps.weight),
        reward=jnp.where(undo, 0.0, steps.reward),
        action=jnp.where(undo[:, None], 0.0, steps.action),
    )


G.GripperReversal.reverse = reverse
# imported after the patch above on purpose, so the CLI sees the patched reverse
from reverse_rl.cli import main  # noqa: E402

sys.exit(main(sys.argv[1:]))
