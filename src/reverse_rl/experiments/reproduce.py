"""The paper's Table 1 and Figure 3, reproduced by one command.

Experiments that can share a compiled program (same algorithm, static
configuration, array shapes and number of updates) are grouped; each group
trains every seed of every structure in one vmapped, jitted call. Groups run in
worker processes, one per core, because on small CPUs two single-threaded
programs beat one program on two XLA threads.

Every experiment writes its own folder under ``OUT/runs/``: ``metrics.csv``
(one row per update per seed), ``evaluation.csv`` (one row per seed and
evaluated direction), ``episodes.csv`` (every final evaluation episode) and,
last, ``summary.json``, whose fingerprint says which configuration produced
it. A rerun reuses every experiment whose summary matches and never overwrites
one that does not, unless told to.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from reverse_rl.experiments import presets
from reverse_rl.experiments.stats import stratified_bootstrap_ci
from reverse_rl.io import atomic_write_text

SEED_VALUES = tuple(range(100, 900, 100))
"""The reference's seeds: 100, 200, ..., 800."""

PAPER_TABLE_KEYS = ("method", "trained_on", "evaluated_on", "bricks")


# --------------------------------------------------------------------------------------------
# What to run
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One row group of Table 1: an algorithm on one structure, all seeds."""

    method: str
    """``ppo`` (direct assembly) or ``rrl``."""
    reversal: str
    """For ``rrl``: ``corrected`` or ``reference``; empty for ``ppo``."""
    bricks: str
    """Preset structure: ``5`` or ``10``."""
    preset: str
    """Training preset: ``paper`` or ``fast``."""
    seeds: tuple[int, ...]
    """Seed values."""
    smoke: bool = False
    """Tiny budgets that only exercise the pipeline."""
    update: str = ""
    """For ``rrl``: the assembly update (``ppo``, ``awr``, ``bc``); empty for the preset's."""

    @property
    def name(self) -> str:
        """Folder name, e.g. ``ppo-5``, ``rrl-reference-10`` or ``rrl-corrected-bc-5``."""
        parts = [self.method, self.reversal, self.update, self.bricks]
        return "-".join(p for p in parts if p)

    @property
    def trained_on(self) -> str:
        """The environment the agent acts in."""
        return "assembly" if self.method == "ppo" else "disassembly"

    @property
    def evaluated_on(self) -> tuple[str, ...]:
        """Directions of the final evaluation, as in Table 1."""
        return ("assembly",) if self.method == "ppo" else ("disassembly", "assembly")

    def settings(self) -> dict[str, Any]:
        """The resolved configuration: everything that changes the results."""
        env = presets.env_settings(self.preset)
        ppo = presets.ppo_config(self.preset, int(self.bricks), self.method, self.trained_on)
        if self.smoke:
            ppo = dataclasses.replace(
                ppo,
                num_envs=min(ppo.num_envs, 2),
                num_steps=32,
                minibatch_size=32,
                update_epochs=1,
                total_timesteps=64 * min(ppo.num_envs, 2),
                eval_episodes=2,
            )
        out: dict[str, Any] = {
            "method": self.method,
            "structure": self.bricks,
            "max_bricks": presets.padded_bricks(self.preset, int(self.bricks)),
            **env,
            "seeds": list(self.seeds),
        }
        if self.method == "ppo":
            out["ppo"] = dataclasses.asdict(ppo)
        else:
            rrl = presets.rrl_config(self.preset, self.reversal, ppo, self.update or None)
            out["rrl"] = dataclasses.asdict(rrl)
        return out

    def fingerprint(self) -> str:
        """Hash of :meth:`settings` and the package version."""
        from reverse_rl import __version__

        text = json.dumps({"settings": self.settings(), "version": __version__}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def table1_experiments(
    preset: str, seeds: Sequence[int] = SEED_VALUES, smoke: bool = False
) -> list[Experiment]:
    """Table 1's runs: direct PPO on 5 and 10 bricks, and RRL on both with the
    corrected and the published (``reference``) reversal."""
    out = [Experiment("ppo", "", b, preset, tuple(seeds), smoke) for b in ("5", "10")]
    for reversal in ("corrected", "reference"):
        out += [Experiment("rrl", reversal, b, preset, tuple(seeds), smoke) for b in ("5", "10")]
    return out


def update_experiments(
    preset: str, seeds: Sequence[int] = SEED_VALUES, smoke: bool = False
) -> list[Experiment]:
    """The assembly-update comparison: corrected RRL with ``ppo`` (the paper's update),
    ``awr`` and ``bc`` on 5 and 10 bricks."""
    default = presets.rrl_config(preset, "corrected", presets.ppo_config(preset, 5, "rrl"))
    # The preset's own update is Table 1's experiment: same name, so it is reused.
    return [
        Experiment(
            "rrl",
            "corrected",
            b,
            preset,
            tuple(seeds),
            smoke,
            update="" if u == default.assembly_update else u,
        )
        for u in ("ppo", "awr", "bc")
        for b in ("5", "10")
    ]


def build_trainer(exp: Experiment) -> Any:
    """The (unbatched) trainer of one experiment."""
    from reverse_rl.agents.config import PPOConfig, RRLConfig
    from reverse_rl.agents.ppo import make_train
    from reverse_rl.agents.reverse import make_rrl_train
    from reverse_rl.env import make

    s = exp.settings()
    if exp.method == "ppo":
        env, params = make("assembly", s["structure"], rules=s["rules"], mask=s["mask"],
                           max_bricks=s["max_bricks"])  # fmt: skip
        return make_train(_from_dict(PPOConfig, s["ppo"]), env, params)
    rrl = dict(s["rrl"])
    rrl["ppo"] = _from_dict(PPOConfig, rrl["ppo"])
    env, params = make("disassembly", s["structure"], rules=s["rules"], mask=s["mask"],
                       max_bricks=s["max_bricks"])  # fmt: skip
    return make_rrl_train(_from_dict(RRLConfig, rrl), env, params)


def _from_dict(cls: type, data: dict[str, Any]) -> Any:
    fields = {f.name for f in dataclasses.fields(cls)}
    clean = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items() if k in fields}
    return cls(**clean)


def program_key(exp: Experiment) -> str:
    """Experiments with equal keys compile to the same program (shapes and statics)."""
    s = exp.settings()
    s.pop("structure")
    return json.dumps(s, sort_keys=True)


def group_experiments(experiments: Sequence[Experiment]) -> list[list[Experiment]]:
    """Experiments grouped by :func:`program_key`, in first-seen order."""
    groups: dict[str, list[Experiment]] = {}
    for exp in experiments:
        groups.setdefault(program_key(exp), []).append(exp)
    return list(groups.values())


# --------------------------------------------------------------------------------------------
# Running (inside a worker process)
# --------------------------------------------------------------------------------------------


def _csv_text(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return buf.getvalue()


def _fmt(x: Any) -> Any:
    if isinstance(x, (float, np.floating)):
        return f"{float(x):.6g}"
    return x


def run_group(group: Sequence[Experiment], out: str) -> dict[str, float]:
    """Train every experiment of a group in one program and write their folders.

    Returns wall seconds by experiment name (the group's time, shared)."""
    import jax

    from reverse_rl.agents.trainer import batch_trainer, run_batched, stack_trainers

    start = time.perf_counter()
    trainers = [build_trainer(exp) for exp in group]
    seeds = group[0].seeds
    n = len(seeds)
    batched = stack_trainers([batch_trainer(t, n) for t in trainers])
    batched = jax.tree.map(lambda x: x.reshape((-1, *x.shape[2:])), batched)
    keys = jax.numpy.stack([jax.random.key(s) for _ in group for s in seeds])
    runner = trainers[0].init_many(batched, keys)
    _, metrics, finals = run_batched(batched, runner, trainers[0].config.num_updates)
    metrics = jax.device_get(metrics)
    finals = jax.device_get(finals)
    wall = time.perf_counter() - start
    for i, exp in enumerate(group):
        mine = slice(i * n, (i + 1) * n)
        write_experiment(
            exp, Path(out), {k: v[mine] for k, v in metrics.items()},
            {d: jax.tree.map(lambda x, sl=mine: x[sl], s) for d, s in finals.items()}, wall,
        )  # fmt: skip
    return {exp.name: wall for exp in group}


def write_experiment(
    exp: Experiment, out: Path, metrics: dict[str, np.ndarray], finals: dict[str, Any],
    wall: float,
) -> None:  # fmt: skip
    """Write one experiment's folder; ``summary.json`` last, as its completion mark."""
    folder = out / "runs" / exp.name
    names = sorted(metrics)
    rows = []
    for s, seed in enumerate(exp.seeds):
        for u in range(metrics[names[0]].shape[1]):
            rows.append([seed, u, *(_fmt(metrics[k][s, u]) for k in names)])
    atomic_write_text(folder / "metrics.csv", _csv_text(["seed", "update", *names], rows))
    from reverse_rl.experiments.runs import evaluation_rows, write_evaluation_csv

    evaluated = {d: finals[d] for d in exp.evaluated_on}
    write_evaluation_csv(folder / "evaluation.csv", evaluation_rows(exp.seeds, evaluated))
    episodes = []
    for direction, stats in evaluated.items():
        for s, seed in enumerate(exp.seeds):
            ret, length = stats.return_normalized[s], stats.length[s]
            success = stats.success[s]
            for e in range(len(ret)):
                episodes.append([seed, direction, e, _fmt(ret[e]), int(length[e]),
                                 int(success[e])])  # fmt: skip
    atomic_write_text(folder / "episodes.csv", _csv_text(
        ["seed", "evaluated_on", "episode", "return_normalized", "episode_length", "success"],
        episodes))  # fmt: skip
    summary = {
        "experiment": exp.name,
        "fingerprint": exp.fingerprint(),
        "settings": exp.settings(),
        "wall_seconds_of_group": round(wall, 3),
        "versions": versions(),
    }
    atomic_write_text(folder / "summary.json", json.dumps(summary, indent=1) + "\n")


def versions() -> dict[str, Any]:
    """Package versions and the machine, as ``rrl train`` records them."""
    from reverse_rl.experiments import runs

    return {**runs.versions(), **runs.machine()}


def _worker_init(counter: Any, cache_dir: str | None) -> None:
    # One core per worker: the training programs are chains of small ops that
    # gain nothing from XLA's thread pool and lose to the contention.
    with counter.get_lock():
        index = counter.value
        counter.value += 1
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if len(cores) > 1:
        os.sched_setaffinity(0, {cores[index % len(cores)]})
    import reverse_rl  # noqa: F401  (the safe XLA flag before JAX)

    if cache_dir:
        import jax

        jax.config.update("jax_compilation_cache_dir", cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def default_cache_dir() -> str:
    """Where compiled programs are kept between runs (``RRL_CACHE_DIR`` overrides)."""
    base = os.environ.get("XDG_CACHE_HOME", os.path.join(os.path.expanduser("~"), ".cache"))
    return os.environ.get("RRL_CACHE_DIR", os.path.join(base, "reverse-rl", "jax"))


# --------------------------------------------------------------------------------------------
# Orchestration
# --------------------------------------------------------------------------------------------


class ResultsConflict(Exception):
    """A results folder holds an experiment made with other settings."""


def experiment_status(exp: Experiment, out: Path) -> str:
    """``done`` (reusable), ``missing`` or ``different`` (other settings on disk)."""
    folder = out / "runs" / exp.name
    summary = folder / "summary.json"
    if not summary.is_file():
        return "different" if folder.exists() and any(folder.iterdir()) else "missing"
    try:
        data = json.loads(summary.read_text())
    except (OSError, json.JSONDecodeError):
        return "different"
    files = ("metrics.csv", "evaluation.csv", "episodes.csv")
    complete = all((folder / f).is_file() for f in files)
    if data.get("fingerprint") != exp.fingerprint() or not complete:
        return "different"
    return "done"


def run_experiments(
    experiments: Sequence[Experiment],
    out: Path,
    force: bool = False,
    workers: int = 2,
    cache_dir: str | None = None,
    progress: bool = False,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run what is not on disk yet; returns counts and timings."""
    status = {exp.name: experiment_status(exp, out) for exp in experiments}
    clashes = [name for name, s in status.items() if s == "different"]
    if clashes and not force:
        raise ResultsConflict(
            f"{out} holds results made with other settings ({', '.join(clashes)}); "
            "choose another --out or pass --force to replace them"
        )
    todo = [exp for exp in experiments if status[exp.name] != "done"]
    groups = group_experiments(todo)
    reused = len(experiments) - len(todo)
    if reused:
        log(f"reusing {reused} finished experiment(s) from {out}")
    start = time.perf_counter()
    walls: dict[str, float] = {}
    if groups:
        log(f"training {len(todo)} experiment(s) in {len(groups)} program(s) "
            f"on {min(workers, len(groups))} worker(s)")  # fmt: skip
        walls = _dispatch(groups, out, workers, cache_dir, progress)
    return {
        "trained": [exp.name for exp in todo],
        "reused": reused,
        "programs": len(groups),
        "wall_seconds": round(time.perf_counter() - start, 3),
        "group_wall_seconds": walls,
    }


def _dispatch(
    groups: list[list[Experiment]], out: Path, workers: int, cache_dir: str | None,
    progress: bool,
) -> dict[str, float]:  # fmt: skip
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("spawn")
    counter = ctx.Value("i", 0)
    walls: dict[str, float] = {}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(groups), desc="programs", unit="program", file=sys.stderr)
    # The biggest programs first, so that the last one to start is a short one.
    order = sorted(groups, key=lambda g: -_cost(g[0]) * len(g))
    with ProcessPoolExecutor(
        max_workers=max(1, min(workers, len(groups))), mp_context=ctx,
        initializer=_worker_init, initargs=(counter, cache_dir),
    ) as pool:  # fmt: skip
        futures = [pool.submit(run_group, g, str(out)) for g in order]
        for fut in as_completed(futures):
            walls.update(fut.result())
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    return walls


def _cost(exp: Experiment) -> float:
    s = exp.settings()
    cfg = s.get("ppo") or s["rrl"]["ppo"]
    learners = 1 if exp.method == "ppo" else 2
    return learners * cfg["total_timesteps"] * cfg["update_epochs"] / cfg["minibatch_size"]


# --------------------------------------------------------------------------------------------
# Table 1
# --------------------------------------------------------------------------------------------

TABLE1_COLUMNS = (
    "method", "reversal", "trained_on", "evaluated_on", "bricks", "steps", "seeds",
    "return_mean", "return_std", "length_mean", "length_std", "success_rate",
    "paper_return_mean", "paper_return_std", "paper_length_mean", "paper_length_std",
)  # fmt: skip


def reference_csv(name: str) -> str:
    """Text of a shipped reference result file (``final_evaluations.csv``, ...)."""
    return resources.files("reverse_rl.data").joinpath(name).read_text()


def paper_table() -> dict[tuple[str, ...], dict[str, float]]:
    """The paper's Table 1 from its per-seed final evaluations: mean and (population)
    standard deviation over every seed's ten episodes, which gives the published numbers."""
    groups: dict[tuple[str, ...], list[tuple[float, float]]] = {}
    for row in csv.DictReader(io.StringIO(reference_csv("final_evaluations.csv"))):
        key = tuple(row[k] for k in PAPER_TABLE_KEYS)
        groups.setdefault(key, []).append(
            (float(row["eval_return_normalized"]), float(row["eval_episode_length"]))
        )
    out = {}
    for key, values in groups.items():
        arr = np.array(values)
        out[key] = {"return_mean": arr[:, 0].mean(), "return_std": arr[:, 0].std(),
                    "length_mean": arr[:, 1].mean(), "length_std": arr[:, 1].std()}  # fmt: skip
    return out


def read_episodes(exp: Experiment, out: Path) -> dict[str, np.ndarray]:
    """Final evaluation episodes of one experiment by direction: ``[seeds, episodes, 3]``
    (return, length, success)."""
    rows = list(csv.DictReader((out / "runs" / exp.name / "episodes.csv").open()))
    result = {}
    for direction in exp.evaluated_on:
        sel = [r for r in rows if r["evaluated_on"] == direction]
        arr = np.array([[float(r["return_normalized"]), float(r["episode_length"]),
                         float(r["success"])] for r in sel])  # fmt: skip
        result[direction] = arr.reshape(len(exp.seeds), -1, 3)
    return result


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


def _num_updates(cfg: dict[str, Any]) -> int:
    batch = cfg["num_envs"] * cfg["num_steps"]
    return max(1, -(-cfg["total_timesteps"] // batch))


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
    csv_rows = [[_fmt(r.get(c, "")) for c in TABLE1_COLUMNS] for r in rows]
    atomic_write_text(out / "table1.csv", _csv_text(TABLE1_COLUMNS, csv_rows))
    atomic_write_text(out / "table1.md", markdown_table(rows))
    atomic_write_text(out / "table1.json", json.dumps({**meta, "rows": list(rows)}, indent=1))


# --------------------------------------------------------------------------------------------
# The command
# --------------------------------------------------------------------------------------------


def seed_values(count: int) -> tuple[int, ...]:
    """The first ``count`` seeds of 100, 200, 300, ..."""
    return tuple(100 * (i + 1) for i in range(count))


def reproduce(
    what: str = "all",
    preset: str = "fast",
    seeds: int = 8,
    out: Path = Path("results/fast"),
    smoke: bool = False,
    force: bool = False,
    workers: int = 2,
    cache: bool = True,
    progress: bool = False,
    argv: Sequence[str] = (),
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run (or reuse) Table 1's experiments, then write the table and the figures."""
    start = time.perf_counter()
    if what == "updates":
        experiments = update_experiments(preset, seed_values(seeds), smoke)
    else:
        experiments = table1_experiments(preset, seed_values(seeds), smoke)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = run_experiments(
        experiments, out, force=force, workers=workers,
        cache_dir=default_cache_dir() if cache else None, progress=progress, log=log,
    )  # fmt: skip
    meta = {
        "preset": preset,
        "seeds": list(seed_values(seeds)),
        "smoke": smoke,
        "command": " ".join(["rrl", *list(argv)[1:]]) if argv else "",
        "versions": versions(),
        **summary,
    }
    if what in ("all", "table1"):
        rows = table1_rows(experiments, out)
        meta["wall_seconds"] = round(time.perf_counter() - start, 3)
        write_table1(rows, out, meta)
        log(format_table(rows))
    if what == "updates":
        rows = table1_rows(experiments, out)
        atomic_write_text(out / "assembly_updates.md", markdown_table(rows))
        atomic_write_text(
            out / "assembly_updates.json", json.dumps({**meta, "rows": rows}, indent=1)
        )
        log(format_table(rows))
    if what in ("all", "figure3"):
        from reverse_rl.experiments.figures import assembly_curves, figure3

        paths = figure3(experiments, out)
        curve_paths, _ = assembly_curves(experiments, out)
        log("figures: " + ", ".join(str(p) for p in [*paths, *curve_paths]))
    meta["wall_seconds"] = round(time.perf_counter() - start, 3)
    log(f"done in {meta['wall_seconds']:.1f} s ({summary['programs']} program(s) trained, "
        f"{summary['reused']} experiment(s) reused); results in {out}")  # fmt: skip
    return meta
