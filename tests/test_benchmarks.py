"""The benchmarks' process pools, run as their users run them, on tiny budgets."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow  # about 80 CPU seconds: four fresh interpreters, three compilations
def test_sb3_compare_runs_every_peer_alone_in_spawned_processes(tmp_path):
    # A worker forked after JAX started once hung in XLA compilation here; every process
    # of the script spawns, and its command line is the one a user types.
    out = tmp_path / "compare.json"
    command = [sys.executable, str(ROOT / "benchmarks" / "sb3_compare.py"), "--steps", "64",
               "--n-steps", "64", "--seeds", "1", "--many", "2", "--skip-fast",
               "--out", str(out)]  # fmt: skip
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
    peer = data["purejaxrl"]
    assert peer["seeds"] == 1 and peer["env_steps_per_seed"] == 64
    assert peer["compile_seconds"] > 0 and peer["run_seconds"] > 0
    assert len(peer["per_seed"][0]["return_normalized"]) == 10
    assert all(0.0 <= r <= 1.0 for r in peer["per_seed"][0]["return_normalized"])
    assert "pinned to core 0" in data["isolation"]
    summary = data["summary"]
    assert summary["at_seeds"]["seeds"] == 1 and summary["at_many"]["seeds"] == 2
    assert summary["at_many"]["ratio"] > 0 and summary["purejaxrl_at_seeds"]["ratio"] > 0


def test_each_peer_runs_alone_on_one_core_with_one_thread(tmp_path):
    # The child sets its affinity and thread settings before torch or JAX starts; the
    # function it runs reports what it sees.
    benchmarks = str(ROOT / "benchmarks")
    code = (
        f"import sys; sys.path.insert(0, {benchmarks!r}); import sb3_compare as s; "
        "import json; print(json.dumps(s.alone(s._seen)))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    cores, omp, xla = json.loads(done.stdout.strip().splitlines()[-1])
    assert cores == 1 and omp == "1" and "--xla_cpu_multi_thread_eigen=false" in xla


def test_sb3_compare_rejects_bad_arguments_in_one_line():
    command = [sys.executable, str(ROOT / "benchmarks" / "sb3_compare.py"), "--n-steps", "10"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert "--n-steps" in done.stderr.strip().splitlines()[-1]
