"""Run folders: determinism, checkpoints, exact resume, signals, the NaN guard, the CLI.

Every in-process run here shares one tiny config, so the chunk program is
compiled once and reused (a second compile costs ~15 s on two cores).
"""

from __future__ import annotations

import csv
import datetime
import importlib.util
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import flax.serialization
import numpy as np
import pytest

from reverse_rl import __version__, cli
from reverse_rl.errors import UsageError
from reverse_rl.experiments import checkpoint, driver, runs
from reverse_rl.experiments import config as C
from reverse_rl.experiments import logging as run_logging
from reverse_rl.experiments.evaluate import EVALUATION_COLUMNS
from reverse_rl.experiments.factory import build_trainer
from reverse_rl.experiments.resolve import train_config

TINY = {"seeds": 2, "total_timesteps": 128, "checkpoint_every": 2, "progress": False,
        "ppo.num_steps": 32, "ppo.minibatch_size": 16, "ppo.update_epochs": 1}  # fmt: skip
"""The options of :func:`tiny`, by field path or short name (as a sweep gives them)."""
TINY_ARGS = [
    "--seeds",
    "2",
    "--total-timesteps",
    "128",
    "--checkpoint-every",
    "2",
    "--ppo.num-steps",
    "32",
    "--ppo.minibatch-size",
    "16",
    "--ppo.update-epochs",
    "1",
    "--no-progress",
]
"""The same run as :func:`tiny`, on the command line: 4 updates of 2 seeds, chunks of 2."""
OUTPUTS = (
    "checkpoints/latest.msgpack",
    "models/last/assembly.msgpack",
    "models/best/assembly.msgpack",
    "metrics.csv",
    "evaluation.csv",
)


def tiny(out: Path, **changes: object) -> C.TrainConfig:
    """The shared tiny run (5-brick assembly, paper preset shrunk) into ``out``, resolved;
    ``changes`` by field path or short name."""
    return train_config({**TINY, "out": str(out), **changes})


def same_outputs(a: Path, b: Path) -> bool:
    """Bitwise equal parameters, optimizer states, keys, metrics and evaluations."""
    return all((a / f).read_bytes() == (b / f).read_bytes() for f in OUTPUTS)


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One uninterrupted tiny run: the folder every other run is compared with."""
    out = tmp_path_factory.mktemp("runs") / "reference"
    assert runs.train(tiny(out)) == 0
    return out


def test_run_folder_layout(reference: Path) -> None:
    saved = json.loads((reference / "config.json").read_text())
    assert saved["config"]["ppo"]["num_steps"] == 32 and saved["config"]["world"]["mask"] == "none"
    assert {"python", "jax", "jaxlib", "numpy", "flax", "optax", "reverse_rl"} <= set(
        saved["versions"]
    )
    # What made it: the command line (here pytest's), when (UTC), which version and commit.
    assert saved["command"] == sys.argv and saved["version"] == __version__
    created = datetime.datetime.fromisoformat(saved["created"])
    assert created.utcoffset() == datetime.timedelta(0)
    assert abs(datetime.datetime.now(datetime.UTC) - created) < datetime.timedelta(hours=1)
    assert "git_commit" not in saved or re.fullmatch(r"[0-9a-f]{40}", saved["git_commit"])
    # Files are made as open() would make them: 0o666 less the umask, not mkstemp's 0o600.
    umask = os.umask(0o022)
    os.umask(umask)
    modes = {p.stat().st_mode & 0o777 for p in reference.rglob("*") if p.is_file()}
    assert modes == {0o666 & ~umask}
    rows = read_csv(reference / "metrics.csv")
    assert [(r["seed"], r["update"]) for r in rows] == [
        (s, u) for u in "1234" for s in ("100", "200")
    ]
    names = list(rows[0])[2:]
    assert names == sorted(names) and "assembly/losses/policy_loss" in names
    assert json.loads((reference / "checkpoints/latest.json").read_text())["update"] == 4
    # The best policy of each seed scores the best of its evaluations (ties: the latest).
    best = json.loads((reference / "models/best/assembly.json").read_text())
    final = {
        r["seed"]: float(r["return_normalized"]) for r in read_csv(reference / "evaluation.csv")
    }
    for i, seed in enumerate(("100", "200")):
        scores = [float(r["assembly/eval/return_normalized"]) for r in rows if r["seed"] == seed]
        assert best["score"][i] == pytest.approx(max(*scores, final[seed]))
    assert [r["evaluated_on"] for r in read_csv(reference / "evaluation.csv")] == ["assembly"] * 2


def test_same_seed_same_result_other_seed_differs(reference: Path, tmp_path: Path) -> None:
    assert runs.train(tiny(tmp_path / "again")) == 0
    assert same_outputs(reference, tmp_path / "again")
    assert runs.train(tiny(tmp_path / "other", seed0=7)) == 0
    for f in ("models/last/assembly.msgpack", "metrics.csv"):
        assert (reference / f).read_bytes() != (tmp_path / "other" / f).read_bytes()


def test_chunking_does_not_change_results(reference: Path, tmp_path: Path) -> None:
    # Chunks of 3 + 1 (the last one skipping two steps) against 2 + 2.
    assert runs.train(tiny(tmp_path / "threes", checkpoint_every=3)) == 0
    assert same_outputs(reference, tmp_path / "threes")


def test_interrupt_then_resume_equals_uninterrupted(
    reference: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    save = checkpoint.Checkpoint.save

    def save_then_interrupt(self: checkpoint.Checkpoint, runner, best, updates, seeds) -> None:  # type: ignore[no-untyped-def]
        save(self, runner, best, updates, seeds)
        if updates == 2:
            signal.raise_signal(signal.SIGINT)

    out = tmp_path / "cut"
    with monkeypatch.context() as m:
        m.setattr(checkpoint.Checkpoint, "save", save_then_interrupt)
        assert runs.train(tiny(out)) == runs.EXIT_INTERRUPTED
    assert "--resume" in capsys.readouterr().err
    assert json.loads((out / "checkpoints/latest.json").read_text())["update"] == 2
    assert not (out / "evaluation.csv").exists()
    # Rows written after the checkpoint (a crash between the two) are dropped on resume.
    with (out / "metrics.csv").open("a") as f:
        f.write("100,3" + ",0" * (len(read_csv(reference / "metrics.csv")[0]) - 2) + "\n")
    assert runs.train(tiny(out, resume=True)) == 0
    assert same_outputs(reference, out)


def test_checkpoint_round_trip_and_refusals(reference: Path, tmp_path: Path) -> None:
    cfg = tiny(reference)
    trainer = build_trainer(cfg)
    runner, best, updates = runs.load_checkpoint(cfg, trainer)
    assert updates == 4
    copy = checkpoint.Checkpoint.of(tmp_path / "latest.msgpack", cfg, runs.load_structure(cfg))
    copy.save(runner, best, updates, cfg.seed_values)
    assert copy.path.read_bytes() == (reference / "checkpoints/latest.msgpack").read_bytes()

    with pytest.raises(UsageError, match=r"another config: --ppo\.gamma 0\.99 \(now 0\.9\)"):
        other = tiny(reference, **{"ppo.gamma": 0.9})
        runs.load_checkpoint(other, build_trainer(other))
    (tmp_path / "damaged.msgpack").write_bytes(copy.path.read_bytes()[:100])
    (tmp_path / "damaged.json").write_bytes(copy.sidecar.read_bytes())
    with pytest.raises(UsageError, match=r"damaged\.msgpack is damaged or incomplete"):
        runs.load_checkpoint(cfg, trainer, tmp_path / "damaged.msgpack")
    state = flax.serialization.msgpack_restore(copy.path.read_bytes())
    state["runner"]["window"]["returns"] = np.zeros((2, 3), np.float32)
    info = json.loads(copy.sidecar.read_text())
    checkpoint.write_pair(  # a complete file, its checksums right, of another shape
        tmp_path / "reshaped.msgpack", flax.serialization.msgpack_serialize(state), info
    )
    with pytest.raises(UsageError, match=r"does not fit this run: .*window.*returns"):
        runs.load_checkpoint(cfg, trainer, tmp_path / "reshaped.msgpack")
    with pytest.raises(UsageError, match="not found"):
        runs.load_checkpoint(cfg, trainer, tmp_path / "missing.msgpack")


def test_nonfinite_loss_stops_with_exit_3(
    reference: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    chunk = driver._chunk_jitted
    calls = []

    def poisoned(*args, **kwargs):  # type: ignore[no-untyped-def]
        carry, metrics = chunk(*args, **kwargs)
        calls.append(1)
        if len(calls) == 2:  # the second chunk: updates 3 and 4; seed 200 diverges at 3
            metrics = dict(metrics)
            metrics["assembly/losses/value_loss"] = (
                metrics["assembly/losses/value_loss"].at[1, 0].set(np.nan)
            )
        return carry, metrics

    monkeypatch.setattr(driver, "_chunk_jitted", poisoned)
    out = tmp_path / "diverged"
    assert runs.train(tiny(out)) == runs.EXIT_NONFINITE
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        len(err) == 1 and "non-finite assembly/losses/value_loss at update 3 of seed 200" in err[0]
    )
    # The good checkpoint stays, and it is the reference run's state after 2 updates.
    assert json.loads((out / "checkpoints/latest.json").read_text())["update"] == 2
    cfg = tiny(out)
    _, _, updates = runs.load_checkpoint(cfg, build_trainer(cfg))
    assert updates == 2


def test_refusals_before_anything_runs(reference: Path, tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="exists and is not empty; use --force"):
        runs.train(tiny(reference))
    with pytest.raises(UsageError, match="nothing to resume"):
        runs.train(tiny(tmp_path / "empty", resume=True))
    with pytest.raises(UsageError, match="exclude each other"):
        tiny(reference, resume=True, force=True)
    # A run takes its config resolved (train_config's), never one made by hand.
    with pytest.raises(ValueError, match="needs a resolved config"):
        runs.train(C.TrainConfig(seeds=2, out=str(tmp_path / "raw")))
    assert not (tmp_path / "raw").exists()
    if not any(importlib.util.find_spec(m) for m in ("tensorboardX", "tensorboard")):
        with pytest.raises(UsageError, match="--tensorboard: TensorBoard output is unavailable"):
            runs.train(tiny(tmp_path / "board", tensorboard=True))
        assert not (tmp_path / "board").exists()


def test_cli_sigint_resume_evaluate(
    reference: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "cli"
    proc = subprocess.Popen(
        [sys.executable, "-m", "reverse_rl.cli", "train", *TINY_ARGS, "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 300
    # config.json is written after the handlers are installed and before anything compiles,
    # so the interrupt lands during the first chunk: it finishes, is checkpointed, and stops.
    while not (out / "config.json").exists() and proc.poll() is None:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == runs.EXIT_INTERRUPTED, err
    assert "rrl train --resume --out" in err
    command = json.loads((out / "config.json").read_text())["command"]
    assert command == ["rrl", "train", *TINY_ARGS, "--out", str(out)]
    assert json.loads((out / "checkpoints/latest.json").read_text())["update"] == 2

    # Resumed in this process, from another process's checkpoint: still bitwise the same.
    assert cli.main(["train", "--resume", "--out", str(out)]) == 0
    assert same_outputs(reference, out)

    capsys.readouterr()
    assert (
        cli.main(
            [
                "evaluate",
                "--checkpoint",
                str(out),
                "--episodes",
                "3",
                "--out",
                str(tmp_path / "ev.csv"),
            ]
        )
        == 0
    )
    table = capsys.readouterr().out
    rows = read_csv(tmp_path / "ev.csv")
    assert list(rows[0]) == list(EVALUATION_COLUMNS)
    assert [(r["seed"], r["evaluated_on"], r["episodes"]) for r in rows] == [
        ("100", "assembly", "3"),
        ("200", "assembly", "3"),
    ]
    final = read_csv(out / "evaluation.csv")
    assert [r["return_normalized"] for r in rows] == [r["return_normalized"] for r in final]
    assert "return_normalized" in table

    # The same policy on the other direction, one seed; a larger structure does not fit.
    best = str(out / "models/best/assembly.msgpack")
    argv = ["evaluate", "--checkpoint", best, "--direction", "disassembly", "--seed", "200"]
    assert cli.main(argv) == 0
    assert cli.main(["evaluate", "--checkpoint", str(out), "--structure", "10"]) == 2
    assert "trained for 5 bricks" in capsys.readouterr().err


def test_tensorboard_events_per_seed(
    reference: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    written: dict[str, list[tuple[str, float, int]]] = {}

    class Writer:
        """Records what a SummaryWriter would write."""

        def __init__(self, logdir: str) -> None:
            self.scalars = written.setdefault(Path(logdir).name, [])

        def add_scalar(self, name: str, value: float, step: int) -> None:
            self.scalars.append((name, value, step))

        def flush(self) -> None:
            pass

        def close(self) -> None:
            pass

    monkeypatch.setattr(run_logging, "tensorboard_writer_class", lambda: Writer)
    assert runs.train(tiny(tmp_path / "board", tensorboard=True)) == 0
    assert sorted(written) == ["seed_100", "seed_200"]
    steps = sorted(
        {step for name, _, step in written["seed_200"] if name == "assembly/losses/entropy"}
    )
    assert steps == [32, 64, 96, 128]  # charts/global_step of updates 1..4
    rows = [r for r in read_csv(reference / "metrics.csv") if r["seed"] == "200"]
    logged = [v for name, v, _ in written["seed_200"] if name == "assembly/losses/entropy"]
    assert logged == pytest.approx([float(r["assembly/losses/entropy"]) for r in rows])
