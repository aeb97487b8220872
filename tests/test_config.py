"""Config dataclasses as command lines and JSON; the presets; the ``rrl train`` refusals."""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
from pathlib import Path
from typing import Literal

import pytest

from reverse_rl import cli
from reverse_rl import config as C
from reverse_rl.agents.config import PPOConfig
from reverse_rl.cli import UsageError
from reverse_rl.experiments import presets, runs


@dataclasses.dataclass(frozen=True)
class Inner:
    """A nested config."""

    rate: float = 0.5
    """Step size."""
    widths: tuple[int, ...] = (4, 4)
    """Layer widths."""


@dataclasses.dataclass(frozen=True)
class Outer:
    """A config with every supported kind of field."""

    name: str = "x"
    """A name with 50% of the letters."""
    count: int = 3
    """How many."""
    flag: bool = False
    """A switch."""
    mode: Literal["a", "b"] = "a"
    """One of two modes."""
    size: str | None = dataclasses.field(default=None, metadata={"choices": ("s", "m")})
    """A size, or the default's."""
    pair: tuple[int, int] = (1, 2)
    """Exactly two numbers."""
    inner: Inner = Inner()
    """Inner options."""


def parser_for(cls: type) -> argparse.ArgumentParser:
    parser = cli.Parser(prog="test")
    C.add_arguments(parser, cls)
    return parser


def test_field_docs_are_the_strings_under_the_fields() -> None:
    docs = C.field_docs(PPOConfig)
    assert docs["learning_rate"] == "Adam step size."
    assert set(docs) == {f.name for f in dataclasses.fields(PPOConfig)}
    assert C.field_docs(Outer)["name"] == "A name with 50% of the letters."


def test_only_given_options_override_the_base() -> None:
    parser = parser_for(Outer)
    args = parser.parse_args(
        ["--count", "1e3", "--flag", "--mode", "b", "--inner.widths", "8", "16", "--pair", "5", "6"]
    )
    given = C.overrides(args, Outer)
    assert given == {
        "count": 1000,
        "flag": True,
        "mode": "b",
        "pair": [5, 6],
        "inner": {"widths": [8, 16]},
    }
    base = Outer(name="preset", inner=Inner(rate=0.1))
    merged = C.from_dict(Outer, given, base=base)
    assert merged == Outer("preset", 1000, True, "b", None, (5, 6), Inner(0.1, (8, 16)))
    assert C.overrides(parser.parse_args(["--no-flag"]), Outer) == {"flag": False}


def test_help_shows_docstrings_defaults_and_choices() -> None:
    text = parser_for(Outer).format_help()
    assert "A name with 50% of the letters. (default: x)" in text
    assert "--inner.rate X" in text and "(default: 4 4)" in text
    assert "{a,b}" in text and "{s,m}" in text and "--flag, --no-flag" in text


def test_bad_command_lines_are_one_line_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    parser = parser_for(Outer)
    for argv in (["--count", "1.5"], ["--mode", "c"], ["--pair", "1"], ["--unknown", "1"]):
        with pytest.raises(SystemExit) as exc:
            parser.parse_args(argv)
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("test: error:")


def test_json_round_trip_and_bad_values() -> None:
    value = Outer("y", 7, True, "b", "m", (3, 4), Inner(float("inf"), (1,)))
    data = json.loads(json.dumps(C.to_dict(value)))
    assert C.from_dict(Outer, data) == value
    resolved = runs.resolve(runs.TrainConfig(structure="10", preset="fast", seeds=2))
    assert C.from_dict(runs.TrainConfig, json.loads(json.dumps(C.to_dict(resolved)))) == resolved
    for data, message in (
        ({"count": "3"}, "--count: expected an integer"),
        ({"flag": 1}, "--flag: expected true or false"),
        ({"inner": {"widths": [1.5]}}, "--inner.widths: expected a list of integers"),
        ({"mode": "c"}, "--mode: invalid choice 'c'"),
        ({"inner": {"speed": 1}}, "unknown option --inner.speed"),
    ):
        with pytest.raises(UsageError, match=message):
            C.from_dict(Outer, data)


def test_presets() -> None:
    assert presets.ppo_config("paper", 5, "ppo", "assembly") == PPOConfig(total_timesteps=100_000)
    assert presets.ppo_config("paper", 10, "ppo", "disassembly").total_timesteps == 250_000
    assert presets.ppo_config("paper", 10, "rrl").total_timesteps == 50_000
    assert presets.env_settings("paper") == {"mask": "none", "rules": "reference"}
    fast = presets.ppo_config("fast", 5)
    fast.validate()
    assert (fast.num_envs, fast.head) == (16, "joint")
    assert fast.total_timesteps == presets.FAST_BUDGETS["ppo"]
    assert presets.ppo_config("fast", 10, "rrl").total_timesteps == presets.FAST_BUDGETS["rrl"]
    assert presets.env_settings("fast")["mask"] == "feasible"


def test_train_config_resolves_over_the_preset() -> None:
    cfg = runs.resolve(
        runs.TrainConfig(preset="fast", head="joint", seeds=3),
        {"learning_rate": 3e-4, "hidden": [32]},
    )
    assert cfg.ppo == dataclasses.replace(
        presets.ppo_config("fast", 5), head="joint", learning_rate=3e-4, hidden=(32,)
    )
    assert (cfg.mask, cfg.rules, cfg.max_steps, cfg.head) == ("feasible", "reference", 50, "joint")
    assert cfg.seed_values == (100, 200, 300)
    assert cfg.out == str(Path("runs/ppo-assembly-5-fast"))
    assert runs.resolve(cfg) == cfg
    with pytest.raises(UsageError, match=r"^--ppo\.minibatch-size: "):
        runs.resolve(runs.TrainConfig(), {"minibatch_size": 7})
    with pytest.raises(UsageError, match=r"^--seeds: must be at least 1"):
        runs.resolve(runs.TrainConfig(seeds=0))


def rrl(*argv: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "reverse_rl.cli", *argv],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_rrl_train_refuses_bad_input_in_one_line(tmp_path: Path) -> None:
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "notes.txt").write_text("mine")
    for argv, message in (
        (["--ppo.learning-rate", "-1"], "--ppo.learning-rate: learning_rate must be positive"),
        (["--out", "taken"], "run folder taken exists and is not empty; use --force"),
    ):
        done = rrl("train", *argv, cwd=tmp_path)
        assert done.returncode == 2, done.stderr
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"rrl train: error: {message}")
    assert (tmp_path / "taken" / "notes.txt").read_text() == "mine"
    assert not (tmp_path / "runs").exists()


def test_rrl_commands_do_not_import_jax() -> None:
    code = "import sys, reverse_rl.cli as c; c.build_parser(); sys.exit('jax' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], timeout=60).returncode == 0


def test_main_refuses_bad_values_in_process(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["train", "--structure", "nope.json"]) == 2
    assert cli.main(["train", "--seeds", "0"]) == 2
    assert cli.main(["evaluate", "--checkpoint", "missing-folder"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "rrl train: error: structure file not found: nope.json",
        "rrl train: error: --seeds: must be at least 1, got 0",
        "rrl evaluate: error: --checkpoint: no such file or folder: missing-folder",
    ]
    with pytest.raises(SystemExit) as exc:
        cli.main(["train", "--ppo.num-envs", "two"])
    assert exc.value.code == 2
    assert capsys.readouterr().err.strip() == (
        "rrl train: error: argument --ppo.num-envs: invalid int value: 'two'"
    )
