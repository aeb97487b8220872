"""Structure distributions: a bank of padded tasks, one drawn at every reset.

A :class:`StructureBank` is the ``EnvParams`` of ``K`` structures padded to one
``max_bricks`` and stacked along a leading axis. Handed to the auto-reset
wrapper (or to :func:`~reverse_rl.evaluation.run_episode`) in place of one
task's parameters, it makes every episode start on a structure drawn uniformly
from the bank, inside the jitted program.

Why a bank and not a jittable generator: the random generator
(:func:`reverse_rl.structures.random_structure`) places bricks by rejection
against the footprints of a growing structure and validates the result, which
is ordinary Python; generated ahead of time, a thousand 16-brick structures are
a quarter of a megabyte of int32, and a draw is one index. The same bank
holds presets and files just as well, so every kind of distribution is one
type.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from reverse_rl.env.params import host_params
from reverse_rl.env.types import EnvParams
from reverse_rl.structures import Structure, StructureError

__all__ = ["StructureBank", "Tasks", "draw_task", "make_bank", "size_buckets"]


@struct.dataclass
class StructureBank:
    """``K`` tasks of one padded size; every field of ``params`` has a leading ``[K]``."""

    params: EnvParams
    """The tasks, stacked."""
    buckets: tuple[tuple[int, int], ...] = struct.field(pytree_node=False, default=())
    """Size buckets ``(low, high)`` that metrics are reported by (:func:`size_buckets`)."""

    @property
    def size(self) -> int:
        """``K``: structures in the bank."""
        return int(self.params.n_bricks.shape[0])

    def task(self, index: Any) -> EnvParams:
        """The task at ``index`` (int32 [], may be traced)."""
        return jax.tree.map(lambda x: x[index], self.params)

    def draw(self, key: jax.Array) -> EnvParams:
        """A task drawn uniformly from the bank."""
        return self.task(jax.random.randint(key, (), 0, self.params.n_bricks.shape[0]))

    def draw_sized(self, key: jax.Array, low: int, high: int) -> EnvParams:
        """A task drawn uniformly from those of ``low`` to ``high`` bricks (a bucket)."""
        n = self.params.n_bricks
        inside = ((n >= low) & (n <= high)).astype(jnp.float32)
        return self.task(jax.random.choice(key, n.shape[0], p=inside / jnp.sum(inside)))


Tasks = EnvParams | StructureBank
"""What an environment's wrapper, a trainer or an evaluation is handed: one task's
parameters, or a bank to draw each episode's from."""


def draw_task(params: Tasks, key: jax.Array) -> EnvParams:
    """``params`` itself for one task; a draw with ``key`` from a bank."""
    return params.draw(key) if isinstance(params, StructureBank) else params


def size_buckets(sizes: Sequence[int]) -> tuple[tuple[int, int], ...]:
    """The buckets of sizes ``(low, high)`` that hold some of ``sizes``: powers of two
    ``(2^k + 1, 2^(k+1))``, clipped to the sizes present (``5..16`` gives ``(5, 8)`` and
    ``(9, 16)``)."""
    out = []
    for k in range(1, 16):
        low, high = 2**k + 1, 2 ** (k + 1)
        inside = [s for s in sizes if low <= s <= high]
        if inside:
            out.append((min(inside), max(inside)))
    return tuple(out)


def make_bank(
    structures: Sequence[Structure],
    max_bricks: int | None = None,
    max_steps: int | None = None,
    reward_mode: str = "per_step",
    slip: float = 0.0,
    drag: float = 0.0,
) -> StructureBank:
    """The bank of ``structures``, padded to ``max_bricks`` (the largest one's size when
    None); each keeps its own default episode limit unless ``max_steps`` is given."""
    if not structures:
        raise StructureError("a structure distribution needs at least one structure")
    size = max(s.n_bricks for s in structures) if max_bricks is None else max_bricks
    tasks = [host_params(s, size, max_steps, reward_mode, slip, drag) for s in structures]
    buckets = size_buckets([s.n_bricks for s in structures])
    return StructureBank(jax.tree.map(lambda *x: jnp.asarray(np.stack(x)), *tasks), buckets)
