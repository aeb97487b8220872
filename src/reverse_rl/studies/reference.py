"""The authors' published results, shipped in ``reverse_rl/data``: per-seed final
evaluations (the paper's Table 1) and learning curves (its Figure 3)."""

from __future__ import annotations

import csv
import io
from importlib import resources
from typing import Any

import numpy as np

from reverse_rl.studies.stats import bricks_short, stratified_bootstrap_ci

PAPER_TABLE_KEYS = ("method", "trained_on", "evaluated_on", "bricks")
"""What a row of the paper's Table 1 is keyed by."""


def reference_csv(name: str) -> str:
    """Text of a shipped reference result file (``final_evaluations.csv``, ...)."""
    return resources.files("reverse_rl.data").joinpath(name).read_text()


def paper_table() -> dict[tuple[str, ...], dict[str, Any]]:
    """The paper's Table 1 from its per-seed final evaluations: mean and (population)
    standard deviation over every seed's ten episodes, which gives the published numbers;
    and, computed the way ours are, the IQM with its 95% interval, the seeds solved and
    how many bricks short each failed seed stalled."""
    groups: dict[tuple[str, ...], dict[str, list[tuple[float, float]]]] = {}
    for row in csv.DictReader(io.StringIO(reference_csv("final_evaluations.csv"))):
        key = tuple(row[k] for k in PAPER_TABLE_KEYS)
        groups.setdefault(key, {}).setdefault(row["seed"], []).append(
            (float(row["eval_return_normalized"]), float(row["eval_episode_length"]))
        )
    out: dict[tuple[str, ...], dict[str, Any]] = {}
    for key, by_seed in groups.items():
        arr = np.array([by_seed[s] for s in sorted(by_seed, key=int)])  # [seeds, episodes, 2]
        ret = arr[..., 0]
        point, low, high = stratified_bootstrap_ci([ret], seed=0)
        out[key] = {"return_mean": float(ret.mean()), "return_std": float(ret.std()),
                    "length_mean": float(arr[..., 1].mean()),
                    "length_std": float(arr[..., 1].std()),
                    "return_iqm": point, "return_iqm_ci95": [low, high],
                    "seeds_solved": int((ret.min(axis=1) >= 1.0 - 1e-6).sum()),
                    "seeds": len(by_seed),
                    "bricks_short": bricks_short(ret, int(key[-1]))}  # fmt: skip
    return out


def reference_curves(
    kind: str, measure: str = "return_normalized"
) -> dict[tuple[str, str, str], tuple[np.ndarray, np.ndarray]]:
    """The reference's curves by (method, task, bricks): timesteps and ``[seeds, points]``.

    ``kind`` is ``train`` (rollout statistics per PPO iteration, the paper's Figure 3)
    or ``eval`` (the deterministic evaluation every 1000 steps); ``measure`` is
    ``return_normalized`` or ``episode_length``."""
    name = "train_curves.csv" if kind == "train" else "eval_curves.csv"
    column = f"{'rollout' if kind == 'train' else 'eval'}_{measure}"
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
