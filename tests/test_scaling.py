"""``rrl reproduce scaling``: its structures, its command line and, on a tiny grid, the run."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from PIL import Image

from reverse_rl.cli import main
from reverse_rl.structures import load
from reverse_rl.studies import scaling
from reverse_rl.studies.job import fingerprint


def test_structure_files_are_fixed_random_structures(tmp_path):
    first = scaling.structure_file(tmp_path, 25, 2)
    stamp = first.stat().st_mtime_ns
    again = scaling.structure_file(tmp_path, 25, 2)
    assert again == first and first.stat().st_mtime_ns == stamp  # written once
    structure = load(str(first), rules="physical")  # valid under both rule sets
    assert structure.n_bricks == 25
    other = load(str(scaling.structure_file(tmp_path, 25, 3)))
    assert other.parent != structure.parent or other.position != structure.position
    exps = scaling.Scaling(seeds=(100, 200), sizes=(5, 30), structures=2).jobs(tmp_path)
    assert [e.name for e in exps] == ["scaling-5-1", "scaling-5-2", "scaling-30-1",
                                      "scaling-30-2"]  # fmt: skip
    # Each structure is its own job: another structure never passes for it.
    assert len({fingerprint(e) for e in exps}) == 4
    cfg = exps[2].config
    assert cfg.ppo is not None
    want = ("rrl", "fast", "brick-conditioned", 30_000)
    assert (cfg.algo, cfg.preset, cfg.ppo.head, cfg.ppo.total_timesteps) == want
    assert exps[0].max_bricks == 10 and exps[2].max_bricks == 30


def test_bad_scaling_options_are_refused_in_one_line(capsys):
    assert main(["reproduce", "scaling", "--seeds", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--seeds must be at least 1" in err[0]


@pytest.mark.slow
def test_scaling_smoke_writes_table_and_figure_and_resumes(tmp_path, capsys):
    out = tmp_path / "scaling"
    argv = ["reproduce", "scaling", "--smoke", "--seeds", "2", "--out", str(out), "--no-cache",
            "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    with (out / "scaling.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["bricks"]) for r in rows] == list(scaling.SMOKE_SIZES)
    for r in rows:
        # Every row names its learner and counts its runs.
        assert (r["method"], r["reversal"], r["assembly_update"], r["preset"]) == (
            "rrl", "corrected", "awr", "fast")  # fmt: skip
        assert r["assembly_head"] in ("joint", "brick-conditioned") and r["mask"] == "feasible"
        assert int(r["structures"]) == 1 and int(r["seeds"]) == 2
        assert 0 <= int(r["solved_at_end"]) <= 2
    runs = list(csv.DictReader((out / "scaling_runs.csv").open()))
    assert len(runs) == 2 * len(scaling.SMOKE_SIZES)
    for r in runs:
        if r["first_success_step"]:
            assert 0 < int(r["first_success_step"]) <= int(r["steps"])
            assert float(r["first_success_seconds"]) > 0
    meta = json.loads((out / "scaling.json").read_text())
    assert meta["smoke"] and len(meta["rows"]) == len(rows)
    assert "| RRL corrected: awr + " in (out / "scaling.md").read_text()
    with Image.open(out / "scaling.png") as img:
        assert img.size[0] > 400 and len(np.unique(np.asarray(img.convert("L")))) > 10
    marks = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/summary.json")}
    assert len(marks) == len(scaling.SMOKE_SIZES)
    capsys.readouterr()
    assert main(argv) == 0  # a rerun reuses every finished structure
    assert "reusing 2 finished job(s)" in capsys.readouterr().out
    assert marks == {p: p.stat().st_mtime_ns for p in out.glob("runs/*/summary.json")}


def test_a_zero_shot_policy_must_be_a_run_with_an_assembly_policy(tmp_path, capsys):
    assert main(["reproduce", "scaling", "--policy", str(tmp_path), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--policy" in err[0] and "no assembly policy" in err[0]
    assert main(["reproduce", "table1", "--policy", str(tmp_path)]) == 2
    assert "an option of rrl reproduce scaling" in capsys.readouterr().err
