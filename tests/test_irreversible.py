"""``rrl reproduce irreversible``: every method at every slip and drag, the table and the
figure, and reuse of finished cells."""

from __future__ import annotations

import csv
import json

import pytest

from reverse_rl.cli import main
from reverse_rl.studies.execute import group_jobs
from reverse_rl.studies.irreversible import CELLS, COLUMNS, MAX_STEPS, METHODS, Irreversible


def test_the_sweep_is_every_method_at_every_cell(tmp_path):
    study = Irreversible("fast", (100, 200))
    jobs = study.jobs(tmp_path)
    # Every trained method at every cell; the inverted plan is derived from rrl's jobs, and
    # the effect-blind learner trains only where the world slips (elsewhere it is rrl).
    slips = [c for c in CELLS if c[0] > 0]
    assert len(jobs) == (len(METHODS) - 2) * len(CELLS) + len(slips) == 32
    assert {j.name for j in jobs if j.derived} == {f"rrl-slip{s:g}-drag{d:g}" for s, d in CELLS}
    assert {j.derived_name("plan") for j in jobs if j.derived} == {
        f"plan-slip{s:g}-drag{d:g}" for s, d in CELLS
    }
    assert {(float(j.label("slip")), float(j.label("drag"))) for j in jobs} == set(CELLS)
    ft = study.job("rrl-finetune", 0.2, 0.0).config
    assert ft.rrl is not None and ft.ppo is not None
    got = (ft.algo, ft.rrl.finetune, ft.world.slip, ft.world.rules, ft.world.structure)
    assert got == ("rrl", 50_000, 0.2, "physical", "10")
    assert ft.ppo.eval_episodes == 20
    bc = study.job("bc", 0.0, 0.5).config
    assert bc.rrl is not None and (bc.rrl.assembly_update, bc.world.drag, bc.rrl.finetune) == (
        "bc", 0.5, 0)  # fmt: skip
    assert study.job("ppo", 0.1, 0.0).config.algo == "ppo"
    blind = study.job("rrl-blind", 0.2, 0.0).config.rrl
    assert blind is not None and not blind.repairs and blind.own_repairs and blind.finetune
    # The cells of one program train one learner: with slips the entity network (and
    # repairs, for Reverse RL's), without them the exact world's; every episode is cut at
    # MAX_STEPS.
    groups = group_jobs(jobs)
    for method in ("ppo", "bc", "rrl", "rrl-finetune"):
        for slips in (True, False):
            mine = [j for j in jobs if j.label("method") == method
                    and (float(j.label("slip")) > 0) == slips]  # fmt: skip
            assert len([g for g in groups if set(g) & set(mine)]) == 1
            configs = [j.config for j in mine]
            assert len({c.ppo for c in configs}) == 1 and configs[0].ppo is not None
            assert configs[0].ppo.network == ("entity" if slips else "mlp")
            assert {bool(c.rrl and c.rrl.repairs) for c in configs} == {
                slips and method != "ppo"}  # fmt: skip
            assert {c.world.max_steps for c in configs} == {MAX_STEPS}
    assert len(groups) == 9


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
    assert len(marks) == 39
    assert main(args) == 0
    assert "reusing 32 finished job(s)" in capsys.readouterr().out
    assert marks == {p: p.stat().st_mtime_ns for p in out.glob("runs/*/summary.json")}
    meta = json.loads((out / "irreversible.json").read_text())
    assert meta["reused"] == 32 and meta["trained"] == []
