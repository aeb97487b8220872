"""``rrl reproduce irreversible``: assembly when the reversal is not exact.

Ten bricks under ``physical`` rules, 8 seeds, with slips (``slip`` in
:data:`SLIPS`, no drag) and with drag (``drag`` in :data:`DRAGS`, no slip); every
method of :data:`METHODS`; 20 evaluation episodes per seed, because the world is
random now. Each cell (a method at one ``(slip, drag)``) is a job of the study core
(:mod:`reverse_rl.studies.execute`), so a rerun reuses every finished cell; the
table ``irreversible.csv`` (and ``.md``) and the figure ``irreversible.png`` are made
from the folders.

Each cell trains the learner that ``rrl train`` gives its world (with slips: the entity
network and the repairs). A method's cells of one learner differ only in two numbers of
the environment parameters, so they (every cell and seed) train as one batch in one
compiled program; the inverted plan is derived in the program of Reverse RL, from its
trained disassembly policies (:mod:`reverse_rl.studies.derived`).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from reverse_rl.experiments.config import Algo, Preset
from reverse_rl.experiments.resolve import study_config
from reverse_rl.io import atomic_write_text
from reverse_rl.studies.job import Job, smoke
from reverse_rl.studies.store import folder, read_csv, read_metrics
from reverse_rl.studies.tables import write_rows
from reverse_rl.world import Rules

SLIPS = (0.0, 0.05, 0.1, 0.2, 0.3)
"""Chances of a slip, with no drag."""
DRAGS = (0.25, 0.5)
"""Chances of a drag, with no slip."""
CELLS = tuple((s, 0.0) for s in SLIPS) + tuple((0.0, d) for d in DRAGS)
"""Every ``(slip, drag)`` of the sweep."""
BRICKS = "10"
RULES: Rules = "physical"
EVAL_EPISODES = 20
"""Evaluation episodes per seed."""
MAX_STEPS = 100
"""Decisions per episode (the world's default for 10 bricks is 1000). A policy that
repairs every slip at once needs about ``9 / (1 - slip)`` placements and as many repairs
as slips (about 16 decisions at slip 0.3, 12 to 15 measured at 0.2); a policy that fails
loops until the limit, and its per-update evaluation, one greedy episode, costs the
limit in sequential steps: at 1000 it took longer than the update's rollout."""
FINETUNE = 50_000
"""Fine-tuning steps of ``rrl-finetune``."""

METHODS = ("ppo", "bc", "rrl", "rrl-finetune", "rrl-blind", "plan")
"""``ppo``: direct PPO on the noisy assembly world; ``bc``: Reverse RL whose assembly
learner clones the reversed disassemblies; ``rrl``: Reverse RL (checked reversal, the
preset's AWR update); ``rrl-finetune``: the same, then :data:`FINETUNE` steps of forward
fine-tuning; ``rrl-blind``: Reverse RL told nothing about the effects (``--no-repairs``):
with slips, the reversed updates and then fine-tuning that learns the repair of each own
placement that landed elsewhere (``rrl.own_repairs``); ``plan``: one successful
disassembly of ``rrl``'s policy, reversed and replayed open-loop.

``bc``, ``rrl`` and ``rrl-finetune`` know the effect model where the world slips (their
repairs are made from it); ``ppo``, ``rrl-blind`` and ``plan`` do not. Without slips
(the exact world and drag, which is an effect of disassembly only) the assembly world has
no effects and the checked reversal reads only the rules without them: ``rrl`` knows
nothing of the effects there, and ``rrl-blind``'s row at those cells is ``rrl``'s."""

KNOWS_EFFECTS = {"ppo": False, "bc": True, "rrl": True, "rrl-finetune": True,
                 "rrl-blind": False, "plan": False}  # fmt: skip
"""Whether a method's learner is told the effect model, in a world with slips."""


def knows_effect_model(method: str, slip: float) -> str:
    """A row's ``knows_effect_model``: ``yes`` where the world slips and the method's
    learner is told how (:data:`KNOWS_EFFECTS`), else ``no``."""
    return "yes" if KNOWS_EFFECTS[method] and slip > 0 else "no"


def trains(method: str, slip: float) -> bool:
    """Whether a method has a training job of its own at a cell (``plan`` is derived from
    ``rrl``; ``rrl-blind`` without slips is ``rrl``)."""
    return method != "plan" and not (method == "rrl-blind" and slip == 0)


def trained_by(method: str, slip: float) -> str:
    """The method whose job trained a method's cell."""
    return method if trains(method, slip) else "rrl"


COLUMNS = (
    "method", "slip", "drag", "bricks", "seeds", "env_steps", "success_mean", "success_std",
    "return_mean", "steps_to_first_success", "steps_to_best", "seeds_solved",
    "knows_effect_model", "update", "head", "network", "mask", "preset",
)  # fmt: skip
"""Columns of ``irreversible.csv``: the method and its cell; per seed env steps; the mean
and spread over seeds of the per-seed success rate (over :data:`EVAL_EPISODES`
episodes); the mean normalized return; the env steps at which a seed's per-update
evaluation first succeeded (mean over the seeds that ever did) and at which the mean of
the seeds' evaluations first reached its best; the seeds that succeeded in every
episode; whether the learner was told the effect model (``yes`` only where the world
slips: :data:`KNOWS_EFFECTS`); and the learner (update, head, network, mask, preset)."""


def cell_name(method: str, slip: float, drag: float) -> str:
    """A cell's folder, e.g. ``rrl-finetune-slip0.2-drag0``."""
    return f"{method}-slip{slip:g}-drag{drag:g}"


@dataclasses.dataclass(frozen=True)
class Irreversible:
    """Every method of :data:`METHODS` at every ``(slip, drag)`` of :data:`CELLS`."""

    preset: Preset = "fast"
    seeds: tuple[int, ...] = tuple(range(100, 900, 100))
    smoke: bool = False
    """Tiny budgets that only exercise the pipeline."""
    name: str = "irreversible"

    def job(self, method: str, slip: float, drag: float) -> Job:
        """One cell's training: the learner ``rrl train`` gives its world (with slips the
        entity network and, for Reverse RL, the repairs; without, the exact world's: the
        entity learner at drag 0.5 built the structure in 6 of 8 seeds where the exact
        world's built it in 8 of 8). ``rrl``'s program also replays its inverted plan."""
        values: dict[str, Any] = {
            "rules": RULES,
            "slip": slip,
            "drag": drag,
            "max_steps": MAX_STEPS,
            "ppo.eval_episodes": EVAL_EPISODES,
        }
        if method == "bc":
            values["rrl.assembly_update"] = "bc"
        if method == "rrl-blind":
            values["rrl.repairs"] = False  # with slips: the effect-blind learner
        if method == "rrl-finetune":
            values["rrl.finetune"] = FINETUNE
        algo: Algo = "ppo" if method == "ppo" else "rrl"
        config = study_config(BRICKS, algo, self.preset, self.seeds, **values)
        if self.smoke:
            config = smoke(config)
        derived = ("plan",) if method == "rrl" else ()
        labels = (("method", method), ("slip", f"{slip:g}"), ("drag", f"{drag:g}"))
        return Job(cell_name(method, slip, drag), config, derived=derived, labels=labels)

    def jobs(self, out: Path) -> list[Job]:
        return [self.job(m, s, d) for m in METHODS for s, d in CELLS if trains(m, s)]

    def report(
        self, jobs: Sequence[Job], out: Path, meta: dict[str, Any], log: Callable[[str], None]
    ) -> None:
        by_name = {job.name: job for job in jobs}
        rows = []
        for method in METHODS:
            for slip, drag in CELLS:
                source = by_name.get(cell_name(trained_by(method, slip), slip, drag))
                if source is not None:
                    rows.append(cell_row(method, slip, drag, source, out))
        csv_path, md_path = write_table(rows, out)
        fig_path = figure(rows, out)
        meta = {"preset": self.preset, "seeds": list(self.seeds), "smoke": self.smoke, **meta}
        atomic_write_text(out / "irreversible.json", json.dumps(meta, indent=1) + "\n")
        log(md_path.read_text())
        log(f"{csv_path}, {md_path}, {fig_path}")


def learner(method: str, job: Job) -> dict[str, str]:
    """The learner-naming columns of a method's row (``job``: the one that trained it)."""
    cfg = job.config
    assert cfg.ppo is not None
    repairs = cfg.rrl is not None and cfg.rrl.repairs
    data = "reversed data + repairs" if repairs else "reversed data"
    own = cfg.rrl is not None and cfg.rrl.own_repairs
    blind = ("awr (reversed data), then ppo (own rollouts) + awr (reversed data + own "
             "repairs)") if own else f"awr ({data}): as rrl, no effects to repair"  # fmt: skip
    update = {"ppo": "ppo", "bc": f"bc ({data})", "rrl": f"awr ({data})",
              "rrl-finetune": f"awr ({data}), then ppo (own rollouts)",
              "rrl-blind": blind, "plan": "open-loop inverted plan"}[method]  # fmt: skip
    head = "none (disassembly: brick head)" if method == "plan" else cfg.ppo.head
    return {"update": update, "head": head, "network": cfg.ppo.network,
            "mask": str(cfg.world.mask), "preset": cfg.preset}  # fmt: skip


# --------------------------------------------------------------------------------------------
# The table and the figure
# --------------------------------------------------------------------------------------------


def cell_row(method: str, slip: float, drag: float, job: Job, out: Path) -> dict[str, Any]:
    """The table row of a method at one cell, read from its folder (``job``: the job that
    trained it; ``plan``'s is ``rrl``'s)."""
    name = cell_name(method, slip, drag) if method == "plan" else job.name
    evaluation = [r for r in read_csv(folder(out, name) / "evaluation.csv")
                  if r["evaluated_on"] == "assembly"]  # fmt: skip
    success = np.array([float(r["success_rate"]) for r in evaluation])
    ret = np.array([float(r["return_normalized"]) for r in evaluation])
    row: dict[str, Any] = {
        "method": method, "slip": slip, "drag": drag, "bricks": int(BRICKS),
        "seeds": len(job.seeds), "success_mean": success.mean(), "success_std": success.std(),
        "return_mean": ret.mean(), "seeds_solved": int((success == 1.0).sum()),
        "knows_effect_model": knows_effect_model(method, slip),
        **learner(method, job),
    }  # fmt: skip
    metrics = read_metrics(out, job.name)
    values = metrics["assembly/eval/success_rate"]
    steps = metrics["charts/global_step"][0]
    row["env_steps"] = int(steps[-1])
    if method == "plan":
        row["steps_to_first_success"] = row["steps_to_best"] = float("nan")
        return row
    values = np.nan_to_num(values, nan=0.0)  # an update that did not evaluate assembly
    hit = values > 0
    first = [steps[np.argmax(h)] for h in hit if h.any()]
    row["steps_to_first_success"] = float(np.mean(first)) if first else float("nan")
    mean = values.mean(axis=0)
    row["steps_to_best"] = float(steps[int(np.argmax(mean >= mean.max()))])
    return row


def write_table(rows: Sequence[dict[str, Any]], out: Path) -> tuple[Path, Path]:
    """``irreversible.csv`` and ``irreversible.md`` in ``out``."""
    shown = ("method", "knows_effect_model", "update", "slip", "drag", "env_steps",
             "success_mean", "success_std", "seeds_solved", "return_mean",
             "steps_to_first_success", "steps_to_best")  # fmt: skip
    return write_rows(rows, out, "irreversible", COLUMNS, shown)


def figure(rows: Sequence[dict[str, Any]], out: Path) -> Path:
    """Success against slip (no drag), one line per method: ``irreversible.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    # Methods that all succeed lie on one line: distinct markers, dashes and a small
    # sideways offset keep each visible.
    styles = dict(zip(METHODS, ("o-", "s--", "^-.", "D:", "P-", "v-"), strict=True))
    for k, method in enumerate(METHODS):
        mine = sorted((r for r in rows if r["method"] == method and r["drag"] == 0),
                      key=lambda r: r["slip"])  # fmt: skip
        if not mine:
            continue
        slip = np.array([r["slip"] for r in mine]) + 0.003 * (k - len(METHODS) // 2)
        mean = np.array([r["success_mean"] for r in mine])
        std = np.array([r["success_std"] for r in mine])
        ax.errorbar(slip, mean, yerr=std, fmt=styles[method], capsize=3, label=method)
    ax.set_xlabel("slip (chance that a correct placement lands one position off)")
    ax.set_ylabel(f"assembly success ({EVAL_EPISODES} episodes per seed)")
    ax.set_title(f"{BRICKS} bricks, {RULES} rules, mean ± std over seeds\n"
                 "slip 0: the exact world's learner (MLP); slip > 0: entity network, "
                 "repairs (rrl-blind: from its own placements)", fontsize=9)  # fmt: skip
    ax.set_ylim(-0.05, 1.05)
    ax.legend()
    fig.tight_layout()
    path = out / "irreversible.png"
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)
    return path
