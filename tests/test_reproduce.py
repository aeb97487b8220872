"""``rrl reproduce --smoke``: the table, the figures, and reuse of finished runs."""

import csv
import json

import numpy as np
import pytest
from PIL import Image

from reverse_rl.cli import main
from reverse_rl.studies.reference import paper_table
from reverse_rl.studies.tables import TABLE1_COLUMNS


def test_paper_table_matches_the_published_numbers():
    table = paper_table()
    ppo5 = table[("ppo", "assembly", "assembly", "5")]
    assert ppo5["return_mean"] == pytest.approx(0.91, abs=0.005)
    assert ppo5["return_std"] == pytest.approx(0.12, abs=0.005)
    assert ppo5["length_mean"] == pytest.approx(21.2, abs=0.06)  # 21.25, printed 21.2
    assert ppo5["length_std"] == pytest.approx(22.3, abs=0.05)
    rrl10 = table[("rrl", "disassembly", "assembly", "10")]
    assert rrl10["return_mean"] == pytest.approx(0.82, abs=0.005)
    assert rrl10["length_mean"] == pytest.approx(381, abs=0.5)


SMOKE = ["reproduce", "--smoke", "--no-cache", "--no-progress", "--workers", "1"]
"""One worker process: the suite already runs a test process per core, and a second
worker would only load JAX once more to compile beside it."""


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke")
    code = main([*SMOKE, "--seeds", "2", "--out", str(out)])
    assert code == 0
    return out


def test_smoke_writes_table1(smoke):
    with (smoke / "table1.csv").open() as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames) == TABLE1_COLUMNS
        rows = list(reader)
    keys = {(r["method"], r["reversal"], r["evaluated_on"], r["bricks"]) for r in rows}
    assert keys == {
        ("ppo", "", "assembly", "5"), ("ppo", "", "assembly", "10"),
        *{("rrl", rev, d, b) for rev in ("corrected", "reference")
          for d in ("disassembly", "assembly") for b in ("5", "10")},
    }  # fmt: skip
    learners = {(r["reversal"], r["assembly_update"], r["assembly_head"]) for r in rows
                if r["method"] == "rrl"}  # fmt: skip
    # The preset's corrected learner, Algorithm 1 with correct data, the published one.
    assert learners == {("corrected", "awr", "joint"), ("corrected", "ppo", "factorized"),
                        ("reference", "ppo", "factorized")}  # fmt: skip
    assert {r["timeouts"] for r in rows} == {"bootstrap"}  # the fast preset's
    for r in rows:
        assert r["seeds"] == "2"
        assert r["paper_return_mean"] != "" and r["paper_length_std"] != ""
        assert 0.0 <= float(r["return_mean"]) <= 1.0
    ppo5 = next(r for r in rows if r["method"] == "ppo" and r["bricks"] == "5")
    assert float(ppo5["paper_return_mean"]) == pytest.approx(0.906, abs=0.001)
    meta = json.loads((smoke / "table1.json").read_text())
    assert meta["wall_seconds"] > 0 and len(meta["rows"]) == 14
    assert "| paper return |" in (smoke / "table1.md").read_text()


def test_smoke_writes_figures_that_open(smoke):
    for name in ("figure3", "assembly_curves"):
        with Image.open(smoke / f"{name}.png") as img:
            assert img.size[0] > 400 and img.size[1] > 200
            assert len(np.unique(np.asarray(img.convert("L")))) > 10  # not blank
        pdf = (smoke / f"{name}.pdf").read_bytes()
        assert pdf.startswith(b"%PDF") and len(pdf) > 1000
    first = list(csv.DictReader((smoke / "first_assembly.csv").open()))
    assert len(first) == 2 * 8  # two seeds of every experiment


def test_each_program_reports_compilation_apart_from_training(smoke):
    meta = json.loads((smoke / "table1.json").read_text())
    assert set(meta["group_seconds"]) == set(meta["trained"])
    for name, t in meta["group_seconds"].items():
        assert t["compile"] > 0 and t["run"] > 0 and t["setup"] > 0
        # The wall time holds the three phases and the little after them (the progress
        # line's end), never less than their sum (each value is rounded to 1 ms).
        parts = t["setup"] + t["compile"] + t["run"]
        assert parts - 0.005 <= t["wall"] <= parts + 0.5
        summary = json.loads((smoke / "runs" / name / "summary.json").read_text())
        assert summary["seconds_of_group"] == t


def test_rerun_recomputes_nothing(smoke, capsys):
    marks = {p: p.stat().st_mtime_ns for p in smoke.glob("runs/*/summary.json")}
    assert len(marks) == 8
    code = main([*SMOKE, "--seeds", "2", "--out", str(smoke)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "reusing 8 finished job(s)" in printed
    assert "training" not in printed
    assert {p: p.stat().st_mtime_ns for p in marks} == marks


def test_results_made_otherwise_are_not_overwritten(smoke, capsys):
    code = main([*SMOKE, "--seeds", "3", "--out", str(smoke)])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--force" in err[0]


def test_bad_arguments_are_one_line_and_exit_2(tmp_path, capsys):
    assert main(["reproduce", "--seeds", "0", "--out", str(tmp_path / "x")]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    (tmp_path / "file").write_text("")
    assert main(["reproduce", "--out", str(tmp_path / "file")]) == 2
