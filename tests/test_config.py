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
from reverse_rl.agents import config as A
from reverse_rl.agents.config import (
    ASSEMBLY_HEADS,
    ASSEMBLY_UPDATES,
    HEADS,
    REVERSALS,
    PPOConfig,
    RRLConfig,
    RRLSettings,
)
from reverse_rl.errors import UsageError
from reverse_rl.experiments import codec, presets, resolve
from reverse_rl.experiments import config as C
from reverse_rl.experiments.resolve import train_config
from reverse_rl.world import RewardMode, World


def flat(text: str) -> str:
    """Help text without tyro's box and line wrapping."""
    return " ".join(text.translate(str.maketrans("│╭╮╰╯─", "      ")).split())


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, list[str]]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err.strip().splitlines()


def train_cfg(*argv: str) -> C.TrainConfig:
    """The resolved config of ``rrl train ARGV``, made as ``commands.train`` makes it: the
    command line parsed once, the options it names laid over the preset's values."""
    name, parsed = cli.parse(["train", *argv])
    assert name == "train"
    given = resolve.given_paths(resolve.expand_aliases(argv))
    return train_config({path: resolve.value_at(parsed, path) for path in given})


def world(structure: str, preset: presets.Preset = presets.PAPER) -> World:
    """The world of ``structure`` resolved under ``preset``'s rules and mask."""
    return World(structure=structure).resolved(preset.rules, preset.mask)  # type: ignore[arg-type]


def sized_world(bricks: int, folder: Path) -> World:
    """The fast preset's world of a random structure of ``bricks`` bricks (a file)."""
    from reverse_rl.structures import random_structure, save

    path = folder / f"random-{bricks}.json"
    save(random_structure(bricks, seed=0), path)
    return world(str(path), presets.FAST)


def test_choices_are_what_the_library_accepts() -> None:
    from reverse_rl.env import DIRECTIONS
    from reverse_rl.env.params import REWARD_MODES
    from reverse_rl.env.rules import MASKS
    from reverse_rl.structures import RULES

    for annotation, names in (
        (C.Rules, RULES), (C.Mask, MASKS), (RewardMode, REWARD_MODES),
        (C.Direction, DIRECTIONS), (A.Head, HEADS), (A.Reversal, REVERSALS),
        (A.AssemblyUpdate, ASSEMBLY_UPDATES), (A.AssemblyHead, ASSEMBLY_HEADS),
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
    cfg = train_cfg("--preset", "fast", "--ppo.learning-rate", "3e-4", "--ppo.hidden", "32",
                    "--head", "joint", "--seeds", "3", "--total-timesteps", "1e5")  # fmt: skip
    assert cfg.ppo == dataclasses.replace(
        presets.FAST.ppo_config(world("5", presets.FAST), "ppo"),
        learning_rate=3e-4, hidden=(32,), total_timesteps=100_000,
    )  # fmt: skip
    assert (cfg.seeds, cfg.preset, cfg.ppo.head) == (3, "fast", "joint")
    # Without options: the preset's config, for this structure and algo.
    cfg = train_cfg("--structure", "10", "--algo", "rrl")
    assert cfg.ppo == presets.PAPER.ppo_config(world("10"), "rrl")
    assert cfg.rrl == presets.PAPER.rrl_settings("corrected", cfg.ppo)
    assert train_cfg("--ppo.total-timesteps", "1_000").ppo.total_timesteps == 1000


def test_a_short_name_is_its_nested_option() -> None:
    # --head is --ppo.head (one option, no longer two that may disagree) ...
    assert train_cfg("--head", "joint") == train_cfg("--ppo.head", "joint")
    assert train_cfg("--head", "joint").ppo.head == "joint"
    rrl = ("--algo", "rrl")
    assert train_cfg(*rrl, "--reversal", "reference") == train_cfg(
        *rrl, "--rrl.reversal", "reference"
    )
    assert train_cfg(*rrl, "--no-finetune-reversed") == train_cfg(
        *rrl, "--rrl.no-finetune-reversed"
    )
    assert train_cfg(*rrl, "--no-finetune-reversed").rrl.finetune_reversed is False
    blind = [*rrl, "--rules", "physical", "--slip", "0.2", "--no-repairs"]
    assert train_cfg(*blind, "--no-own-repairs") == train_cfg(*blind, "--rrl.no-own-repairs")
    assert train_cfg(*blind, "--no-own-repairs").rrl.own_repairs is False
    # ... so both given are one option given twice: the later wins, as tyro parses it.
    assert train_cfg("--head", "joint", "--ppo.head", "brick").ppo.head == "brick"
    assert train_cfg("--ppo.head", "brick", "--head", "joint").ppo.head == "joint"
    # Every short name spells out its field path, on the command line and in a sweep's values.
    for short, path in resolve.ALIASES.items():
        option = "--" + short.replace("_", "-")
        assert resolve.expand_aliases([option, f"{option}=x"]) == [
            codec.option_name(path),
            f"{codec.option_name(path)}=x",
        ]
        assert resolve.field_path(short) == path
    assert resolve.expand_aliases(["--no-repairs"]) == ["--rrl.no-repairs"]
    assert train_config({"head": "joint"}) == train_config({"ppo.head": "joint"})
    assert train_config({"algo": "rrl", "reversal": "reference"}) == train_config(
        {"algo": "rrl", "rrl.reversal": "reference"}
    )


SETTABLE_BASE = ("--structure", "5", "--algo", "rrl", "--preset", "fast")
"""The run whose every learner field is set in turn (a resolved PPOConfig and RRLSettings)."""

SETTABLE: dict[str, tuple[object, dict[str, object]]] = {
    "ppo.total_timesteps": (4096, {}),
    "ppo.num_envs": (8, {}),
    "ppo.num_steps": (64, {}),
    "ppo.minibatch_size": (256, {}),
    "ppo.update_epochs": (2, {}),
    "ppo.learning_rate": (5e-4, {}),
    "ppo.anneal_lr": (True, {}),
    "ppo.adam_eps": (1e-6, {}),
    "ppo.gamma": (0.9, {}),
    "ppo.gae_lambda": (0.8, {}),
    "ppo.clip_eps": (0.1, {}),
    "ppo.ent_coef": (0.01, {}),
    "ppo.vf_coef": (0.25, {}),
    "ppo.max_grad_norm": (1.0, {}),
    "ppo.normalize_advantages": (False, {}),
    "ppo.timeouts": ("terminal", {}),
    "ppo.eval_on_train_env": (500, {}),
    "ppo.hidden": ((16, 8), {}),
    "ppo.activation": ("relu", {}),
    "ppo.head": ("autoregressive", {}),
    # The entity networks' pointer heads are autoregressive or brick: given with one.
    "ppo.network": ("entity-studs", {"ppo.head": "autoregressive"}),
    "ppo.eval_episodes": (3, {}),
    "rrl.disassembly_head": ("factorized", {}),
    "rrl.assembly_head": ("autoregressive", {}),
    "rrl.assembly_update": ("bc", {}),
    "rrl.reversal": ("reference", {}),
    "rrl.side_channel": ("removals", {}),
    "rrl.awr_beta": (2.0, {}),
    "rrl.awr_max_weight": (5.0, {}),
    "rrl.repairs": (True, {}),
    "rrl.finetune": (4096, {}),
    "rrl.finetune_episode_steps": (20, {}),
    "rrl.finetune_reversed": (False, {}),
    "rrl.own_repairs": (True, {"rrl.finetune": 4096}),
    "rrl.potential_steps": (20, {}),
    "rrl.potential_buffer": (50_000, {}),
    "rrl.filter_threshold": (0.05, {}),
    "rrl.model_steps": (20, {}),
}
"""A value for every PPOConfig and RRLSettings field that the base run's preset would not
give it (and the options it needs beside it)."""


def _tokens(path: str, value: object) -> list[str]:
    """The command line of one option's value."""
    option = codec.option_name(path)
    if isinstance(value, bool):
        group, _, leaf = option.rpartition(".")
        return [option if value else f"{group}.no-{leaf}"]
    if isinstance(value, tuple):
        return [option, *map(str, value)]
    return [option, str(value)]


def test_every_learner_field_is_covered() -> None:
    fields = {f"ppo.{f.name}" for f in dataclasses.fields(PPOConfig)} | {
        f"rrl.{f.name}" for f in dataclasses.fields(RRLSettings)
    }
    assert set(SETTABLE) | SAC_ONLY == fields


SAC_ONLY = {"rrl.potential_shaping", "rrl.prior_filter"}
"""Fields that only a SAC assembly learner takes, so only in the gripper world, not in
this brick-world run: ``tests/test_trdrl.py`` sets them from the command line there."""


@pytest.mark.parametrize("path", sorted(SETTABLE))
def test_every_learner_field_is_settable(path: str) -> None:
    value, beside = SETTABLE[path]
    base = train_cfg(*SETTABLE_BASE)
    assert resolve.value_at(base, path) != value  # the preset would not give it
    # From the command line (rrl train --rrl.awr-beta 2 ...) ...
    argv = [*SETTABLE_BASE, *(t for p, v in beside.items() for t in _tokens(p, v))]
    cfg = train_cfg(*argv, *_tokens(path, value))
    assert resolve.value_at(cfg, path) == value
    for other, given in beside.items():
        assert resolve.value_at(cfg, other) == given
    assert cfg.rrl is not None and cfg.ppo is not None
    RRLConfig.of(cfg.rrl, cfg.ppo).validate()
    # ... and from a dict of values, as a sweep gives them (lists where TOML has arrays).
    values = {"structure": "5", "algo": "rrl", "preset": "fast", **beside,
              path: list(value) if isinstance(value, tuple) else value}  # fmt: skip
    assert train_config(values) == cfg
    # The other fields keep what the base run resolves to (the preset's for the world),
    # but for those the preset derives from the one set.
    derived = {p for p in SETTABLE if p.startswith("rrl.")} if path == "rrl.reversal" else set()
    if "ppo.head" in (path, *beside):
        derived.add("rrl.assembly_head")  # the fast preset's assembly head is the PPO head
    for other in set(SETTABLE) - {path, *beside} - derived:
        assert resolve.value_at(cfg, other) == resolve.value_at(base, other), other


def test_resume_lays_the_command_line_over_the_saved_run(tmp_path: Path) -> None:
    saved = train_config({"structure": "10", "preset": "fast", "seeds": 3, "out": str(tmp_path)})
    (tmp_path / "config.json").write_text(json.dumps({"config": codec.to_dict(saved)}))
    assert resolve.saved_config(tmp_path) == saved
    cfg = train_cfg("--resume", "--out", str(tmp_path), "--checkpoint-every", "3")
    assert cfg == dataclasses.replace(saved, resume=True, checkpoint_every=3)
    cfg = train_cfg("--resume", "--out", str(tmp_path), "--ppo.gamma", "0.9")
    assert cfg.ppo == dataclasses.replace(saved.ppo, gamma=0.9)


BAD_COMMAND_LINES = [
    (["train", "--preset", "nope"],
     "rrl train: error: --preset: invalid choice 'nope' (choose from paper, fast)"),
    (["train", "--ppo.num-envs", "two"],
     "rrl train: error: --ppo.num-envs: invalid int value: 'two'"),
    (["train", "--total-timesteps", "1.5"],
     "rrl train: error: --ppo.total-timesteps: invalid int value: '1.5'"),
    (["train", "--seeds"], "rrl train: error: --seeds: expected a value"),
    (["train", "--bogus", "1"], "rrl train: error: unrecognized arguments: --bogus 1"),
    (["train", "--structure", "5", "--structures", "random:5-6", "--preset", "fast"],
     "rrl train: error: --structure and --structures exclude each other"),
    (["train", "--out", ""], "rrl train: error: --out: an empty folder name"),
    (["train", "--out", "  "], "rrl train: error: --out: an empty folder name"),
    (["train", "--ppo.minibatch-size", "7"], "rrl train: error: --ppo.minibatch-size: "),
    (["train", "--structures", "random:1-3", "--preset", "fast"],
     "rrl train: error: --structures random:1-3: need 2 <= MIN <= MAX bricks"),
    (["train", "--algo", "rrl", "--structures", "random:5-6", "--preset", "fast",
      "--finetune", "100"],
     "rrl train: error: --rrl.finetune: fine-tunes in one structure's world; not with "
     "--structures"),
    (["train", "--structures", "random:5-6"],
     "rrl train: error: --structures: a structure distribution trains with the fast preset"),
    (["train", "--structures", "random:5-6", "--preset", "fast", "--algo", "rrl",
      "--reversal", "reference"],
     "rrl train: error: --structures: needs the corrected reversal (--rrl.reversal corrected)"),
    (["train", "--structures", "5,nope.json", "--preset", "fast"],
     "rrl train: error: structure file not found: nope.json"),
    (["train", "--structures", "random:5-6", "--preset", "fast", "--ppo.network", "mlp"],
     "rrl train: error: --structures: the mlp network is built for one size"),
    (["train", "--repairs"],
     "rrl train: error: --rrl.repairs: an option of Reverse RL; needs --algo rrl"),
    (["train", "--finetune", "100"],
     "rrl train: error: --rrl.finetune: an option of Reverse RL; needs --algo rrl"),
    (["train", "--rrl.awr-beta", "2"],
     "rrl train: error: --rrl.awr-beta: an option of Reverse RL; needs --algo rrl"),
    (["train", "--algo", "rrl", "--reversal", "reference", "--repairs"],
     "rrl train: error: --rrl.repairs: needs the corrected reversal (--rrl.reversal corrected)"),
    (["train", "--algo", "rrl", "--reversal", "reference", "--finetune", "100"],
     "rrl train: error: --rrl.finetune: needs the corrected reversal (--rrl.reversal corrected)"),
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
    resolved = train_config({"structure": "10", "preset": "fast", "seeds": 2, "algo": "rrl"})
    data = json.loads(json.dumps(codec.to_dict(resolved)))
    assert codec.from_dict(C.TrainConfig, data) == resolved
    odd = PPOConfig(max_grad_norm=float("inf"), hidden=(3,))
    assert codec.from_dict(PPOConfig, json.loads(json.dumps(codec.to_dict(odd)))) == odd
    for data, message in (
        ({"seeds": "3"}, "--seeds: expected an integer"),
        ({"tensorboard": 1}, "--tensorboard: expected true or false"),
        ({"ppo": {"hidden": [1.5]}}, "--ppo.hidden: expected a list of integers"),
        ({"preset": "c"}, "--preset: invalid choice 'c'"),
        ({"ppo": {"speed": 1}}, "unknown option --ppo.speed"),
        ({"rrl": {"awr_beta": "hot"}}, "--rrl.awr-beta: expected a number"),
        ({"world": {"structure": None}}, "--structure: a value is required"),
        ({"structure": "5"}, "unknown option --structure"),  # the world's, nested in JSON
    ):
        with pytest.raises(UsageError, match=message):
            codec.from_dict(C.TrainConfig, data)
    # Values by field path (a sweep's) name the world's fields without "world.".
    for values, message in (
        ({"structure": None}, "--structure: a value is required"),
        ({"slip": "x"}, "--slip: expected a number"),
        ({"ppo.speed": 1}, "unknown option --ppo.speed"),
        ({"ppo": 1, "ppo.gamma": 0.9}, "--ppo: a table of options"),
    ):
        with pytest.raises(UsageError, match=message):
            train_config(values)
    assert codec.option_name("world.max_steps") == "--max-steps"
    assert codec.option_name("rrl.awr_beta") == "--rrl.awr-beta"


def test_presets() -> None:
    paper_preset, fast_preset = presets.PAPER, presets.FAST
    assert dict(presets.PRESETS) == {"paper": paper_preset, "fast": fast_preset}
    assert presets.preset("fast") is fast_preset
    with pytest.raises(ValueError, match="unknown preset 'nope'"):
        presets.preset("nope")
    paper = PPOConfig(total_timesteps=100_000, timeouts="terminal", eval_on_train_env=1000)
    assert paper_preset.ppo_config(world("5"), "ppo") == paper
    assert paper_preset.ppo_config(world("10"), "ppo").total_timesteps == 250_000
    assert paper_preset.ppo_config(world("10"), "rrl").total_timesteps == 50_000
    assert (paper_preset.mask, paper_preset.rules) == ("none", "reference")
    fast = fast_preset.ppo_config(world("5", fast_preset))
    fast.validate()
    assert (fast.num_envs, fast.head) == (16, "joint")
    assert fast.total_timesteps == presets.FAST_BUDGETS["ppo"]
    ten = world("10", fast_preset)
    assert fast_preset.ppo_config(ten, "rrl").total_timesteps == presets.FAST_BUDGETS["rrl"]
    assert (fast_preset.mask, fast_preset.rules) == ("feasible", "reference")
    with pytest.raises(ValueError, match="unknown algo"):
        fast_preset.ppo_config(ten, "sac")
    # The fast preset pads structures to 10 bricks (5 and 10 share a program); paper does not.
    assert [fast_preset.pad(n) for n in (2, 5, 10, 25)] == [10, 10, 10, 25]
    assert [paper_preset.pad(n) for n in (2, 5, 10, 25)] == [2, 5, 10, 25]
    # Reverse RL's settings: the preset's corrected learners, or the published ones.
    assert paper_preset.rrl_settings("reference", paper) == presets.PUBLISHED_RRL
    assert fast_preset.rrl_settings("reference", fast) == presets.PUBLISHED_RRL
    corrected = fast_preset.rrl_settings("corrected", fast)
    assert (corrected.assembly_update, corrected.disassembly_head) == ("awr", "brick")
    assert corrected.assembly_head == fast.head
    RRLConfig.of(corrected, fast).validate()


def test_gripper_reverse_rl_shapes_its_disassembly_and_fine_tunes_by_default() -> None:
    base = {"world": "gripper", "algo": "rrl", "structure": "5", "preset": "fast"}
    cfg = train_config(base)
    assert cfg.rrl is not None and cfg.ppo is not None
    steps = presets.GRIPPER_BUDGETS["rrl"]
    assert (cfg.world.reach_shaping, cfg.world.carry_shaping) == (1.0, 1.0)
    assert (cfg.ppo.total_timesteps, cfg.ppo.ent_coef) == (steps, 0.01)
    assert cfg.rrl.finetune == round(steps * presets.GRIPPER_FINETUNE_SHARE)
    assert cfg.rrl.finetune_episode_steps == 0  # the gripper world's own time limit
    assert resolve.resolve(cfg) == cfg
    # Fine-tuning follows the budget given, so a short run stays short.
    short = train_config({**base, "total_timesteps": 30_000})
    assert short.rrl is not None and short.rrl.finetune == 10_000
    # What is given stays: one weight, no fine-tuning (and then the brick world's cut).
    given = train_config({**base, "reach_shaping": 0.0, "finetune": 0})
    assert given.rrl is not None
    assert (given.world.reach_shaping, given.world.carry_shaping) == (0.0, 1.0)
    assert (given.rrl.finetune, given.rrl.finetune_episode_steps) == (0, 50)
    # The other updates do not fine-tune by default (SAC refuses it); direct learners
    # are not shaped.
    for update in ("bc", "sac"):
        other = train_config({**base, "rrl.assembly_update": update})
        assert other.rrl is not None and other.rrl.finetune == 0
    direct = train_config({**base, "algo": "ppo"})
    assert (direct.world.reach_shaping, direct.world.carry_shaping) == (0.0, 0.0)
    # The brick world has no shaping to give.
    brick = train_config({"algo": "rrl", "structure": "5", "preset": "fast"})
    assert brick.rrl is not None and brick.rrl.finetune == 0
    assert brick.world.reach_shaping == 0.0


def test_fast_rrl_budget_and_head_follow_the_size(tmp_path: Path) -> None:
    fast_preset = presets.FAST
    # Up to 10 bricks the flat budget and the joint head: Table 1's fast runs are unchanged.
    for n in (2, 5, 10):
        assert presets.fast_rrl_budget(n) == presets.FAST_BUDGETS["rrl"] == 10_000
        assert fast_preset.ppo_config(sized_world(n, tmp_path), "rrl").head == "joint"
    budgets = [presets.fast_rrl_budget(n) for n in (10, 15, 25, 40, 50, 100)]
    assert budgets == [10_000, 15_000, 25_000, 40_000, 50_000, 100_000]
    for n in (15, 25, 40, 100):
        sized = sized_world(n, tmp_path)
        ppo = fast_preset.ppo_config(sized, "rrl")
        assert ppo.total_timesteps == presets.fast_rrl_budget(n)
        assert ppo.head == ("joint" if n <= presets.FAST_JOINT_MAX_BRICKS else "brick-conditioned")
        assert ppo.head == presets.fast_head(n)
        ppo.validate()
        # Direct PPO keeps its flat budget; the paper preset keeps the paper's.
        assert fast_preset.ppo_config(sized, "ppo").total_timesteps == presets.FAST_BUDGETS["ppo"]
        assert presets.PAPER.ppo_config(sized, "rrl").total_timesteps == 50_000
    ppo = fast_preset.ppo_config(sized_world(100, tmp_path), "rrl")
    rrl = fast_preset.rrl_settings("corrected", ppo)
    assert (rrl.assembly_head, rrl.disassembly_head) == ("brick-conditioned", "brick")
    RRLConfig.of(rrl, ppo).validate()
    # The preset's choice for a structure file follows its size too.
    cfg = train_config({"structure": "25", "algo": "rrl", "preset": "fast"})
    assert cfg.ppo is not None and cfg.rrl is not None
    assert cfg.ppo.total_timesteps == 25_000 and cfg.ppo.head == "joint"
    assert cfg.rrl.assembly_head == "joint"
    path = tmp_path / "random-40.json"
    cfg = train_config({"structure": str(path), "algo": "rrl", "preset": "fast"})
    assert cfg.ppo is not None and cfg.rrl is not None
    assert (cfg.ppo.total_timesteps, cfg.ppo.head) == (40_000, "brick-conditioned")
    assert cfg.rrl.assembly_head == "brick-conditioned"


def repairs(cfg: C.TrainConfig) -> bool:
    """Whether the run's reversal makes repairs (direct PPO has no reversal)."""
    return cfg.rrl is not None and cfg.rrl.repairs


def test_a_world_with_slips_gets_the_entity_network_repairs_and_a_larger_budget() -> None:
    ten = {"structure": "10", "preset": "fast"}
    for algo in ("rrl", "ppo"):
        exact = train_config({**ten, "algo": algo})
        slips = train_config({**ten, "algo": algo, "slip": 0.2})
        assert exact.ppo is not None and slips.ppo is not None
        assert exact.ppo.network == "mlp" and not repairs(exact)
        assert (slips.ppo.network, slips.ppo.head) == ("entity", "autoregressive")
        assert repairs(slips) == (algo == "rrl")
        assert (slips.rrl is None) == (algo == "ppo")
        assert slips.ppo.eval_episodes == presets.RANDOM_WORLD_EVAL_EPISODES
    slips = train_config({**ten, "algo": "rrl", "slip": 0.2})
    assert slips.ppo is not None
    assert slips.ppo.total_timesteps == presets.fast_slip_rrl_budget(10) == 20_000
    # Drag alone needs no repair and keeps the exact world's learner.
    drag = train_config({**ten, "algo": "rrl", "drag": 0.5})
    assert drag.ppo is not None and drag.ppo.network == "mlp" and not repairs(drag)
    assert drag.ppo.eval_episodes == presets.RANDOM_WORLD_EVAL_EPISODES
    off = train_config({**ten, "algo": "rrl", "slip": 0.2, "repairs": False})
    assert off.rrl is not None and off.rrl.repairs is False
    # The trainer is built with them: a goal-conditioned world, the reversal with repairs.
    from reverse_rl.experiments.factory import build_trainer

    trainer = build_trainer(train_config({**ten, "algo": "rrl", "slip": 0.2, "finetune": 4096}))
    assert trainer.config.repairs and trainer.assembly_env.goal_in_obs
    assert trainer.config.finetune == 4096
    # Only a resolved config (train_config's) builds a trainer.
    with pytest.raises(ValueError, match="needs a resolved config"):
        build_trainer(C.TrainConfig(world=World(structure="10", slip=0.2), algo="rrl"))


def test_train_config_resolves_over_the_preset() -> None:
    cfg = train_config({"preset": "fast", "head": "joint", "seeds": 3,
                        "ppo.learning_rate": 3e-4, "ppo.hidden": [32]})  # fmt: skip
    assert cfg.ppo == dataclasses.replace(
        presets.FAST.ppo_config(world("5", presets.FAST)), head="joint", learning_rate=3e-4,
        hidden=(32,),
    )  # fmt: skip
    assert cfg.world == World(structure="5", rules="reference", mask="feasible", max_steps=50)
    assert cfg.ppo.head == "joint" and cfg.rrl is None
    assert cfg.seed_values == (100, 200, 300)
    assert cfg.out == str(Path("runs/ppo-assembly-5-fast"))
    assert resolve.resolve(cfg) == cfg
    # A TrainConfig made by hand resolves as its values do.
    by_hand = C.TrainConfig(world=World(structure="10"), algo="rrl", preset="fast", seeds=2)
    assert resolve.resolve(by_hand) == train_config(
        {"structure": "10", "algo": "rrl", "preset": "fast", "seeds": 2}
    )
    assert resolve.resolve(resolve.resolve(by_hand)) == resolve.resolve(by_hand)
    with pytest.raises(UsageError, match=r"^--ppo\.minibatch-size: "):
        train_config({"ppo.minibatch_size": 7})
    with pytest.raises(UsageError, match=r"^--seeds: must be at least 1"):
        train_config({"seeds": 0})
    with pytest.raises(UsageError, match=r"^--mask: invalid choice 'all'"):
        train_config({"mask": "all"})
    with pytest.raises(UsageError, match=r"^--structure and --structures exclude each other"):
        train_config({"structure": "5", "structures": "random:5-6", "preset": "fast"})
    with pytest.raises(UsageError, match=r"^--out: an empty folder name"):
        train_config({"out": ""})
    with pytest.raises(UsageError, match=r"^--rrl\.awr-beta: an option of Reverse RL"):
        train_config({"rrl.awr_beta": 2.0})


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
