"""The reshaped house trains exactly what the old one did.

``tests/data/identity/`` holds the metrics, final evaluations and model-file
hashes of five short fixed runs (2 updates of 2 seeds), recorded with the
trainers as they were before the rules, the learners and the experiment layer
were reorganized. The same command lines must give the same files: the metrics
and final evaluations to 1e-3 (XLA compiles for the host CPU, so bits differ
between machines; the model hashes, bitwise on the recording machine, are kept in
the data for that machine) and the same model files.
"""

from __future__ import annotations

import csv
import hashlib
from pathlib import Path

import numpy as np
import pytest

from reverse_rl import cli

DATA = Path(__file__).parent / "data" / "identity"

COMMON = ["--seeds", "2", "--checkpoint-every", "1", "--total-timesteps", "4096", "--no-progress"]
PAPER_BEFORE = ["--ppo.timeouts", "bootstrap", "--ppo.eval-on-train-env", "0"]
"""The paper preset as it was when the runs were recorded (bootstrapped time limits, no
evaluations on the training environment)."""
RUNS = {
    "ppo-paper": ["--algo", "ppo", "--structure", "5", "--preset", "paper", *PAPER_BEFORE],
    "ppo-fast": ["--algo", "ppo", "--structure", "5", "--preset", "fast"],
    "rrl-paper": ["--algo", "rrl", "--structure", "5", "--preset", "paper", *PAPER_BEFORE],
    "rrl-reference": [
        *("--algo", "rrl", "--structure", "5", "--preset", "paper", "--reversal", "reference"),
        *("--side-channel", "removals", *PAPER_BEFORE),
    ],
    "rrl-fast": ["--algo", "rrl", "--structure", "10", "--preset", "fast"],
}
"""The recorded runs, as ``rrl train`` command lines (without ``--out``)."""


ADDED = ("reversal/kept_fraction",)
"""Metrics added since the runs were recorded. The self-checking reversal keeps every
reversed step of these exactly reversible worlds, so they read 1 on every row."""


SENSITIVE = {"rrl-reference": ("assembly/losses/", "disassembly/losses/")}
"""Metrics that move more between CPUs: under the published reversal the stored actions
(relabelled by the side channel in both learners' buffers) are often masked, their
log-probabilities sit at the floor, and the losses, ratios and gradient norms moved by up
to 2% between two CPUs running the same code; they are compared to 5e-2."""


def without_added(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    """The rows without the :data:`ADDED` columns, each checked to read 1 where present."""
    out = []
    for row in rows:
        row = dict(row)
        for column in ADDED:
            if column in row:
                assert float(row.pop(column)) == 1.0, (column, row["seed"], row["update"])
        out.append(row)
    return out


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def hashes(run: Path) -> dict[str, str]:
    return {
        str(p.relative_to(run)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(run.glob("models/*/*.msgpack"))
    }


def recorded_hashes(name: str) -> dict[str, str]:
    lines = (DATA / name / "models.sha256").read_text().splitlines()
    return {path: digest for digest, path in (line.split() for line in lines)}


DEFAULT = ("ppo-paper",)
"""The runs of the default suite: the paper preset's PPO (every other program, the fast
preset's corrected Reverse RL among them, runs with -m slow; each learner's own tests keep
it in the default suite, and ``tests/test_runs.py`` checks that chunked and resumed runs
keep their bytes). Each run is a compilation of a whole program, tens of seconds on two
cores: the fast preset's Reverse RL took 22 s of the default suite's time."""


@pytest.mark.parametrize(
    "name", [n if n in DEFAULT else pytest.param(n, marks=pytest.mark.slow) for n in sorted(RUNS)]
)
def test_same_run_same_files(name: str, tmp_path: Path) -> None:
    out = tmp_path / name
    assert cli.main(["train", *RUNS[name], *COMMON, "--out", str(out)]) == 0
    want = read_csv(DATA / name / "metrics.csv")
    got = without_added(read_csv(out / "metrics.csv"))
    assert [r.keys() for r in got] == [r.keys() for r in want]
    assert [(r["seed"], r["update"]) for r in got] == [(r["seed"], r["update"]) for r in want]
    # Every metric and final evaluation agrees to 1e-3: XLA compiles for the host's
    # instruction set, so the bits of the recording machine are not every machine's.
    for g, w in zip(got, want, strict=True):
        for column, expected in w.items():
            tolerance = 1e-3
            if name in SENSITIVE and column.startswith(SENSITIVE[name]):
                tolerance = 5e-2
            np.testing.assert_allclose(float(g[column]), float(expected), rtol=tolerance,
                                       atol=tolerance,
                                       err_msg=f"{name}: {column}, seed {w['seed']}")  # fmt: skip
    evaluation = read_csv(out / "evaluation.csv")
    recorded = read_csv(DATA / name / "evaluation.csv")
    assert [(r["seed"], r["evaluated_on"]) for r in evaluation] == [
        (r["seed"], r["evaluated_on"]) for r in recorded
    ]
    for g, w in zip(evaluation, recorded, strict=True):
        for column in ("return_normalized", "episode_length", "success_rate"):
            np.testing.assert_allclose(float(g[column]), float(w[column]), rtol=1e-3, atol=1e-3)
    assert set(hashes(out)) == set(recorded_hashes(name))  # the same model files
