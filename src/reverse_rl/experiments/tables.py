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
from reverse_rl.experiments.stats import bricks_short, fisher_exact, stratified_bootstrap_ci
from reverse_rl.io import atomic_write_text

TABLE1_COLUMNS = (
    "method", "reversal", "assembly_update", "assembly_head", "head", "mask", "timeouts",
    "preset",
    "trained_on", "evaluated_on", "bricks", "steps", "seeds",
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


def learner_columns(settings: dict[str, Any]) -> dict[str, str]:
    """What made a row: the update and head of the learner evaluated, the acting
    (PPO or disassembly) learner's head, the mask and the preset's timeouts."""
    rrl = settings.get("rrl")
    ppo = settings["ppo"] if rrl is None else rrl["ppo"]
    return {
        "assembly_update": rrl["assembly_update"] if rrl else "",
        "assembly_head": rrl["assembly_head"] if rrl else "",
        "head": rrl["disassembly_head"] if rrl else ppo["head"],
        "mask": settings["mask"],
        "timeouts": ppo.get("timeouts", "bootstrap"),
    }


def learner_name(row: dict[str, Any]) -> str:
    """A row's learner in words, e.g. ``PPO, factorized head`` or ``RRL corrected: awr
    + joint head (disassembly: PPO + factorized head)``."""
    if row["method"] == "ppo":
        return f"PPO, {row['head']} head"
    return (f"RRL {row['reversal']}: {row['assembly_update']} + {row['assembly_head']} head "
            f"(disassembly: PPO + {row['head']} head)")  # fmt: skip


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
            solved = int((success.mean(axis=1) == 1.0).sum())
            rows.append({
                "method": exp.method,
                "reversal": exp.reversal,
                **learner_columns(settings),
                "preset": exp.preset,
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
                **{f"paper_{k}": v for k, v in ref.items()},
                "return_iqm": point,
                "return_iqm_ci95": [low, high],
                "seeds_solved": solved,
                "bricks_short": bricks_short(ret, int(exp.bricks)),
                # Could ours and the paper's seeds share one success rate? (Fisher, 2-sided)
                "solved_p_value": fisher_exact(solved, len(exp.seeds), ref["seeds_solved"],
                                               ref["seeds"]) if ref else None,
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
        method = learner_name(r)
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
    out = ["| learner (update + head) | mask, time limits | evaluated on | bricks | steps "
           "| return | paper return | length | paper length | seeds solved (paper) "
           "| failed seeds: bricks short (paper) | IQM return [95% CI] (paper) |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        method = learner_name(r)
        paper_ret = (f"{r['paper_return_mean']:.2f} ± {r['paper_return_std']:.2f}"
                     if "paper_return_mean" in r else "")  # fmt: skip
        paper_len = (f"{r['paper_length_mean']:.1f} ± {r['paper_length_std']:.1f}"
                     if "paper_length_mean" in r else "")  # fmt: skip
        low, high = r["return_iqm_ci95"]
        paper_solved = f" ({r['paper_seeds_solved']}/{r['paper_seeds']})" if paper_ret else ""
        shorts = " ".join(map(str, r["bricks_short"])) or "–"
        if paper_ret:
            shorts += f" ({' '.join(map(str, r['paper_bricks_short'])) or '–'})"
        paper_iqm = ""
        if paper_ret:
            p_low, p_high = r["paper_return_iqm_ci95"]
            paper_iqm = f" ({r['paper_return_iqm']:.2f} [{p_low:.2f}, {p_high:.2f}])"
        out.append(
            f"| {method} | {r['mask']}, {r['timeouts']} | {r['evaluated_on']} | {r['bricks']} "
            f"| {r['steps']:,} | {r['return_mean']:.2f} ± {r['return_std']:.2f} | {paper_ret} "
            f"| {r['length_mean']:.1f} ± {r['length_std']:.1f} | {paper_len} "
            f"| {r['seeds_solved']}/{r['seeds']}{paper_solved} | {shorts} "
            f"| {r['return_iqm']:.2f} [{low:.2f}, {high:.2f}]{paper_iqm} |"
        )
    return "\n".join(out) + "\n"


def write_table1(rows: Sequence[dict[str, Any]], out: Path, meta: dict[str, Any]) -> None:
    """``table1.csv`` (exactly :data:`TABLE1_COLUMNS`), ``table1.md`` and ``table1.json``."""
    csv_rows = [[six_digits(r.get(c, "")) for c in TABLE1_COLUMNS] for r in rows]
    atomic_write_text(out / "table1.csv", csv_text(TABLE1_COLUMNS, csv_rows))
    atomic_write_text(out / "table1.md", markdown_table(rows))
    atomic_write_text(out / "table1.json", json.dumps({**meta, "rows": list(rows)}, indent=1))
