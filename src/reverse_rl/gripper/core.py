"""The gripper world's environments: one step rule, two directions.

:class:`GripperEnv` holds the public ``reset`` / ``step`` / ``observe`` and enforces
the invariants once (step counting, termination versus truncation, rewards); a
direction supplies its start state, its progress count and its shaping potential.
The rule itself is :func:`reverse_rl.gripper.physics.dynamics`.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp

from reverse_rl.env.types import Array, Observation, TimeStep
from reverse_rl.gripper import physics, potentials
from reverse_rl.gripper import types as T
from reverse_rl.gripper.types import GripperParams, GripperState
from reverse_rl.rulesets import RuleSet

RULES = "physical"
"""The one rule set of the gripper world: bricks rest on studs, never inside each other."""
MOVE_EPS = 1e-6
"""A tip that moved less than this did not move (the step was not effective)."""


def check_rules(rules: str | RuleSet) -> str:
    """The rule set's name, ``physical``; ``ValueError`` in one line for any other."""
    name = rules.name if isinstance(rules, RuleSet) else rules
    if name != RULES:
        raise ValueError(f"the gripper world has physical rules only, got rules={name!r}")
    return RULES


@dataclasses.dataclass(frozen=True)
class GripperEnv:
    """A gripper environment of static shape; all numbers come in ``GripperParams``.

    The object holds no state and is hashable, so it can be closed over by jitted
    functions or passed as a static argument.
    """

    max_bricks: int
    """``N``: bricks per structure, padding included (fixes every array shape)."""
    rules: str = RULES
    """The rule set's name: only ``physical`` (a RuleSet of that name is accepted)."""
    mask: str = "none"
    """Action mask: only ``none`` (the action is continuous; the mask is a dummy)."""

    direction: ClassVar[str] = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "rules", check_rules(self.rules))
        if self.mask != "none":
            raise ValueError(f"the gripper world has no action mask, got mask={self.mask!r}")
        if self.max_bricks < 2:
            raise ValueError(f"max_bricks must be at least 2, got {self.max_bricks}")

    # -- shapes ------------------------------------------------------------------------------

    @property
    def feature_size(self) -> int:
        """Length of ``Observation.features``."""
        return T.feature_size(self.max_bricks)

    @property
    def action_size(self) -> int:
        """Numbers in an action: ``(vx, vz, grip)``."""
        return T.ACTION_SIZE

    @property
    def action_shape(self) -> tuple[int]:
        """Shape of an action."""
        return (T.ACTION_SIZE,)

    # -- what a direction supplies -----------------------------------------------------------

    def initial_state(self, params: GripperParams, key: Array) -> GripperState:
        """The state an episode reset with ``key`` starts from."""
        raise NotImplementedError

    def progress(self, state: GripperState, params: GripperParams) -> Array:
        """int32 []: what the task counts (slots filled, or bricks in the tray); each unit
        is worth ``params.reward``."""
        raise NotImplementedError

    def potential(self, state: GripperState, params: GripperParams) -> Array:
        """float32 []: the shaping potential ``Phi``; 0 with both shaping weights 0."""
        raise NotImplementedError

    # -- the public API ----------------------------------------------------------------------

    def start(self, params: GripperParams, key: Array) -> GripperState:
        """:meth:`initial_state` (what ``reset`` and ``env.wrappers.AutoReset`` call)."""
        return self.initial_state(params, key)

    def is_done_state(self, state: GripperState, params: GripperParams) -> Array:
        """bool []: every real brick but the base is where the task wants it."""
        return self.progress(state, params) >= params.n_bricks - 1

    def dynamics(self, state: GripperState, action: Array, params: GripperParams) -> GripperState:
        """The deterministic move / grip rule alone (:func:`physics.dynamics`): no step
        count, no reward; what a reversal replays."""
        return physics.dynamics(state, action, params)

    def deterministic(self, params: GripperParams) -> Array:
        """bool []: True; nothing in this world happens by chance."""
        return jnp.bool_(True)

    def observe(self, state: GripperState, params: GripperParams) -> Observation:
        """The observation: 6 global numbers ``[gx, gz, closed, holding, in_tray / N,
        tray_x0 - gx]``, then 10 per brick ``[present, placed, loose, held, in_tray,
        grasp point - tip (x, z), goal slot's grasp point - tip (x, z), slot filled]``;
        lengths are divided by ``SCALE``; a tray brick's position, the base's goal and
        every number of a padding brick are 0. The action mask is a single True."""
        gx, gz = state.gripper[0], state.gripper[1]
        status = state.status
        holding = state.held >= 0
        glob = jnp.stack([
            gx / T.SCALE, gz / T.SCALE, state.closed.astype(jnp.float32),
            holding.astype(jnp.float32), physics.in_tray(state) / self.max_bricks,
            (params.tray_x0 - gx) / T.SCALE,
        ])  # fmt: skip
        boxed = (status == T.PLACED) | (status == T.LOOSE) | (status == T.HELD)
        slot = params.goal_valid
        per_brick = jnp.stack(
            [
                status != T.ABSENT,
                status == T.PLACED,
                status == T.LOOSE,
                status == T.HELD,
                status == T.TRAY,
                jnp.where(boxed, (state.x + physics.HALF - gx) / T.SCALE, 0.0),
                jnp.where(boxed, (state.z + 1.0 - gz) / T.SCALE, 0.0),
                jnp.where(slot, (params.goal_x + physics.HALF - gx) / T.SCALE, 0.0),
                jnp.where(slot, (params.goal_z + 1.0 - gz) / T.SCALE, 0.0),
                physics.filled_slots(state, params),
            ],
            axis=1,
        ).astype(jnp.float32)
        return Observation(
            features=jnp.concatenate([glob.astype(jnp.float32), per_brick.reshape(-1)]),
            action_mask=jnp.ones((1,), dtype=bool),
        )

    def shaping(self, state: GripperState, nxt: GripperState, params: GripperParams) -> Array:
        """float32 []: the shaping reward of a step from ``state`` to ``nxt``,
        ``Phi(nxt) - Phi(state)``. With both weights 0 (the default) it is 0 and, where the
        parameters are not batched, the potentials are not computed at all (they cost as
        much as a third of a step)."""
        on = (params.reach_shaping != 0) | (params.carry_shaping != 0)
        return jax.lax.cond(
            on,
            lambda: self.potential(nxt, params) - self.potential(state, params),
            lambda: jnp.float32(0.0),
        )

    def unshaped(self, params: GripperParams) -> GripperParams:
        """``params`` paying the task's reward alone: both shaping weights 0."""
        zero = jnp.zeros_like(params.reach_shaping)
        return dataclasses.replace(params, reach_shaping=zero, carry_shaping=zero)

    def reset(self, key: Array, params: GripperParams) -> tuple[GripperState, TimeStep]:
        """Start an episode; its start state is drawn with ``key``."""
        state = self.start(params, key)
        zero, no = jnp.float32(0.0), jnp.bool_(False)
        # The keys and shapes of every step's extras, so scans see one structure.
        extras = {
            "effective": no,
            "augmented_action": jnp.zeros((T.ACTION_SIZE,), dtype=jnp.float32),
            "task_reward": zero,
        }
        return state, TimeStep(self.observe(state, params), zero, no, no, extras)

    def step(
        self, state: GripperState, action: Array, params: GripperParams
    ) -> tuple[GripperState, TimeStep]:
        """Take ``action = (vx, vz, grip)`` in ``[-1, 1]^3`` (clipped; a non-finite one
        does nothing). The reward is the task's (``reward`` per unit of progress, either
        way) plus the shaping ``Phi(s') - Phi(s)``; ``extras["task_reward"]`` is the
        task's alone."""
        nxt = self.dynamics(state, action, params)
        nxt = dataclasses.replace(nxt, step_count=state.step_count + 1)
        shift = nxt.gripper - state.gripper
        moved = (jnp.abs(shift[0]) > MOVE_EPS) | (jnp.abs(shift[1]) > MOVE_EPS)
        effective = moved | (nxt.closed != state.closed)
        gain = self.progress(nxt, params) - self.progress(state, params)
        task = params.reward * gain.astype(jnp.float32)
        shaping = self.shaping(state, nxt, params)
        terminated = self.is_done_state(nxt, params)
        truncated = (nxt.step_count >= params.max_steps) & ~terminated
        per_move = jnp.where(params.max_move > 0, shift / params.max_move, 0.0)
        augmented = jnp.concatenate([per_move, jnp.where(nxt.closed, 1.0, -1.0)[None]])
        return nxt, TimeStep(
            observation=self.observe(nxt, params),
            reward=(task + shaping).astype(jnp.float32),
            terminated=terminated,
            truncated=truncated,
            extras={
                "effective": effective,
                "augmented_action": augmented.astype(jnp.float32),
                "task_reward": task,
            },
        )


# -- the two directions ----------------------------------------------------------------------


def built(params: GripperParams, tip: Array) -> GripperState:
    """The target structure, every real brick placed at its goal slot, the gripper open
    and empty at ``tip``."""
    n = params.goal_x.shape[0]
    real = jnp.arange(n) < params.n_bricks
    return GripperState(
        x=params.goal_x.astype(jnp.float32),
        z=params.goal_z.astype(jnp.float32),
        status=jnp.where(real, T.PLACED, T.ABSENT).astype(jnp.int32),
        tray_rank=jnp.full((n,), -1, dtype=jnp.int32),
        gripper=tip.astype(jnp.float32),
        closed=jnp.bool_(False),
        held=jnp.int32(-1),
        step_count=jnp.int32(0),
        key=jnp.zeros((2,), dtype=jnp.uint32),
    )


def uniform(key: Array, lo: Array, hi: Array) -> Array:
    """float32 [2]: a point drawn uniformly from the box ``[lo, hi]``."""
    return jax.random.uniform(key, (2,), minval=lo, maxval=hi, dtype=jnp.float32)


class GripperDisassemblyEnv(GripperEnv):
    """Take the built structure apart into the tray: ``reward`` per brick put in the tray
    (and as much taken off per brick taken out); done when all are in it."""

    direction = "disassembly"

    def initial_state(self, params: GripperParams, key: Array) -> GripperState:
        """The target, built; the tip at a uniform x, at the top of the workspace."""
        lo = jnp.stack([params.x_lo, params.z_hi])
        hi = jnp.stack([params.x_hi, params.z_hi])
        return built(params, uniform(key, lo, hi))

    def progress(self, state: GripperState, params: GripperParams) -> Array:
        """Bricks in the tray."""
        return physics.in_tray(state)

    def potential(self, state: GripperState, params: GripperParams) -> Array:
        """:func:`reverse_rl.gripper.potentials.disassembly`."""
        return potentials.disassembly(state, params)


class GripperAssemblyEnv(GripperEnv):
    """Build the structure from the tray: ``reward`` per goal slot filled (and as much
    taken off per slot emptied); done when all are filled."""

    direction = "assembly"

    def initial_state(self, params: GripperParams, key: Array) -> GripperState:
        """Every real brick but the base in the tray (brick 1 on top, so it comes out
        first; ranks from 0, as releases into an empty tray give them); the tip uniform in
        the tray zone. Up to the bricks' labels, exactly where a disassembly ends."""
        lo = jnp.stack([params.tray_x0, jnp.float32(1.0)])
        hi = jnp.stack([params.x_hi, params.z_hi])
        state = built(params, uniform(key, lo, hi))
        ids = jnp.arange(self.max_bricks)
        tray = (ids > 0) & (state.status == T.PLACED)
        return dataclasses.replace(
            state,
            x=jnp.where(tray, params.tray_x0, state.x),
            z=jnp.where(tray, 0.0, state.z),
            status=jnp.where(tray, T.TRAY, state.status).astype(jnp.int32),
            tray_rank=jnp.where(tray, params.n_bricks - 1 - ids, -1).astype(jnp.int32),
        )

    def progress(self, state: GripperState, params: GripperParams) -> Array:
        """Goal slots filled."""
        filled = physics.filled_slots(state, params).astype(jnp.int32)
        return physics.fold(jnp.add, physics.unroll(filled))

    def potential(self, state: GripperState, params: GripperParams) -> Array:
        """:func:`reverse_rl.gripper.potentials.assembly`."""
        return potentials.assembly(state, params)
