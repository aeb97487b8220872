"""The log's sinks (console, TensorBoard with hparams, W&B offline) and the progress
lines, fed the way the training loop feeds them: ``[seeds, chunk]`` metrics."""

from __future__ import annotations

import io
import math
import struct
from pathlib import Path

import numpy as np
import pytest

from reverse_rl.experiments import logging as run_logging

SEEDS = (100, 200)


def chunk(first: int, count: int = 3) -> dict[str, np.ndarray]:
    """Metrics of updates ``first ..`` for two seeds, 64 environment steps per update."""
    u = np.arange(first, first + count, dtype=np.float64)
    return {
        "charts/global_step": np.stack([u * 64, u * 64]),
        "assembly/eval/return_normalized": np.stack([u / 10, u / 20]),
        "disassembly/eval/return_normalized": np.ones((2, count)),
        "disassembly/rollout/ep_return_mean": np.full((2, count), 0.4),
        "disassembly/losses/policy_loss": np.full((2, count), -0.02),
        "disassembly/losses/value_loss": np.full((2, count), 0.5),
    }


def events(folder: Path) -> list:
    """Every Event record in a folder's event files (TFRecord framing)."""
    from tensorboardX.proto import event_pb2

    out = []
    for path in sorted(folder.glob("events.out.tfevents.*")):
        data = path.read_bytes()
        at = 0
        while at < len(data):
            (length,) = struct.unpack("<Q", data[at : at + 8])
            event = event_pb2.Event()
            event.ParseFromString(data[at + 12 : at + 12 + length])
            out.append(event)
            at += 12 + length + 4
    return out


def test_tensorboard_has_scalars_and_the_runs_hyperparameters(tmp_path):
    pytest.importorskip("tensorboardX")
    hparams = run_logging.hyperparameters(
        {"algo": "rrl", "ppo": {"learning_rate": 0.001, "hidden": [64, 64]}, "rules": None}
    )
    assert hparams == {"algo": "rrl", "ppo.learning_rate": 0.001, "ppo.hidden": "[64, 64]",
                       "rules": "None"}  # fmt: skip
    log = run_logging.RunLog(tmp_path, SEEDS, tensorboard=True, resumed_at=None, hparams=hparams)
    log.append(1, chunk(1), 3)
    log.append(4, chunk(4), 3)
    log.close()
    for s, seed in enumerate(SEEDS):
        records = events(tmp_path / "tensorboard" / f"seed_{seed}")
        values = [(v.tag, e.step, v.simple_value) for e in records for v in e.summary.value]
        assessed = [x for x in values if x[0] == "assembly/eval/return_normalized"]
        assert [step for _, step, _ in assessed][:6] == [64, 128, 192, 256, 320, 384]
        assert assessed[-1][2] == pytest.approx(0.6 / (1 + s))  # the hparams' score
        plugin = [v for e in records for v in e.summary.value if v.tag.startswith("_hparams_/")]
        tags = {v.tag for v in plugin}
        assert {"_hparams_/experiment", "_hparams_/session_start_info"} <= tags
        start = next(v for v in plugin if v.tag == "_hparams_/session_start_info")
        content = start.metadata.plugin_data.content
        for name in ("algo", "ppo.learning_rate", "ppo.hidden", "seed"):
            assert name.encode() in content
        assert b"rrl" in content


def test_wandb_offline_writes_a_run_per_seed_without_network(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.setenv("WANDB_API_KEY", "")  # no account: offline needs none
    sink = run_logging.WandB(tmp_path, SEEDS, {"algo": "rrl"}, "reverse-rl-test", "offline")
    sink.append(1, chunk(1), 3)
    sink.close()
    runs = sorted((tmp_path / "wandb").glob("offline-run-*"))
    assert len(runs) == 2
    for run in runs:
        assert list(run.glob("*.wandb")), sorted(p.name for p in run.iterdir())


def test_console_line_per_chunk_with_returns_losses_and_rate():
    out = io.StringIO()
    console = run_logging.Console(total=6, seeds=2, stream=out, name="runs/x")
    console.append(1, chunk(1), 3)
    console.append(4, chunk(4), 3)
    lines = out.getvalue().splitlines()
    assert len(lines) == 2
    assert lines[1].startswith("runs/x: update 6/6  steps 384")
    for word in ("ass eval 0.45", "dis eval 1", "dis return 0.4", "dis pi_loss -0.02",
                 "dis v_loss 0.5"):  # fmt: skip
        assert word in lines[1], lines[1]
    assert lines[0].endswith("- steps/s") and not lines[1].endswith("- steps/s")


def test_progress_is_plain_every_10_s_off_a_terminal_and_live_on_one():
    plain = io.StringIO()
    bar = run_logging.Progress("rrl 5", total=10, steps_per_update=128, stream=plain, live=False)
    for done in range(1, 11):
        bar.update(done, eval_return=done / 10)
    bar.close()
    lines = plain.getvalue().splitlines()
    assert len(lines) == 2  # the first report, then the last at the end (< 10 s apart)
    assert lines[0].startswith("rrl 5: 1/10 updates")
    assert lines[-1].startswith("rrl 5: 10/10 updates") and "eval 1" in lines[-1]
    assert "env steps/s" in lines[-1] and "ETA 0 s" in lines[-1]

    live = io.StringIO()
    bar = run_logging.Progress("rrl 5", total=10, steps_per_update=128, stream=live, live=True)
    for done in range(1, 4):
        bar.update(done)
    bar.close()
    assert live.getvalue().count("\r") == 3 and live.getvalue().endswith("\n")

    once = io.StringIO()  # nothing new since the last line: close adds none
    bar = run_logging.Progress("p", 2, 128, stream=once, live=False)
    bar.update(2, 0.5)
    bar.close()
    assert len(once.getvalue().splitlines()) == 1

    quiet = io.StringIO()
    bar = run_logging.Progress("q", 10, 128, stream=quiet, quiet=True, live=True)
    bar.update(5, 0.5)
    bar.close()
    assert quiet.getvalue() == ""


def test_progress_board_one_line_per_program():
    out = io.StringIO()
    board = run_logging.ProgressBoard(out, live=False, every=0.0)
    board.add("ppo-5 (+1)", total=4, steps_per_update=256)
    board.add("rrl-corrected-5", total=2, steps_per_update=128)
    board.update("ppo-5 (+1)", 1, 0.2)
    board.update("rrl-corrected-5", 1, math.nan)
    board.end("rrl-corrected-5")
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("ppo-5 (+1): 1/4 updates")
    assert lines[-1].startswith("rrl-corrected-5: 1/2 updates") and "eval -" in lines[-1]
