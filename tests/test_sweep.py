"""``rrl sweep``: specs checked before anything starts, and a 4-cell grid with a cell
that fails on purpose, then a rerun that skips: on an in-process stand-in for Ray, and
(slow) on a real local Ray."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest

from reverse_rl.cli import main
from reverse_rl.experiments import sweep

TINY = """\
algo = "ppo"
preset = "fast"
structure = "5"
seeds = 2
checkpoint_every = 4
[ppo]
num_envs = 2
num_steps = 16
minibatch_size = 16
update_epochs = 1
total_timesteps = 128
eval_episodes = 1
[grid]
max_steps = [20, 30]
seed0 = [100, 1000]
"""
# Cells that differ in traced numbers only (episode limits, seeds) share one compiled
# program: with the compilation cache, the grid compiles about once.

ISSUE_EXAMPLE = """\
algo = "rrl"
preset = "fast"
seeds = 2
[grid]
structure = ["5", "10"]
"ppo.learning_rate" = [0.0003, 0.001]
"""


def write(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_the_documented_example_expands_to_four_resolved_cells(tmp_path):
    spec = sweep.load_spec(write(tmp_path, ISSUE_EXAMPLE))
    assert [dict(c.values) for c in spec.cells] == [
        {"structure": s, "ppo.learning_rate": lr} for s in ("5", "10") for lr in (0.0003, 0.001)
    ]
    for cell in spec.cells:
        assert cell.config.algo == "rrl" and cell.config.seeds == 2
        assert cell.config.ppo.learning_rate == dict(cell.values)["ppo.learning_rate"]
    assert len({c.name for c in spec.cells}) == 4
    assert spec.cells[0].name.startswith("structure=5_ppo.learning_rate=0.0003-")


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (
            'algo = "rrl"\n[grid]\n"ppo.learnin_rate" = [0.1]\n',
            "unknown field 'ppo.learnin_rate' in [grid]",
        ),
        ('algoo = "rrl"\n', "unknown field 'algoo'"),
        ('[grid]\nstructure = "5"\n', "grid.structure: expected a non-empty list"),
        ('[grid]\n"ppo.learning_rate" = ["fast"]\n', "ppo.learning_rate: expected a number"),
        ('[grid]\nstructure = ["5", "11"]\n', "(cell structure='11')"),
        ('preset = "slow"\n', "preset: invalid choice 'slow'"),
        ('out = "x"\n', "out: set by the sweep for each cell"),
        ("seeds = 2\n[grid]\nseeds = [1, 2]\n", "seeds: both fixed and in the grid"),
        ("[grid\n", "not valid TOML"),
    ],
)
def test_bad_specs_are_one_line_and_exit_2(tmp_path, capsys, text, expected):
    path = write(tmp_path, text)
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"rrl sweep: error: {path}: ") and expected in err, err
    assert err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_the_driver_starts_neither_jax_nor_ray_to_check_a_spec(tmp_path):
    bad = write(tmp_path, '[grid]\n"ppo.num_envs" = [0]\n', "bad.toml")
    good = write(tmp_path, ISSUE_EXAMPLE, "good.toml")
    code = f"""
import sys
from reverse_rl.cli import main
from reverse_rl.experiments import sweep
assert sweep.load_spec({str(good)!r}).cells
print(main(["sweep", {str(bad)!r}]), "jax" in sys.modules, "ray" in sys.modules)
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.stdout.split() == ["2", "False", "False"], done.stderr
    assert "ppo.num_envs: must be at least 1" in done.stderr or "num_envs" in done.stderr


class InProcessRay:
    """What ``rrl sweep`` uses of Ray, run in this process: a task runs when it is
    submitted, and ``wait`` hands back the oldest pending one. The cells' runs, the
    retries and the summary are the sweep's own code; only the scheduling is not Ray's."""

    def __init__(self) -> None:
        self.outcomes: dict[int, tuple[bool, Any]] = {}
        self.shut = False

    def cluster_resources(self) -> dict[str, float]:
        return {"CPU": 1.0}

    def remote(self, fn):
        ray = self

        class Task:
            def options(self, **_: object) -> Task:
                return self

            def remote(self, *args: object) -> int:
                ref = len(ray.outcomes)
                try:
                    ray.outcomes[ref] = (True, fn(*args))
                except Exception as exc:  # what Ray would raise from ray.get
                    ray.outcomes[ref] = (False, exc)
                return ref

        return Task()

    def wait(self, refs: list[int], num_returns: int = 1) -> tuple[list[int], list[int]]:
        refs = sorted(refs)
        return refs[:num_returns], refs[num_returns:]

    def get(self, ref: int) -> object:
        ok, value = self.outcomes[ref]
        if not ok:
            raise value
        return value

    def shutdown(self) -> None:
        self.shut = True


def broken_grid(tmp_path: Path) -> tuple[sweep.Spec, Path, sweep.Cell]:
    """The TINY grid in ``tmp_path / "out"``, with the folder of its last cell taken by a
    file, so that its run cannot start (twice)."""
    spec = sweep.load_spec(write(tmp_path, TINY))
    out = tmp_path / "out"
    broken = spec.cells[3]
    sweep.cell_folder(out, broken).parent.mkdir(parents=True)
    sweep.cell_folder(out, broken).write_text("in the way")
    return spec, out, broken


def check_broken_cell_failed(
    summary: dict[str, Any], broken: sweep.Cell, lines: list[str]
) -> dict[str, Any]:
    """The first sweep of :func:`broken_grid`: its broken cell tried twice and reported,
    nothing skipped. Returns the summary's cells by name."""
    assert summary["failed"] == 1 and summary["skipped"] == 0
    by_cell = {c["cell"]: c for c in summary["cells"]}
    assert by_cell[broken.name]["status"] == "failed" and by_cell[broken.name]["attempts"] == 2
    assert "is a file" in by_cell[broken.name]["error"]
    assert any("trying once more" in line for line in lines)
    return by_cell


def test_the_grid_runs_retries_a_failure_and_skips_on_rerun(tmp_path, monkeypatch):
    # The sweep's own logic on a stand-in for Ray (the real one: the slow test below).
    ray = InProcessRay()
    monkeypatch.setattr(sweep, "_start_ray", lambda *a: ray)
    spec, out, broken = broken_grid(tmp_path)
    lines: list[str] = []
    summary = sweep.run_sweep(spec, out, log=lines.append)
    assert ray.shut
    by_cell = check_broken_cell_failed(summary, broken, lines)
    for cell in spec.cells[:3]:
        assert by_cell[cell.name]["status"] == "done" and by_cell[cell.name]["attempts"] == 1
        assert sweep.cell_status(out, cell) == "done"
        assert by_cell[cell.name]["cpu_seconds"] > 0
    with (out / "sweep.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert {(r["max_steps"], r["seed0"]) for r in rows} == {("20", "100"), ("20", "1000"),
                                                           ("30", "100")}  # fmt: skip
    assert {r["seed"] for r in rows} == {"100", "200", "1000", "2000"}

    sweep.cell_folder(out, broken).unlink()
    again = sweep.run_sweep(spec, out, log=lines.append)
    assert again["skipped"] == 3 and again["failed"] == 0
    assert [c["cell"] for c in again["cells"] if not c.get("skipped")] == [broken.name]
    with (out / "sweep.csv").open(newline="") as f:
        assert len(list(csv.DictReader(f))) == 4 * 2


# Two local Ray starts and three compiled runs: about 40 s on a quiet 2-core machine, over
# two minutes beside the rest of the suite. Ray starts its processes with subprocess (fork,
# then exec at once), which JAX's fork hook warns about when this test process already
# loaded JAX for other tests; an exec'd child never runs JAX's threads, and `rrl sweep`
# itself starts Ray before JAX.
@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:os.fork\\(\\) was called:RuntimeWarning")
@pytest.mark.timeout(1200)
def test_local_ray_runs_the_grid_retries_a_failure_and_skips_on_rerun(tmp_path):
    pytest.importorskip("ray")
    spec, out, broken = broken_grid(tmp_path)
    lines: list[str] = []
    cache = str(tmp_path / "cache")
    summary = sweep.run_sweep(spec, out, cpus=2, cache_dir=cache, log=lines.append)

    by_cell = check_broken_cell_failed(summary, broken, lines)
    for cell in spec.cells[:3]:
        assert by_cell[cell.name]["status"] == "done"
        assert sweep.cell_status(out, cell) == "done"
    with (out / "sweep.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 * 2  # finished cells x seeds (one evaluated direction)
    assert {(r["max_steps"], r["seed0"]) for r in rows} == {("20", "100"), ("20", "1000"),
                                                           ("30", "100")}  # fmt: skip
    assert {r["seed"] for r in rows} == {"100", "200", "1000", "2000"}
    assert all(0.0 <= float(r["return_normalized"]) <= 1.0 for r in rows)
    assert (out / "sweep.png").stat().st_size > 1000
    assert json.loads((out / "sweep.json").read_text())["failed"] == 1

    # Rerun with the obstacle gone: the finished cells are skipped (their files untouched),
    # the failed one runs.
    stamps = {c.name: (sweep.cell_folder(out, c) / "evaluation.csv").stat().st_mtime_ns
              for c in spec.cells[:3]}  # fmt: skip
    sweep.cell_folder(out, broken).unlink()
    lines.clear()
    again = sweep.run_sweep(spec, out, cpus=2, cache_dir=cache, log=lines.append)
    assert again["skipped"] == 3 and again["failed"] == 0
    assert lines[0].startswith("skipping 3 finished cell(s) of 4")
    for cell in spec.cells[:3]:
        stamp = (sweep.cell_folder(out, cell) / "evaluation.csv").stat().st_mtime_ns
        assert stamp == stamps[cell.name]
    with (out / "sweep.csv").open(newline="") as f:
        assert len(list(csv.DictReader(f))) == 4 * 2

    # Once every cell is finished, a rerun starts no Ray at all.
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sweep, "_start_ray", lambda *a: pytest.fail("Ray started"))
        assert sweep.run_sweep(spec, out, log=lines.append)["skipped"] == 4
