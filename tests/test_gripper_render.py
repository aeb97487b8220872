"""Pictures of the gripper world, its MuJoCo scene, and ``rrl render --world gripper`` /
``rrl play --checkpoint`` for both worlds."""

from __future__ import annotations

import json
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from PIL import Image

from reverse_rl import gripper as G
from reverse_rl.cli import main
from reverse_rl.gripper import mjcf
from reverse_rl.gripper import render as GR
from reverse_rl.structures import load


def start(direction: str, structure: str = "5") -> tuple[G.GripperState, G.GripperParams]:
    env, params = G.make(direction, structure)
    return env.initial_state(params, jax.random.key(0)), params


def near(img: np.ndarray, hex_color: str, tol: int = 12) -> int:
    """Pixels within ``tol`` of a colour."""
    rgb = np.array([int(hex_color[k : k + 2], 16) for k in (1, 3, 5)])
    return int((np.abs(img.astype(int) - rgb).sum(axis=-1) < tol).sum())


# -- pictures --------------------------------------------------------------------------------


def test_picture_of_the_two_start_states():
    built, params = start("disassembly")
    empty, same = start("assembly")
    a = GR.picture(built, params, width=400)
    b = GR.picture(empty, same, width=400)
    assert a.dtype == np.uint8 and a.ndim == 3 and a.shape[1:] == (400, 3)
    assert a.shape == b.shape and 80 < a.shape[0] < 400
    assert (a != b).any(axis=-1).mean() > 0.02
    c = GR.STATUS_COLORS
    # built: the four bricks in their slots (green), none in the tray; the assembly start
    # the other way round, with only the base on the table.
    assert near(a, c["slot"]) > 4 * 500 and near(a, c["tray"]) == 0
    assert near(b, c["slot"]) == 0 and near(b, c["tray"]) > 4 * 300
    assert near(a, c["base"]) > 300 and near(b, c["base"]) > 300
    titled = GR.picture(built, params, width=400, title="step 0")
    assert titled.shape[1] == 400 and titled.shape[0] > a.shape[0]


def test_picture_of_a_held_and_a_loose_brick():
    state, params = start("disassembly")
    # brick 4 (top right, nothing on it) in the fingers above the tray gap, brick 3 fallen
    gx = float(params.tray_x0) - 3
    state = state.replace(
        status=state.status.at[4].set(G.HELD).at[3].set(G.LOOSE),
        x=state.x.at[4].set(gx - 2).at[3].set(float(params.tray_x0) - 6.5),
        z=state.z.at[4].set(2.0).at[3].set(0.0),
        held=jnp.int32(4), closed=jnp.bool_(True), gripper=jnp.array([gx, 3.0]),
    )  # fmt: skip
    img = GR.picture(state, params, width=400)
    c = GR.STATUS_COLORS
    assert near(img, c["held"]) > 300 and near(img, c["loose"]) > 300
    assert near(img, c["slot"]) > 2 * 300  # bricks 1 and 2 are still in place
    opened = GR.picture(state.replace(closed=jnp.bool_(False)), params, width=400)
    assert (opened != img).any()


def test_episode_frames_and_gif(tmp_path):
    env, params = G.make("disassembly", "5")
    state = env.initial_state(params, jax.random.key(1))
    states, step = [state], jax.jit(env.step)
    for _ in range(5):  # straight down
        state, _ = step(state, jnp.array([0.0, -1.0, -1.0]), params)
        states.append(state)
    titles = [f"step {k}" for k in range(6)]
    frames = GR.episode_frames(states, params, titles, width=240)
    assert len({f.shape for f in frames}) == 1 and not np.array_equal(frames[0], frames[-1])
    # (titled: a GIF writer merges frames that are the same, as a blocked move's are)
    GR.save_episode(states, params, tmp_path / "e.gif", titles, width=240, frame_ms=50)
    with Image.open(tmp_path / "e.gif") as gif:
        assert gif.n_frames == 6 and gif.size[0] == 240
    GR.save_episode(states[:2], params, tmp_path / "e.png", width=100)
    with Image.open(tmp_path / "e.png") as strip:
        assert strip.size[0] == 2 * 100 + 6
    with pytest.raises(ValueError, match=r"\.gif"):
        GR.save_episode(states, params, tmp_path / "e.mp4")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.gif", "e.png"]


# -- MuJoCo ----------------------------------------------------------------------------------


def simulate(
    xml: str, steps: int, settle: int = 0
) -> tuple[mujoco.MjModel, np.ndarray, np.ndarray, float]:
    """The model, every body's position before and after ``steps`` steps, and the deepest
    penetration (metres, >= 0) of any contact after the first ``settle`` steps."""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    before = data.xpos.copy()
    deepest = 0.0
    for k in range(steps):
        mujoco.mj_step(model, data)
        for i in range(data.ncon if k >= settle else 0):
            deepest = max(deepest, -float(data.contact[i].dist))
    return model, before, data.xpos.copy(), deepest


def test_built_structure_rests_in_mujoco():
    s = load("5")
    xml = mjcf.scene_xml("5")
    model, before, after, deepest = simulate(xml, 500)
    bricks = [model.body(f"brick{i}").id for i in range(s.n_bricks)]
    assert model.nbody == 1 + s.n_bricks + 1  # the world, the bricks, the gripper
    assert model.body("gripper").mocapid[0] == 0
    np.testing.assert_allclose(model.geom("brick1").size, [0.016, 0.008, 0.0048])
    # Every brick where the structure puts it: x from its studs, z from its layer.
    for i, b in enumerate(bricks):
        x, z = (s.offsets()[i] + 2) * mjcf.STUD_M, (s.layers()[i] + 0.5) * mjcf.LAYER_M
        np.testing.assert_allclose(before[b], [x, 0, z], atol=1e-9)
    assert np.abs(after[bricks] - before[bricks]).max() < 1e-4  # a tenth of a millimetre
    assert deepest < 5e-5  # nothing sinks 0.05 mm into anything
    assert model.neq == 4 and model.nq == 7 * (s.n_bricks - 1)  # 4 clutches; the base is fixed


def test_without_the_clutch_an_overhang_topples_and_a_loose_brick_falls():
    xml = re.sub(r"\s*<weld [^>]*/>", "", mjcf.scene_xml("5"))
    model, before, after, _ = simulate(xml, 500)
    assert np.abs(after - before).max() > 1e-3  # brick 4 stands 3 studs out over brick 2
    state, params = start("disassembly")
    state = state.replace(status=state.status.at[4].set(G.LOOSE), z=state.z.at[4].set(2.5),
                          x=state.x.at[4].set(float(params.tray_x0) - 6))  # fmt: skip
    model, before, after, deepest = simulate(mjcf.scene_xml(state, params), 800, settle=600)
    b = model.body("brick4").id
    assert before[b, 2] == pytest.approx(3.0 * mjcf.LAYER_M)
    assert after[b, 2] == pytest.approx(0.5 * mjcf.LAYER_M, abs=1e-4)  # on the table
    assert deepest < 5e-5  # once it has come to rest (its impact sinks it in for a moment)


def test_assembly_start_and_held_brick_scenes():
    state, params = start("assembly")
    model, before, after, deepest = simulate(mjcf.scene_xml(state, params), 200)
    assert model.neq == 0 and np.abs(after - before).max() < 1e-4 and deepest < 5e-5
    built, params = start("disassembly")
    gx = float(params.tray_x0) - 3
    held = built.replace(status=built.status.at[4].set(G.HELD), held=jnp.int32(4),
                         closed=jnp.bool_(True), gripper=jnp.array([gx, 4.0]))  # fmt: skip
    model, before, after, _ = simulate(mjcf.scene_xml(held, params), 200)
    b = model.body("brick4").id
    assert model.eq("grasp").id >= 0 and model.neq == 4  # 3 clutches left and the grasp
    np.testing.assert_allclose(after[b], [gx * mjcf.STUD_M, 0, 3.5 * mjcf.LAYER_M], atol=1e-4)


def test_save_scene_is_atomic_and_checks_the_suffix(tmp_path):
    mjcf.save_scene("5", tmp_path / "s.xml")
    assert mjcf.load_model((tmp_path / "s.xml").read_text()).nbody == 7
    with pytest.raises(ValueError, match=r"\.xml"):
        mjcf.save_scene("5", tmp_path / "s.mjcf")
    assert [p.name for p in tmp_path.iterdir()] == ["s.xml"]


# -- commands --------------------------------------------------------------------------------


def run(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_render_gripper(tmp_path, capsys):
    scene, pic = tmp_path / "scene.xml", tmp_path / "pic.png"
    code, out, _ = run(capsys, "render", "5", "--world", "gripper", "-o", str(scene))
    assert code == 0 and str(scene) in out
    assert mujoco.MjModel.from_xml_string(scene.read_text()).nbody == 7
    code, _, _ = run(capsys, "render", "5", "--world", "gripper", "-o", str(pic), "--width", "300")
    with Image.open(pic) as im:
        assert code == 0 and im.size[0] == 300
    code, out, _ = run(capsys, "render", "5", "--world", "gripper")
    assert code == 0 and out.startswith("<mujoco") and out.count("<freejoint") == 4
    for args, words in (
        (["-o", str(tmp_path / "s.pdf")], ".png, .xml"),
        (["--rules", "reference"], "physical"),
        (["--world", "arm"], "--world"),
    ):  # fmt: skip
        code, out, err = run(capsys, "render", "5", "--world", "gripper", *args)
        assert code == 2 and out == "" and len(err.splitlines()) == 1 and words in err, err
    code, _, err = run(capsys, "render", "5", "-o", str(tmp_path / "s.xml"))  # bricks world
    assert code == 2 and ".ldr" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pic.png", "scene.xml"]


def saved_run(folder: Path, direction: str, spec: object, world: object) -> Path:
    """A run folder holding a policy of 2 seeds for ``direction``, as ``rrl train`` saves
    one, with untrained parameters."""
    from reverse_rl.agents.networks import init_params_batched
    from reverse_rl.experiments.checkpoint import save_policies
    from reverse_rl.experiments.codec import to_dict

    network, _ = spec.build()  # type: ignore[attr-defined]
    params = init_params_batched(network, jax.random.split(jax.random.key(0), 2),
                                 spec.feature_size)  # type: ignore[attr-defined]  # fmt: skip
    meta = {"seeds": [100, 200], **to_dict(world), "structure": load("5").to_dict(),
            "algo": "ppo", "preset": "fast", "config_hash": "0" * 16}  # fmt: skip
    save_policies(folder / "models" / "last", {direction: params}, {direction: spec}, meta)
    return folder


@pytest.fixture(scope="module")
def brick_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A brick-world disassembly policy: under the feasible mask every greedy choice, even
    an untrained one, is a removal that can be made, so its episode is a whole
    disassembly."""
    from reverse_rl.agents.policy import PolicySpec
    from reverse_rl.world import World

    world = World(structure="5", rules="physical", mask="feasible").resolved("physical", "none")
    folder = tmp_path_factory.mktemp("runs") / "bricks"
    return saved_run(folder, "disassembly", PolicySpec("joint", 5, (16,), "tanh"), world)


@pytest.fixture(scope="module")
def gripper_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A gripper-world assembly policy (the Gaussian head), with episodes of 30 steps."""
    from reverse_rl.agents.policy import PolicySpec
    from reverse_rl.world import World

    world = World(kind="gripper", structure="5", max_steps=30).resolved("physical", "none")
    spec = PolicySpec("gaussian", 5, (16,), "tanh", features=G.feature_size(5), action_size=3)
    return saved_run(tmp_path_factory.mktemp("runs") / "gripper", "assembly", spec, world)


def test_cli_play_a_brick_policy(brick_run, tmp_path, capsys):
    gif = tmp_path / "ep.gif"
    code, out, _ = run(capsys, "play", "--checkpoint", str(brick_run), "-o", str(gif))
    assert code == 0 and "seed 100, disassembly policy) on disassembly of 5" in out
    assert "4 steps, done, return 0.4" in out and str(gif) in out
    with Image.open(gif) as im:
        assert im.n_frames == 5
    code, out, _ = run(capsys, "play", "--checkpoint", str(brick_run), "--seed", "200")
    assert code == 0 and out.count("(+0.1") == 4 and "loose: 1, 2, 3, 4" in out
    for args, words in (
        (["--checkpoint", str(tmp_path / "none")], "no such file or folder"),
        (["--checkpoint", str(brick_run), "--seed", "7"], "seeds 100, 200"),
        (["--checkpoint", str(brick_run), "-o", str(tmp_path / "e.xml")], ".gif"),
        (["10", "--checkpoint", str(brick_run)], "5 bricks"),
        (["--checkpoint", str(brick_run), "--world", "gripper"], "bricks world"),
        (["--seed", "100"], "--checkpoint"),
        (["5", "--world", "gripper"], "--checkpoint"),
        ([], "STRUCTURE"),
    ):  # fmt: skip
        code, out, err = run(capsys, "play", *args)
        assert code == 2 and len(err.splitlines()) == 1 and words in err, err
    assert [p.name for p in tmp_path.iterdir()] == ["ep.gif"]
    info = json.loads((brick_run / "models/last/disassembly.json").read_text())
    assert info["mask"] == "feasible"  # what the episode above was played under


def test_cli_play_a_gripper_policy(gripper_run, tmp_path, capsys):
    gif = tmp_path / "ep.gif"
    code, out, _ = run(capsys, "play", "--checkpoint", str(gripper_run), "-o", str(gif))
    assert code == 0 and "seed 100, assembly policy) on assembly of 5" in out
    found = re.search(r"(\d+) steps, (done|time limit|stuck)", out)
    assert found and 1 <= int(found[1]) <= 30, out
    with Image.open(gif) as im:  # every frame is titled with its step: none merge
        assert im.n_frames == int(found[1]) + 1 and im.size[0] == 480
    strip = tmp_path / "ep.png"
    code, out, _ = run(capsys, "play", "--checkpoint", str(gripper_run), "-o", str(strip),
                       "--direction", "disassembly", "--width", "120")  # fmt: skip
    assert code == 0 and "assembly policy) on disassembly of 5" in out
    with Image.open(strip) as im:
        assert im.size[0] % (120 + 6) == 120
    for args, words in (
        ([], "-o"),
        (["-o", str(tmp_path / "e.txt")], ".gif, .png"),
        (["-o", str(tmp_path / "e.gif"), "--rules", "reference"], "physical"),
    ):  # fmt: skip
        code, out, err = run(capsys, "play", "--checkpoint", str(gripper_run), *args)
        assert code == 2 and len(err.splitlines()) == 1 and words in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.gif", "ep.png"]


TINY_TRAIN = ["--seeds", "2", "--total-timesteps", "128", "--checkpoint-every", "2",
              "--ppo.num-steps", "32", "--ppo.minibatch-size", "16", "--ppo.update-epochs", "1",
              "--no-progress"]  # fmt: skip


@pytest.mark.slow
def test_cli_play_trained_runs_of_both_worlds(tmp_path, capsys):
    """Runs as ``rrl train`` makes them (4 updates), played from the run folder and from the
    checkpoint, whose world the run's config.json names."""
    for world, direction in (("bricks", "assembly"), ("gripper", "disassembly")):
        folder = tmp_path / world
        assert main(["train", "--world", world, "--structure", "5", "--direction", direction,
                     *TINY_TRAIN, "--out", str(folder)]) == 0  # fmt: skip
        capsys.readouterr()
        for source in (folder, folder / "checkpoints" / "latest.msgpack"):
            gif = tmp_path / f"{world}-{source.name}.gif"
            code, out, err = run(capsys, "play", "--checkpoint", str(source), "-o", str(gif))
            assert code == 0, err
            found = re.search(rf"{direction} policy\) on {direction} of 5 bricks: (\d+) step", out)
            assert found, out
            with Image.open(gif) as im:
                assert im.n_frames == int(found[1]) + 1
