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
    from reverse_rl.agents.policy import PolicySpec
    from reverse_rl.evaluation import EpisodeStats
    from reverse_rl.world import World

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
    world: World,
    structure: Structure,
    episodes: int,
    sample: bool = False,
) -> EpisodeStats:
    """Greedy evaluation of each seed's policy (``params`` [S]) on ``direction`` of
    ``structure`` in ``world`` (its kind, rules, mask, time limit and effects), or with
    ``sample`` of its sampled actions (:func:`~reverse_rl.agents.rollout.sampled_policy`);
    fields ``[S, episodes]``. The structure may have fewer bricks than the policy was built for,
    or any number where its network fits every size (the entity network's)."""
    import jax

    from reverse_rl.agents.rollout import greedy_policy, sampled_policy
    from reverse_rl.evaluation import evaluate
    from reverse_rl.experiments.driver import seed_keys
    from reverse_rl.experiments.factory import make_env

    if spec.any_size:
        spec = spec.resized(structure.n_bricks)
    if structure.n_bricks > spec.max_bricks:
        raise UsageError(
            f"the policy was trained for {spec.max_bricks} bricks; the structure has "
            f"{structure.n_bricks}"
        )
    try:
        env, env_params = make_env(direction, world, spec.max_bricks, goal_in_obs=spec.any_size,
                                   structure=structure)  # fmt: skip
    except ValueError as exc:  # an unknown mask or rule set
        raise UsageError(str(exc)) from None
    network, head = spec.build()
    policy = sampled_policy if sample else greedy_policy

    def one(p: Any, key: jax.Array) -> EpisodeStats:
        return evaluate(env, env_params, policy(network, head, p), key, episodes)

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


ZERO_SHOT_COLUMNS = ("structure", "n_bricks", *EVALUATION_COLUMNS)
"""Keys of :func:`zero_shot`'s rows: the structure, its size, then ``evaluation.csv``'s."""


def zero_shot(
    run: str | Path,
    structures: Sequence[Structure | str],
    rules: str | None = None,
    episodes: int = 1,
    mask: str | None = None,
    which: str = "last",
) -> list[dict[str, Any]]:
    """The saved assembly policy of a run (``models/<which>/assembly.msgpack``) on each of
    ``structures`` (presets, files or :class:`Structure` objects), every seed, greedily.

    The run's rules and mask unless given. Structures of one size are evaluated by
    one compiled program. Returns one row per structure and seed, in order, with the
    keys :data:`ZERO_SHOT_COLUMNS` (``evaluated_on`` is ``assembly``). A policy whose
    network is built for one size (the MLP) can only be handed structures of at most
    that many bricks."""
    from reverse_rl.experiments.checkpoint import load_policy
    from reverse_rl.structures import load

    path = Path(run) / "models" / which / "assembly.msgpack"
    if not path.is_file():
        raise UsageError(f"no assembly policy in {Path(run)} (looked for {path})")
    if episodes < 1:
        raise UsageError(f"episodes must be at least 1, got {episodes}")
    spec, params, info = load_policy(path)
    rules = rules or str(info["rules"])
    mask = mask or str(info["mask"])
    seeds = [int(s) for s in info["seeds"]]
    loaded = [load(s, rules=rules) for s in structures]
    by_size: dict[int, list[int]] = {}
    for i, s in enumerate(loaded):
        by_size.setdefault(s.n_bricks, []).append(i)
    stats: dict[int, Any] = {}
    for members in by_size.values():
        group = _evaluate_group(spec, params, seeds, [loaded[i] for i in members], rules, mask,
                                episodes)  # fmt: skip
        for j, i in enumerate(members):
            stats[i] = group[j]
    rows = []
    for i, s in enumerate(loaded):
        for row in evaluation_rows(seeds, {"assembly": stats[i]}):
            rows.append(dict(zip(ZERO_SHOT_COLUMNS, [s.name, s.n_bricks, *row], strict=True)))
    return rows


def _evaluate_group(
    spec: PolicySpec,
    params: Any,
    seeds: Sequence[int],
    structures: Sequence[Structure],
    rules: str,
    mask: str,
    episodes: int,
) -> list[EpisodeStats]:
    """:func:`evaluate_policies` of structures of one size, in one vmapped program; one
    :class:`EpisodeStats` ``[S, episodes]`` per structure."""
    import jax

    from reverse_rl.agents.ppo import greedy_policy
    from reverse_rl.env import make_env
    from reverse_rl.env.bank import make_bank
    from reverse_rl.evaluation import evaluate
    from reverse_rl.experiments.driver import seed_keys

    n = structures[0].n_bricks
    if spec.any_size:
        spec = spec.resized(n)
    if n > spec.max_bricks:
        raise UsageError(
            f"the policy was trained for {spec.max_bricks} bricks; a structure has {n}"
        )
    try:
        env = make_env("assembly", spec.max_bricks, rules=rules, mask=mask,
                       goal_in_obs=spec.any_size)  # fmt: skip
    except ValueError as exc:  # an unknown mask or rule set
        raise UsageError(str(exc)) from None
    tasks = make_bank(structures, spec.max_bricks).params
    network, head = spec.build()

    def one(task: Any, p: Any, key: jax.Array) -> EpisodeStats:
        return evaluate(env, task, greedy_policy(network, head, p), key, episodes)

    per_seed = jax.vmap(one, in_axes=(None, 0, 0))
    per_task = jax.vmap(per_seed, in_axes=(0, None, None))
    out = jax.device_get(jax.jit(per_task)(tasks, params, seed_keys(seeds)))
    return [jax.tree.map(lambda x, i=i: x[i], out) for i in range(len(structures))]
