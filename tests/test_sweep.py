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
from reverse_rl.studies import execute, store, sweep
from reverse_rl.studies.study import run_study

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
        ("", "an empty spec"),
        ('algo = "ppo"\n[grid]\n', "grid: an empty table"),
        ('algo = "ppo"\n[grid]\n"rrl.awr_beta" = [1.0, 2.0]\n', "an option of Reverse RL"),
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
from reverse_rl.studies import sweep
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


def broken_grid(tmp_path: Path, monkeypatch: Any) -> tuple[sweep.Spec, Path, sweep.Cell]:
    """The TINY grid in ``tmp_path / "out"``, whose last cell's program fails (in this
    process) while the ``BROKEN`` file lies beside the spec."""
    spec = sweep.load_spec(write(tmp_path, TINY))
    out = tmp_path / "out"
    broken = spec.cells[3]
    (tmp_path / "BROKEN").write_text("")
    program = execute.run_program

    def failing(group: Any, where: str) -> Any:
        if (tmp_path / "BROKEN").exists() and any(j.name == broken.name for j in group):
            raise OSError(f"cannot write {broken.name}")
        return program(group, where)

    monkeypatch.setattr(execute, "run_program", failing)
    return spec, out, broken


def run_sweep(spec: sweep.Spec, out: Path, lines: list[str], **how: Any) -> dict[str, Any]:
    """``rrl sweep``'s study on a local Ray; returns ``sweep.json``."""
    run_study(sweep.Sweep(spec), out, execute.Execution(address="local", **how),
              log=lines.append)  # fmt: skip
    return json.loads((out / "sweep.json").read_text())


def check_broken_cell_failed(
    summary: dict[str, Any], broken: sweep.Cell, lines: list[str]
) -> dict[str, Any]:
    """The first sweep of :func:`broken_grid`: its broken cell tried twice and reported,
    nothing skipped. Returns the summary's cells by name."""
    assert summary["failed"] == 2 and summary["skipped"] == 0
    by_cell = {c["cell"]: c for c in summary["cells"]}
    assert by_cell[broken.name]["status"] == "failed"
    assert broken.name in by_cell[broken.name]["error"]  # the program's own error
    assert sum("trying once more" in line for line in lines) == 1
    assert any("failed 2 times" in line for line in lines)
    return by_cell


def test_the_grid_runs_retries_a_failure_and_skips_on_rerun(tmp_path, monkeypatch):
    # The sweep's own logic on a stand-in for Ray (the real one: the slow test below).
    ray = InProcessRay()
    monkeypatch.setattr(execute, "start_ray", lambda *a: ray)
    spec, out, broken = broken_grid(tmp_path, monkeypatch)
    lines: list[str] = []
    summary = run_sweep(spec, out, lines)
    assert ray.shut
    by_cell = check_broken_cell_failed(summary, broken, lines)
    for cell in (spec.cells[0], spec.cells[2]):
        assert by_cell[cell.name]["status"] == "done" and not by_cell[cell.name]["skipped"]
        assert store.status(cell.job, out) == "done"
    with (out / "sweep.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    # The broken cell's program-mate (same seeds, another episode limit) failed with it.
    assert {(r["max_steps"], r["seed0"]) for r in rows} == {("20", "100"), ("30", "100")}
    assert {r["seed"] for r in rows} == {"100", "200"}

    (tmp_path / "BROKEN").unlink()
    again = run_sweep(spec, out, lines)
    assert again["skipped"] == 2 and again["failed"] == 0
    assert [c["cell"] for c in again["cells"] if not c.get("skipped")] == [
        spec.cells[1].name, broken.name]  # fmt: skip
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
def test_local_ray_runs_the_grid_and_skips_on_rerun(tmp_path):
    pytest.importorskip("ray")
    spec = sweep.load_spec(write(tmp_path, TINY))
    out = tmp_path / "out"
    lines: list[str] = []
    cache = str(tmp_path / "cache")
    summary = run_sweep(spec, out, lines, cpus=2, cache_dir=cache)
    assert summary["failed"] == 0 and summary["skipped"] == 0
    for cell in spec.cells:
        assert store.status(cell.job, out) == "done"
    with (out / "sweep.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 * 2  # cells x seeds (one evaluated direction)
    assert {r["seed"] for r in rows} == {"100", "200", "1000", "2000"}
    assert all(0.0 <= float(r["return_normalized"]) <= 1.0 for r in rows)
    assert (out / "sweep.png").stat().st_size > 1000

    # A rerun skips the finished cells (their files untouched) and starts no Ray at all.
    stamps = {c.name: (store.folder(out, c.name) / "evaluation.csv").stat().st_mtime_ns
              for c in spec.cells}  # fmt: skip
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(execute, "start_ray", lambda *a: pytest.fail("Ray started"))
        assert run_sweep(spec, out, lines)["skipped"] == 4
    for cell in spec.cells:
        stamp = (store.folder(out, cell.name) / "evaluation.csv").stat().st_mtime_ns
        assert stamp == stamps[cell.name]
