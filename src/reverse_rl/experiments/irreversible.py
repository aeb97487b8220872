"""``rrl reproduce irreversible``: assembly when the reversal is not exact.

Ten bricks under ``physical`` rules, 8 seeds, with slips (``slip`` in
:data:`SLIPS`, no drag) and with drag (``drag`` in :data:`DRAGS`, no slip); every
method of :data:`METHODS`; 20 evaluation episodes per seed, because the world is
random now. Each cell (a method at one ``(slip, drag)``) writes its own folder under
``OUT/runs/`` as ``rrl reproduce`` does
(:func:`~reverse_rl.experiments.reproduce.write_experiment`), so a rerun reuses every
finished cell; the table ``irreversible.csv`` (and ``.md``) and the figure
``irreversible.png`` are made from the folders.

Each cell trains the learner that ``rrl train`` gives its world (with slips: the entity
network and the repairs). A method's cells of one learner differ only in two numbers of
the environment parameters, so they (every cell and seed) train as one batch in one
compiled program; the inverted plan is computed in the program of Reverse RL, from its
trained disassembly policies.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from reverse_rl.experiments.config import Preset, Rules, TrainConfig, resolve
from reverse_rl.io import atomic_write_text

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

METHODS = ("ppo", "bc", "rrl", "rrl-finetune", "plan")
"""``ppo``: direct PPO on the noisy assembly world; ``bc``: Reverse RL whose assembly
learner clones the reversed disassemblies; ``rrl``: Reverse RL (checked reversal, the
preset's AWR update); ``rrl-finetune``: the same, then :data:`FINETUNE` steps of forward
fine-tuning; ``plan``: one successful disassembly of ``rrl``'s policy, reversed and
replayed open-loop."""
PROGRAMS = {"ppo": ("ppo",), "bc": ("bc",), "rrl": ("rrl", "plan"),
            "rrl-finetune": ("rrl-finetune",)}  # fmt: skip
"""The compiled programs and the methods each one's runs give."""

COLUMNS = (
    "method", "slip", "drag", "bricks", "seeds", "env_steps", "success_mean", "success_std",
    "return_mean", "steps_to_first_success", "steps_to_best", "seeds_solved",
    "update", "head", "network", "mask", "preset",
)  # fmt: skip
"""Columns of ``irreversible.csv``: the method and its cell; per seed env steps; the mean
and spread over seeds of the per-seed success rate (over :data:`EVAL_EPISODES`
episodes); the mean normalized return; the env steps at which a seed's per-update
evaluation first succeeded (mean over the seeds that ever did) and at which the mean of
the seeds' evaluations first reached its best; the seeds that succeeded in every
episode; and the learner (update, head, network, mask, preset)."""


@dataclasses.dataclass(frozen=True)
class Cell:
    """One method at one ``(slip, drag)``, every seed."""

    method: str
    slip: float
    drag: float
    preset: Preset
    seeds: tuple[int, ...]
    smoke: bool = False
    """Tiny budgets that only exercise the pipeline."""

    @property
    def name(self) -> str:
        """Folder name, e.g. ``rrl-finetune-slip0.2-drag0``."""
        return f"{self.method}-slip{self.slip:g}-drag{self.drag:g}"

    @property
    def program(self) -> str:
        """The program that trains it: its method's (:data:`PROGRAMS`), one for the cells
        with slips and one for the others, whose learners differ (see
        :meth:`train_config`)."""
        method = next(p for p, methods in PROGRAMS.items() if self.method in methods)
        return f"{method}-{'slips' if self.slip > 0 else 'exact'}"

    @property
    def evaluated_on(self) -> tuple[str, ...]:
        """The directions of its final evaluation."""
        return ("disassembly", "assembly") if self.method in ("bc", "rrl", "rrl-finetune") else (
            "assembly",)  # fmt: skip

    def train_config(self) -> TrainConfig:
        """The cell's training as an ``rrl train`` config (``plan``: Reverse RL's), resolved."""
        method = "rrl" if self.method == "plan" else self.method
        cfg = TrainConfig(
            structure=BRICKS, algo="ppo" if method == "ppo" else "rrl", direction="assembly",
            preset=self.preset, rules=RULES, seeds=len(self.seeds), seed0=self.seeds[0],
            assembly_update="bc" if method == "bc" else None,
            finetune=(64 if self.smoke else FINETUNE) if method == "rrl-finetune" else 0,
            slip=self.slip, drag=self.drag, max_steps=MAX_STEPS,
        )  # fmt: skip
        # Each cell trains the learner `rrl train` gives its world: with slips the entity
        # network and, for Reverse RL, the repairs; without, the exact world's. (The entity
        # learner at drag 0.5 built the structure in 6 of 8 seeds where the exact world's
        # built it in 8 of 8.) Cells of one learner share a program.
        cfg = resolve(cfg)
        assert cfg.ppo is not None
        ppo = dataclasses.replace(cfg.ppo, eval_episodes=2 if self.smoke else EVAL_EPISODES)
        if self.smoke:
            ppo = dataclasses.replace(ppo, num_envs=2, num_steps=32, minibatch_size=32,
                                      update_epochs=1, total_timesteps=64)  # fmt: skip
        return resolve(dataclasses.replace(cfg, ppo=ppo, total_timesteps=None, head=None))

    def learner(self) -> dict[str, str]:
        """The learner-naming columns."""
        cfg = self.train_config()
        assert cfg.ppo is not None
        data = "reversed data + repairs" if cfg.repairs else "reversed data"
        update = {"ppo": "ppo", "bc": f"bc ({data})", "rrl": f"awr ({data})",
                  "rrl-finetune": f"awr ({data}), then ppo (own rollouts)",
                  "plan": "open-loop inverted plan"}[self.method]  # fmt: skip
        head = "none (disassembly: brick head)" if self.method == "plan" else cfg.ppo.head
        return {"update": update, "head": head, "network": cfg.ppo.network,
                "mask": str(cfg.mask), "preset": self.preset}  # fmt: skip

    def settings(self) -> dict[str, Any]:
        """Everything that changes the results."""
        from reverse_rl.experiments.config import to_dict
        from reverse_rl.experiments.factory import build_trainer

        train = self.train_config()
        cfg = to_dict(train)
        for name in ("out", "progress", "force", "resume", "tensorboard", "checkpoint_every"):
            cfg.pop(name)
        learner = dataclasses.asdict(build_trainer(train).config)  # every learner setting
        return {"method": self.method, "slip": self.slip, "drag": self.drag, "train": cfg,
                "learner": learner}  # fmt: skip

    def fingerprint(self) -> str:
        """Hash of :meth:`settings` and the package version."""
        from reverse_rl import __version__

        text = json.dumps({"settings": self.settings(), "version": __version__}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def cells(preset: Preset, seeds: Sequence[int], smoke: bool = False) -> list[Cell]:
    """Every cell of the sweep: each method at each ``(slip, drag)`` of :data:`CELLS`."""
    return [Cell(m, s, d, preset, tuple(seeds), smoke) for m in METHODS for s, d in CELLS]


# --------------------------------------------------------------------------------------------
# One program (inside a worker process)
# --------------------------------------------------------------------------------------------


def plan_evaluations(trainers: Any, disassembly_params: Any, keys: Any) -> Any:
    """The inverted plan of each run (batched ``[B]``): found or not ``[B]``, and its
    open-loop evaluation, fields ``[B, episodes]``."""
    import jax

    from reverse_rl.agents.plan import disassembly_plan, evaluate_plan

    def one(trainer: Any, params: Any, key: Any) -> Any:
        plan_key, eval_key = jax.random.split(key)
        policy = trainer.learner("disassembly").policy(params)
        plan = disassembly_plan(trainer.disassembly_env, trainer.assembly_env,
                                trainer.env_params, policy, plan_key,
                                length=4 * trainer.disassembly_env.max_bricks)  # fmt: skip
        stats = evaluate_plan(trainer.assembly_env, trainer.env_params, plan, eval_key,
                              trainer.config.eval_episodes)  # fmt: skip
        return plan.found, stats

    return jax.device_get(jax.jit(jax.vmap(one))(trainers, disassembly_params, keys))


def run_program(group: Sequence[Cell], out: str) -> dict[str, float]:
    """Train the cells of one program (same method, or ``rrl`` with ``plan``) as one batch
    and write their folders; returns wall seconds by cell (the program's, shared)."""
    import jax

    from reverse_rl.experiments import driver
    from reverse_rl.experiments.factory import build_trainer
    from reverse_rl.experiments.reproduce import write_experiment

    start = time.perf_counter()
    trained = [c for c in group if c.method != "plan"]
    seeds = trained[0].seeds
    trainers = [build_trainer(c.train_config()) for c in trained]
    batched, runner = driver.start_runs(trainers, seeds)
    runner, metrics, finals = driver.run_to_end(batched, runner,
                                                int(trainers[0].config.num_updates))  # fmt: skip
    n = len(seeds)
    plans = None
    if any(c.method == "plan" for c in group):
        keys = driver.seed_keys([s + 1 for _ in trained for s in seeds])
        plans = plan_evaluations(batched, runner.disassembly.params, keys)
    wall = time.perf_counter() - start
    out_path = Path(out)
    for i, cell in enumerate(trained):
        mine = slice(i * n, (i + 1) * n)
        # A Cell has the fields of an Experiment that write_experiment reads.
        write_experiment(
            cell, out_path, {k: v[mine] for k, v in metrics.items()},  # type: ignore[arg-type]
            {d: jax.tree.map(lambda x, sl=mine: x[sl], s) for d, s in finals.items()},
            {"wall": wall},
        )  # fmt: skip
        twin = dataclasses.replace(cell, method="plan")
        if plans is not None and twin in group:
            found, stats = plans
            found_here = {"plan/found": np.asarray(found)[mine, None].astype(float)}
            write_experiment(
                twin, out_path, found_here,  # type: ignore[arg-type]
                {"assembly": jax.tree.map(lambda x, sl=mine: x[sl], stats)}, {"wall": wall},
            )  # fmt: skip
    return {c.name: wall for c in group}


# --------------------------------------------------------------------------------------------
# The table and the figure
# --------------------------------------------------------------------------------------------


def _read(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _curves(rows: list[dict[str, str]], metric: str) -> tuple[np.ndarray, np.ndarray]:
    """``(steps [U], values [S, U])`` of one metric of a metrics.csv."""
    seeds = sorted({r["seed"] for r in rows}, key=int)
    by_seed = [[r for r in rows if r["seed"] == s] for s in seeds]
    steps = np.array([float(r["charts/global_step"]) for r in by_seed[0]])
    values = np.array([[float(r[metric]) for r in seed_rows] for seed_rows in by_seed])
    return steps, values


def cell_row(cell: Cell, out: Path) -> dict[str, Any]:
    """The table row of a finished cell, read from its folder."""
    folder = out / "runs" / cell.name
    evaluation = [r for r in _read(folder / "evaluation.csv") if r["evaluated_on"] == "assembly"]
    success = np.array([float(r["success_rate"]) for r in evaluation])
    ret = np.array([float(r["return_normalized"]) for r in evaluation])
    row: dict[str, Any] = {
        "method": cell.method, "slip": cell.slip, "drag": cell.drag, "bricks": int(BRICKS),
        "seeds": len(cell.seeds), "success_mean": success.mean(), "success_std": success.std(),
        "return_mean": ret.mean(), "seeds_solved": int((success == 1.0).sum()),
        **cell.learner(),
    }  # fmt: skip
    source = cell if cell.method != "plan" else dataclasses.replace(cell, method="rrl")
    metrics = _read(out / "runs" / source.name / "metrics.csv")
    name = "eval/success_rate" if cell.method == "ppo" else "assembly/eval/success_rate"
    steps, values = _curves(metrics, name)
    row["env_steps"] = int(steps[-1])
    if cell.method == "plan":
        row["steps_to_first_success"] = row["steps_to_best"] = float("nan")
        return row
    values = np.nan_to_num(values, nan=0.0)  # an update that did not evaluate assembly
    hit = values > 0
    first = [steps[np.argmax(h)] for h in hit if h.any()]
    row["steps_to_first_success"] = float(np.mean(first)) if first else float("nan")
    mean = values.mean(axis=0)
    row["steps_to_best"] = float(steps[int(np.argmax(mean >= mean.max()))])
    return row


def _cell_text(value: Any) -> str:
    if isinstance(value, float):
        return "" if np.isnan(value) else f"{value:.4g}"
    return str(value)


def write_table(rows: Sequence[dict[str, Any]], out: Path) -> tuple[Path, Path]:
    """``irreversible.csv`` and ``irreversible.md`` in ``out``."""
    from reverse_rl.experiments.logging import csv_text

    csv_path, md_path = out / "irreversible.csv", out / "irreversible.md"
    atomic_write_text(csv_path, csv_text(COLUMNS, [[_cell_text(r[c]) for c in COLUMNS]
                                                   for r in rows]))  # fmt: skip
    shown = ("method", "update", "slip", "drag", "env_steps", "success_mean", "success_std",
             "seeds_solved", "return_mean", "steps_to_first_success", "steps_to_best")  # fmt: skip
    lines = ["| " + " | ".join(shown) + " |", "|" + "---|" * len(shown)]
    for r in rows:
        lines.append("| " + " | ".join(_cell_text(r[c]) for c in shown) + " |")
    atomic_write_text(md_path, "\n".join(lines) + "\n")
    return csv_path, md_path


def figure(rows: Sequence[dict[str, Any]], out: Path) -> Path:
    """Success against slip (no drag), one line per method: ``irreversible.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    # Methods that all succeed lie on one line: distinct markers, dashes and a small
    # sideways offset keep each visible.
    styles = dict(zip(METHODS, ("o-", "s--", "^-.", "D:", "v-"), strict=True))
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
                 "repairs", fontsize=9)  # fmt: skip
    ax.set_ylim(-0.05, 1.05)
    ax.legend()
    fig.tight_layout()
    path = out / "irreversible.png"
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)
    return path


# --------------------------------------------------------------------------------------------
# The command
# --------------------------------------------------------------------------------------------


def irreversible(
    preset: Preset = "fast",
    seeds: Sequence[int] = tuple(range(100, 900, 100)),
    out: Path = Path("results/fast"),
    smoke: bool = False,
    force: bool = False,
    workers: int = 2,
    cache_dir: str | None = None,
    argv: Sequence[str] = (),
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Train (or reuse) every cell of the sweep, then write the table and the figure."""
    from reverse_rl.experiments.reproduce import ResultsConflict, experiment_status, versions

    start = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    todo_all = cells(preset, seeds, smoke)
    status = {c.name: experiment_status(c, out) for c in todo_all}  # type: ignore[arg-type]
    clashes = [n for n, s in status.items() if s == "different"]
    if clashes and not force:
        raise ResultsConflict(
            f"{out} holds results made with other settings ({', '.join(clashes[:3])}...); "
            "choose another --out or pass --force to replace them"
        )
    missing = [c for c in todo_all if status[c.name] != "done"]
    # A program runs for every cell one of its methods misses (plan needs rrl's runs).
    groups: dict[str, list[Cell]] = {}
    for c in todo_all:
        program_cells = [m for m in missing if m.program == c.program
                         and (m.slip, m.drag) == (c.slip, c.drag)]  # fmt: skip
        if program_cells:
            groups.setdefault(c.program, [])
            if c not in groups[c.program]:
                groups[c.program].append(c)
    reused = len(todo_all) - len(missing)
    if reused:
        log(f"reusing {reused} finished cell(s) from {out}")
    walls: dict[str, float] = {}
    if groups:
        log(f"training {sum(len(g) for g in groups.values())} cell(s) in {len(groups)} "
            f"program(s) on {min(workers, len(groups))} worker(s)")  # fmt: skip
        walls = _dispatch(list(groups.values()), out, workers, cache_dir)
    rows = [cell_row(c, out) for c in todo_all]
    csv_path, md_path = write_table(rows, out)
    fig_path = figure(rows, out)
    meta = {
        "preset": preset,
        "seeds": list(seeds),
        "smoke": smoke,
        "command": " ".join(["rrl", *list(argv)[1:]]) if argv else "",
        "versions": versions(),
        "trained": sorted(walls),
        "reused": reused,
        "program_wall_seconds": {p: walls[g[0].name] for p, g in groups.items()},
        "wall_seconds": round(time.perf_counter() - start, 3),
    }
    atomic_write_text(out / "irreversible.json", json.dumps(meta, indent=1) + "\n")
    log(md_path.read_text())
    log(f"done in {meta['wall_seconds']:.1f} s; {csv_path}, {md_path}, {fig_path}")
    return meta


def _dispatch(
    groups: list[list[Cell]], out: Path, workers: int, cache_dir: str | None
) -> dict[str, float]:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from reverse_rl.experiments.reproduce import _worker_init

    ctx = mp.get_context("spawn")  # a child forked after JAX started hangs
    counter = ctx.Value("i", 0)
    # The longest programs first (direct PPO and fine-tuning), so the last to start is short.
    order = sorted(groups, key=lambda g: -int(g[0].train_config().ppo.total_timesteps  # type: ignore[union-attr]
                                              + g[0].train_config().finetune))  # fmt: skip
    walls: dict[str, float] = {}
    with ProcessPoolExecutor(
        max_workers=max(1, min(workers, len(groups))), mp_context=ctx,
        initializer=_worker_init, initargs=(counter, cache_dir),
    ) as pool:  # fmt: skip
        for result in pool.map(run_program, order, [str(out)] * len(order)):
            walls.update(result)
    return walls
