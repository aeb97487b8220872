"""Pictures: text, images, episodes, LDraw, and the render/play/structure commands."""

from __future__ import annotations

import itertools
import json
import re

import numpy as np
import pytest
from PIL import Image

from reverse_rl.cli import main
from reverse_rl.env import render as R
from reverse_rl.structures import Structure, load, random_structure

PRESETS = ("5", "10", "25")


def brick_ids(text: str) -> list[int]:
    return sorted(int(m) for m in re.findall(r"\[[ =]*(\d+)[ =]*\]", text))


# -- text ------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", PRESETS)
def test_text_picture_of_presets(name):
    s = load(name)
    text = R.render_text(s.parent, s.position)
    rows = [line for line in text.splitlines() if re.match(r"^\s*\d+ \|", line)]
    assert len(rows) == s.layers().max() + 1
    assert brick_ids(text) == list(range(s.n_bricks))
    assert "[==0===]" in rows[-1]  # the base, in the bottom row
    assert "loose" not in text and R.render_text(s) == text


def test_text_picture_puts_bricks_at_their_studs():
    text = R.render_text(load("5"))
    rows = {int(line.split("|")[0]): line.split("| ", 1)[1] for line in text.splitlines()
            if "|" in line}  # fmt: skip
    x_min = -1  # brick 1 and 3 sit one stud left of the base
    for b, (layer, x) in enumerate(zip(load("5").layers(), load("5").offsets(), strict=True)):
        start = (x - x_min) * 2
        assert rows[layer][start] == "[" and rows[layer][start + 7] == "]"
        assert str(b) in rows[layer][start : start + 8]


def test_text_picture_of_a_partial_state():
    # Assembly under reference rules: 3 hangs on 1, which is still loose.
    parent = np.array([-1, -1, 0, 1, -1, -1, -1], dtype=np.int32)
    position = np.array([-1, -1, 6, 3, -1, -1, -1], dtype=np.int32)
    text = R.render_text(parent, position, n_bricks=5)  # the last two are padding
    assert brick_ids(text) == [0, 2]
    assert "loose: 1, 4" in text
    assert re.search(r"floating.*: 3$", text, re.M)
    placement = R.place_bricks(parent, position, n_bricks=5)
    assert placement.loose == (1, 4) and placement.floating == (3,)
    assert placement.placed == [0, 2]


def test_text_picture_without_names_and_with_overlaps():
    blank = R.render_text(load("10"), names=False)
    assert brick_ids(blank) == [] and "[      ]" in blank and "[======]" in blank
    overlapping = Structure.from_goal([None, (0, 0), (0, 2)])
    assert "X" in R.render_text(overlapping)


def test_place_bricks_survives_cycles_and_bad_ids():
    placement = R.place_bricks([-1, 2, 1, 9], [-1, 3, 3, 3])
    assert placement.placed == [0] and placement.floating == (1, 2, 3)


# -- images ----------------------------------------------------------------------------------


def test_rgb_image_is_a_colored_picture():
    s = load("10")
    img = R.structure_rgb(s.parent, s.position, width=400)
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[1:] == (400, 3)
    assert 100 < img.shape[0] < 400
    white = (img == 255).all(axis=-1)
    assert 0.2 < 1 - white.mean() < 0.9
    colors = {tuple(c) for c in img.reshape(-1, 3)[::7]}
    assert len(colors) > 20
    for layer in range(4):
        hex_color = R.layer_color(layer)[1]
        rgb = np.array([int(hex_color[k : k + 2], 16) for k in (1, 3, 5)])
        assert (np.abs(img.astype(int) - rgb).sum(axis=-1) < 12).sum() > 100, layer


def test_rgb_frames_of_one_extent_share_a_size():
    s = load("25")
    empty = np.full(25, -1)
    full = R.structure_rgb(s, extent=s, show_loose=True, title="t")
    start = R.structure_rgb(empty, empty, extent=s, show_loose=True, title="t")
    assert full.shape == start.shape
    assert (start != 255).any(axis=-1).mean() < (full != 255).any(axis=-1).mean()


def test_structure_figure_is_a_matplotlib_figure():
    fig = R.structure_figure(load("5"), width=300)
    assert fig.get_figwidth() * fig.dpi == pytest.approx(300)
    assert any("base" in t.get_text() for ax in fig.axes for t in ax.texts)


@pytest.mark.parametrize("suffix", [".png", ".pdf", ".svg"])
def test_save_structure_image(tmp_path, suffix):
    path = tmp_path / f"s{suffix}"
    R.save_structure_image(load("10"), path, width=320)
    data = path.read_bytes()
    if suffix == ".png":
        with Image.open(path) as im:
            assert im.format == "PNG" and im.size[0] == 320
    elif suffix == ".pdf":
        assert data.startswith(b"%PDF")
    else:
        assert b"<svg" in data
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary left


def test_save_structure_image_refuses_other_suffixes(tmp_path):
    with pytest.raises(ValueError, match=r"\.png"):
        R.save_structure_image(load("5"), tmp_path / "s.jpg")
    assert not list(tmp_path.iterdir())


# -- episodes --------------------------------------------------------------------------------


def test_replay_of_the_optimal_assembly():
    s = load("5")
    steps = R.replay(s, s.assembly_actions(), "assembly")
    assert [st.step for st in steps] == [0, 1, 2, 3, 4]
    assert all(st.effective for st in steps[1:]) and not steps[0].effective
    assert [st.terminated for st in steps] == [False] * 4 + [True]
    np.testing.assert_array_equal(steps[-1].parent, s.parent)
    assert R.placement_order(steps, "assembly") == s.assembly_order()


def test_replay_stops_at_the_end_and_reports_no_ops():
    s = load("5")
    # Reference disassembly: one more decision after the last removal ends it.
    actions = [*s.disassembly_actions(), (1, 0, 0), (2, 0, 0)]
    steps = R.replay(s, actions, "disassembly")
    assert len(steps) == 6 and steps[-1].terminated and not steps[-1].effective
    assert R.placement_order(steps, "disassembly") == s.assembly_order()
    failed = R.replay(s, [(1, 0, 2)], "disassembly")  # 1 carries 3: nothing happens
    assert not failed[1].effective and failed[1].augmented_action == (-1, -1, -1)


def test_episode_frames(tmp_path):
    s = load("5")
    frames = R.episode_frames(s, s.assembly_actions(), "assembly", width=200)
    assert len(frames) == 5 and len({f.shape for f in frames}) == 1
    assert frames[0].shape[1] == 200 and frames[0].dtype == np.uint8
    assert not np.array_equal(frames[0], frames[-1])
    text = R.episode_frames(s, s.assembly_actions(), "assembly", kind="text")
    assert text[0].startswith("step 0:") and "loose: 1, 2, 3, 4" in text[0]
    assert text[3].startswith("step 3: place 3 on 1 at 3 (+0.1)")
    assert "done" in text[-1].splitlines()[0] and "loose: none" in text[-1]


def test_save_episode_files(tmp_path):
    s = load("5")
    actions = s.assembly_actions()
    R.save_episode(s, actions, "assembly", tmp_path / "e.gif", width=160)
    with Image.open(tmp_path / "e.gif") as gif:
        assert gif.n_frames == len(actions) + 1 and gif.size[0] == 160
    R.save_episode(s, actions, "assembly", tmp_path / "e.png", width=100)
    with Image.open(tmp_path / "e.png") as strip:
        assert strip.size[0] == 5 * 100 + 4 * 6
    R.save_episode(s, actions, "assembly", tmp_path / "e.txt")
    assert (tmp_path / "e.txt").read_text().count("step ") == 5
    R.save_episode(s, s.disassembly_actions()[:2], "disassembly", tmp_path / "e.ldr")
    ldr = (tmp_path / "e.ldr").read_text()
    assert ldr.count("3001.dat") == 3 and ldr.count("0 STEP") == 3  # base + the two removed
    with pytest.raises(ValueError, match=r"\.gif"):
        R.save_episode(s, actions, "assembly", tmp_path / "e.mp4")


# -- LDraw -----------------------------------------------------------------------------------


def parts(ldr: str) -> list[list[str]]:
    return [line.split() for line in ldr.splitlines() if line.startswith("1 ")]


@pytest.mark.parametrize("name", PRESETS)
def test_ldraw_model(name):
    s = load(name)
    ldr = R.to_ldraw(s)
    lines = ldr.splitlines()
    assert lines[0] == f"0 {s.name}" and lines[1].startswith("0 Name: ")
    assert "0 Author: reverse-rl" in lines
    placed = parts(ldr)
    assert len(placed) == s.n_bricks and all(p[-1] == "3001.dat" for p in placed)
    assert ldr.count("0 STEP") == s.n_bricks
    # Each placement is followed by its STEP, the base first.
    kinds = [line.split()[0] + (line.split()[1] if line.startswith("0 STEP") else "")
             for line in lines if line.startswith(("1 ", "0 STEP"))]  # fmt: skip
    assert kinds == ["1", "0STEP"] * s.n_bricks
    order = [0, *s.assembly_order()]
    layers, offsets = s.layers(), s.offsets()
    for b, p in zip(order, placed, strict=True):
        assert int(p[1]) == R.layer_color(int(layers[b]))[0]
        assert float(p[2]) == (offsets[b] + 2) * 20  # centre of a 4-stud brick
        assert int(p[3]) == -24 * layers[b]  # -Y is up
        assert p[4:14] == ["0", "1", "0", "0", "0", "1", "0", "0", "0", "1"]


def test_ldraw_bricks_of_a_layer_touch_without_overlapping():
    s = load("25")
    placed = parts(R.to_ldraw(s))
    by_layer: dict[int, list[float]] = {}
    for p in placed:
        by_layer.setdefault(int(p[3]), []).append(float(p[2]))
    for xs in by_layer.values():
        xs.sort()
        assert all(b - a >= 80 for a, b in itertools.pairwise(xs))  # 80 LDU = 4 studs


def test_ldraw_sequence(tmp_path):
    s = load("10")
    ldr = R.to_ldraw(s, sequence=[2, 1, (4, 2, 5)])
    assert ldr.count("0 STEP") == 4 and len(parts(ldr)) == 4
    assert [line for line in ldr.splitlines() if line.startswith("0 // brick")] == [
        "0 // brick 0", "0 // brick 2", "0 // brick 1", "0 // brick 4",
    ]  # fmt: skip
    for bad in ([0], [1, 1], [10], ["a"]):
        with pytest.raises(ValueError):
            R.to_ldraw(s, sequence=bad)
    R.save_ldraw(s, tmp_path / "m.ldr")
    assert (tmp_path / "m.ldr").read_text().splitlines()[1] == "0 Name: m.ldr"
    with pytest.raises(ValueError, match=r"\.ldr"):
        R.save_ldraw(s, tmp_path / "m.dat")


# -- commands --------------------------------------------------------------------------------


def run(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_render(tmp_path, capsys):
    code, out, _ = run(capsys, "render", "10")
    assert code == 0 and brick_ids(out) == list(range(10))
    for suffix in (".png", ".svg", ".pdf", ".ldr", ".txt"):
        path = tmp_path / f"r{suffix}"
        code, out, _ = run(capsys, "render", "5", "-o", str(path), "--width", "300")
        assert code == 0 and path.stat().st_size > 0 and str(path) in out
    with Image.open(tmp_path / "r.png") as im:
        assert im.size[0] == 300
    assert len(parts((tmp_path / "r.ldr").read_text())) == 5
    assert brick_ids((tmp_path / "r.txt").read_text()) == list(range(5))
    code, _, err = run(capsys, "render", "5", "-o", str(tmp_path / "r.gif"))
    assert code == 2 and len(err.splitlines()) == 1 and "r.gif" in err


def test_cli_render_warns_about_overlaps_and_refuses_them_under_physical(tmp_path, capsys):
    path = tmp_path / "o.json"
    path.write_text(json.dumps({"goal": [None, [0, 0], [0, 2]]}))
    code, out, err = run(capsys, "render", str(path))
    assert code == 0 and "X" in out and "overlaps brick 1" in err
    code, out, err = run(capsys, "render", str(path), "--rules", "physical")
    assert code == 2 and out == "" and len(err.splitlines()) == 1 and "brick 2" in err


def test_cli_play(tmp_path, capsys):
    code, out, _ = run(capsys, "play", "5")
    assert code == 0 and out.count("step ") == 5 and "done" in out
    code, out, _ = run(capsys, "play", "5", "--direction", "disassembly")
    assert out.count("step ") == 6 and "step 5: remove" in out and "done" in out  # N decisions
    code, out, _ = run(capsys, "play", "5", "--direction", "disassembly", "--rules", "physical")
    last = next(line for line in out.splitlines() if line.startswith("step 4:"))
    assert out.count("step ") == 5 and "done" in last
    gif = tmp_path / "p.gif"
    assert run(capsys, "play", "5", "-o", str(gif), "--width", "200")[0] == 0
    with Image.open(gif) as im:
        assert im.n_frames == 5
    for suffix in (".png", ".txt", ".ldr"):
        assert run(capsys, "play", "5", "--direction", "disassembly",
                   "-o", str(tmp_path / f"p{suffix}"))[0] == 0  # fmt: skip
    assert len(parts((tmp_path / "p.ldr").read_text())) == 5


def test_cli_structure(tmp_path, capsys):
    code, out, _ = run(capsys, "structure", "25")
    assert code == 0
    assert out.strip() == "25: 25 bricks, 8 layers, 20 studs wide, no overlaps"
    toml = tmp_path / "s.toml"
    code, out, _ = run(capsys, "structure", "10", "--to", str(toml))
    assert code == 0 and load(toml).goal() == load("10").goal()
    code, out, _ = run(capsys, "structure", str(toml), "--to", str(tmp_path / "s.json"))
    assert load(tmp_path / "s.json").goal() == load("10").goal()
    code, out, _ = run(capsys, "structure", "--random", "12", "--seed", "3")
    first, text = out.split("\n", 1)
    assert first.startswith("random 12 seed 3: 12 bricks")
    assert Structure.from_goal(json.loads(text)["goal"]).goal() == random_structure(12, 3).goal()
    code, out, _ = run(capsys, "structure", "--random", "7", "--to", str(tmp_path / "r.json"))
    assert load(tmp_path / "r.json", rules="physical").goal() == random_structure(7, 0).goal()
    (tmp_path / "o.json").write_text(json.dumps({"goal": [None, [0, 0], [0, 2]]}))
    code, out, err = run(capsys, "structure", str(tmp_path / "o.json"))
    assert code == 0 and "1 overlap" in out and "brick 2: overlaps brick 1" in err
