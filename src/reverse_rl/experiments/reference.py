"""The authors' published results, shipped in ``reverse_rl/data``: per-seed final
evaluations (the paper's Table 1) and learning curves (its Figure 3)."""

from __future__ import annotations

import csv
import io
from importlib import resources

import numpy as np

PAPER_TABLE_KEYS = ("method", "trained_on", "evaluated_on", "bricks")
"""What a row of the paper's Table 1 is keyed by."""


def reference_csv(name: str) -> str:
    """Text of a shipped reference result file (``final_evaluations.csv``, ...)."""
    return resources.files("reverse_rl.data").joinpath(name).read_text()


def paper_table() -> dict[tuple[str, ...], dict[str, float]]:
    """The paper's Table 1 from its per-seed final evaluations: mean and (population)
    standard deviation over every seed's ten episodes, which gives the published numbers."""
    groups: dict[tuple[str, ...], list[tuple[float, float]]] = {}
    for row in csv.DictReader(io.StringIO(reference_csv("final_evaluations.csv"))):
        key = tuple(row[k] for k in PAPER_TABLE_KEYS)
        groups.setdefault(key, []).append(
            (float(row["eval_return_normalized"]), float(row["eval_episode_length"]))
        )
    out = {}
    for key, values in groups.items():
        arr = np.array(values)
        out[key] = {"return_mean": arr[:, 0].mean(), "return_std": arr[:, 0].std(),
                    "length_mean": arr[:, 1].mean(), "length_std": arr[:, 1].std()}  # fmt: skip
    return out


def reference_curves(kind: str) -> dict[tuple[str, str, str], tuple[np.ndarray, np.ndarray]]:
    """The reference's curves by (method, task, bricks): timesteps and ``[seeds, points]``.

    ``kind`` is ``train`` (rollout return per PPO iteration, the paper's Figure 3)
    or ``eval`` (the deterministic evaluation every 1000 steps)."""
    name, column = (("train_curves.csv", "rollout_return_normalized") if kind == "train"
                    else ("eval_curves.csv", "eval_return_normalized"))  # fmt: skip
    table: dict[tuple[str, str, str], dict[int, dict[int, float]]] = {}
    for r in csv.DictReader(io.StringIO(reference_csv(name))):
        key = (r["method"], r["task"], r["bricks"])
        table.setdefault(key, {}).setdefault(int(r["seed"]), {})[int(r["timesteps"])] = float(
            r[column]
        )
    out = {}
    for key, by_seed in table.items():
        steps = sorted(set.intersection(*(set(v) for v in by_seed.values())))
        values = np.array([[by_seed[s][t] for t in steps] for s in sorted(by_seed)])
        out[key] = (np.array(steps), values)
    return out
