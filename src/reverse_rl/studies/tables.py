"""Table 1 from the jobs on disk, beside the paper's numbers: rows, text, Markdown.

Each job is labelled by its study (:mod:`reverse_rl.studies.table1`) with its
``variant`` and the names of its learner; everything else is read from its config."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from reverse_rl.experiments.logging import csv_text, six_digits
from reverse_rl.io import atomic_write_text
from reverse_rl.studies.job import Job
from reverse_rl.studies.reference import paper_table
from reverse_rl.studies.stats import bricks_short, fisher_exact, stratified_bootstrap_ci
from reverse_rl.studies.store import read_episodes

TABLE1_COLUMNS = (
    "method", "reversal", "assembly_update", "assembly_head", "head", "mask", "timeouts",
    "preset",
    "trained_on", "evaluated_on", "bricks", "steps", "seeds",
    "return_mean", "return_std", "length_mean", "length_std", "success_rate",
    "paper_return_mean", "paper_return_std", "paper_length_mean", "paper_length_std",
)  # fmt: skip
"""Columns of ``table1.csv``."""


def learner_columns(job: Job) -> dict[str, str]:
    """What made a row: the update and head of the learner evaluated, the acting
    (PPO or disassembly) learner's head, the mask and the PPO config's timeouts."""
    cfg = job.config
    assert cfg.ppo is not None  # resolved
    rrl = cfg.rrl
    return {
        "assembly_update": rrl.assembly_update if rrl else "",
        "assembly_head": rrl.assembly_head if rrl else "",
        "head": rrl.disassembly_head if rrl else cfg.ppo.head,
        "mask": str(cfg.world.mask),
        "network": cfg.ppo.network,
        "timeouts": cfg.ppo.timeouts,
    }


def learner_name(row: dict[str, Any]) -> str:
    """A row's learner in words, e.g. ``PPO, factorized head`` or ``RRL corrected: awr
    + joint head (disassembly: PPO + factorized head)``."""
    if row["method"] == "ppo":
        return f"PPO, {row['head']} head"
    return (f"RRL {row['reversal']}: {row['assembly_update']} + {row['assembly_head']} head "
            f"(disassembly: PPO + {row['head']} head)")  # fmt: skip


def table1_rows(jobs: Sequence[Job], out: Path) -> list[dict[str, Any]]:
    """Table 1 rows (see :data:`TABLE1_COLUMNS`) from the jobs on disk, with IQM."""
    paper = paper_table()
    rows = []
    for job in jobs:
        cfg = job.config
        assert cfg.ppo is not None  # resolved
        steps = cfg.ppo.batch_size * cfg.ppo.num_updates
        bricks = job.label("bricks")
        for direction in job.evaluated_on:
            episodes = read_episodes(out, job.name, direction)
            ret, length = episodes["return_normalized"], episodes["episode_length"]
            success = episodes["success"]
            ref = paper.get((cfg.algo, cfg.trained_on, direction, bricks), {})
            point, low, high = stratified_bootstrap_ci([ret], seed=0)
            solved = int((success.mean(axis=1) == 1.0).sum())
            rows.append({
                "method": cfg.algo,
                "reversal": cfg.rrl.reversal if cfg.rrl else "",
                **learner_columns(job),
                "preset": cfg.preset,
                "trained_on": cfg.trained_on,
                "evaluated_on": direction,
                "bricks": int(bricks),
                "steps": steps,
                "seeds": len(job.seeds),
                "return_mean": float(ret.mean()),
                "return_std": float(ret.std()),
                "length_mean": float(length.mean()),
                "length_std": float(length.std()),
                "success_rate": float(success.mean()),
                **{f"paper_{k}": v for k, v in ref.items()},
                "return_iqm": point,
                "return_iqm_ci95": [low, high],
                "seeds_solved": solved,
                "bricks_short": bricks_short(ret, int(bricks)),
                # Could ours and the paper's seeds share one success rate? (Fisher, 2-sided)
                "solved_p_value": fisher_exact(solved, len(job.seeds), ref["seeds_solved"],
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


def cell_text(value: Any) -> str:
    """A table cell: a float to 4 significant digits (NaN: empty), anything else as text."""
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.4g}"
    return str(value)


def write_rows(
    rows: Sequence[dict[str, Any]], out: Path, stem: str, columns: Sequence[str],
    shown: Sequence[str],
) -> tuple[Path, Path]:  # fmt: skip
    """``STEM.csv`` (every one of ``columns``) and ``STEM.md`` (the ``shown`` ones) of a
    study's ``rows`` in ``out``."""
    csv_path, md_path = out / f"{stem}.csv", out / f"{stem}.md"
    atomic_write_text(csv_path, csv_text(columns, [[cell_text(r[c]) for c in columns]
                                                   for r in rows]))  # fmt: skip
    lines = ["| " + " | ".join(shown) + " |", "|" + "---|" * len(shown)]
    lines += ["| " + " | ".join(cell_text(r[c]) for c in shown) + " |" for r in rows]
    atomic_write_text(md_path, "\n".join(lines) + "\n")
    return csv_path, md_path
