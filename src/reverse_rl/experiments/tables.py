"""Table 1 from the experiments on disk, beside the paper's numbers: rows, text, Markdown."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from reverse_rl.experiments.experiment import Experiment
from reverse_rl.experiments.logging import csv_text, six_digits
from reverse_rl.experiments.reference import paper_table
from reverse_rl.experiments.stats import stratified_bootstrap_ci
from reverse_rl.io import atomic_write_text

TABLE1_COLUMNS = (
    "method", "reversal", "trained_on", "evaluated_on", "bricks", "steps", "seeds",
    "return_mean", "return_std", "length_mean", "length_std", "success_rate",
    "paper_return_mean", "paper_return_std", "paper_length_mean", "paper_length_std",
)  # fmt: skip
"""Columns of ``table1.csv``."""


def read_episodes(exp: Experiment, out: Path) -> dict[str, np.ndarray]:
    """Final evaluation episodes of one experiment by direction: ``[seeds, episodes, 3]``
    (return, length, success)."""
    with (out / "runs" / exp.name / "episodes.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    result = {}
    for direction in exp.evaluated_on:
        sel = [r for r in rows if r["evaluated_on"] == direction]
        arr = np.array([[float(r["return_normalized"]), float(r["episode_length"]),
                         float(r["success"])] for r in sel])  # fmt: skip
        result[direction] = arr.reshape(len(exp.seeds), -1, 3)
    return result


def _num_updates(cfg: dict[str, Any]) -> int:
    batch = cfg["num_envs"] * cfg["num_steps"]
    return max(1, -(-cfg["total_timesteps"] // batch))


def table1_rows(experiments: Sequence[Experiment], out: Path) -> list[dict[str, Any]]:
    """Table 1 rows (see :data:`TABLE1_COLUMNS`) from the experiments on disk, with IQM."""
    paper = paper_table()
    rows = []
    for exp in experiments:
        settings = exp.settings()
        cfg = settings.get("ppo") or settings["rrl"]["ppo"]
        steps = cfg["num_envs"] * cfg["num_steps"] * _num_updates(cfg)
        for direction, arr in read_episodes(exp, out).items():
            ret, length, success = arr[..., 0], arr[..., 1], arr[..., 2]
            ref = paper.get((exp.method, exp.trained_on, direction, exp.bricks), {})
            point, low, high = stratified_bootstrap_ci([ret], seed=0)
            rows.append({
                "method": exp.method,
                "reversal": exp.reversal,
                "assembly_update": settings["rrl"]["assembly_update"] if "rrl" in settings else "",
                "trained_on": exp.trained_on,
                "evaluated_on": direction,
                "bricks": int(exp.bricks),
                "steps": steps,
                "seeds": len(exp.seeds),
                "return_mean": float(ret.mean()),
                "return_std": float(ret.std()),
                "length_mean": float(length.mean()),
                "length_std": float(length.std()),
                "success_rate": float(success.mean()),
                **{f"paper_{k}": float(v) for k, v in ref.items()},
                "return_iqm": point,
                "return_iqm_ci95": [low, high],
                "seeds_solved": int((success.mean(axis=1) == 1.0).sum()),
            })  # fmt: skip
    return rows


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    """Table 1 as aligned text: ours beside the paper's."""

    def pm(mean: Any, std: Any, digits: int) -> str:
        if mean is None or mean == "":
            return "-"
        return f"{mean:.{digits}f} ± {std:.{digits}f}"

    header = ["method", "evaluated on", "bricks", "steps", "return", "paper return",
              "length", "paper length", "solved"]  # fmt: skip
    lines = []
    for r in rows:
        method = r["method"].upper() + (f" ({r['reversal']})" if r["reversal"] else "")
        if r["assembly_update"]:
            method += f" {r['assembly_update']}"
        lines.append([
            method, r["evaluated_on"], str(r["bricks"]), f"{r['steps'] // 1000}k",
            pm(r["return_mean"], r["return_std"], 2),
            pm(r.get("paper_return_mean"), r.get("paper_return_std"), 2),
            pm(r["length_mean"], r["length_std"], 1),
            pm(r.get("paper_length_mean"), r.get("paper_length_std"), 1),
            f"{r['seeds_solved']}/{r['seeds']}",
        ])  # fmt: skip
    widths = [max(len(x) for x in col) for col in zip(header, *lines, strict=True)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    rule = "  ".join("-" * w for w in widths)
    return "\n".join([fmt.format(*header), rule, *(fmt.format(*line) for line in lines)])


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    """Table 1 in Markdown, ours beside the paper's, with IQM and 95% intervals."""
    out = ["| method / assembly update | reversal | evaluated on | bricks | steps | return "
           "| paper return "
           "| length | paper length | success | IQM return [95% CI] |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        method = r["method"] + (f" / {r['assembly_update']}" if r["assembly_update"] else "")
        paper_ret = (f"{r['paper_return_mean']:.2f} ± {r['paper_return_std']:.2f}"
                     if "paper_return_mean" in r else "")  # fmt: skip
        paper_len = (f"{r['paper_length_mean']:.1f} ± {r['paper_length_std']:.1f}"
                     if "paper_length_mean" in r else "")  # fmt: skip
        low, high = r["return_iqm_ci95"]
        out.append(
            f"| {method} | {r['reversal'] or '-'} | {r['evaluated_on']} | {r['bricks']} "
            f"| {r['steps']:,} | {r['return_mean']:.2f} ± {r['return_std']:.2f} | {paper_ret} "
            f"| {r['length_mean']:.1f} ± {r['length_std']:.1f} | {paper_len} "
            f"| {r['success_rate']:.2f} | {r['return_iqm']:.2f} [{low:.2f}, {high:.2f}] |"
        )
    return "\n".join(out) + "\n"


def write_table1(rows: Sequence[dict[str, Any]], out: Path, meta: dict[str, Any]) -> None:
    """``table1.csv`` (exactly :data:`TABLE1_COLUMNS`), ``table1.md`` and ``table1.json``."""
    csv_rows = [[six_digits(r.get(c, "")) for c in TABLE1_COLUMNS] for r in rows]
    atomic_write_text(out / "table1.csv", csv_text(TABLE1_COLUMNS, csv_rows))
    atomic_write_text(out / "table1.md", markdown_table(rows))
    atomic_write_text(out / "table1.json", json.dumps({**meta, "rows": list(rows)}, indent=1))
