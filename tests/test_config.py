"""The configs and their command lines: tyro's options, one-line refusals, presets, JSON."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import typing
from pathlib import Path

import pytest

from reverse_rl import __version__, cli
from reverse_rl.agents.config import ASSEMBLY_HEADS, ASSEMBLY_UPDATES, HEADS, REVERSALS, PPOConfig
from reverse_rl.errors import UsageError
from reverse_rl.experiments import config as C
from reverse_rl.experiments import presets


def flat(text: str) -> str:
    """Help text without tyro's box and line wrapping."""
    return " ".join(text.translate(str.maketrans("│╭╮╰╯─", "      ")).split())


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, list[str]]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err.strip().splitlines()


def test_choices_are_what_the_library_accepts() -> None:
    from reverse_rl.env import DIRECTIONS
    from reverse_rl.env.params import REWARD_MODES
    from reverse_rl.env.rules import MASKS
    from reverse_rl.structures import RULES

    for annotation, names in (
        (C.Rules, RULES), (C.Mask, MASKS), (C.RewardMode, REWARD_MODES),
        (C.Direction, DIRECTIONS), (C.Head, HEADS), (C.Reversal, REVERSALS),
        (C.AssemblyUpdate, ASSEMBLY_UPDATES), (C.AssemblyHead, ASSEMBLY_HEADS),
        (C.Preset, presets.PRESETS),
    ):  # fmt: skip
        assert set(typing.get_args(annotation)) == set(names), annotation


def test_help_comes_from_the_field_docstrings(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "train", "--help")
    text = flat(out)
    assert code == 0
    assert "Train PPO (on one direction) or Reverse RL" in text  # the class docstring
    assert "--structure STRUCTURE Target structure: a preset name (5, 10, 25)" in text
    assert "--preset {paper,fast}" in text and "(default: paper)" in text
    assert "--tensorboard, --no-tensorboard" in text and "--progress, --no-progress" in text
    # Nested: PPOConfig's fields as --ppo.* options, with its docstrings and defaults.
    assert "--ppo.learning-rate FLOAT Adam step size. (default: 0.0003)" in text
    assert "--ppo.hidden [INT [INT ...]]" in text and "(default: 64 64)" in text
    code, out, _ = run(capsys, "render", "--help")
    assert code == 0 and "-o OUT, --output OUT Output file: .png" in flat(out)
    code, out, _ = run(capsys, "--help")
    assert code == 0
    for name, command in cli.COMMANDS.items():
        assert f"{name} {command.summary}" in flat(out)
    assert run(capsys, "--version")[:2] == (0, f"reverse-rl {__version__}\n")


def test_nested_options_lay_over_the_preset() -> None:
    name, cfg = cli.parse(
        ["train", "--preset", "fast", "--ppo.learning-rate", "3e-4", "--ppo.hidden", "32",
         "--head", "joint", "--seeds", "3", "--total-timesteps", "1e5"]
    )  # fmt: skip
    assert name == "train"
    assert C.resolve(cfg).ppo == dataclasses.replace(
        presets.ppo_config("fast", 5), learning_rate=3e-4, hidden=(32,), total_timesteps=100_000
    )
    assert (cfg.seeds, cfg.preset, cfg.ppo.head) == (3, "fast", "joint")
    # Without options: the preset's config, for this structure and algo.
    _, cfg = cli.parse(["train", "--structure", "10", "--algo", "rrl"])
    assert cfg.ppo == presets.ppo_config("paper", 10, "rrl")
    _, cfg = cli.parse(["train", "--ppo.total-timesteps", "1_000"])
    assert C.resolve(cfg).total_timesteps == 1000


def test_resume_lays_the_command_line_over_the_saved_run(tmp_path: Path) -> None:
    saved = C.resolve(C.TrainConfig(structure="10", preset="fast", seeds=3, out=str(tmp_path)))
    (tmp_path / "config.json").write_text(json.dumps({"config": C.to_dict(saved)}))
    _, cfg = cli.parse(["train", "--resume", "--out", str(tmp_path), "--checkpoint-every", "3"])
    assert C.resolve(cfg) == dataclasses.replace(saved, resume=True, checkpoint_every=3)
    _, cfg = cli.parse(["train", "--resume", "--out", str(tmp_path), "--ppo.gamma", "0.9"])
    assert C.resolve(cfg).ppo == dataclasses.replace(saved.ppo, gamma=0.9)


BAD_COMMAND_LINES = [
    (["train", "--preset", "nope"],
     "rrl train: error: --preset: invalid choice 'nope' (choose from paper, fast)"),
    (["train", "--ppo.num-envs", "two"],
     "rrl train: error: --ppo.num-envs: invalid int value: 'two'"),
    (["train", "--total-timesteps", "1.5"], "rrl train: error: --total-timesteps: invalid value"),
    (["train", "--seeds"], "rrl train: error: --seeds: expected a value"),
    (["train", "--bogus", "1"], "rrl train: error: unrecognized arguments: --bogus 1"),
    (["train", "--head", "joint", "--ppo.head", "brick"],
     "rrl train: error: --head joint and --ppo.head brick disagree"),
    (["train", "--ppo.minibatch-size", "7"], "rrl train: error: --ppo.minibatch-size: "),
    (["train", "--structures", "random:1-3", "--preset", "fast"],
     "rrl train: error: --structures random:1-3: need 2 <= MIN <= MAX bricks"),
    (["train", "--algo", "rrl", "--structures", "random:5-6", "--preset", "fast",
      "--finetune", "100"],
     "rrl train: error: --finetune: fine-tunes in one structure's world; not with --structures"),
    (["train", "--structures", "random:5-6"],
     "rrl train: error: --structures: a structure distribution trains with the fast preset"),
    (["train", "--structures", "random:5-6", "--preset", "fast", "--algo", "rrl",
      "--reversal", "reference"], "rrl train: error: --structures: needs the corrected reversal"),
    (["train", "--structures", "5,nope.json", "--preset", "fast"],
     "rrl train: error: structure file not found: nope.json"),
    (["train", "--structures", "random:5-6", "--preset", "fast", "--ppo.network", "mlp"],
     "rrl train: error: --structures: the mlp network is built for one size"),
    (["train", "--repairs"],
     "rrl train: error: --repairs: adds repairs to Reverse RL's reversal; needs --algo rrl"),
    (["train", "--algo", "rrl", "--reversal", "reference", "--repairs"],
     "rrl train: error: --repairs: needs the corrected reversal"),
    (["reproduce", "tabel1"], "rrl reproduce: error: what: invalid choice 'tabel1'"),
    (["render"], "rrl render: error: the following arguments are required: STRUCTURE"),
    (["evaluate"], "rrl evaluate: error: the following arguments are required: --checkpoint"),
    (["play", "5", "--rules", "loose"], "rrl play: error: --rules: invalid choice 'loose'"),
    (["nope"], "rrl: error: invalid command 'nope' (choose from train, evaluate, "),
    ([], "rrl: error: choose a command: train, evaluate, "),
]  # fmt: skip


@pytest.mark.parametrize(("argv", "message"), BAD_COMMAND_LINES)
def test_bad_command_lines_are_one_line_exit_2(
    capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    code, out, err = run(capsys, *argv)
    assert (code, out) == (2, "")
    assert len(err) == 1 and err[0].startswith(message), err


def test_errors_tyro_reports_in_its_own_words_are_one_line_too(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(cli, "_event_line", lambda event: None)  # as for an unknown event
    code, _, err = run(capsys, "train", "--preset", "nope")
    assert code == 2 and len(err) == 1 and err[0].startswith("rrl train: error: ")
    assert "nope" in err[0] and "╭" not in err[0]


def test_json_round_trip_and_bad_values() -> None:
    resolved = C.resolve(C.TrainConfig(structure="10", preset="fast", seeds=2))
    assert C.from_dict(C.TrainConfig, json.loads(json.dumps(C.to_dict(resolved)))) == resolved
    odd = PPOConfig(max_grad_norm=float("inf"), hidden=(3,))
    assert C.from_dict(PPOConfig, json.loads(json.dumps(C.to_dict(odd)))) == odd
    for data, message in (
        ({"seeds": "3"}, "--seeds: expected an integer"),
        ({"tensorboard": 1}, "--tensorboard: expected true or false"),
        ({"ppo": {"hidden": [1.5]}}, "--ppo.hidden: expected a list of integers"),
        ({"preset": "c"}, "--preset: invalid choice 'c'"),
        ({"ppo": {"speed": 1}}, "unknown option --ppo.speed"),
        ({"structure": None}, "--structure: a value is required"),
    ):
        with pytest.raises(UsageError, match=message):
            C.from_dict(C.TrainConfig, data)


def test_presets() -> None:
    paper = PPOConfig(total_timesteps=100_000, timeouts="terminal", eval_on_train_env=1000)
    assert presets.ppo_config("paper", 5, "ppo", "assembly") == paper
    assert presets.ppo_config("paper", 10, "ppo", "disassembly").total_timesteps == 250_000
    assert presets.ppo_config("paper", 10, "rrl").total_timesteps == 50_000
    assert presets.env_settings("paper") == {"mask": "none", "rules": "reference"}
    fast = presets.ppo_config("fast", 5)
    fast.validate()
    assert (fast.num_envs, fast.head) == (16, "joint")
    assert fast.total_timesteps == presets.FAST_BUDGETS["ppo"]
    assert presets.ppo_config("fast", 10, "rrl").total_timesteps == presets.FAST_BUDGETS["rrl"]
    assert presets.env_settings("fast")["mask"] == "feasible"


def test_fast_rrl_budget_and_head_follow_the_size() -> None:
    # Up to 10 bricks the flat budget and the joint head: Table 1's fast runs are unchanged.
    for n in (2, 5, 10):
        assert presets.fast_rrl_budget(n) == presets.FAST_BUDGETS["rrl"] == 10_000
        assert presets.ppo_config("fast", n, "rrl").head == "joint"
    budgets = [presets.fast_rrl_budget(n) for n in (10, 15, 25, 40, 50, 100)]
    assert budgets == [10_000, 15_000, 25_000, 40_000, 50_000, 100_000]
    for n in (15, 25, 40, 100):
        ppo = presets.ppo_config("fast", n, "rrl")
        assert ppo.total_timesteps == presets.fast_rrl_budget(n)
        assert ppo.head == ("joint" if n <= presets.FAST_JOINT_MAX_BRICKS else "brick-conditioned")
        ppo.validate()
        # Direct PPO keeps its flat budget; the paper preset keeps the paper's.
        assert presets.ppo_config("fast", n, "ppo").total_timesteps == presets.FAST_BUDGETS["ppo"]
        assert presets.ppo_config("paper", n, "rrl").total_timesteps == 50_000
    rrl = presets.rrl_config("fast", "corrected", presets.ppo_config("fast", 100, "rrl"))
    assert (rrl.assembly_head, rrl.disassembly_head) == ("brick-conditioned", "brick")
    rrl.validate()
    # The preset's choice for a structure file follows its size too.
    cfg = C.resolve(C.TrainConfig(structure="25", algo="rrl", preset="fast"))
    assert cfg.total_timesteps == 25_000 and cfg.head == "joint"


def test_a_world_with_slips_gets_the_entity_network_repairs_and_a_larger_budget() -> None:
    for algo in ("rrl", "ppo"):
        exact = C.resolve(C.TrainConfig(structure="10", algo=algo, preset="fast"))
        slips = C.resolve(C.TrainConfig(structure="10", algo=algo, preset="fast", slip=0.2))
        assert exact.ppo is not None and slips.ppo is not None
        assert exact.ppo.network == "mlp" and not exact.repairs
        assert (slips.ppo.network, slips.ppo.head) == ("entity", "autoregressive")
        assert slips.repairs == (algo == "rrl")
        assert slips.ppo.eval_episodes == presets.RANDOM_WORLD_EVAL_EPISODES
    assert C.resolve(C.TrainConfig(structure="10", algo="rrl", preset="fast", slip=0.2)
                     ).total_timesteps == presets.fast_slip_rrl_budget(10) == 20_000  # fmt: skip
    # Drag alone needs no repair and keeps the exact world's learner.
    drag = C.resolve(C.TrainConfig(structure="10", algo="rrl", preset="fast", drag=0.5))
    assert drag.ppo is not None and drag.ppo.network == "mlp" and not drag.repairs
    off = C.resolve(C.TrainConfig(structure="10", algo="rrl", preset="fast", slip=0.2,
                                  repairs=False))  # fmt: skip
    assert off.repairs is False
    # The trainer is built with them: a goal-conditioned world, the reversal with repairs.
    from reverse_rl.experiments.factory import build_trainer

    trainer = build_trainer(C.TrainConfig(structure="10", algo="rrl", preset="fast", slip=0.2,
                                          finetune=4096))  # fmt: skip
    assert trainer.config.repairs and trainer.assembly_env.goal_in_obs
    assert trainer.config.finetune == 4096


def test_train_config_resolves_over_the_preset() -> None:
    cfg = C.resolve(
        C.TrainConfig(preset="fast", head="joint", seeds=3),
        {"learning_rate": 3e-4, "hidden": [32]},
    )
    assert cfg.ppo == dataclasses.replace(
        presets.ppo_config("fast", 5), head="joint", learning_rate=3e-4, hidden=(32,)
    )
    assert (cfg.mask, cfg.rules, cfg.max_steps, cfg.head) == ("feasible", "reference", 50, "joint")
    assert cfg.seed_values == (100, 200, 300)
    assert cfg.out == str(Path("runs/ppo-assembly-5-fast"))
    assert C.resolve(cfg) == cfg
    with pytest.raises(UsageError, match=r"^--ppo\.minibatch-size: "):
        C.resolve(C.TrainConfig(), {"minibatch_size": 7})
    with pytest.raises(UsageError, match=r"^--seeds: must be at least 1"):
        C.resolve(C.TrainConfig(seeds=0))
    with pytest.raises(UsageError, match=r"^--mask: invalid choice 'all'"):
        C.resolve(C.TrainConfig(mask="all"))  # type: ignore[arg-type]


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
        (["--preset", "nope"], "--preset: invalid choice 'nope' (choose from paper, fast)"),
    ):
        done = rrl("train", *argv, cwd=tmp_path)
        assert done.returncode == 2, done.stderr
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"rrl train: error: {message}")
    assert (tmp_path / "taken" / "notes.txt").read_text() == "mine"
    assert not (tmp_path / "runs").exists()


def test_parsing_imports_no_jax(tmp_path: Path) -> None:
    code = (
        "import sys, reverse_rl.cli as c\n"
        "for argv in (['train', '--preset', 'fast', '--ppo.gamma', '0.9'], ['render', '5'],\n"
        "             ['evaluate', '--checkpoint', 'x'], ['reproduce', 'table1'],\n"
        "             ['play', '10'], ['structure', '--random', '4']):\n"
        "    c.parse(argv)\n"
        "assert c.main(['train', '--preset', 'nope']) == 2\n"
        "assert c.main(['train', '--ppo.learning-rate', '-1']) == 2\n"
        "assert c.main(['train', '--structure', 'missing.json']) == 2\n"
        "sys.exit('jax' in sys.modules)"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, timeout=60)
    assert done.returncode == 0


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
