"""Runs saved before a field existed keep their fingerprints."""

from __future__ import annotations

import pytest

from reverse_rl.experiments.checkpoint import config_hash
from reverse_rl.experiments.config import ADDED_LATER, computed
from reverse_rl.experiments.resolve import train_config

# Made by the package before the gripper world (World.kind, the shaping weights) existed.
SAVED_HASHES = [
    ({"structure": "5", "preset": "fast"}, "e291e8794262bd79"),
    (
        {"structure": "10", "algo": "rrl", "rules": "physical", "slip": 0.2, "preset": "fast"},
        "13bca930d8c47aab",
    ),
]


@pytest.mark.parametrize(("values", "saved"), SAVED_HASHES)
def test_a_brick_run_hashes_as_before_the_new_fields(values: dict, saved: str) -> None:
    cfg = train_config(values)
    assert config_hash(cfg, cfg.world.load()) == saved


def test_the_new_fields_count_where_they_are_used() -> None:
    brick = train_config({"structure": "5", "preset": "fast"})
    gripper = train_config({"structure": "5", "preset": "fast", "world": "gripper"})
    shaped = train_config({"structure": "5", "world": "gripper", "reach_shaping": 1.0})
    assert "kind" not in computed(brick)["world"]
    assert computed(gripper)["world"]["kind"] == "gripper"
    assert computed(shaped)["world"]["reach_shaping"] == 1.0
    hashes = {config_hash(c, c.world.load()) for c in (brick, gripper, shaped)}
    assert len(hashes) == 3
    assert all(path.count(".") <= 1 for path in ADDED_LATER)
