"""Target structures: presets, forms, files, geometry, random generation, and every fault."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from reverse_rl.structures import (
    BRICK_WIDTH,
    NUM_POSITIONS,
    PRESETS,
    Structure,
    StructureError,
    dumps,
    find_overlaps,
    geometry,
    load,
    random_structure,
    save,
    validate,
)

SETTINGS = settings(max_examples=25, deadline=None, database=None)
EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "structures"

# Written out again from reference/README.md, so a typo in the package cannot hide.
REFERENCE_PRESETS = {
    "5": [None, (0, 2), (0, 6), (1, 3), (2, 5)],
    "10": [None, (0, 2), (0, 6), (1, 3), (2, 5), (3, 1), (3, 6), (4, 6), (6, 1), (7, 2)],
    "25": [
        None, (0, 1), (0, 5), (1, 1), (1, 5), (2, 5), (3, 1), (3, 5), (4, 5), (5, 5), (6, 1),
        (7, 1), (8, 1), (9, 1), (9, 5), (10, 3), (12, 3), (14, 3), (15, 5), (16, 1), (16, 5),
        (17, 1), (18, 5), (19, 5), (20, 5),
    ],
}  # fmt: skip


def one_line_error(excinfo: pytest.ExceptionInfo[StructureError]) -> str:
    message = str(excinfo.value)
    assert message and "\n" not in message, message
    return message


# -- presets and forms -----------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(REFERENCE_PRESETS))
def test_presets_are_the_references(name):
    assert PRESETS[name] == REFERENCE_PRESETS[name]
    structure = load(name)
    assert structure.goal() == REFERENCE_PRESETS[name]
    assert structure.n_bricks == int(name)
    assert structure.parent[0] == -1 and structure.position[0] == -1


def test_array_and_list_forms_agree():
    goal = REFERENCE_PRESETS["10"]
    array = np.array([[-1, -1]] + [list(g) for g in goal[1:]], dtype=np.int64)
    from_array = Structure.from_goal(array)
    from_list = Structure.from_goal(goal)
    from_minus_one = Structure.from_goal([[-1, -1]] + [list(g) for g in goal[1:]])
    assert from_array == from_list == from_minus_one
    assert from_list.as_array().shape == (10, 2)
    assert from_list.as_array().dtype == np.int32
    np.testing.assert_array_equal(from_list.as_array(), array)
    assert Structure.from_goal(from_list.as_array()) == from_list
    assert load(array) == from_list and load(goal) == from_list


def test_connections_form_equals_goal_form():
    goal = REFERENCE_PRESETS["5"]
    conns = [(b, *goal[b]) for b in range(1, len(goal))]
    assert Structure.from_connections(5, reversed(conns)) == Structure.from_goal(goal)


# -- files -----------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".json", ".toml"])
@pytest.mark.parametrize("name", sorted(REFERENCE_PRESETS))
def test_file_round_trip(tmp_path, name, suffix):
    structure = load(name)
    path = tmp_path / f"s{suffix}"
    save(structure, path)
    again = load(path)
    assert again == structure and again.name == structure.name == f"{name} bricks"
    text = dumps(structure, suffix.lstrip("."))
    assert path.read_text() == text
    parsed = json.loads(text) if suffix == ".json" else tomllib.loads(text)
    assert Structure.from_goal(parsed["goal"]).goal() == structure.goal()
    assert parsed["name"] == structure.name


def test_round_trip_keeps_random_structures_and_unnamed_files_take_the_stem(tmp_path):
    structure = random_structure(17, seed=4)
    for suffix in (".json", ".toml"):
        save(structure, tmp_path / f"r{suffix}")
        assert load(tmp_path / f"r{suffix}") == structure
    (tmp_path / "plain.json").write_text(json.dumps({"goal": [None, [0, 3]]}))
    assert load(tmp_path / "plain.json").name == "plain"


def test_toml_connections_form(tmp_path):
    path = tmp_path / "tower.toml"
    path.write_text(
        'name = "t"\nbricks = 3\n'
        "[[connections]]\nbrick = 2\nparent = 1\nposition = 3\n"
        "[[connections]]\nbrick = 1\nparent = 0\nposition = 3\n"
    )
    assert load(path) == Structure.from_goal([None, (0, 3), (1, 3)], name="t")


def test_example_files_load():
    files = sorted(EXAMPLES.iterdir())
    names = {f.name for f in files}
    assert {"5.json", "10.json", "25.toml", "arch.json"} <= names
    for name in ("5", "10", "25"):
        assert load(next(f for f in files if f.stem == name)) == load(name)
    assert "connections" in json.loads((EXAMPLES / "arch.json").read_text())
    for f in files:
        assert load(f, rules="physical").n_bricks >= 2


# -- geometry --------------------------------------------------------------------------------


@pytest.mark.parametrize("p", range(NUM_POSITIONS))
def test_position_is_an_offset_of_p_minus_3(p):
    s = Structure.from_goal([None, (0, p), (1, p)])
    assert s.layers().tolist() == [0, 1, 2]
    assert s.offsets().tolist() == [0, p - 3, 2 * (p - 3)]


def test_small_presets_have_no_overlaps():
    for name in REFERENCE_PRESETS:
        assert load(name).overlaps() == []
    assert load("5").layers().tolist() == [0, 1, 1, 2, 2]
    assert load("5").offsets().tolist() == [0, -1, 3, -1, 5]


def test_25_is_a_running_bond_wall_of_8_layers_with_two_windows():
    s = load("25")
    layers, x = s.layers(), s.offsets()
    assert layers.max() + 1 == 8
    assert s.overlaps() == []
    rows = {layer: sorted(x[layers == layer].tolist()) for layer in range(8)}
    assert [len(rows[k]) for k in range(8)] == [1, 2, 3, 4, 5, 3, 4, 3]
    for layer, row in rows.items():
        gaps = [b - a - BRICK_WIDTH for a, b in itertools.pairwise(row)]
        shift = (row[0] - rows[layer - 1][0]) % BRICK_WIDTH if layer else 2
        if layer == 5:
            # Not quite gap-free (as reference/README.md says): bricks 15, 16, 17
            # stand straight on 10, 12, 14, leaving two one-brick windows.
            assert gaps == [4, 4] and shift == 0
            assert [s.parent[b] for b in (15, 16, 17)] == [10, 12, 14]
        else:
            # A closed row, half a brick (2 studs) shifted from the row below.
            assert gaps == [0] * (len(row) - 1) and shift == 2, (layer, row)


def test_geometry_and_overlaps():
    layer, x = geometry([-1, 0, 0, 1], [-1, 0, 2, 6])
    assert layer.tolist() == [0, 1, 1, 2] and x.tolist() == [0, -3, -1, 0]
    assert find_overlaps([-1, 0, 0, 1], [-1, 0, 2, 6]) == [(1, 2)]
    assert find_overlaps([-1, 0, 0], [-1, 0, 4]) == []  # exactly a brick apart: touching


def test_assembly_order_is_parent_first():
    randoms = [random_structure(40, seed=k) for k in range(3)]
    for s in [load(n) for n in REFERENCE_PRESETS] + randoms:
        order = s.assembly_order()
        assert sorted(order) == list(range(1, s.n_bricks))
        seen = {0}
        for b in order:
            assert s.parent[b] in seen
            seen.add(b)
        assert s.assembly_actions() == [(b, s.parent[b], s.position[b]) for b in order]
        assert s.disassembly_actions() == s.assembly_actions()[::-1]


def test_children():
    s = load("10")
    assert s.children(0) == [1, 2] and s.children(3) == [5, 6] and s.children(9) == []


# -- random structures -----------------------------------------------------------------------


@SETTINGS
@given(n=st.integers(2, 60), seed=st.integers(0, 2**31 - 1))
def test_random_structure_is_valid_and_seeded(n, seed):
    s = random_structure(n, seed=seed)
    assert s.n_bricks == n
    assert validate(s.parent, s.position, rules="physical") == []
    assert s.overlaps() == []
    assert random_structure(n, seed=seed) == s
    assert random_structure(n, seed=np.random.default_rng(seed)) == s


def test_random_structures_differ_by_seed():
    assert len({random_structure(12, seed=k).goal().__repr__() for k in range(10)}) > 5


@pytest.mark.parametrize("n", [1, 0, -3, True, 2.5])
def test_random_structure_needs_two_bricks(n):
    with pytest.raises(StructureError) as excinfo:
        random_structure(n)
    assert "at least 2 bricks" in one_line_error(excinfo)


# -- every fault, one line naming the brick --------------------------------------------------

GOAL_FAULTS = [
    ("base not brick 0", [(1, 2), None, (0, 3)], 0, "base"),
    ("base with a parent", [(0, 1), (0, 2)], 0, "base"),
    ("base with a position only", [(-1, 3), (0, 2)], 0, "base"),
    ("brick without parent", [None, None, (0, 1)], 1, "no parent"),
    ("parent out of range", [None, (5, 1)], 1, "parent 5 out of range"),
    ("negative parent", [None, (0, 2), (-2, 1)], 2, "parent -2 out of range"),
    ("self parent", [None, (0, 1), (2, 2)], 2, "own parent"),
    ("two-cycle", [None, (2, 1), (1, 1)], 1, "cycle"),
    ("three-cycle off the base", [None, (0, 3), (4, 1), (2, 1), (3, 1)], 2, "cycle"),
    ("position too large", [None, (0, 7)], 1, "position 7 out of range"),
    ("negative position", [None, (0, 3), (1, -1)], 2, "position -1 out of range"),
    ("same slot", [None, (0, 1), (0, 1)], 2, "position 1 on brick 0 is taken by brick 1"),
    ("float parent", [None, (0.0, 2)], 1, "parent must be an integer"),
    ("bool position", [None, (0, True)], 1, "position must be an integer"),
    ("string parent", [None, ("0", 2)], 1, "parent must be an integer"),
    ("three numbers", [None, (0, 2, 1)], 1, "expected (parent, position)"),
    ("a number for a row", [None, 3], 1, "expected (parent, position)"),
]


@pytest.mark.parametrize(
    ("case", "goal", "brick", "fault"), GOAL_FAULTS, ids=[c[0] for c in GOAL_FAULTS]
)
def test_goal_faults(case, goal, brick, fault):
    with pytest.raises(StructureError) as excinfo:
        Structure.from_goal(goal)
    message = one_line_error(excinfo)
    assert message.startswith(f"brick {brick}:"), message
    assert fault in message, message


CONNECTION_FAULTS = [
    ("two parents", 3, [(1, 0, 2), (2, 0, 3), (2, 1, 3)], 2, "has 2 parents"),
    ("no parent", 3, [(1, 0, 2)], 2, "has 0 parents"),
    ("id out of range", 3, [(1, 0, 2), (2, 0, 3), (7, 0, 1)], 7, "out of range"),
    ("negative id", 3, [(1, 0, 2), (-1, 0, 3)], -1, "out of range"),
    ("base with a parent", 3, [(0, 1, 2), (1, 0, 2), (2, 0, 3)], 0, "base"),
    ("parent out of range", 3, [(1, 0, 2), (2, 9, 3)], 2, "parent 9 out of range"),
    ("non-integer id", 3, [(1, 0, 2), ("2", 0, 3)], None, "must be an integer"),
]


@pytest.mark.parametrize(
    ("case", "n", "conns", "brick", "fault"),
    CONNECTION_FAULTS,
    ids=[c[0] for c in CONNECTION_FAULTS],
)
def test_connection_faults(case, n, conns, brick, fault):
    with pytest.raises(StructureError) as excinfo:
        Structure.from_connections(n, conns)
    message = one_line_error(excinfo)
    if brick is not None:
        assert message.startswith(f"brick {brick}:"), message
    assert fault in message, message


MALFORMED = [[None], [], "abc", 5, {"a": 1}, np.zeros((3, 3), int), np.zeros((3, 2))]


@pytest.mark.parametrize("goal", MALFORMED)
def test_malformed_goals(goal):
    with pytest.raises(StructureError) as excinfo:
        Structure.from_goal(goal)
    one_line_error(excinfo)


def test_overlap_is_a_warning_under_reference_and_an_error_under_physical():
    goal = [None, (0, 0), (0, 2)]  # offsets -3 and -1: two studs shared in layer 1
    s = Structure.from_goal(goal)
    assert s.overlaps() == [(1, 2)]
    warnings = validate(s.parent, s.position, rules="reference")
    assert warnings == ["brick 2: overlaps brick 1 in layer 1"]
    with pytest.raises(StructureError) as excinfo:
        Structure.from_goal(goal, rules="physical")
    message = one_line_error(excinfo)
    assert message.startswith("brick 2:") and "overlaps brick 1" in message
    assert "physical" in message


def test_unknown_rules():
    with pytest.raises(StructureError) as excinfo:
        load("5", rules="lenient")
    assert "lenient" in one_line_error(excinfo)


# -- bad files -------------------------------------------------------------------------------

BAD_FILES = [
    ("bad.json", "{not json", "cannot be read"),
    ("bad.toml", "goal = [", "cannot be read"),
    ("list.json", "[null, [0, 2]]", "must hold a table"),
    ("empty.json", "{}", "must have 'goal' or 'connections'"),
    ("both.json", '{"goal": [null, [0, 1]], "bricks": 2, "connections": []}', "not both"),
    ("nobricks.json", '{"connections": [{"brick": 1, "parent": 0, "position": 2}]}', "'bricks'"),
    ("nokey.json", '{"bricks": 2, "connections": [{"brick": 1, "parent": 0}]}', "connection 0"),
    ("strbricks.json", '{"bricks": "2", "connections": []}', "at least 2 bricks"),
    ("types.json", '{"goal": [null, ["0", 2]]}', "brick 1: parent must be an integer"),
    ("cycle.toml", "goal = [[-1, -1], [2, 1], [1, 1]]", "brick 1: its parents form a cycle"),
    ("slot.json", '{"goal": [null, [0, 3], [0, 3]]}', "brick 2: position 3 on brick 0"),
    ("latin1.json", b'{"name": "\xe9"}', "cannot be read"),
    ("typo.json", '{"gaol": [null, [0, 2]]}', "unknown key 'gaol'"),
    ("extra.json", '{"goal": [null, [0, 2]], "colour": "red"}', "unknown key 'colour'"),
    ("extra.toml", 'goal = [[-1, -1], [0, 2]]\nauthor = "x"', "unknown key 'author'"),
    (
        "conn.json",
        '{"bricks": 2, "connections": [{"brick": 1, "parent": 0, "position": 2, "color": 4}]}',
        "connection 0: unknown key 'color'",
    ),
]


@pytest.mark.parametrize(("name", "text", "fault"), BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_bad_files(tmp_path, name, text, fault):
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    with pytest.raises(StructureError) as excinfo:
        load(path)
    message = one_line_error(excinfo)
    assert fault in message and name in message, message


def test_unknown_keys_name_what_a_file_may_have(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('name = "t"\ngoal = [[-1, -1], [0, 2]]\nbricks = 2\nlayers = 2\n')
    with pytest.raises(StructureError) as excinfo:
        load(path)
    message = one_line_error(excinfo)
    assert "unknown key 'layers'" in message
    assert "name, goal, bricks, connections" in message and "s.toml" in message


def test_missing_file_wrong_suffix_and_folder(tmp_path):
    cases = [
        (tmp_path / "missing.json", "not found"),
        (tmp_path / "s.yaml", "not a preset"),
        ("seven", "not a preset"),
    ]
    (tmp_path / "folder.json").mkdir()
    cases.append((tmp_path / "folder.json", "is a folder"))  # said as it is, not "not found"
    for spec, fault in cases:
        with pytest.raises(StructureError) as excinfo:
            load(spec)
        assert fault in one_line_error(excinfo)


def test_save_refuses_unknown_formats(tmp_path):
    with pytest.raises(StructureError) as excinfo:
        save(load("5"), tmp_path / "s.yaml")
    assert "yaml" in one_line_error(excinfo)
    assert not (tmp_path / "s.yaml").exists()


def test_connections_that_are_not_a_list(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"bricks": 3, "connections": 5}))
    with pytest.raises(StructureError) as excinfo:
        load(path)
    assert "connections" in one_line_error(excinfo)


# -- the command line refuses bad files before JAX -------------------------------------------


def _poisoned_env(tmp_path: Path) -> dict[str, str]:
    """An environment in which importing JAX ends the process with code 97."""
    fake = tmp_path / "poison"
    (fake / "jax").mkdir(parents=True)
    (fake / "jax" / "__init__.py").write_text(
        "import sys\nsys.stderr.write('jax was imported\\n')\nraise SystemExit(97)\n"
    )
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(fake), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def _run(args: list[str], env: dict[str, str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, env=env, cwd=cwd, capture_output=True, text=True, timeout=120)


IN_ONE_PROCESS = """
import contextlib, io, json, sys
from reverse_rl.cli import main
results = []
for args in json.loads(sys.argv[1]):
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main(args)
        except SystemExit as exc:
            code = exc.code
    results.append([code, err.getvalue(), out.getvalue()])
print(json.dumps(results))
"""
"""Runs ``rrl`` on each command line of ``argv[1]`` (JSON) in one interpreter and prints
each one's exit code, stderr and stdout: one start of Python for many command lines (a
start here costs seconds). A JAX import by any of them still ends the process (the poison)."""


def _run_each(argvs: list[list[str]], env: dict[str, str], cwd: Path) -> list[list]:
    result = _run([sys.executable, "-c", IN_ONE_PROCESS, json.dumps(argvs)], env, cwd)
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(result.stdout.splitlines()[-1])


def test_poison_catches_a_jax_import(tmp_path):
    args = [sys.executable, "-c", "import reverse_rl.env"]
    result = _run(args, _poisoned_env(tmp_path), tmp_path)
    assert result.returncode == 97


CLI_BAD_FILES = {
    "cycle.json": '{"goal": [null, [2, 1], [1, 1]]}',
    "orphan.json": '{"goal": [null, null, [0, 1]]}',
    "broken.json": '{"goal": [null,',
    "range.json": '{"goal": [null, [0, 9]]}',
    "twice.json": '{"bricks": 3, "connections": [{"brick": 1, "parent": 0, "position": 2},'
    ' {"brick": 2, "parent": 0, "position": 3}, {"brick": 2, "parent": 1, "position": 3}]}',
}


def test_cli_refuses_bad_files_in_one_line_without_jax(tmp_path):
    env = _poisoned_env(tmp_path)
    for name, text in CLI_BAD_FILES.items():
        (tmp_path / name).write_text(text)
    runs = [["render", name] for name in CLI_BAD_FILES]
    runs += [
        ["render", "missing.json", "-o", "x.png"],
        ["play", "cycle.json", "-o", "x.gif"],
        ["play", "5", "--direction", "sideways"],
        ["structure", "orphan.json"],
        ["render", "5", "--rules", "loose"],
    ]
    for args, (code, stderr, stdout) in zip(runs, _run_each(runs, env, tmp_path), strict=True):
        lines = stderr.splitlines()
        assert code == 2, (args, stderr)
        assert len(lines) == 1 and lines[0].startswith("rrl "), (args, stderr)
        assert stdout == ""
    assert list(tmp_path.glob("x.*")) == []


USAGE_FAULTS = [
    (["render", "5", "-o", "x.jpg"], "x.jpg"),
    (["play", "5", "-o", "x.pdf"], "x.pdf"),
    (["play", "5", "--width", "3"], "--width"),
    (["structure", "5", "--to", "x.yaml"], "x.yaml"),
    (["structure"], "STRUCTURE"),
    (["structure", "5", "--random", "4"], "not both"),
    (["structure", "5", "--seed", "4"], "--seed"),
    (["structure", "--random", "1"], "at least 2 bricks"),
    (["play", "5", "-o", "."], "."),
]


def test_cli_refuses_bad_arguments_in_one_line_without_jax(tmp_path):
    env = _poisoned_env(tmp_path)
    argvs = [args for args, _ in USAGE_FAULTS]
    for (args, fault), (code, stderr, _) in zip(
        USAGE_FAULTS, _run_each(argvs, env, tmp_path), strict=True
    ):
        lines = stderr.splitlines()
        assert code == 2, (args, stderr)
        assert len(lines) == 1 and fault in lines[0], (args, stderr)
    assert list(tmp_path.glob("x.*")) == []


def test_module_entry_point_reports_usage_errors(tmp_path):
    result = _run(
        [sys.executable, "-m", "reverse_rl.cli", "render", "5", "-o", "x.jpg"],
        _poisoned_env(tmp_path), tmp_path,
    )  # fmt: skip
    assert result.returncode == 2 and len(result.stderr.splitlines()) == 1, result.stderr
