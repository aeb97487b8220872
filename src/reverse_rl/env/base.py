"""What assembly and disassembly share: construction, ``reset`` and ``step``.

The public ``step`` enforces the invariants once (range checks, step counting,
termination versus truncation, rewards, masks); a direction only supplies its
initial state, its transition (``can_act``, ``act``, ``augmented_action``), its
goal test and its masks, all from ``rules``.

Every method but ``reset`` and ``step`` also runs on numpy states and
parameters (see :mod:`reverse_rl.env.rules`): the Gymnasium face steps one
host-side episode with them, through :meth:`BrickEnv.outcome` as ``step``
does.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp

from reverse_rl.env import effects
from reverse_rl.env import rules as R
from reverse_rl.env.types import NUM_POSITIONS, Array, EnvParams, Observation, State, TimeStep
from reverse_rl.rulesets import REFERENCE, RuleSet


@dataclasses.dataclass(frozen=True)
class BrickEnv:
    """A brick environment of static shape; all numbers come in ``EnvParams``.

    The object holds no state and is hashable, so it can be closed over by
    jitted functions or passed as a static argument.
    """

    max_bricks: int
    """``N``: bricks per structure, padding included (fixes every array shape)."""
    rules: RuleSet = REFERENCE
    """The rule set; its name (``reference``, ``physical``) is accepted too and
    turned into the :class:`~reverse_rl.rulesets.RuleSet` on construction."""
    mask: str = "none"
    """``none``, ``brick`` (the reference's per-brick mask) or ``feasible`` (joint)."""
    goal_in_obs: bool = False
    """Observe the target too: 6 numbers per brick (:func:`rules.goal_features`) instead
    of the reference's 3, so one policy can be handed any structure."""

    direction: ClassVar[str] = ""

    def __post_init__(self) -> None:
        # Frozen: the one write, so that ``env.rules`` is a RuleSet whatever was given.
        object.__setattr__(self, "rules", R.rule_set(self.rules))
        if self.mask not in R.MASKS:
            raise ValueError(f"unknown mask {self.mask!r}; choose one of {', '.join(R.MASKS)}")
        if self.max_bricks < 2:
            raise ValueError(f"max_bricks must be at least 2, got {self.max_bricks}")

    # -- shapes ------------------------------------------------------------------------------

    @property
    def num_positions(self) -> int:
        """``P``: positions on top of a brick."""
        return NUM_POSITIONS

    @property
    def action_shape(self) -> tuple[int, int, int]:
        """Sizes of the three action branches ``(brick, target, position)``."""
        return (self.max_bricks, self.max_bricks, NUM_POSITIONS)

    @property
    def feature_size(self) -> int:
        """Length of ``Observation.features``: 3 numbers per brick, 6 with the goal."""
        return (R.GOAL_FEATURES if self.goal_in_obs else 3) * self.max_bricks

    # -- what a direction supplies -----------------------------------------------------------

    def initial_state(self, params: EnvParams) -> State:
        """The state an episode starts from."""
        raise NotImplementedError

    def can_act(self, state: State, action: Array, params: EnvParams) -> Array:
        """bool []: whether an in-range ``action`` may change the structure (for certain,
        or by chance where :meth:`chancy` holds)."""
        raise NotImplementedError

    def chancy(self, state: State, action: Array, params: EnvParams) -> Array:
        """bool []: whether what an action that :meth:`can_act` allows does depends on
        the step's draws (a non-reversible effect may happen)."""
        raise NotImplementedError

    def act(
        self, state: State, action: Array, params: EnvParams, draws: Array | None = None
    ) -> tuple[State, Array, Array, Array]:
        """What an in-range ``action`` that :meth:`can_act` allows does, given the step's
        ``draws`` (:func:`effects.effect_draws`; None where :meth:`chancy` does not hold):
        ``(state, lands, removed, gain)``, the state it leads to, whether it took
        effect (bool []), the bricks it took off (bool [N]) and the net goal
        connections it made (int32 [], see :func:`rules.step_reward`)."""
        raise NotImplementedError

    def augmented_action(self, state: State, next_state: State, action: Array) -> Array:
        """int32 [3]: ``(brick, parent, position)`` of the connection that an effective
        ``action`` made (the brick is connected in ``next_state``) or removed (it was
        in ``state``): the brick the action named, wherever it went."""
        xp = R.array_namespace(state.parent)
        brick = action[0]
        placed = next_state.connected[brick]
        parent = xp.where(placed, next_state.parent[brick], state.parent[brick])
        position = xp.where(placed, next_state.position[brick], state.position[brick])
        return xp.asarray([brick, parent, position], dtype=xp.int32)

    def feasible_mask(self, state: State, params: EnvParams) -> Array:
        """bool [N, N, P]: the joint mask of physically possible actions."""
        raise NotImplementedError

    def brick_mask(self, state: State, params: EnvParams) -> Array:
        """bool [N]: the reference's coarse per-brick mask."""
        raise NotImplementedError

    def is_done_state(self, state: State, params: EnvParams) -> Array:
        """bool []: the task's goal holds in ``state`` (built, or taken apart)."""
        raise NotImplementedError

    def deterministic(self, params: EnvParams) -> Array:
        """bool []: no chance decides an outcome (neither slips nor drag): a step's result
        follows from the state and the action alone."""
        return ~effects.effects_on(params)

    def ends_episode(self, was_done: Array, is_done: Array) -> Array:
        """bool []: whether a step ends the episode, from :meth:`is_done_state` before
        it (``was_done``) and after it (``is_done``): by default, when it reaches the
        goal."""
        return is_done

    # -- the public API ----------------------------------------------------------------------

    def effective_actions(self, state: State, params: EnvParams) -> Array:
        """bool [N, N, P]: :meth:`can_act` of every action at once; the rules are
        elementwise, so they broadcast over a grid of all actions."""
        xp = R.array_namespace(state.parent)
        ids = xp.arange(self.max_bricks)
        grid = (ids[:, None, None], ids[None, :, None], xp.arange(NUM_POSITIONS)[None, None, :])
        # ``&`` broadcasts a removal's [N, 1, 1] to every target and position, and
        # costs less on the host than ``broadcast_to``.
        return xp.ones(self.action_shape, dtype=bool) & self.can_act(state, grid, params)  # type: ignore[no-any-return]

    def action_mask(self, state: State, params: EnvParams) -> Array:
        """bool [N, N, P]: the configured mask, never empty."""
        if self.mask == "none":
            return R.array_namespace(state.parent).ones(self.action_shape, dtype=bool)
        if self.mask == "brick":
            allowed = self.brick_mask(state, params)
        else:
            allowed = self.feasible_mask(state, params)
        mask = R.brick_rows(allowed) if self.mask == "brick" else allowed
        return R.never_empty(mask)

    def observe_features(self, state: State, params: EnvParams) -> Array:
        """``Observation.features`` of ``state``: with the goal or without."""
        return R.goal_features(state, params) if self.goal_in_obs else R.features(state)

    def observe(self, state: State, params: EnvParams) -> Observation:
        """The observation of ``state``, with its action mask."""
        return Observation(
            features=self.observe_features(state, params),
            action_mask=self.action_mask(state, params),
        )

    def start(self, params: EnvParams, key: Array) -> State:
        """The initial state of an episode reset with ``key``: its ``State.key`` is
        :func:`effects.episode_key` of it where the world has effects, zeros (nothing
        draws from it) where it has none (what ``reset`` and ``AutoReset`` use)."""
        state = self.initial_state(params)
        key = R.when(
            effects.effects_on(params), lambda: effects.episode_key(key), lambda: state.key
        )
        return dataclasses.replace(state, key=key)

    def reset(self, key: Array, params: EnvParams) -> tuple[State, TimeStep]:
        """Start an episode. The episode's effects draw from ``key`` (see
        :meth:`start`); the initial state itself does not depend on it."""
        state = self.start(params, key)
        return state, TimeStep(
            observation=self.observe(state, params),
            reward=jnp.float32(0.0),
            terminated=jnp.bool_(False),
            truncated=jnp.bool_(False),
            extras={
                "effective": jnp.bool_(False),
                "augmented_action": jnp.full((3,), -1, dtype=jnp.int32),
                "removed": jnp.zeros((self.max_bricks,), dtype=bool),
            },
        )

    def outcome(
        self, effective: Array, was_done: Array, is_done: Array,
        step_count: Array, params: EnvParams, gain: Array | None = None,
    ) -> tuple[Array, Array, Array]:  # fmt: skip
        """``(terminated, truncated, reward)`` of a step, from its facts: whether it
        took effect, :meth:`is_done_state` before and after it, the step count
        after it and its ``gain`` (see :func:`rules.step_reward`; 1 if not given).
        Termination wins over truncation on the same step."""
        terminated = self.ends_episode(was_done, is_done)
        truncated = (step_count >= params.max_steps) & ~terminated
        # The step that achieves the goal is the last effective one, even where the
        # episode ends a step later (reference disassembly).
        reward = R.step_reward(effective, effective & is_done, params, gain)
        return terminated, truncated, reward

    def step(self, state: State, action: Array, params: EnvParams) -> tuple[State, TimeStep]:
        """Take ``action = (brick, target, position)``: deterministic given the state,
        whose key decides the chances of the effects (none when ``params.slip`` and
        ``params.drag`` are 0).

        Out-of-range actions (a policy can't produce them; the Gymnasium face
        rejects them) do nothing. An action that is in range but infeasible is a
        no-op with reward 0, as in the reference.
        """
        action = jnp.asarray(action, dtype=jnp.int32)
        upper = jnp.array(self.action_shape, dtype=jnp.int32)
        in_range = ((action >= 0) & (action < upper)).all()
        safe = jnp.clip(action, 0, upper - 1)
        # Without effects (parameters shared by every environment, as in training) the
        # branch skips the draws and the effects' rules altogether.
        moved, lands, removed, gain = R.when(
            effects.effects_on(params),
            lambda: self.act(
                state, safe, params, effects.effect_draws(state.key, state.step_count)
            ),
            lambda: self.act(state, safe, params),
        )
        effective = self.can_act(state, safe, params) & in_range & lands
        next_state = jax.tree.map(lambda a, b: jnp.where(effective, a, b), moved, state)
        next_state = next_state.replace(step_count=state.step_count + 1)
        terminated, truncated, reward = self.outcome(
            effective,
            self.is_done_state(state, params),
            self.is_done_state(next_state, params),
            next_state.step_count,
            params,
            gain,
        )
        augmented = self.augmented_action(state, moved, safe)
        return next_state, TimeStep(
            observation=self.observe(next_state, params),
            reward=reward,
            terminated=terminated,
            truncated=truncated,
            extras={
                "effective": effective,
                "augmented_action": jnp.where(effective, augmented, -1).astype(jnp.int32),
                "removed": removed & effective,
            },
        )
