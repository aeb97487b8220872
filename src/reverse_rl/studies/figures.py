"""Figure 3 of the paper, and the assembly learning curves it lacks, from saved logs.

Every figure is drawn from the experiments' ``metrics.csv`` files and the
reference's shipped curves; nothing is recomputed here.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from reverse_rl.experiments.logging import csv_text
from reverse_rl.io import atomic_write_bytes, atomic_write_text
from reverse_rl.studies.job import Job
from reverse_rl.studies.reference import reference_curves
from reverse_rl.studies.stats import iqm_band, stratified_bootstrap_ci
from reverse_rl.studies.store import read_metrics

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


def variant(job: Job) -> str:
    """The kind of a Table 1 job, as its study labels it: ``ppo``, ``corrected`` (the
    preset's corrected RRL), ``algorithm1`` (corrected with the paper's update and head),
    ``reference``, or its name for any other assembly learner."""
    return job.label("variant", job.name)


BAND_NOTE = "lines: IQM over seeds; bands: 95% bootstrap interval of the IQM, clipped to {}"
"""What the bands are, written on every figure that has them."""


def _band(
    ax: Any, x: np.ndarray, y: np.ndarray, color: str, label: str, dashed: bool,
    clip: tuple[float, float], lw: float = 1.6,
) -> None:  # fmt: skip
    """The IQM of ``y`` ([seeds, points]) over seeds, with its 95% bootstrap interval,
    clipped to the score's range ``clip`` (a resampled IQM cannot leave it; the clip
    says so in code). Points before any episode ended (NaN for every seed) are skipped."""
    point, low, high = iqm_band(y)
    low, high = np.clip(low, *clip), np.clip(high, *clip)
    ax.plot(x, point, color=color, lw=lw, ls="--" if dashed else "-", label=label)
    ax.fill_between(x, low, high, color=color, alpha=0.15 if dashed else 0.25, lw=0)


def _steps_axis(ax: Any, what: str = "environment steps") -> None:
    """Environment steps on the x axis, written as 20k, 40k, ... (1.2M past a million)."""
    from matplotlib.ticker import FuncFormatter

    def text(x: float, _: Any) -> str:
        if abs(x) >= 1e6:
            return f"{x / 1e6:g}M"
        return f"{x / 1e3:g}k" if x else "0"

    ax.xaxis.set_major_formatter(FuncFormatter(text))
    ax.set_xlabel(what)


def _legend_below(fig: Any, axes: Any, note: str) -> None:
    """One legend for the figure, below the panels (never over the data), and the note
    that says what lines and bands are."""
    seen: dict[str, Any] = {}
    for ax in np.ravel(axes):
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(label, handle)
    fig.legend(list(seen.values()), list(seen), loc="outside lower center",
               ncols=min(4, max(1, len(seen))), fontsize=8, frameon=False)  # fmt: skip
    fig.suptitle(note, fontsize=8, color="#444444")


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


def figure3(jobs: Sequence[Job], out: Path) -> list[Path]:
    """The paper's Figure 3: training progress of direct PPO on assembly (rollout return,
    normalized) and of RRL's disassembly (rollout episode length, where disassembly
    learning shows: the normalized return reaches 1 early in every variant, while the
    episodes shorten towards the fewest removals), 5 and 10 bricks, IQM and 95%
    bootstrap interval over seeds, with the reference's curves overlaid."""
    fig, axes = _figure(2, 2)
    refs = {m: reference_curves("train", m) for m in ("return_normalized", "episode_length")}
    # The disassembly learner is the same in every corrected variant: show the preset's.
    by: dict[tuple[str, str, str], Job] = {
        (j.config.algo, j.config.rrl.reversal if j.config.rrl else "", j.label("bricks")): j
        for j in jobs
        if variant(j) in VARIANT and variant(j) != "algorithm1"
    }
    panels = [
        (0, 0, "assembly", "5", [("ppo", "")]),
        (0, 1, "assembly", "10", [("ppo", "")]),
        (1, 0, "disassembly", "5", [("rrl", "corrected"), ("rrl", "reference")]),
        (1, 1, "disassembly", "10", [("rrl", "corrected"), ("rrl", "reference")]),
    ]
    for row, col, task, bricks, variants in panels:
        ax = axes[row][col]
        length = task == "disassembly"
        rules = "reference"
        for i, (method, reversal) in enumerate(variants):
            job = by.get((method, reversal, bricks))
            if job is None:
                continue
            rules = str(job.config.world.rules)
            m = read_metrics(out, job.name)
            prefix = f"{job.config.trained_on}/"
            y = m[f"{prefix}rollout/{'ep_length_mean' if length else 'ep_return_mean'}"]
            x = m["charts/global_step"][0]
            clip = (0.0, np.inf) if length else (0.0, 1.0)
            label = "ours: PPO" if method == "ppo" else f"ours: RRL ({reversal})"
            # Variants can coincide (a mask that leaves one way to act): the later one is
            # drawn thinner, on top, so both stay visible.
            _band(ax, x, y, VARIANT[reversal or "ppo"], label, dashed=False, clip=clip,
                  lw=2.8 - 1.2 * i)  # fmt: skip
        measure = "episode_length" if length else "return_normalized"
        ref = refs[measure].get(("ppo" if task == "assembly" else "rrl", task, bricks))
        if ref is not None:
            clip = (0.0, np.inf) if length else (0.0, 1.0)
            _band(ax, ref[0], ref[1], REFERENCE, "paper (reference logs)", dashed=True, clip=clip)
        method_name = "PPO" if task == "assembly" else "RRL"
        ax.set_title(f"{task.capitalize()}, {bricks} bricks ({method_name})", fontsize=10)
        _steps_axis(ax)
        if length:
            # The reference rules end a disassembly one step after the last removal.
            fewest = int(bricks) - (0 if rules == "reference" else 1)
            ax.axhline(fewest, color="black", lw=0.8, ls=":", label="fewest possible steps")
            ax.set_ylabel("rollout episode length (steps)")
            ax.set_ylim(bottom=0)
        else:
            ax.set_ylabel("rollout return (normalized)")
            ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    _legend_below(fig, axes, BAND_NOTE.format("the score's range ([0, 1]; lengths >= 0)"))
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


def assembly_curves(jobs: Sequence[Job], out: Path) -> tuple[list[Path], str]:
    """The figure the paper lacks: the assembly policy's deterministic evaluation during
    training, RRL against direct PPO (IQM and 95% bootstrap interval over seeds), with
    each seed's first full assembly marked.

    Also writes ``first_assembly.csv``; returns the figure paths and that CSV's text."""
    fig, axes = _figure(2)
    fig.set_size_inches(10.5, 3.8)
    rows = []
    for col, bricks in enumerate(("5", "10")):
        ax = axes[0][col]
        for job in (j for j in jobs if j.label("bricks") == bricks):
            m = read_metrics(out, job.name)
            prefix = "assembly/"
            y = m[f"{prefix}eval/return_normalized"]
            steps = m["charts/global_step"][0]
            batch = int(steps[0])
            x = steps - batch  # the policy of update u collected steps u*B .. (u+1)*B
            kind = variant(job)
            if kind not in VARIANT:
                continue
            _band(ax, x, y, VARIANT[kind], LABEL[kind], dashed=False, clip=(0.0, 1.0))
            firsts = first_success_steps(m[f"{prefix}eval/success_rate"], batch)
            hit = [f for f in firsts if f is not None]
            level = -0.02 - 0.025 * list(VARIANT).index(kind)
            ax.plot(hit, [level] * len(hit), "|", color=VARIANT[kind], ms=8)
            for seed, first in zip(job.seeds, firsts, strict=True):
                rows.append([job.config.algo, job.label("reversal"), job.label("update"),
                             job.label("head"), bricks, seed, first if first else ""])  # fmt: skip
        ax.set_title(f"Assembly policy, {bricks} bricks", fontsize=10)
        _steps_axis(ax)
        ax.set_ylabel("greedy evaluation return (normalized)")
        ax.set_ylim(-0.12, 1.05)
        ax.grid(alpha=0.3)
    columns = ["method", "reversal", "assembly_update", "assembly_head", "bricks", "seed",
               "first_success_step"]  # fmt: skip
    text = csv_text(columns, rows)
    atomic_write_text(out / "first_assembly.csv", text)
    note = BAND_NOTE.format("[0, 1]") + "; ticks below 0: each seed's first full assembly"
    _legend_below(fig, axes, note)
    return _save(fig, out / "assembly_curves"), text


def sweep_figure(
    spec: Any, columns: Sequence[str], rows: Sequence[Sequence[Any]], stem: Path
) -> list[Path]:
    """A sweep's final evaluations: per evaluated direction, every cell's normalized
    return, IQM over seeds with its 95% bootstrap interval (clipped to [0, 1]) and the
    seeds as dots. ``columns`` and ``rows`` are ``sweep.csv``'s; ``spec`` is the sweep's
    :class:`~reverse_rl.studies.sweep.Spec`."""
    at = {c: i for i, c in enumerate(columns)}
    directions = sorted({r[at["evaluated_on"]] for r in rows})
    cells = [c for c in spec.cells if any(r[0] == c.name for r in rows)]
    fig, axes = _figure(len(directions))
    fig.set_size_inches(max(4.2, 1.5 * len(cells) + 1.0) * len(directions), 3.6)
    for col, direction in enumerate(directions):
        ax = axes[0][col]
        for i, cell in enumerate(cells):
            scores = [float(r[at["return_normalized"]]) for r in rows
                      if r[0] == cell.name and r[at["evaluated_on"]] == direction]  # fmt: skip
            if not scores:
                continue
            point, low, high = stratified_bootstrap_ci([np.array(scores)])
            low, high = max(low, 0.0), min(high, 1.0)
            ax.errorbar([i], [point], yerr=[[point - low], [high - point]], fmt="o",
                        color=OURS, capsize=3, label="IQM, 95% bootstrap interval")  # fmt: skip
            ax.plot([i] * len(scores), scores, ".", color=REFERENCE, alpha=0.6, label="seeds")
        ax.set_xticks(range(len(cells)), [c.label.replace(", ", "\n") for c in cells],
                      fontsize=7)  # fmt: skip
        ax.set_xlim(-0.6, len(cells) - 0.4)
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel("final evaluation return (normalized)")
        ax.set_title(f"Evaluated on {direction}", fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    _legend_below(fig, axes, BAND_NOTE.replace("lines", "points").replace("bands", "bars")
                  .format("[0, 1]") + f"; {spec.path.name}")  # fmt: skip
    return _save(fig, stem)
