"""Fault injection: killed runs resume to the same bytes, damage is named, one writer.

One uninterrupted run is the reference. A second run of the same command is killed
again and again, each time at another point of its life (paused inside a checkpoint
write while a second writer is refused, then SIGKILLed; inside a checkpoint's sidecar
write; inside a model write; at a random moment), and resumed after each kill; it ends
with the reference's bytes. Flipped bytes in every kind of run file are named.

Every run is a child process (``python -m reverse_rl``) sharing one compilation cache
(the test session's, where there is one), so only the reference compiles; the hook
that stops a write is ``io.FAULT_VARIABLE``.
"""

from __future__ import annotations

import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from reverse_rl import cli
from reverse_rl.errors import UsageError
from reverse_rl.experiments import lock, metrics_csv
from reverse_rl.experiments.checkpoint import Checkpoint, load_policy
from reverse_rl.experiments.integrity import DamagedFile, read_sealed
from reverse_rl.experiments.resolve import saved_config
from reverse_rl.experiments.runs import load_structure
from reverse_rl.io import FAULT_VARIABLE

ARGS = ["--structure", "5", "--preset", "fast", "--seeds", "2", "--total-timesteps", "6144",
        "--checkpoint-every", "1", "--no-progress", "--quiet"]  # fmt: skip
"""3 updates of 2 seeds (rollouts of 16 x 128 steps), a checkpoint after each."""
COMPARED = ("metrics.csv", "models/last/assembly.msgpack", "models/best/assembly.msgpack")


def _env(cache: Path, fault: str | None = None) -> dict[str, str]:
    env = dict(os.environ)
    env.pop(FAULT_VARIABLE, None)
    env.update(JAX_COMPILATION_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
               JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")  # fmt: skip
    if fault is not None:
        env[FAULT_VARIABLE] = fault
    return env


def _start(
    out: Path, cache: Path, fault: str | None = None, resume: bool = False
) -> subprocess.Popen[str]:
    argv = (
        ["train", "--resume", "--out", str(out)] if resume else ["train", *ARGS, "--out", str(out)]
    )
    return subprocess.Popen([sys.executable, "-m", "reverse_rl", *argv], env=_env(cache, fault),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip


def _killed(proc: subprocess.Popen[str]) -> str:
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == -signal.SIGKILL, err
    return err


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The uninterrupted run and the compilation cache it filled: the session's (where
    the same program, the fast preset's one-update chunk of 2 seeds, may already be)."""
    root = tmp_path_factory.mktemp("faults")
    session = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    cache, out = (Path(session) if session else root / "cache"), root / "reference"
    proc = _start(out, cache)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    return out, cache


# Five processes in turn, each loading JAX and its programs: minutes on a loaded 2-core
# machine. The default suite keeps resuming after Ctrl-C (test_runs) and the refusals here.
@pytest.mark.slow
def test_killed_anywhere_resumes_to_the_same_bytes_with_one_writer(
    reference: tuple[Path, Path], tmp_path: Path
) -> None:
    ref, cache = reference
    out = tmp_path / "run"
    # Paused inside the second checkpoint write (update 1), holding the folder's lock.
    first = _start(out, cache, fault="pause:latest.msgpack:2")
    assert first.stderr is not None
    lines = iter(first.stderr.readline, "")
    assert any(line.startswith("test fault: paused writing") for line in lines)
    second = _start(out, cache, resume=True)
    _, err = second.communicate(timeout=300)
    assert second.returncode == 2 and f"is being written by process {first.pid}" in err, err
    assert len(err.strip().splitlines()) == 1
    first.kill()
    first.communicate(timeout=60)
    assert list(out.glob("checkpoints/.*.tmp")), "the killed write left its temporary"

    # Killed while writing a sidecar (its checkpoint is incomplete: the previous one is
    # used), while writing a model, and at a random moment; resumed after each.
    delay = random.Random(0).uniform(2.0, 10.0)
    errors = []
    for fault in ("kill:latest.json:1", "kill:assembly.msgpack:2", None):
        proc = _start(out, cache, fault=fault, resume=True)
        if fault is None:
            time.sleep(delay)
            proc.kill()
            errors.append(proc.communicate(timeout=60)[1])
        else:
            errors.append(_killed(proc))
        assert "Traceback" not in errors[-1], errors[-1]
    assert "resuming from" in errors[0] and "update 0" in errors[0], errors[0]
    # The checkpoint whose sidecar was cut is passed over, and named.
    assert "latest.msgpack is damaged or incomplete" in errors[1], errors[1]
    assert "resuming from" in errors[1] and "previous.msgpack" in errors[1], errors[1]
    resumed = _start(out, cache, resume=True)
    _, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err
    assert "taking over the lock" in err and "resuming from" in err
    assert not list(out.rglob("*.tmp")) and not (out / lock.LOCK_NAME).exists()
    for name in COMPARED:
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name


def test_a_second_ctrl_c_inside_a_checkpoint_write_stops_in_one_line(
    reference: tuple[Path, Path], tmp_path: Path
) -> None:
    out = tmp_path / "run"
    proc = _start(out, reference[1], fault="pause:latest.msgpack:2")
    assert proc.stderr is not None
    lines = iter(proc.stderr.readline, "")
    assert any(line.startswith("test fault: paused writing") for line in lines)
    proc.send_signal(signal.SIGINT)  # the first: stop after this chunk
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)  # the second: at once, inside the write
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == (
        f"rrl train: stopped at once; continue with: rrl train --resume --out {out}"
    )
    assert not list(out.rglob("*.tmp")) and not (out / lock.LOCK_NAME).exists()
    cfg = saved_config(out)
    assert cfg is not None
    found = Checkpoint.of(out / "checkpoints/latest.msgpack", cfg, load_structure(cfg)).find()
    assert found.update == 0  # the checkpoint before the write, complete


def test_a_stale_lock_is_taken_over_and_a_live_one_refused(tmp_path: Path) -> None:
    (tmp_path / lock.LOCK_NAME).write_text("999999999 nowhere\n")  # a holder long gone
    with lock.hold(tmp_path) as path:
        assert path.read_text().split()[0] == str(os.getpid())
        refused = pytest.raises(UsageError, match=f"being written by process {os.getpid()}")
        with refused, lock.hold(tmp_path):
            pass
    assert not path.exists()


def _flip(path: Path, at: int) -> None:
    data = bytearray(path.read_bytes())
    data[at % len(data)] ^= 0x01
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    "name",
    [
        "checkpoints/latest.msgpack",
        "checkpoints/latest.json",
        "models/last/assembly.msgpack",
        "models/best/assembly.json",
        "metrics.csv",
        "config.json",
    ],
)
def test_a_flipped_byte_is_named(reference: tuple[Path, Path], tmp_path: Path, name: str) -> None:
    run = tmp_path / "run"
    shutil.copytree(reference[0], run)
    target = run / name
    _flip(target, random.Random(name).randrange(target.stat().st_size))
    cfg = saved_config(run) if name != "config.json" else saved_config(reference[0])
    assert cfg is not None
    checkpoint = Checkpoint.of(run / "checkpoints/latest.msgpack", cfg, load_structure(cfg))
    with pytest.raises(UsageError, match=re.escape(str(target))):
        if name.startswith("checkpoints/"):
            checkpoint.find()
        elif name.startswith("models/"):
            load_policy(target.with_suffix(".msgpack"))
        elif name == "metrics.csv":
            found = checkpoint.find()
            metrics_csv.restore(target, found.update, found.info["metrics"])
        else:
            read_sealed(target, "the run's config")
    if name.startswith("checkpoints/"):  # a resume falls back to the previous checkpoint
        found = checkpoint.find(fallback=True)
        assert found.path.name == "previous.msgpack" and found.update == 2
        assert str(target) in found.skipped[0]


def test_evaluate_and_resume_name_the_damaged_file(
    reference: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    shutil.copytree(reference[0], run)
    model = run / "models/last/assembly.msgpack"
    _flip(model, 100)
    assert cli.main(["evaluate", "--checkpoint", str(model), "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"rrl evaluate: error: {model} is damaged or incomplete: its sha256 differs "\
        "from the one in assembly.json"  # fmt: skip
    metrics = run / "metrics.csv"
    metrics.write_bytes(metrics.read_bytes()[:50] + b"\xff\xfe" + metrics.read_bytes()[52:])
    assert cli.main(["train", "--resume", "--out", str(run)]) == 2  # before anything compiles
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"rrl train: error: {metrics} is damaged")
    metrics.unlink()
    assert cli.main(["train", "--resume", "--out", str(run)]) == 2
    assert f"{metrics} is missing" in capsys.readouterr().err


def test_damaged_json_is_refused_in_one_line(tmp_path: Path) -> None:
    (tmp_path / "a.json").write_bytes(b'{"x": 1, \xff')
    with pytest.raises(DamagedFile, match="is damaged: cannot read it as JSON"):
        read_sealed(tmp_path / "a.json", "a file")
