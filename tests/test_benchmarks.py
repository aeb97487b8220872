"""The benchmarks' process pools, run as their users run them, on tiny budgets."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow  # about 50 CPU seconds: three fresh interpreters, two compilations
def test_sb3_compare_runs_both_learners_in_spawned_pools(tmp_path):
    # A worker forked after JAX started once hung in XLA compilation here; every pool
    # of the script spawns, and its command line is the one a user types.
    out = tmp_path / "compare.json"
    command = [sys.executable, str(ROOT / "benchmarks" / "sb3_compare.py"), "--steps", "64",
               "--n-steps", "64", "--seeds", "1", "--many", "2", "--workers", "1",
               "--skip-fast", "--out", str(out)]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    data = json.loads(out.read_text())
    (run,) = data["sb3"].values()
    assert run["seed"] == 100 and run["wall_seconds"] > 0 and len(run["return_normalized"]) == 10
    assert data["ours"]["seeds"] == 1 and data["ours_many"]["seeds"] == 2
    for ours in (data["ours"], data["ours_many"]):
        assert ours["compile_seconds"] > 0 and ours["run_seconds"] > 0
        assert ours["wall_seconds"] >= ours["compile_seconds"] + ours["run_seconds"]
        for seed in ours["per_seed"]:
            assert all(0.0 <= r <= 1.0 for r in seed["return_normalized"])
    summary = data["summary"]
    assert summary["at_seeds"]["seeds"] == 1 and summary["at_many"]["seeds"] == 2
    assert summary["at_many"]["ratio"] > 0


def test_sb3_compare_rejects_bad_arguments_in_one_line():
    command = [sys.executable, str(ROOT / "benchmarks" / "sb3_compare.py"), "--n-steps", "10"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert "--n-steps" in done.stderr.strip().splitlines()[-1]
