"""Figure 3 of the paper, and the assembly learning curves it lacks, from saved logs.

Every figure is drawn from the experiments' ``metrics.csv`` files and the
reference's shipped curves; nothing is recomputed here.
"""

from __future__ import annotations

import csv
import io
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from reverse_rl.experiments.experiment import Experiment
from reverse_rl.experiments.logging import csv_text
from reverse_rl.experiments.reference import reference_curves
from reverse_rl.io import atomic_write_bytes, atomic_write_text

EVAL_EVERY = 1000
"""The reference evaluated every 1000 environment steps."""

OURS = "#1f77b4"
REFERENCE = "#7f7f7f"
VARIANT = {"ppo": "#2ca02c", "corrected": "#1f77b4", "algorithm1": "#9467bd",
           "reference": "#d62728"}  # fmt: skip
LABEL = {
    "ppo": "PPO on assembly",
    "corrected": "RRL (corrected)",
    "algorithm1": "RRL (Algorithm 1: ppo + factorized)",
    "reference": "RRL (reference)",
}
"""Colour and legend of each kind of experiment (see :func:`variant`)."""


def variant(exp: Experiment) -> str:
    """``ppo``, ``corrected`` (the preset's corrected RRL), ``algorithm1`` (corrected
    with the paper's update and head), ``reference``, or the experiment's name for any
    other assembly learner."""
    if exp.method == "ppo":
        return "ppo"
    if not exp.update and not exp.head:
        return exp.reversal
    return "algorithm1" if (exp.update, exp.head) == ("ppo", "factorized") else exp.name


def read_metrics(exp: Experiment, out: Path) -> dict[str, np.ndarray]:
    """``metrics.csv`` of one experiment as arrays ``[seeds, updates]`` by name."""
    with (out / "runs" / exp.name / "metrics.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    seeds = sorted({int(r["seed"]) for r in rows})
    updates = 1 + max(int(r["update"]) for r in rows)
    names = [k for k in rows[0] if k not in ("seed", "update")]
    arrays = {k: np.full((len(seeds), updates), np.nan) for k in names}
    index = {s: i for i, s in enumerate(seeds)}
    for r in rows:
        i, u = index[int(r["seed"])], int(r["update"])
        for k in names:
            arrays[k][i, u] = float(r[k]) if r[k] not in ("", "nan") else np.nan
    return arrays


def _band(ax: Any, x: np.ndarray, y: np.ndarray, color: str, label: str, dashed: bool) -> None:
    # Before any episode has ended a rollout statistic is NaN; those points are skipped.
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mean, std = np.nanmean(y, axis=0), np.nanstd(y, axis=0)
    ax.plot(x, mean, color=color, lw=1.6, ls="--" if dashed else "-", label=label)
    ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.15 if dashed else 0.25, lw=0)


def _save(fig: Any, stem: Path) -> list[Path]:
    paths = []
    for suffix in (".png", ".pdf"):
        buf = io.BytesIO()
        fig.savefig(buf, format=suffix[1:], dpi=150, bbox_inches="tight")
        path = stem.with_suffix(suffix)
        atomic_write_bytes(path, buf.getvalue())
        paths.append(path)
    return paths


def _figure(ncols: int, nrows: int = 1) -> tuple[Any, Any]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.2 * ncols, 3.2 * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def figure3(experiments: Sequence[Experiment], out: Path) -> list[Path]:
    """The paper's Figure 3: training progress (rollout return, normalized) of direct PPO
    on assembly and of RRL's disassembly, 5 and 10 bricks, mean ± std over seeds, with
    the reference's curves overlaid."""
    fig, axes = _figure(2, 2)
    refs = reference_curves("train")
    # The disassembly learner is the same in every corrected variant: show the preset's.
    by: dict[tuple[str, str, str], Experiment] = {
        (e.method, e.reversal, e.bricks): e
        for e in experiments
        if variant(e) in VARIANT and variant(e) != "algorithm1"
    }
    panels = [
        (0, 0, "assembly", "5", [("ppo", "")]),
        (0, 1, "assembly", "10", [("ppo", "")]),
        (1, 0, "disassembly", "5", [("rrl", "corrected"), ("rrl", "reference")]),
        (1, 1, "disassembly", "10", [("rrl", "corrected"), ("rrl", "reference")]),
    ]
    for row, col, task, bricks, variants in panels:
        ax = axes[row][col]
        for method, reversal in variants:
            exp = by.get((method, reversal, bricks))
            if exp is None:
                continue
            m = read_metrics(exp, out)
            prefix = "" if method == "ppo" else "disassembly/"
            y = m[f"{prefix}rollout/ep_return_mean"]
            x = m["charts/global_step"][0]
            label = "ours: PPO" if method == "ppo" else f"ours: RRL ({reversal})"
            _band(ax, x, y, VARIANT[reversal or "ppo"], label, dashed=False)
        ref = refs.get(("ppo" if task == "assembly" else "rrl", task, bricks))
        if ref is not None:
            _band(ax, ref[0], ref[1], REFERENCE, "paper (reference logs)", dashed=True)
        method_name = "PPO" if task == "assembly" else "RRL"
        ax.set_title(f"{task.capitalize()}, {bricks} bricks ({method_name})")
        ax.set_xlabel("environment steps")
        ax.set_ylabel("rollout return (normalized)")
        ax.set_ylim(bottom=-0.05)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    return _save(fig, out / "figure3")


def first_success_steps(
    success: np.ndarray, batch: int, eval_every: int = EVAL_EVERY
) -> list[int | None]:
    """Per seed, the first evaluation step at which the deterministic policy succeeded.

    ``success`` is ``[seeds, updates]``: the policy that collected rollout ``u``
    (steps ``u*batch+1 .. (u+1)*batch``); an evaluation every ``eval_every``
    steps first sees it at the first multiple of ``eval_every`` in that range."""
    out: list[int | None] = []
    for row in success:
        hits = np.flatnonzero(row > 0.5)
        if hits.size == 0:
            out.append(None)
            continue
        u = int(hits[0])
        step = (u * batch // eval_every + 1) * eval_every
        out.append(step if step <= (u + 1) * batch else (u + 1) * batch)
    return out


def assembly_curves(experiments: Sequence[Experiment], out: Path) -> tuple[list[Path], str]:
    """The figure the paper lacks: the assembly policy's deterministic evaluation during
    training, RRL against direct PPO, with each seed's first full assembly marked.

    Also writes ``first_assembly.csv``; returns the figure paths and that CSV's text."""
    fig, axes = _figure(2)
    rows = []
    for col, bricks in enumerate(("5", "10")):
        ax = axes[0][col]
        for exp in (e for e in experiments if e.bricks == bricks):
            m = read_metrics(exp, out)
            prefix = "" if exp.method == "ppo" else "assembly/"
            y = m[f"{prefix}eval/return_normalized"]
            steps = m["charts/global_step"][0]
            batch = int(steps[0])
            x = steps - batch  # the policy of update u collected steps u*B .. (u+1)*B
            kind = variant(exp)
            if kind not in VARIANT:
                continue
            _band(ax, x, y, VARIANT[kind], LABEL[kind], dashed=False)
            firsts = first_success_steps(m[f"{prefix}eval/success_rate"], batch)
            hit = [f for f in firsts if f is not None]
            level = -0.02 - 0.025 * list(VARIANT).index(kind)
            ax.plot(hit, [level] * len(hit), "|", color=VARIANT[kind], ms=8)
            for seed, first in zip(exp.seeds, firsts, strict=True):
                rows.append([exp.method, exp.reversal, exp.update, exp.head, bricks, seed,
                             first if first else ""])  # fmt: skip
        ax.set_title(f"Assembly policy, {bricks} bricks")
        ax.set_xlabel("environment steps (ticks: first full assembly per seed)")
        ax.set_ylabel("deterministic evaluation return")
        ax.set_ylim(-0.12, 1.05)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="center right")
    columns = ["method", "reversal", "assembly_update", "assembly_head", "bricks", "seed",
               "first_success_step"]  # fmt: skip
    text = csv_text(columns, rows)
    atomic_write_text(out / "first_assembly.csv", text)
    return _save(fig, out / "assembly_curves"), text
