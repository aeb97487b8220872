"""``rrl reproduce scaling``: how single-structure Reverse RL grows with the structure.

Random structures of 5, 10, 25, 50 and 100 bricks (3 of each, from
:func:`~reverse_rl.structures.random_structure`), each trained by the preset's corrected
Reverse RL (budget and head by size, see :mod:`~reverse_rl.experiments.presets`) for
every seed. Each structure is one job of the study core (:mod:`~reverse_rl.studies.execute`:
(its own folder under ``OUT/runs/``, reused when finished, never overwritten without
``--force``), so an interrupted run resumes with the structures not yet done.

The table (``scaling.csv``, ``scaling.md``, ``scaling.json``) has one row per size,
naming its learner, with the runs built at the end of the budget and the steps and
wall time to the first full assembly; ``scaling_runs.csv`` has every run; the figure
(``scaling.png``/``.pdf``) draws both against ``N``. Given a goal-conditioned run
(``rrl train --algo rrl --structures random:5-16 --preset fast``), its assembly policy is
also evaluated zero-shot on the same structures (``scaling_zero_shot.csv``, a column of
the table and a panel of the figure).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from reverse_rl.experiments import presets
from reverse_rl.experiments.config import Preset
from reverse_rl.experiments.logging import csv_text, six_digits
from reverse_rl.experiments.resolve import study_config
from reverse_rl.io import atomic_write_text
from reverse_rl.structures import dumps, load, random_structure
from reverse_rl.studies.figures import EVAL_EVERY, first_success_steps
from reverse_rl.studies.job import Job, smoke
from reverse_rl.studies.store import folder, read_episodes, read_metrics
from reverse_rl.studies.tables import learner_columns, learner_name

__all__ = [
    "SEEDS",
    "SIZES",
    "SMOKE_SIZES",
    "STRUCTURES",
    "Scaling",
    "scaling_rows",
    "structure_file",
    "zero_shot_rows",
]

SIZES = (5, 10, 25, 50, 100)
"""Structure sizes, in bricks."""
STRUCTURES = 3
"""Random structures of each size."""
SEEDS = 4
"""Seeds per structure."""
SMOKE_SIZES = (5, 30)
"""The sizes of a smoke run (one structure each, tiny budgets): one with each head the
fast preset picks."""

RUN_COLUMNS = ("bricks", "structure", "seed", "steps", "first_success_step",
               "first_success_seconds", "stable_step", "final_success_rate",
               "final_return")  # fmt: skip
"""Columns of ``scaling_runs.csv``: one row per run (structure and seed)."""


def structure_file(out: Path, bricks: int, index: int) -> Path:
    """``OUT/structures/random-N-k.json``: random structure ``k`` of ``N`` bricks, written
    (atomically) if it is not there yet."""
    path = Path(out) / "structures" / f"random-{bricks}-{index}.json"
    structure = dataclasses.replace(random_structure(bricks, seed=index),
                                    name=f"random {bricks} bricks #{index}")  # fmt: skip
    text = dumps(structure)
    if not path.is_file() or path.read_text() != text:
        atomic_write_text(path, text)
    return path


@dataclasses.dataclass(frozen=True)
class Scaling:
    """Corrected Reverse RL on :data:`STRUCTURES` random structures of each size; with
    ``policy`` (a goal-conditioned run folder) also its zero-shot success on the same
    structures (:func:`zero_shot_rows`). ``smoke`` runs :data:`SMOKE_SIZES`, one structure
    each, with tiny budgets: it exercises the pipeline, its numbers mean nothing."""

    preset: Preset = "fast"
    seeds: tuple[int, ...] = (100, 200, 300, 400)
    sizes: tuple[int, ...] = SIZES
    structures: int = STRUCTURES
    smoke: bool = False
    policy: Path | None = None
    name: str = "scaling"

    def jobs(self, out: Path) -> list[Job]:
        """One job per random structure, its file written under ``out``."""
        sizes, structures = (SMOKE_SIZES, 1) if self.smoke else (self.sizes, self.structures)
        jobs = []
        for n in sizes:
            for k in range(1, structures + 1):
                path = str(structure_file(out, n, k))
                config = study_config(path, "rrl", self.preset, self.seeds)
                if self.smoke:
                    config = smoke(config)
                pad = presets.preset(self.preset).pad(n)
                labels = (("bricks", str(n)), ("index", str(k)))
                jobs.append(Job(f"scaling-{n}-{k}", config, max_bricks=pad, labels=labels))
        return jobs

    def report(
        self, jobs: Sequence[Job], out: Path, meta: dict[str, Any], log: Callable[[str], None]
    ) -> None:
        zero_shot = zero_shot_rows(jobs, Path(self.policy)) if self.policy is not None else []
        rows = scaling_rows(jobs, out, zero_shot)
        runs = run_rows(jobs, out)
        sizes = SMOKE_SIZES if self.smoke else self.sizes
        meta = {"preset": self.preset, "sizes": list(sizes), "structures": self.structures,
                "seeds": list(self.seeds), "smoke": self.smoke,
                "zero_shot_policy": None if self.policy is None else str(self.policy),
                **meta}  # fmt: skip
        write_table(rows, runs, out, meta, zero_shot)
        paths = scaling_figure(runs, out, zero_shot)
        log(markdown(rows))
        log("figure: " + ", ".join(str(p) for p in paths))


# --------------------------------------------------------------------------------------------
# The table
# --------------------------------------------------------------------------------------------


def _wall(job: Job, out: Path) -> float:
    summary = json.loads((folder(out, job.name) / "summary.json").read_text())
    return float(summary["wall_seconds_of_group"])


def run_rows(experiments: Sequence[Job], out: Path) -> list[dict[str, Any]]:
    """Every run of ``experiments`` on disk: :data:`RUN_COLUMNS`.

    ``first_success_step`` is the first deterministic assembly evaluation (one every
    1000 steps, as in Table 1's first-assembly counts) that builds the structure;
    ``first_success_seconds`` is the experiment's wall time (its seeds side by side in
    one program on one core, compilation included) spread evenly over its updates, up to
    the update whose policy first built it. ``stable_step`` is the first evaluation from
    which every later one, the final evaluation included, builds it (the run's whole
    budget when only the final policy does; empty when that fails): a policy often
    builds a large structure once, early, then falls one brick short for a while, and
    the budget has to cover the settling, not the first success."""
    rows = []
    for exp in experiments:
        m = read_metrics(out, exp.name)
        steps = m["charts/global_step"][0]
        batch, updates = int(steps[0]), len(steps)
        success = m["assembly/eval/success_rate"] > 0.5
        firsts = first_success_steps(success, batch, EVAL_EVERY)
        final = read_episodes(out, exp.name, "assembly")
        built = final["success"].mean(axis=1) == 1.0
        # From each update on, is every later evaluation (the final one too) a success?
        stays = np.flip(np.cumprod(np.flip(success, axis=1), axis=1), axis=1).astype(bool)
        stays &= built[:, None]
        stables = first_success_steps(stays, batch, EVAL_EVERY)
        per_update = _wall(exp, out) / updates
        for s, seed in enumerate(exp.seeds):
            first = firsts[s]
            stable = stables[s] if stables[s] is not None else (
                batch * updates if built[s] else None)  # fmt: skip
            seconds = None if first is None else per_update * -(-first // batch)
            rows.append({
                "bricks": int(exp.label("bricks")), "structure": int(exp.label("index")),
                "seed": seed,
                "steps": batch * updates, "first_success_step": first,
                "first_success_seconds": seconds, "stable_step": stable,
                "final_success_rate": float(final["success"][s].mean()),
                "final_return": float(final["return_normalized"][s].mean()),
            })  # fmt: skip
    return rows


def _spread(values: Sequence[float], digits: int = 0) -> dict[str, Any]:
    if not values:
        return {"median": None, "min": None, "max": None}
    stats = {"median": np.median(values), "min": min(values), "max": max(values)}
    return {k: round(float(v), digits) for k, v in stats.items()}


def _mean(values: Sequence[float]) -> float | None:
    return float(np.mean(values)) if values else None


def scaling_rows(
    experiments: Sequence[Job], out: Path,
    zero_shot: Sequence[dict[str, Any]] = (),
) -> list[dict[str, Any]]:  # fmt: skip
    """One row per size: the learner (update, head, mask, preset), the budget, runs
    built at the end and ever, the steps and seconds to the first full assembly, and,
    given :func:`zero_shot_rows`, the goal-conditioned policy's mean success on the same
    structures (None without)."""
    runs = run_rows(experiments, out)
    rows = []
    for n in sorted({int(e.label("bricks")) for e in experiments}):
        exps = [e for e in experiments if int(e.label("bricks")) == n]
        mine = [r for r in runs if r["bricks"] == n]
        firsts = [r["first_success_step"] for r in mine if r["first_success_step"] is not None]
        seconds = [r["first_success_seconds"] for r in mine if r["first_success_step"] is not None]
        row = {
            "method": "rrl", "reversal": "corrected",
            **learner_columns(exps[0]), "preset": exps[0].config.preset,
            "bricks": n, "structures": len(exps), "seeds": len(exps[0].seeds),
            "runs": len(mine), "steps": mine[0]["steps"],
            "solved_at_end": sum(r["final_success_rate"] == 1.0 for r in mine),
            "solved_ever": len(firsts),
            "final_return_mean": float(np.mean([r["final_return"] for r in mine])),
            "first_success_steps": _spread(firsts),
            "first_success_seconds": _spread(seconds, 1),
            "stable_steps": _spread([r["stable_step"] for r in mine
                                     if r["stable_step"] is not None]),
            "zero_shot_success": _mean([z["success_rate"] for z in zero_shot
                                        if z["bricks"] == n]),
        }  # fmt: skip
        rows.append(row)
    return rows


ZERO_SHOT_RUN_COLUMNS = ("bricks", "structure", "policy_seed", "episodes", "success_rate",
                         "return_normalized")  # fmt: skip
"""Columns of ``scaling_zero_shot.csv``: the goal-conditioned policy on each structure."""


def zero_shot_rows(
    experiments: Sequence[Job], policy: Path, episodes: int = 1
) -> list[dict[str, Any]]:
    """The assembly policy of the goal-conditioned run ``policy`` (``rrl train
    --structures ...``), every seed of it, greedily on each experiment's structure, under
    the rules and mask it was trained with: :data:`ZERO_SHOT_RUN_COLUMNS`."""
    from reverse_rl.experiments.evaluate import zero_shot

    files = [e.config.world.structure for e in experiments]
    rows = zero_shot(policy, files, episodes=episodes)
    by_name = {load(f).name: e for f, e in zip(files, experiments, strict=True)}
    return [
        {"bricks": int(by_name[r["structure"]].label("bricks")),
         "structure": int(by_name[r["structure"]].label("index")),
         "policy_seed": int(r["seed"]), "episodes": int(r["episodes"]),
         "success_rate": float(r["success_rate"]),
         "return_normalized": float(r["return_normalized"])}
        for r in rows
    ]  # fmt: skip


TABLE_COLUMNS = ("method", "reversal", "assembly_update", "assembly_head", "head", "mask",
                 "timeouts", "preset", "bricks", "structures", "seeds", "steps",
                 "solved_at_end", "solved_ever", "final_return_mean",
                 "first_success_steps_median", "first_success_steps_min",
                 "first_success_steps_max", "first_success_seconds_median",
                 "first_success_seconds_min", "first_success_seconds_max",
                 "stable_steps_median", "stable_steps_min", "stable_steps_max",
                 "zero_shot_success")  # fmt: skip
"""Columns of ``scaling.csv``."""


def _flat(row: dict[str, Any]) -> dict[str, Any]:
    flat = {k: v for k, v in row.items() if not isinstance(v, dict)}
    for key in ("first_success_steps", "first_success_seconds", "stable_steps"):
        for stat, value in row[key].items():
            flat[f"{key}_{stat}"] = value
    return flat


def _two(value: float | None) -> str:
    return "–" if value is None else f"{value:.2f}"


def markdown(rows: Sequence[dict[str, Any]]) -> str:
    """The table in Markdown: one row per size, its learner named."""

    def span(d: dict[str, Any], unit: str = "") -> str:
        if d["median"] is None:
            return "–"
        return f"{d['median']:,g}{unit} ({d['min']:,g}–{d['max']:,g})"

    lines = ["| learner (update + head) | mask, preset | bricks | runs | steps "
             "| built at the end | built ever | final return "
             "| steps to first full assembly: median (range) | seconds to it: median (range) "
             "| steps until it stays built: median (range) "
             "| zero-shot success (goal-conditioned policy) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        lines.append(
            f"| {learner_name(r)} | {r['mask']}, {r['preset']} | {r['bricks']} "
            f"| {r['structures']} × {r['seeds']} | {r['steps']:,} "
            f"| {r['solved_at_end']}/{r['runs']} | {r['solved_ever']}/{r['runs']} "
            f"| {r['final_return_mean']:.2f} | {span(r['first_success_steps'])} "
            f"| {span(r['first_success_seconds'], ' s')} | {span(r['stable_steps'])} "
            f"| {_two(r['zero_shot_success'])} |"
        )
    return "\n".join(lines) + "\n"


def write_table(
    rows: Sequence[dict[str, Any]], runs: Sequence[dict[str, Any]], out: Path,
    meta: dict[str, Any], zero_shot: Sequence[dict[str, Any]] = (),
) -> None:  # fmt: skip
    """``scaling.csv``, ``scaling.md``, ``scaling.json``, ``scaling_runs.csv`` and, given
    zero-shot rows, ``scaling_zero_shot.csv``."""

    def cell(value: Any) -> Any:
        return "" if value is None else six_digits(value)

    table = [[cell(_flat(r).get(c)) for c in TABLE_COLUMNS] for r in rows]
    atomic_write_text(out / "scaling.csv", csv_text(TABLE_COLUMNS, table))
    per_run = [[cell(r[c]) for c in RUN_COLUMNS] for r in runs]
    atomic_write_text(out / "scaling_runs.csv", csv_text(RUN_COLUMNS, per_run))
    if zero_shot:
        zs = [[cell(r[c]) for c in ZERO_SHOT_RUN_COLUMNS] for r in zero_shot]
        atomic_write_text(out / "scaling_zero_shot.csv", csv_text(ZERO_SHOT_RUN_COLUMNS, zs))
    atomic_write_text(out / "scaling.md", markdown(rows))
    atomic_write_text(out / "scaling.json", json.dumps({**meta, "rows": list(rows)}, indent=1))


# --------------------------------------------------------------------------------------------
# The figure
# --------------------------------------------------------------------------------------------


def scaling_figure(
    runs: Sequence[dict[str, Any]], out: Path, zero_shot: Sequence[dict[str, Any]] = ()
) -> list[Path]:
    """Steps and wall seconds to the first full assembly against ``N``: every run a dot,
    the median per size a line (with, for steps, the median steps until the structure
    stays built), the budget dashed; given zero-shot rows, a third panel of the
    goal-conditioned policy's success on the same structures."""
    from matplotlib.ticker import NullLocator

    from reverse_rl.studies.figures import _figure, _save

    fig, axes = _figure(3 if zero_shot else 2)
    sizes = sorted({r["bricks"] for r in runs})
    panels = (("first_success_step", "environment steps to the first full assembly"),
              ("first_success_seconds", "wall seconds to it (one core, shared)"))  # fmt: skip
    rng = np.random.default_rng(0)
    for ax, (key, label) in zip(axes[0][:2], panels, strict=True):
        medians = []
        for n in sizes:
            values = [r[key] for r in runs if r["bricks"] == n and r[key] is not None]
            jitter = n * np.exp(rng.uniform(-0.06, 0.06, len(values)))
            ax.plot(jitter, values, "o", color="#1f77b4", alpha=0.45, ms=4)
            medians.append(np.median(values) if values else np.nan)
        ax.plot(sizes, medians, "-", color="#1f77b4", label="median over runs")
        if key == "first_success_step":
            stable = [np.median([r["stable_step"] for r in runs if r["bricks"] == n
                                 and r["stable_step"] is not None] or [np.nan])
                      for n in sizes]  # fmt: skip
            ax.plot(sizes, stable, "s-", color="#ff7f0e", ms=4,
                    label="median: steps until it stays built")  # fmt: skip
            budget = [next(r["steps"] for r in runs if r["bricks"] == n) for n in sizes]
            ax.plot(sizes, budget, "--", color="#7f7f7f", label="budget (preset)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(sizes, [str(n) for n in sizes])
        ax.xaxis.set_minor_locator(NullLocator())
        ax.set_xlabel("bricks N")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="upper left")
    if zero_shot:
        ax = axes[0][2]
        zs_sizes = sorted({z["bricks"] for z in zero_shot})
        rates = [np.mean([z["success_rate"] for z in zero_shot if z["bricks"] == n])
                 for n in zs_sizes]  # fmt: skip
        ax.plot(zs_sizes, rates, "o-", color="#d62728", label="goal-conditioned, zero-shot")
        ax.set_xscale("log")
        ax.set_xticks(zs_sizes, [str(n) for n in zs_sizes])
        ax.xaxis.set_minor_locator(NullLocator())
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel("bricks N")
        ax.set_ylabel("success on the same structures")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    return _save(fig, out / "scaling")
