"""``rrl reproduce motion``: every method on every structure of the gripper world, the
table (with the reward each learner saw) and the figure."""

from __future__ import annotations

import csv
import time

import numpy as np
import pytest

from reverse_rl.cli import main
from reverse_rl.evaluation import EpisodeStats
from reverse_rl.structures import load
from reverse_rl.studies.execute import group_jobs
from reverse_rl.studies.motion import (
    PPO_BUDGETS,
    PPO_SETTINGS,
    SAC_BUDGETS,
    SAC_SETTINGS,
    SIZES,
    SMOKE_PAD,
    Motion,
    methods,
)
from reverse_rl.studies.motion_report import COLUMNS
from reverse_rl.studies.store import write_job


def test_the_study_is_every_method_on_every_structure(tmp_path):
    study = Motion("fast", (100, 200))
    jobs = study.jobs(tmp_path)
    trained = [m for m in methods() if m.derived_from is None]
    assert len(jobs) == len(trained) * len(SIZES)
    # The random structures are fixed, physical, and the 3-brick one is a stack.
    two, three = (load(str(tmp_path / "structures" / f"random-{n}-1.json")) for n in (2, 3))
    assert (two.n_bricks, three.n_bricks) == (2, 3)
    assert three.parent == (-1, 0, 1)
    by = {j.name: j.config for j in jobs}
    for n in (2, 3, 5):
        ppo, sac, rrl, bc = (by[f"{m}-{n}"] for m in ("ppo", "sac", "rrl", "bc"))
        assert ppo.ppo is not None and ppo.ppo.total_timesteps == PPO_BUDGETS[n]
        assert sac.sac is not None and sac.sac.total_timesteps == SAC_BUDGETS[n]
        assert sac.sac.buffer_size == SAC_BUDGETS[n] and sac.sac.eval_episodes == 20
        assert (sac.sac.hidden, sac.sac.num_envs) == (dict(SAC_SETTINGS)["hidden"], 8)
        assert ppo.ppo.ent_coef == rrl.ppo.ent_coef == dict(PPO_SETTINGS)["ent_coef"]
        # Reverse RL with SAC: its two learners' acting shares PPO's budget.
        for name in ("rrl-sac", "trdrl"):
            off = by[f"{name}-{n}"]
            assert off.ppo is not None and off.sac is not None and off.rrl is not None
            assert off.ppo.total_timesteps + off.sac.total_timesteps == PPO_BUDGETS[n]
            assert off.sac.total_timesteps == SAC_BUDGETS[n] and off.rrl.assembly_update == "sac"
        trdrl = by[f"trdrl-{n}"].rrl
        assert trdrl is not None and trdrl.prior_filter == "learned"
        assert trdrl.potential_shaping > 0 and by[f"rrl-sac-{n}"].rrl.potential_shaping == 0
        assert rrl.ppo is not None and rrl.ppo.total_timesteps == PPO_BUDGETS[n]
        assert rrl.rrl is not None and bc.rrl is not None
        assert (rrl.rrl.assembly_update, bc.rrl.assembly_update) == ("awr", "bc")
        assert {c.world.kind for c in (ppo, sac, rrl, bc)} == {"gripper"}
        # Fine-tuning shares the direct learners' budget, at the world's episode limit.
        ft = by[f"rrl-ft-{n}"]
        assert ft.ppo is not None and ft.rrl is not None and rrl.rrl.finetune == 0
        assert ft.ppo.total_timesteps + ft.rrl.finetune == PPO_BUDGETS[n]
        assert 0 < ft.rrl.finetune < PPO_BUDGETS[n] and ft.rrl.finetune_episode_steps == 0
        # Sparse: no shaping; shaped and Reverse RL's disassembly world: both terms.
        for name, weight in (("ppo", 0), ("sac", 0), ("ppo-shaped", 1), ("sac-shaped", 1),
                             ("rrl", 1), ("rrl-ft", 1), ("bc", 1), ("rrl-sac", 1),
                             ("trdrl", 1)):  # fmt: skip
            world = by[f"{name}-{n}"].world
            assert (world.reach_shaping, world.carry_shaping) == (weight, weight)
    # Only rrl's programs derive the inverted plan.
    assert {j.name for j in jobs if j.derived} == {f"rrl-{s.bricks}" for s in SIZES}
    # Shaping is a traced number: a learner's sparse and shaped jobs share a program.
    learners = {(m.algo, m.rrl, m.finetune_share) for m in trained}
    assert len(group_jobs(jobs)) == len(learners) * len(SIZES)


def test_rrl_sac_is_listed_only_where_reverse_rl_has_the_sac_update(monkeypatch):
    from reverse_rl.agents import config

    monkeypatch.setattr(config, "ASSEMBLY_UPDATES", ("ppo", "awr", "bc"))
    names = [m.name for m in methods()]
    assert "rrl-sac" not in names and names.index("sac") < names.index("ppo-shaped")
    monkeypatch.setattr(config, "ASSEMBLY_UPDATES", ("ppo", "awr", "bc", "sac"))
    assert "rrl-sac" in [m.name for m in methods()]


def test_bad_input_is_one_line_and_exit_2(capsys):
    assert main(["reproduce", "motion", "--seeds", "0", "--smoke"]) == 2
    assert (
        capsys.readouterr().err.strip() == "rrl reproduce: error: --seeds must be at least 1, got 0"
    )
    assert main(["reproduce", "motion", "--sizes", "4", "--smoke"]) == 2
    assert capsys.readouterr().err.strip() == (
        "rrl reproduce: error: --sizes 4: motion's structures have [2, 3, 5] bricks"
    )
    assert main(["reproduce", "table1", "--sizes", "2"]) == 2
    assert capsys.readouterr().err.strip() == (
        "rrl reproduce: error: --sizes is an option of rrl reproduce motion"
    )


def test_sizes_runs_only_the_structures_named(tmp_path):
    from reverse_rl.commands.reproduce import study_of
    from reverse_rl.experiments.config import ReproduceConfig

    study = study_of(ReproduceConfig("motion", seeds=2, sizes=(3, 2)))
    assert [s.bricks for s in study.sizes] == [2, 3]
    jobs = study.jobs(tmp_path)
    assert {j.name.rsplit("-", 1)[1] for j in jobs} == {"2", "3"}
    # Smaller structures first: a run cut short has finished whole sizes.
    assert [j.name for j in jobs].index("ppo-3") > max(
        i for i, j in enumerate(jobs) if j.name.endswith("-2")
    )


def check_report(out, seeds):
    """The table's columns, one row per method and size (sparse-reward rows first, every
    row naming what each learner was paid), the Markdown table and the figure."""
    with (out / "motion.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == COLUMNS
    names = [m.name for m in methods()]
    assert [(r["method"], int(r["bricks"])) for r in rows] == [
        (m, s.bricks) for m in names for s in SIZES
    ]
    rewards = [r["reward"] for r in rows]
    assert rewards[: 2 * len(SIZES)] == ["sparse"] * (2 * len(SIZES))
    assert all(r != "sparse" for r in rewards[2 * len(SIZES) :])
    for r in rows:
        assert 0.0 <= float(r["success_mean"]) <= 1.0 and r["seeds"] == str(seeds)
        assert 0 <= int(r["seeds_solved"]) <= seeds
        assert int(r["env_steps"]) > 0 and r["preset"] == "fast"
        reversed_data = r["method"] in ("rrl", "rrl-ft", "bc", "rrl-sac", "trdrl")
        assert (r["kept_fraction"] != "") == reversed_data
        if reversed_data:
            assert 0.0 <= float(r["kept_fraction"]) <= 1.0
            assert "assembly: sparse (reversed task reward" in r["reward"]
        assert (r["steps_to_first_success"] == "") or r["method"] != "plan"
    assert (out / "motion.png").stat().st_size > 0
    assert (out / "motion.md").read_text().count("\n") == len(rows) + 2
    return rows


def test_the_report_from_finished_folders(tmp_path):
    """Folders written as a program writes them (numbers made up): every seed succeeds
    from the second evaluation on, Reverse RL keeps half its steps."""
    study = Motion("fast", (100, 200))
    jobs = study.jobs(tmp_path)
    times = {"wall": 1.0}
    for job in jobs:
        steps = np.tile([1000.0, 2000.0, 3000.0], (2, 1))
        metrics = {"charts/global_step": steps,
                   "assembly/eval/success_rate": np.tile([0.0, 1.0, 1.0], (2, 1))}  # fmt: skip
        if job.config.rrl is not None:
            metrics["reversal/kept_fraction"] = np.full((2, 3), 0.5)
            if job.config.rrl.prior_filter == "learned":  # the filter decides: its share
                metrics["reversal/filter_kept_fraction"] = np.full((2, 3), 0.25)
        ones = np.ones((2, 4))
        stats = EpisodeStats(ones * 0.5, ones.astype(int), ones > 0, np.zeros((2, 4, 3)))
        write_job(job, tmp_path, metrics, {"assembly": stats}, times)
        for what in job.derived:
            write_job(job, tmp_path, {"plan/found": np.ones((2, 1))}, {"assembly": stats},
                      times, name=job.derived_name(what))  # fmt: skip
    study.report(jobs, tmp_path, {}, lambda _: None)
    rows = check_report(tmp_path, 2)
    for r in rows:
        assert float(r["success_mean"]) == 1.0 and float(r["return_mean"]) == 0.5
        assert int(r["env_steps"]) == 3000 and r["seeds_solved"] == "2"
        if r["method"] != "plan":
            assert float(r["steps_to_first_success"]) == 2000.0
    assert {r["kept_fraction"] for r in rows if r["method"] in ("rrl", "bc")} == {"0.5"}
    assert {r["kept_fraction"] for r in rows if r["method"] == "trdrl"} == {"0.25"}


@pytest.mark.slow
@pytest.mark.timeout(3600)  # four or five programs compile: minutes on a loaded 2-core machine
def test_smoke_study_writes_the_table_and_the_figure(tmp_path, capsys):
    out = tmp_path / "motion"
    start = time.perf_counter()
    args = ["reproduce", "motion", "--smoke", "--seeds", "1", "--out", str(out), "--no-cache",
            "--workers", "2", "--no-progress"]  # fmt: skip
    assert main(args) == 0
    seconds = time.perf_counter() - start
    check_report(out, 1)
    assert (out / "runs" / "plan-3" / "summary.json").is_file()
    with capsys.disabled():
        print(f"smoke study: {seconds:.1f} s, every size padded to {SMOKE_PAD} bricks")
