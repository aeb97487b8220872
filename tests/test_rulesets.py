"""Rule sets as values: lookup, hashing, and a new rule set made of the same switches."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reverse_rl.env import AssemblyEnv, DisassemblyEnv, State, make, make_env
from reverse_rl.env import rules as R
from reverse_rl.rulesets import PHYSICAL, REFERENCE, RULE_SETS, RuleSet, rule_set
from reverse_rl.structures import RULES, Structure, StructureError, load, validate

# Every switch of the published environment but its extra final disassembly step.
PROMPT = dataclasses.replace(REFERENCE, name="prompt", disassembly_extra_step=False)


def test_names_and_lookup():
    assert RULE_SETS == ("reference", "physical") and RULES is RULE_SETS
    assert R.RULE_SETS is RULE_SETS and R.RuleSet is RuleSet
    for rules in (REFERENCE, PHYSICAL):
        assert rule_set(rules.name) is rules and rule_set(rules) is rules
    assert rule_set(PROMPT) is PROMPT


@pytest.mark.parametrize("bad", ["lenient", "", "Reference", 5, None])
def test_unknown_rules_are_one_line_errors(bad):
    with pytest.raises(ValueError, match="unknown rules") as excinfo:
        rule_set(bad)
    assert "\n" not in str(excinfo.value) and "reference, physical" in str(excinfo.value)
    with pytest.raises(ValueError, match="unknown rules"):
        make_env("assembly", 5, rules=bad)


def test_rule_sets_are_frozen_and_hashable():
    with pytest.raises(dataclasses.FrozenInstanceError):
        REFERENCE.forbid_overlaps = True  # type: ignore[misc]
    assert len({REFERENCE, PHYSICAL, PROMPT, rule_set("reference")}) == 3


def test_an_env_takes_a_name_or_a_rule_set():
    by_name = AssemblyEnv(max_bricks=5, rules="physical", mask="feasible")
    by_value = AssemblyEnv(max_bricks=5, rules=PHYSICAL, mask="feasible")
    assert by_name.rules is PHYSICAL and by_name.rules.name == "physical"
    assert by_name == by_value and hash(by_name) == hash(by_value)
    assert AssemblyEnv(max_bricks=5).rules is REFERENCE
    # The env stays a static argument: equal envs share one compiled program.
    counted = []

    def f(env, x):
        counted.append(env)
        return x + 1

    g = jax.jit(f, static_argnums=0)
    g(by_name, 1)
    g(by_value, 2)
    assert len(counted) == 1


def test_the_switches():
    assert (REFERENCE.placement_needs_support, REFERENCE.forbid_overlaps) == (False, False)
    assert (PHYSICAL.placement_needs_support, PHYSICAL.forbid_overlaps) == (True, True)
    assert REFERENCE.disassembly_extra_step and not PHYSICAL.disassembly_extra_step
    assert REFERENCE.disassembly_ends(was_empty=True, is_empty=True)
    assert not REFERENCE.disassembly_ends(was_empty=False, is_empty=True)
    assert PHYSICAL.disassembly_ends(was_empty=False, is_empty=True)


def test_validation_follows_forbid_overlaps():
    goal = [None, (0, 0), (0, 2)]  # two bricks sharing studs in layer 1
    assert validate([-1, 0, 0], [-1, 0, 2], rules=PROMPT) == [
        "brick 2: overlaps brick 1 in layer 1"
    ]
    strict = dataclasses.replace(PROMPT, name="solid", forbid_overlaps=True)
    with pytest.raises(StructureError, match="not allowed under solid rules"):
        Structure.from_goal(goal, rules=strict)
    with pytest.raises(StructureError, match="unknown rules 'lenient'"):
        load("5", rules="lenient")


def play(env, params, actions):
    state, _ = env.reset(jax.random.key(0), params)
    step = jax.jit(env.step)
    out = []
    for action in actions:
        state, ts = step(state, jnp.asarray(action, dtype=jnp.int32), params)
        out.append(ts)
    return out


def test_a_new_rule_set_is_a_new_value():
    """``prompt``: reference placements (onto loose bricks too) with a physical end."""
    s = load("5")
    env, params = make("disassembly", s, rules=PROMPT)
    assert isinstance(env, DisassemblyEnv) and env.rules is PROMPT
    ends = [bool(ts.terminated) for ts in play(env, params, s.disassembly_actions())]
    assert ends == [False, False, False, True]
    env, params = make("assembly", s, rules=PROMPT, mask="feasible")
    (ts,) = play(env, params, [(3, 1, 3)])  # brick 3 onto brick 1, which is still loose
    assert bool(ts.extras["effective"])
    physical, params = make("assembly", s, rules="physical", mask="feasible")
    (ts,) = play(physical, params, [(3, 1, 3)])
    assert not bool(ts.extras["effective"])


def test_rules_run_alike_on_numpy_and_jax():
    s = load("10")
    for rules in (REFERENCE, PHYSICAL):
        env, params = make("assembly", s, rules=rules, mask="feasible")
        host_params = jax.tree.map(np.asarray, params)
        parent = np.array([-1, 0, -1, 1, -1, 3, -1, -1, 6, -1], dtype=np.int32)
        position = np.where(parent >= 0, np.array(s.position), -1).astype(np.int32)
        host = State(parent=parent, position=position, step_count=np.int32(0))
        core = jax.tree.map(jnp.asarray, host)
        for fn in (
            lambda st, p, rules=rules: R.placement_mask(st, p, rules),
            R.removal_mask,
            R.in_structure,
            lambda st, p: R.features(st),
            lambda st, p: R.has_children(st),
            env.effective_actions,
            env.action_mask,
        ):
            on_host = fn(host, host_params)
            assert isinstance(on_host, np.ndarray)
            np.testing.assert_array_equal(on_host, np.asarray(jax.jit(fn)(core, params)))
