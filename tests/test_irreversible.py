"""``rrl reproduce irreversible``: every method at every slip and drag, the table and the
figure, and reuse of finished cells."""

from __future__ import annotations

import csv
import json

import pytest

from reverse_rl.cli import main
from reverse_rl.experiments.irreversible import CELLS, COLUMNS, MAX_STEPS, METHODS, Cell, cells


def test_the_sweep_is_every_method_at_every_cell():
    sweep = cells("fast", (100, 200))
    assert len(sweep) == len(METHODS) * len(CELLS) == 35
    assert {(c.slip, c.drag) for c in sweep} == set(CELLS)
    ft = Cell("rrl-finetune", 0.2, 0.0, "fast", (100,)).train_config()
    got = (ft.algo, ft.finetune, ft.slip, ft.rules, ft.structure)
    assert got == ("rrl", 50_000, 0.2, "physical", "10")
    assert ft.ppo is not None and ft.ppo.eval_episodes == 20
    bc = Cell("bc", 0.0, 0.5, "fast", (100,)).train_config()
    assert (bc.assembly_update, bc.drag, bc.finetune) == ("bc", 0.5, 0)
    assert Cell("ppo", 0.1, 0.0, "fast", (100,)).train_config().algo == "ppo"
    # The cells of one program train one learner: with slips the entity network (and
    # repairs, for Reverse RL's), without them the exact world's; every episode is cut at
    # MAX_STEPS.
    for method in ("ppo", "bc", "rrl", "rrl-finetune"):
        for slips in (True, False):
            mine = [c for c in sweep if c.method == method and (c.slip > 0) == slips]
            assert len({c.program for c in mine}) == 1
            configs = [c.train_config() for c in mine]
            assert len({c.ppo for c in configs}) == 1 and configs[0].ppo is not None
            assert configs[0].ppo.network == ("entity" if slips else "mlp")
            assert {c.repairs for c in configs} == {slips and method != "ppo"}
            assert {c.max_steps for c in configs} == {MAX_STEPS}
    assert len({c.program for c in sweep}) == 8


@pytest.mark.slow
@pytest.mark.timeout(3600)  # four programs compile: minutes on a loaded 2-core machine
def test_smoke_sweep_writes_the_table_and_the_figure_and_reuses_cells(tmp_path, capsys):
    out = tmp_path / "irr"
    args = ["reproduce", "irreversible", "--smoke", "--seeds", "2", "--out", str(out),
            "--no-cache", "--workers", "2", "--no-progress"]  # fmt: skip
    assert main(args) == 0
    with (out / "irreversible.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == COLUMNS
    assert {(r["method"], float(r["slip"]), float(r["drag"])) for r in rows} == {
        (m, s, d) for m in METHODS for s, d in CELLS
    }
    for r in rows:
        assert 0.0 <= float(r["success_mean"]) <= 1.0
        assert r["seeds"] == "2" and r["bricks"] == "10" and r["preset"] == "fast"
    ft = [r for r in rows if r["method"] == "rrl-finetune"]
    rrl = [r for r in rows if r["method"] == "rrl"]
    # Fine-tuning's steps are counted: its runs took more env steps than Reverse RL's.
    assert all(int(a["env_steps"]) > int(b["env_steps"]) for a, b in zip(ft, rrl, strict=True))
    assert (out / "irreversible.png").stat().st_size > 0
    capsys.readouterr()
    # A rerun trains nothing.
    marks = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/summary.json")}
    assert len(marks) == 35
    assert main(args) == 0
    assert "reusing 35 finished cell(s)" in capsys.readouterr().out
    assert marks == {p: p.stat().st_mtime_ns for p in out.glob("runs/*/summary.json")}
    meta = json.loads((out / "irreversible.json").read_text())
    assert meta["reused"] == 35 and meta["trained"] == []
