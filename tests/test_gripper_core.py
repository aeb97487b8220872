"""The gripper world's functional core: the step rule's invariants under random play,
scripted episodes in both directions, and the properties the rest of the package relies
on (determinism, jit and vmap, padding, potential-based shaping, the tray as the meeting
point of the two directions)."""

from __future__ import annotations

import dataclasses
from functools import cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from reverse_rl import gripper as G
from reverse_rl.gripper import physics
from reverse_rl.gripper.types import ABSENT, HELD, LOOSE, PLACED, SCALE, TRAY
from reverse_rl.structures import load

PRESET = load("5", rules="physical")
TOL = 1e-4
"""Overlap that counts as real in the checks (the rule's own slack is 1e-5)."""
SETTINGS = settings(
    max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)


@cache
def world(direction: str, max_bricks: int = 5) -> tuple[G.GripperEnv, G.GripperParams]:
    return G.make(direction, PRESET, max_bricks=max_bricks, max_steps=100_000)


@cache
def stepper(direction: str, max_bricks: int = 5):
    """The jitted step of a direction; parameters are arguments, so one program serves
    every parameter value."""
    return jax.jit(world(direction, max_bricks)[0].step)


def host(state: G.GripperState) -> dict[str, np.ndarray]:
    return {f.name: np.asarray(getattr(state, f.name)) for f in dataclasses.fields(state)}


# -- the invariants --------------------------------------------------------------------------


def boxes(s: dict[str, np.ndarray]) -> list[tuple[int, float, float, float, float]]:
    """``(index, x0, x1, z0, z1)`` of every brick that is a box (placed, loose, held)."""
    kinds = (PLACED, LOOSE, HELD)
    return [
        (i, s["x"][i], s["x"][i] + 4, s["z"][i], s["z"][i] + 1)
        for i in range(len(s["x"]))
        if s["status"][i] in kinds
    ]


def overlap(a: tuple, b: tuple) -> bool:
    """Whether two ``(index, x0, x1, z0, z1)`` boxes share more than a boundary."""
    return min(a[2], b[2]) - max(a[1], b[1]) > TOL and min(a[4], b[4]) - max(a[3], b[3]) > TOL


def check_invariants(s: dict[str, np.ndarray], params: G.GripperParams) -> None:
    """Everything that must hold in every reachable state."""
    gx, gz = s["gripper"]
    assert float(params.x_lo) - TOL <= gx <= float(params.x_hi) + TOL
    assert 1 - TOL <= gz <= float(params.z_hi) + TOL
    solid = boxes(s)
    for k, a in enumerate(solid):
        assert a[3] >= -TOL, f"brick {a[0]} below the table"
        for b in solid[k + 1 :]:
            assert not overlap(a, b), f"bricks {a[0]} and {b[0]} overlap: {s}"
    body = (None, gx - 0.5, gx + 0.5, gz, gz + 1)
    for a in solid:
        assert not overlap(body, a), f"the gripper's body is inside brick {a[0]}"
    held = int(s["held"])
    assert (s["status"] == HELD).sum() == (held >= 0)
    if held >= 0:
        assert s["closed"]
        assert s["status"][held] == HELD
        np.testing.assert_allclose([s["x"][held], s["z"][held]], [gx - 2, gz - 1], atol=1e-5)
    placed = [(i, s["x"][i], s["z"][i]) for i in np.flatnonzero(s["status"] == PLACED)]
    for i, x, z in placed:
        if i == 0:
            assert (x, z) == (0, 0)
            continue
        assert x == round(x) and z == round(z) and z >= 1, f"brick {i} placed off the studs"
        assert any(zj == z - 1 and abs(xj - x) < 4 for _, xj, zj in placed), f"{i} unsupported"
    for i in np.flatnonzero(s["status"] == LOOSE):
        x, z = s["x"][i], s["z"][i]
        rests = z == 0 or any(
            s["status"][j] in (PLACED, LOOSE) and s["z"][j] + 1 == z and abs(s["x"][j] - x) < 4
            for j in range(len(s["x"]))
        )
        assert rests, f"loose brick {i} floats"
    ranks = np.sort(s["tray_rank"][s["status"] == TRAY])
    np.testing.assert_array_equal(ranks, np.arange(len(ranks)))
    assert (s["tray_rank"][s["status"] != TRAY] == -1).all()


# -- playing episodes ------------------------------------------------------------------------


@dataclasses.dataclass
class Episode:
    """A played episode, on the host: the states before and after every step."""

    states: list[G.GripperState]
    actions: list[np.ndarray]
    reward: list[float]
    task: list[float]
    terminated: list[bool]
    truncated: list[bool]
    effective: list[bool]
    augmented: list[np.ndarray]

    @property
    def end(self) -> G.GripperState:
        return self.states[-1]


def play(direction, params, key, policy, steps, max_bricks=5) -> Episode:
    """Play ``policy(state) -> action or None`` (None: stop) for at most ``steps`` steps."""
    env, _ = world(direction, max_bricks)
    step = stepper(direction, max_bricks)
    state, _ = env.reset(jax.random.key(key), params)
    ep = Episode([state], [], [], [], [], [], [], [])
    for _ in range(steps):
        action = policy(state)
        if action is None:
            break
        state, ts = step(state, jnp.asarray(action, jnp.float32), params)
        ep.states.append(state)
        ep.actions.append(np.asarray(action, np.float32))
        ep.reward.append(float(ts.reward))
        ep.task.append(float(ts.extras["task_reward"]))
        ep.terminated.append(bool(ts.terminated))
        ep.truncated.append(bool(ts.truncated))
        ep.effective.append(bool(ts.extras["effective"]))
        ep.augmented.append(np.asarray(ts.extras["augmented_action"]))
        if ts.terminated or ts.truncated:
            break
    return ep


def follow(plan, params):
    """A policy that visits ``plan``'s waypoints ``((x, z), closed)`` in turn: it first
    sets the fingers, then moves straight at full speed until it is there or a step does
    not move the tip (blocked: how a brick is lowered until it touches)."""
    waypoints = list(plan)
    last = [None]

    def policy(state):
        tip = np.asarray(state.gripper)
        while waypoints:
            (tx, tz), grip = waypoints[0]
            sign = 1.0 if grip else -1.0
            if bool(state.closed) != grip:
                last[0] = None
                return [0.0, 0.0, sign]
            diff = np.array([tx, tz]) - tip
            stuck = last[0] is not None and np.abs(tip - last[0]).max() < 1e-6
            if np.abs(diff).max() < 1e-4 or stuck:
                waypoints.pop(0)
                last[0] = None
                continue
            last[0] = tip
            v = np.clip(diff / float(params.max_move), -1, 1)
            return [v[0], v[1], sign]
        return None

    return policy


def disassembly_plan(params):
    """Take every brick, top down, to the tray."""
    top, tray = float(params.z_hi), float(params.tray_x0) + 1
    layer, x = PRESET.layers(), PRESET.offsets()
    plan = []
    for b, _, _ in PRESET.disassembly_actions():
        px, pz = x[b] + 2.0, layer[b] + 1.0
        plan += [((px, top), False), ((px, pz), False), ((px, pz), True), ((px, top), True)]
        plan += [((tray, top), True), ((tray, top), False)]
    return plan


def assembly_plan(params):
    """Fill every goal slot, parents first, with the brick on top of the tray: carried
    above the slot, lowered until it touches, let go."""
    top, tray = float(params.z_hi), float(params.tray_x0) + 1
    plan = []
    for b in PRESET.assembly_order():
        px = PRESET.offsets()[b] + 2.0
        plan += [((tray, top), False), ((tray, top), True), ((px, top), True)]
        plan += [((px, 0.0), True), ((px, 0.0), False)]
    return plan


def disassemble(key=0, params=None, max_bricks=5) -> Episode:
    params = G.make_params(PRESET, max_bricks=max_bricks) if params is None else params
    return play("disassembly", params, key, follow(disassembly_plan(params), params), 1000,
                max_bricks)  # fmt: skip


def assemble(key=0, params=None) -> Episode:
    params = G.make_params(PRESET) if params is None else params
    return play("assembly", params, key, follow(assembly_plan(params), params), 1000)


def wanderer(seed: int, params):
    """Random play that often goes where something happens: towards a brick's grasp point,
    a goal slot, the tray or anywhere, with noise; the fingers switch near the target."""
    rng = np.random.default_rng(seed)
    goal = np.stack([np.asarray(params.goal_x) + 2, np.asarray(params.goal_z) + 1], 1)
    target = [None, 0]

    def policy(state):
        tip = np.asarray(state.gripper)
        if target[0] is None or target[1] == 0:
            kind = rng.integers(4)
            if kind == 0:
                i = rng.integers(len(goal))
                target[0] = np.array([state.x[i] + 2, state.z[i] + 1]) + rng.normal(0, 0.2, 2)
            elif kind == 1:
                target[0] = goal[rng.integers(1, len(goal))] + rng.uniform(-0.5, 0.5, 2)
            elif kind == 2:
                target[0] = np.array([float(params.tray_x0) + 1, rng.uniform(1, 4)])
            else:
                target[0] = rng.uniform([float(params.x_lo), 1], [float(params.x_hi), 5])
            target[1] = int(rng.integers(5, 30))
        target[1] -= 1
        diff = target[0] - tip
        v = np.clip(diff / 0.5 + rng.normal(0, 0.3, 2), -1, 1)
        closed = bool(state.closed)
        if (np.abs(diff).max() < 0.4 and rng.random() < 0.5) or rng.random() < 0.03:
            closed = not closed
            target[1] = 0
        return [v[0], v[1], 1.0 if closed else -1.0]

    return policy


# -- the rule's invariants -------------------------------------------------------------------


@pytest.mark.parametrize("direction", ["disassembly", "assembly"])
@SETTINGS
@given(seed=st.integers(0, 2**31 - 1))
def test_random_play_keeps_the_world_physical(direction, seed):
    """No brick inside another, none below the table, the body never inside a brick, a
    held brick hanging under the tip, placed bricks on whole supported studs, loose ones
    resting on something, tray ranks 0..k-1."""
    _, params = world(direction)
    ep = play(direction, params, seed % 1000, wanderer(seed, params), 150)
    for state in ep.states:
        check_invariants(host(state), params)


def test_random_play_reaches_every_event():
    """The wanderer above does grasp, carry, snap, drop and use the tray, so the invariants
    are tested where they can break."""
    _, params = world("disassembly")
    seen = set()
    for seed in range(4):
        ep = play("disassembly", params, seed, wanderer(seed, params), 400)
        for a, b in zip(ep.states, ep.states[1:], strict=False):
            before, after = np.asarray(a.status), np.asarray(b.status)
            seen |= {(int(p), int(q)) for p, q in zip(before, after, strict=True) if p != q}
    for change in [(PLACED, HELD), (HELD, TRAY), (HELD, LOOSE), (LOOSE, HELD)]:
        assert change in seen, f"no {change} in random play: {seen}"


def held_state(dx: float, dz: float) -> tuple[G.GripperState, G.GripperParams]:
    """The built preset with brick 4 (slot at x 5, layer 2) in the closed gripper, the tip
    ``(dx, dz)`` from the brick's grasp point at its slot."""
    env, params = world("disassembly")
    state = env.initial_state(params, jax.random.key(0))
    status = np.asarray(state.status).copy()
    status[4] = HELD
    tip = jnp.array([7.0 + dx, 3.0 + dz], jnp.float32)
    x = state.x.at[4].set(tip[0] - 2)
    z = state.z.at[4].set(tip[1] - 1)
    state = dataclasses.replace(
        state, x=x, z=z, status=jnp.asarray(status), gripper=tip, closed=jnp.bool_(True),
        held=jnp.int32(4),
    )  # fmt: skip
    return state, params


@SETTINGS
@given(dx=st.floats(-1.6, 1.6), dz=st.floats(0.0, 0.6))
def test_a_release_snaps_only_within_tolerance(dx, dz):
    """Let go over the slot: within 0.25 studs of whole studs and at most 0.25 above the
    layer, the brick snaps (placed on whole, supported studs); otherwise it falls, loose,
    onto the brick below, and fills no slot even where it lands on the slot's studs."""
    x_b = 5.0 + dx
    assume(abs(abs(x_b - round(x_b)) - 0.25) > 1e-3 and abs(dz - 0.25) > 1e-3)
    state, params = held_state(dx, dz)
    nxt, ts = stepper("disassembly")(state, jnp.array([0.0, 0.0, -1.0]), params)
    s = host(nxt)
    check_invariants(s, params)
    assert s["held"] == -1 and not s["closed"]
    near = abs(x_b - round(x_b)) <= 0.25 and dz <= 0.25
    filled = int(np.asarray(ts.observation.features[6:]).reshape(5, 10)[:, 9].sum())
    if near:
        assert s["status"][4] == PLACED
        assert (s["x"][4], s["z"][4]) == (round(x_b), 2.0)
        assert filled == (4 if round(x_b) == 5 else 3)
    else:
        assert s["status"][4] == LOOSE
        np.testing.assert_allclose([s["x"][4], s["z"][4]], [x_b, 2.0], atol=1e-5)
        assert filled == 3


def test_a_brick_falls_to_the_table_and_snaps_only_where_supported():
    """Far from any support a released brick falls to the table, loose; grasped again and
    let go on whole studs one layer up, it falls again: nothing placed holds it there."""
    state, params = held_state(-10.0, 1.3)  # the brick at x -5, over nothing
    step = stepper("disassembly")
    state, _ = step(state, jnp.array([0.0, 0.0, -1.0]), params)
    assert int(state.status[4]) == LOOSE
    np.testing.assert_allclose([float(state.x[4]), float(state.z[4])], [-5.0, 0.0])
    state = dataclasses.replace(state, gripper=jnp.array([-3.2, 1.2]))
    state, _ = step(state, jnp.array([0.0, 0.0, 1.0]), params)  # caught, tip centred
    assert int(state.held) == 4
    np.testing.assert_allclose(state.gripper, [-3.0, 1.0])
    for _ in range(2):
        state, _ = step(state, jnp.array([0.0, 1.0, 1.0]), params)
    state, _ = step(state, jnp.array([0.0, 0.0, -1.0]), params)  # at (-5, 1): unsupported
    assert int(state.status[4]) == LOOSE and float(state.z[4]) == 0.0
    check_invariants(host(state), params)


def test_moves_stop_at_contact():
    """Lowered onto a brick, the tip stops on its top; a held brick carried sideways into
    a neighbour stops touching it; the augmented action is the move that happened."""
    env, params = world("disassembly")
    step = stepper("disassembly")
    state = dataclasses.replace(
        env.initial_state(params, jax.random.key(0)), gripper=jnp.array([7.0, 4.2])
    )
    zs = []
    for _ in range(4):
        state, ts = step(state, jnp.array([0.0, -1.0, -1.0]), params)
        zs.append(float(state.gripper[1]))
    np.testing.assert_allclose(zs, [3.7, 3.2, 3.0, 3.0], atol=1e-5)
    np.testing.assert_allclose(ts.extras["augmented_action"], [0.0, 0.0, -1.0], atol=1e-5)
    assert not bool(ts.extras["effective"])
    # Brick 4 lifted a little and carried left: it stops against brick 3 (x in [-1, 3]).
    state, _ = held_state(0.0, 0.5)
    for _ in range(8):
        state, ts = step(state, jnp.array([-1.0, 0.0, 1.0]), params)
    np.testing.assert_allclose(float(state.x[4]), 3.0, atol=1e-5)
    check_invariants(host(state), params)


def test_the_tray_is_last_in_first_out():
    """A tray grasp takes the brick released last; one put back goes on top again."""
    env, params = world("assembly")
    step = stepper("assembly")
    state = env.initial_state(params, jax.random.key(1))
    np.testing.assert_array_equal(state.tray_rank, [-1, 3, 2, 1, 0])
    state, _ = step(state, jnp.array([0.0, 0.0, 1.0]), params)
    assert int(state.held) == 1  # brick 1 is on top
    state, _ = step(state, jnp.array([0.0, 0.0, -1.0]), params)
    assert int(state.status[1]) == TRAY and int(state.tray_rank[1]) == 3
    # In a disassembly, bricks go in as they come out: 4 first, then 3; 3 comes back out.
    ep = disassemble()
    order = [int(s.held) for s in ep.states]
    first_two = list(dict.fromkeys(h for h in order if h >= 0))[:2]
    cut = next(k for k, s in enumerate(ep.states) if int(physics.in_tray(s)) == 2)
    state = ep.states[cut]
    assert state.gripper[0] >= params.tray_x0
    taken, _ = stepper("disassembly")(state, jnp.array([0.0, 0.0, 1.0]), params)
    assert int(taken.held) == first_two[1]


def test_only_a_brick_with_a_free_top_is_grasped():
    """Brick 2 sits one stud over brick 1's right end: brick 1's grasp point is clear of
    it, but brick 1 cannot be taken while brick 2 rests on it; brick 2 can. In the
    preset, the fingers reaching brick 2's grasp point would put the body into brick 4:
    nothing is caught either."""
    env, params = G.make("disassembly", [None, (0, 3), (1, 6)])
    dynamics = jax.jit(physics.dynamics)
    close = jnp.array([0.0, 0.0, 1.0])
    built = env.initial_state(params, jax.random.key(0))
    lower = dynamics(dataclasses.replace(built, gripper=jnp.array([2.0, 2.0])), close, params)
    assert int(lower.held) == -1 and bool(lower.closed)
    upper = dynamics(dataclasses.replace(built, gripper=jnp.array([5.2, 3.1])), close, params)
    assert int(upper.held) == 2
    np.testing.assert_allclose(upper.gripper, [5.0, 3.0])
    env, params = world("disassembly")
    state = dataclasses.replace(env.initial_state(params, jax.random.key(0)),
                                gripper=jnp.array([4.5, 2.0]))  # fmt: skip
    check_invariants(host(state), params)
    nxt, _ = stepper("disassembly")(state, close, params)
    assert int(nxt.held) == -1


def test_a_non_finite_action_does_nothing():
    env, params = world("disassembly")
    state, _ = env.reset(jax.random.key(0), params)
    for bad in ([jnp.nan, 0.5, 1.0], [0.5, jnp.inf, 1.0], [0.5, 0.5, jnp.nan]):
        nxt, ts = stepper("disassembly")(state, jnp.array(bad), params)
        assert not bool(ts.extras["effective"])
        same = dataclasses.replace(nxt, step_count=state.step_count)
        jax.tree.map(np.testing.assert_array_equal, same, state)


# -- scripted episodes -----------------------------------------------------------------------


def test_scripted_disassembly_takes_the_preset_apart_in_time():
    """Each removable brick, top down: over it, down, grasp, up, to the tray, let go. The
    episode terminates (within the default limit) with every brick in the tray and a
    normalized return of 1."""
    ep = disassemble()
    n = PRESET.n_bricks
    assert ep.terminated[-1] and not any(ep.truncated)
    assert len(ep.task) <= G.default_max_steps(n)
    assert sum(ep.task) == pytest.approx(0.1 * (n - 1))
    assert sum(ep.task) / (0.1 * (n - 1)) == pytest.approx(1.0)
    assert sorted(t for t in ep.task if t) == [pytest.approx(0.1)] * (n - 1)
    np.testing.assert_array_equal(ep.end.status, [PLACED] + [TRAY] * (n - 1))
    for state in ep.states:
        check_invariants(host(state), world("disassembly")[1])


def test_scripted_assembly_builds_the_preset():
    """Each goal slot, parents first: take the tray's top brick, carry it above the slot,
    lower it until it touches, let go; it snaps, and the episode terminates with every
    slot filled."""
    ep = assemble()
    n = PRESET.n_bricks
    _, params = world("assembly")
    assert ep.terminated[-1] and not any(ep.truncated)
    assert len(ep.task) <= G.default_max_steps(n)
    assert sum(ep.task) == pytest.approx(0.1 * (n - 1))
    assert bool(physics.filled_slots(ep.end, params)[1:].all())
    np.testing.assert_array_equal(ep.end.status, [PLACED] * n)
    np.testing.assert_array_equal(ep.end.x, PRESET.offsets())
    np.testing.assert_array_equal(ep.end.z, PRESET.layers())


def test_disassembly_ends_where_assembly_starts():
    """What Reverse RL relies on: a finished disassembly (every brick in the tray, the tip
    in the tray zone, open, empty) is an assembly start state, the same one the assembly
    draws for that tip."""
    end = disassemble(key=3).end
    env, params = world("assembly")
    gx, gz = np.asarray(end.gripper)
    assert float(params.tray_x0) <= gx <= float(params.x_hi) and 1.0 <= gz <= float(params.z_hi)
    start = dataclasses.replace(env.initial_state(params, jax.random.key(0)), gripper=end.gripper)
    end = dataclasses.replace(end, step_count=start.step_count)
    jax.tree.map(np.testing.assert_array_equal, end, start)
    # and the assembly's start states all lie in that zone, open and empty:
    starts = jax.vmap(env.initial_state, in_axes=(None, 0))(
        params, jax.random.split(jax.random.key(1), 64)
    )
    assert (starts.gripper[:, 0] >= params.tray_x0).all() and (
        starts.gripper[:, 0] <= params.x_hi
    ).all()
    assert not starts.closed.any() and (starts.held == -1).all()


# -- the environment's properties ------------------------------------------------------------


def test_episodes_are_determined_by_the_key():
    a, b, c = disassemble(key=5), disassemble(key=5), disassemble(key=6)
    assert a.task == b.task and a.reward == b.reward
    for s, t in zip(a.states, b.states, strict=True):
        jax.tree.map(np.testing.assert_array_equal, s, t)
    assert float(a.states[0].gripper[0]) != float(c.states[0].gripper[0])
    assert bool(world("disassembly")[0].deterministic(world("disassembly")[1]))


def test_jit_and_vmap_agree_with_single_steps():
    env, params = world("disassembly")
    keys = jax.random.split(jax.random.key(0), 4)
    states, ts = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    assert ts.observation.features.shape == (4, env.feature_size)
    actions = jax.random.uniform(jax.random.key(1), (6, 4, 3), minval=-1, maxval=1)
    batched = jax.jit(jax.vmap(env.step, in_axes=(0, 0, None)))
    singles = [jax.tree.map(lambda a, i=i: a[i], states) for i in range(4)]
    for t in range(6):
        states, ts = batched(states, actions[t], params)
        for i in range(4):
            singles[i], one = stepper("disassembly")(singles[i], actions[t, i], params)
            np.testing.assert_allclose(states.gripper[i], singles[i].gripper, atol=1e-6)
            np.testing.assert_array_equal(states.status[i], singles[i].status)
            assert float(ts.reward[i]) == pytest.approx(float(one.reward))


def test_padding_changes_nothing_on_the_real_bricks():
    """The scripted disassembly replayed with 8 bricks (3 of padding): the same tip, the same
    bricks, the same rewards; the padding stays absent and observes as zeros."""
    small = disassemble(key=2)
    big_env, big_params = world("disassembly", 8)
    actions = iter(small.actions)
    big = play("disassembly", G.make_params(PRESET, max_bricks=8), 2, lambda s: next(actions, None),
               1000, max_bricks=8)  # fmt: skip
    assert big.task == small.task and big.terminated == small.terminated
    for s, b in zip(small.states, big.states, strict=True):
        np.testing.assert_array_equal(s.gripper, b.gripper)
        np.testing.assert_array_equal(s.x, b.x[:5])
        np.testing.assert_array_equal(s.status, b.status[:5])
        assert (np.asarray(b.status[5:]) == ABSENT).all()
    features = big_env.observe(big.end, big_params).features
    assert big_env.feature_size == G.feature_size(8) == features.shape[0]
    assert not np.asarray(features[6 + 10 * 5 :]).any()


@pytest.mark.parametrize("direction", ["disassembly", "assembly"])
def test_shaping_is_off_by_default_and_potential_based(direction):
    """By default the reward is the task's; with both weights on, each step adds
    ``Phi(s') - Phi(s)``, so an episode's shaping sums to ``Phi(end) - Phi(start)``."""
    episode = disassemble if direction == "disassembly" else assemble
    plain = episode()
    assert plain.reward == plain.task
    env, _ = world(direction)
    params = G.make_params(PRESET, reach_shaping=1.0, carry_shaping=1.0)
    shaped = episode(params=params)
    assert shaped.task == plain.task
    potential = jax.jit(env.potential)
    phis = [float(potential(s, params)) for s in shaped.states]
    extra = np.array(shaped.reward) - np.array(shaped.task)
    np.testing.assert_allclose(extra, np.diff(phis), atol=1e-5)
    assert extra.sum() == pytest.approx(phis[-1] - phis[0], abs=1e-4)
    assert np.abs(extra).max() > 0.01
    held = np.array([int(s.held) >= 0 for s in shaped.states])
    assert np.ptp(np.array(phis)[held]) > 0 and np.ptp(np.array(phis)[~held]) > 0
    # The finished task has Phi = 0 (stopping short never pays), and no grasp or release
    # of the solution (each finishes a leg) lowers Phi.
    assert shaped.terminated[-1] and phis[-1] == pytest.approx(0.0, abs=1e-6)
    events = np.flatnonzero(np.diff(held.astype(int)) != 0)
    assert len(events) == 2 * 4 and (np.diff(phis)[events] >= -1e-6).all()


@pytest.mark.parametrize("direction", ["disassembly", "assembly"])
def test_a_drop_costs_what_the_carry_gained(direction):
    """Opening the fingers where the brick does not belong (in the air left of the
    structure, where it falls loose to the table) takes back what the carry had gained."""
    from reverse_rl.gripper import potentials

    episode = disassemble if direction == "disassembly" else assemble
    env, _ = world(direction)
    params = G.make_params(PRESET, reach_shaping=0.0, carry_shaping=1.0)
    states = episode(params=params).states
    grasped = next(s for s in states if int(s.held) >= 0)
    away = dataclasses.replace(grasped, gripper=jnp.array([-3.7, 4.0]))
    away = dataclasses.replace(away, x=away.x.at[grasped.held].set(-3.7 - 2.0),
                               z=away.z.at[grasped.held].set(3.0))  # fmt: skip
    dropped, _ = stepper(direction)(away, jnp.array([0.0, 0.0, -1.0]), params)
    assert int(dropped.status[grasped.held]) == LOOSE
    phi = jax.jit(env.potential)
    bound = float(potentials.leg_bound(params))
    # Four legs to carry again, none under way; the carry had made up some of one.
    assert float(phi(dropped, params)) == pytest.approx(-4 * bound / SCALE, abs=1e-5)
    assert float(phi(away, params)) > float(phi(dropped, params)) + 0.5


def test_the_observation_layout():
    env, params = world("disassembly")
    state = dataclasses.replace(env.initial_state(params, jax.random.key(0)),
                                gripper=jnp.array([2.0, 5.0]))  # fmt: skip
    obs = env.observe(state, params)
    assert obs.features.dtype == jnp.float32 and obs.features.shape == (G.feature_size(5),)
    np.testing.assert_array_equal(obs.action_mask, [True])
    f = np.asarray(obs.features)
    np.testing.assert_allclose(f[:6], [0.2, 0.5, 0, 0, 0, (13 - 2) / SCALE])
    bricks = f[6:].reshape(5, 10)
    # brick 3: placed at (-1, 2), its grasp point (1, 3); its slot is filled.
    np.testing.assert_allclose(bricks[3], [1, 1, 0, 0, 0, -0.1, -0.2, -0.1, -0.2, 1], atol=1e-6)
    np.testing.assert_allclose(bricks[0, 7:], 0)  # the base has no goal slot


def test_augmented_action_is_the_realised_move():
    ep = disassemble(key=1)
    for a, b, aug, eff in zip(ep.states, ep.states[1:], ep.augmented, ep.effective, strict=False):
        shift = (np.asarray(b.gripper) - np.asarray(a.gripper)) / 0.5
        np.testing.assert_allclose(aug[:2], shift, atol=1e-5)
        assert aug[2] == (1.0 if bool(b.closed) else -1.0)
        assert eff == (np.abs(shift).max() > 2e-6 or bool(a.closed) != bool(b.closed))


# -- building one ----------------------------------------------------------------------------


def test_building_refuses_what_the_gripper_world_does_not_have():
    with pytest.raises(ValueError, match="gripper world has physical rules only"):
        G.make("assembly", "5", rules="reference")
    with pytest.raises(ValueError, match="direction"):
        G.make_env("sideways", 5)
    with pytest.raises(ValueError, match="unknown gripper parameter 'slip'"):
        G.make_params("5", slip=0.1)
    with pytest.raises(ValueError, match="snap_tolerance"):
        G.make_params("5", snap_tolerance=0.5)
    with pytest.raises(ValueError, match="max_move"):
        G.make_params("5", max_move=0)
    with pytest.raises(ValueError, match="max_steps"):
        G.make_params("5", max_steps=0)
    with pytest.raises(ValueError, match="max_bricks"):
        G.make("assembly", "5", max_bricks=4)
    with pytest.raises(ValueError, match="overlaps"):
        G.make_params([None, (0, 3), (0, 4)])  # two bricks sharing studs


def test_from_world_reads_one_structure():
    from reverse_rl.world import World

    env, params = G.from_world("disassembly", World(structure="5", max_steps=77))
    assert isinstance(env, G.GripperDisassemblyEnv) and env.max_bricks == 5
    assert int(params.max_steps) == 77 and int(params.n_bricks) == 5
    env, params = G.from_world("assembly", World(structure="5"), max_bricks=7)
    assert env.max_bricks == 7 and int(params.max_steps) == G.default_max_steps(5)
    with pytest.raises(ValueError, match="not supported yet"):
        G.from_world("assembly", World(structures="5,10"))
    with pytest.raises(ValueError, match="physical rules only"):
        G.from_world("assembly", World(rules="reference"))


def test_make_params_lays_out_the_workspace():
    p = G.make_params("5", max_bricks=6)
    assert (float(p.x_lo), float(p.tray_x0), float(p.x_hi), float(p.z_hi)) == (-5, 13, 17, 5)
    np.testing.assert_array_equal(p.goal_valid, [False, True, True, True, True, False])
    np.testing.assert_array_equal(p.goal_x, [0, -1, 3, -1, 5, 0])
    assert G.DIRECTIONS["assembly"] is G.GripperAssemblyEnv
    assert hash(G.make_env("assembly", 5)) == hash(G.make_env("assembly", 5))
