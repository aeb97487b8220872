"""Bad input refused in one line, before anything compiles: options, limits, folders,
files, and the Gymnasium faces' constructors."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import reverse_rl.env.gym  # noqa: F401  (registers the environments)
from reverse_rl import cli
from reverse_rl.distributions import MAX_RANDOM_BRICKS
from reverse_rl.env.vector import BrickAssemblyVectorEnv
from reverse_rl.errors import StructureError
from reverse_rl.structures import load

TINY = ["--no-progress"]


def refusal(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """The one line ``rrl`` prints for ``argv``, checked to exit with code 2."""
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize(
    ("options", "words"),
    [
        (["--total-timesteps", "1e15"], "--total-timesteps 1000000000000000: "),
        (["--seeds", "10000000"], "--seeds 10000000: "),  # TiBs of memory
        (["--max-steps", "10000000000"], "--max-steps: must be between 1 and 2147483647"),
        (["--checkpoint-every", "1e10"], "--checkpoint-every 10000000000: more than an int32"),
        (["--structures", "random:5-100000", "--preset", "fast"], f"at most {MAX_RANDOM_BRICKS}"),
        (["--structure", "10", "--structures", "5,10"], "--structure and --structures exclude"),
        (["--out", ""], "--out: an empty folder name"),
    ],
)
def test_train_refuses_work_that_cannot_run(
    options: list[str], words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["train", *TINY, "--out", str(tmp_path / "run"), *options]
    line = refusal(argv, capsys)
    assert line.startswith("rrl train: error: ") and words in line, line
    assert not (tmp_path / "run").exists()


def test_limits_name_what_fits(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    line = refusal(["train", *TINY, "--seeds", "1e7", "--out", str(tmp_path / "r")], capsys)
    assert "than this machine's" in line and "of memory; at most" in line
    most = int(line.rsplit("at most ", 1)[1].split()[0])
    assert 1 <= most < 10**7


def test_a_run_folder_that_cannot_be_made_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "file").write_text("x")  # an unwritable place, even for root
    run = tmp_path / "file" / "run"
    line = refusal(["train", *TINY, "--seeds", "2", "--out", str(run)], capsys)
    assert line.startswith(f"rrl train: error: --out: cannot create {run}: "), line


def test_ctrl_c_before_training_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from reverse_rl.experiments import runs

    def interrupted(cfg: object) -> None:
        raise KeyboardInterrupt  # as Ctrl-C lands while the seeds' trainers are built

    monkeypatch.setattr(runs, "build_trainer", interrupted)
    assert cli.main(["train", *TINY, "--seeds", "2", "--out", str(tmp_path / "r")]) == 130
    assert capsys.readouterr().err == "rrl train: interrupted\n"
    assert not (tmp_path / "r").exists()


def test_a_folder_is_not_a_structure_file(tmp_path: Path) -> None:
    (tmp_path / "s.json").mkdir()
    for spec in (tmp_path / "s.json", tmp_path):
        with pytest.raises(StructureError, match=r"is a folder, not a \.json/\.toml file"):
            load(str(spec))


def test_evaluate_out_is_checked_first(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    existing = tmp_path / "ev.csv"
    existing.write_text("keep\n")
    nothing = str(tmp_path / "no-run")
    line = refusal(["evaluate", "--checkpoint", nothing, "--out", str(existing)], capsys)
    assert line == f"rrl evaluate: error: --out: {existing} exists; use --force to replace it"
    assert existing.read_text() == "keep\n"
    line = refusal(["evaluate", "--checkpoint", nothing, "--out", ""], capsys)
    assert "--out: an empty file name" in line
    (tmp_path / "file").write_text("x")
    line = refusal(["evaluate", "--checkpoint", nothing, "--out", str(tmp_path / "file/x.csv")],
                   capsys)  # fmt: skip
    assert "--out: cannot write" in line
    # With --force, the file may be replaced: the next refusal is the missing policy.
    line = refusal(["evaluate", "--checkpoint", nothing, "--out", str(existing), "--force"], capsys)
    assert "no such file or folder" in line


@pytest.mark.parametrize(
    ("settings", "words"),
    [
        ({"max_steps": 0}, "max_steps must be a whole number"),
        ({"max_steps": 2.5}, "max_steps must be a whole number"),
        ({"max_steps": 2**31}, "max_steps must be a whole number"),
        ({"mask": "all"}, "unknown mask 'all'"),
        ({"slip": 1.5}, "slip must be a chance"),
    ],
)
def test_gym_constructor_checks_its_settings(settings: dict[str, Any], words: str) -> None:
    with pytest.raises(ValueError, match=words):
        gym.make("reverse_rl/BrickAssembly-v0", structure="5", **settings)


def test_vector_range_message_prints_plain_numbers() -> None:
    env = BrickAssemblyVectorEnv(num_envs=2, structure="5")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"must be below \(5, 5, 7\)$"):
        env.step(np.full((2, 3), 9, np.int64))
