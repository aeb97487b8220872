"""Final evaluations: greedy play of saved policies, and ``evaluation.csv``.

``rrl train`` writes ``evaluation.csv`` at the end of a run, ``rrl reproduce``
for every experiment and ``rrl evaluate --out`` for any saved policy, all with
:func:`write_evaluation_csv`: one row per seed and evaluated direction.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from reverse_rl.errors import UsageError
from reverse_rl.experiments.logging import csv_text
from reverse_rl.io import atomic_write_text
from reverse_rl.structures import Structure

if TYPE_CHECKING:
    from reverse_rl.agents.networks import PolicySpec
    from reverse_rl.evaluation import EpisodeStats

EVALUATION_COLUMNS = (
    "seed",
    "evaluated_on",
    "episodes",
    "return_normalized",
    "episode_length",
    "success_rate",
)
"""Columns of ``evaluation.csv`` (``rrl train``, ``rrl evaluate`` and ``rrl reproduce``)."""


def evaluate_policies(
    spec: PolicySpec,
    params: Any,
    seeds: Sequence[int],
    direction: str,
    structure: Structure,
    rules: str,
    mask: str,
    max_steps: int | None,
    episodes: int,
    slip: float = 0.0,
    drag: float = 0.0,
) -> EpisodeStats:
    """Greedy evaluation of each seed's policy (``params`` [S]) on a task; fields
    ``[S, episodes]``. The structure may have fewer bricks than the policy was built for."""
    import jax

    from reverse_rl.agents.ppo import greedy_policy
    from reverse_rl.env import make
    from reverse_rl.evaluation import evaluate
    from reverse_rl.experiments.driver import seed_keys

    if structure.n_bricks > spec.max_bricks:
        raise UsageError(
            f"the policy was trained for {spec.max_bricks} bricks; the structure has "
            f"{structure.n_bricks}"
        )
    try:
        env, env_params = make(
            direction,
            structure,
            rules=rules,
            mask=mask,
            max_bricks=spec.max_bricks,
            max_steps=max_steps,
            slip=slip,
            drag=drag,
        )
    except ValueError as exc:  # an unknown mask or rule set
        raise UsageError(str(exc)) from None
    network, head = spec.build()

    def one(p: Any, key: jax.Array) -> EpisodeStats:
        return evaluate(env, env_params, greedy_policy(network, head, p), key, episodes)

    return jax.device_get(jax.jit(jax.vmap(one))(params, seed_keys(seeds)))


def evaluation_rows(seeds: Sequence[int], stats: Mapping[str, EpisodeStats]) -> list[list[Any]]:
    """Rows of ``evaluation.csv`` from evaluations by direction (fields ``[S, episodes]``)."""
    rows = []
    for s, seed in enumerate(seeds):
        for d, st in stats.items():
            ret = np.asarray(st.return_normalized)[s]
            rows.append(
                [
                    seed,
                    d,
                    ret.shape[0],
                    float(ret.mean()),
                    float(np.asarray(st.length)[s].mean()),
                    float(np.asarray(st.success)[s].mean()),
                ]
            )
    return rows


def write_evaluation_csv(path: Path, rows: Sequence[Sequence[Any]]) -> None:
    """Write ``evaluation.csv`` (:data:`EVALUATION_COLUMNS`) atomically."""
    cells = [r[:3] + [f"{x:.6g}" for x in r[3:]] for r in map(list, rows)]
    atomic_write_text(path, csv_text(EVALUATION_COLUMNS, cells))


def evaluation_table(rows: Sequence[Sequence[Any]]) -> str:
    """Rows of :data:`EVALUATION_COLUMNS` as an aligned text table."""
    text = [list(EVALUATION_COLUMNS)]
    text += [[str(r[0]), str(r[1]), str(r[2]), *(f"{x:.3f}" for x in r[3:])] for r in rows]
    widths = [max(len(r[i]) for r in text) for i in range(len(EVALUATION_COLUMNS))]
    return "\n".join(
        "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in text
    )
