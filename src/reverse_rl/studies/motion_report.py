"""The table and the figure of ``rrl reproduce motion`` (:mod:`reverse_rl.studies.motion`),
read from the finished jobs' folders."""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from reverse_rl.io import atomic_write_bytes
from reverse_rl.studies.job import Job
from reverse_rl.studies.motion_cells import Method, Size
from reverse_rl.studies.store import folder, read_csv, read_metrics
from reverse_rl.studies.tables import write_rows

__all__ = ["COLUMNS", "figure", "learner_columns", "row", "rows_of", "write_table"]

COLUMNS = (
    "method", "learner", "bricks", "structure", "seeds", "env_steps", "success_mean",
    "success_std", "seeds_solved", "return_mean", "steps_to_first_success", "kept_fraction",
    "reward", "update", "head", "network", "preset",
)  # fmt: skip
"""Columns of ``motion.csv``: the method, what acts in the assembly world and the
structure; per seed env steps (Reverse RL: its disassembly learner's, and where it
fine-tunes its assembly learner's own); the mean and spread over seeds of the per-seed
success rate (over the final evaluation's episodes), the seeds that succeeded in every one
of those episodes, and the mean normalized return (the task's reward); the env steps at
which a seed's per-update evaluation first succeeded (mean over the seeds that ever did);
the fraction of the effective disassembly steps the reversal kept (mean over the run;
Reverse RL only; where a learned filter decides, the fraction it kept); the reward each
learner saw; the learner (update, head, network, preset). A row's ``derived`` (not
written) says it trained nothing itself (the inverted plan)."""


def job_name(method: str, size: Size) -> str:
    """A job's folder: ``rrl-3`` (the plan's, derived, ``plan-3``)."""
    return f"{method}-{size.bricks}"


def learner_columns(method: Method, job: Job) -> dict[str, str]:
    """The learner-naming columns of a method's row (``job``: the one that trained it)."""
    cfg = job.config
    if cfg.sac is not None:
        head = "tanh-gaussian"
        network = "mlp " + "x".join(str(h) for h in cfg.sac.hidden)
    else:
        assert cfg.ppo is not None  # resolved
        network = cfg.ppo.network
        head = cfg.ppo.head
        if cfg.rrl is not None:
            head = f"{cfg.rrl.assembly_head} (disassembly: {cfg.rrl.disassembly_head})"
        if method.derived_from is not None:
            head = f"none (disassembly: {cfg.rrl.disassembly_head if cfg.rrl else head})"
    return {"learner": method.learner, "reward": method.reward, "update": method.update,
            "head": head, "network": network, "preset": cfg.preset}  # fmt: skip


def row(method: Method, size: Size, job: Job, out: Path) -> dict[str, Any]:
    """The table row of ``method`` on ``size``, read from its folder (``job``: the job that
    trained it; a derived method's is the one it derives from)."""
    path = folder(out, job_name(method.name, size)) / "evaluation.csv"
    evaluation = [r for r in read_csv(path) if r["evaluated_on"] == "assembly"]
    success = np.array([float(r["success_rate"]) for r in evaluation])
    ret = np.array([float(r["return_normalized"]) for r in evaluation])
    metrics = read_metrics(out, job.name)
    steps = metrics["charts/global_step"][0]
    out_row: dict[str, Any] = {
        "method": method.name, "bricks": size.bricks, "structure": size.label,
        "seeds": len(job.seeds), "env_steps": int(steps[-1]),
        "success_mean": float(success.mean()), "success_std": float(success.std()),
        "seeds_solved": int((success == 1.0).sum()),
        "return_mean": float(ret.mean()), "steps_to_first_success": float("nan"),
        "kept_fraction": float("nan"), **learner_columns(method, job),
        "derived": method.derived_from is not None,
    }  # fmt: skip
    if out_row["derived"]:
        return out_row
    values = np.nan_to_num(metrics["assembly/eval/success_rate"], nan=0.0)
    first = [steps[np.argmax(h)] for h in values > 0 if h.any()]
    if first:
        out_row["steps_to_first_success"] = float(np.mean(first))
    # Where a learned filter decides (TR-DRL-style), what it kept; else the reversal's check.
    kept = metrics.get("reversal/filter_kept_fraction", metrics.get("reversal/kept_fraction"))
    if kept is not None:
        out_row["kept_fraction"] = float(np.nanmean(kept))
    return out_row


def rows_of(
    methods: Sequence[Method], sizes: Sequence[Size], jobs: Sequence[Job], out: Path
) -> list[dict[str, Any]]:
    """Every row whose job finished: methods in order (sparse-reward ones first), each at
    every size."""
    by_name = {job.name: job for job in jobs}
    rows = []
    for method in methods:
        for size in sizes:
            source = by_name.get(job_name(method.derived_from or method.name, size))
            if source is not None:
                rows.append(row(method, size, source, out))
    return rows


def write_table(rows: Sequence[dict[str, Any]], out: Path) -> tuple[Path, Path]:
    """``motion.csv`` (:data:`COLUMNS`) and ``motion.md`` in ``out``."""
    shown = ("method", "learner", "update", "head", "network", "preset", "reward", "bricks",
             "env_steps", "success_mean", "success_std", "seeds_solved", "return_mean",
             "steps_to_first_success", "kept_fraction")  # fmt: skip
    return write_rows(rows, out, "motion", COLUMNS, shown)


def figure(rows: Sequence[dict[str, Any]], sizes: Sequence[Size], out: Path) -> Path:
    """Assembly success against environment steps, one panel per size, one line per
    method (the mean over seeds of the per-update greedy evaluation, one episode each;
    the inverted plan, which trains nothing itself, a dotted level at its final success):
    ``motion.png``."""
    from reverse_rl.studies.figures import _figure, _legend_below, _steps_axis

    fig, axes = _figure(len(sizes))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    colors = {m: f"C{i}" for i, m in enumerate(methods)}
    for ax, size in zip(axes[0], sizes, strict=True):
        for r in (r for r in rows if r["bricks"] == size.bricks):
            name = r["method"]
            if r["derived"]:
                ax.axhline(r["success_mean"], color=colors[name], ls=":", label=name)
                continue
            m = read_metrics(out, job_name(name, size))
            x = m["charts/global_step"][0]
            y = np.nanmean(m["assembly/eval/success_rate"], axis=0)
            ax.plot(x, y, color=colors[name], ls="--" if "shaped" in r["reward"] else "-",
                    label=name)  # fmt: skip
        ax.set_title(f"{size.label} ({size.bricks} bricks)", fontsize=10)
        _steps_axis(ax, "env steps (every learner's acting)")
        if ax is axes[0][0]:  # one label for the row: the panels share their y axis
            ax.set_ylabel("assembly success (greedy, seeds' mean)")
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    _legend_below(fig, axes, "gripper world; lines: per-update evaluations (dashed: a "
                  "learner saw shaping); dotted: the inverted plan's final success")  # fmt: skip
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    path = out / "motion.png"
    atomic_write_bytes(path, buf.getvalue())
    return path
