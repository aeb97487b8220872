"""Work that cannot finish, refused before anything compiles: :func:`check_fits`.

A run is refused in one line, naming the option and the largest value that fits,
when it would

- overflow a counter: the environment and the learners count steps and updates in
  int32, so the steps of one seed (whole rollouts), ``--checkpoint-every``,
  ``--ppo.eval-on-train-env`` and ``--rrl.finetune`` stay at most
  :data:`INT32_MAX`;
- not fit in memory: :func:`bytes_per_seed` is a lower bound of what one seed
  keeps while it trains, from the config alone. For each learner, its rollout
  buffer (``num_envs x num_steps`` stored steps, each holding the float32
  observation, the acting head's action mask, one bool per logit, and
  :data:`STEP_SCALARS` float32 numbers: action, log-probability, value, reward,
  flags) and :data:`STATE_COPIES` float32 copies of its actor's and critic's
  parameters (parameters, gradient, Adam's two moments); for SAC, its replay buffer
  (``buffer_size`` transitions: two observations, the action, the reward and two flags)
  and the same copies of its actor's and its four critics' parameters (twin critics and
  their targets); XLA's working memory comes on top. Times the seeds, it must stay below
  the machine's physical memory;
- not finish: its environment steps over all seeds, at
  :data:`FASTEST_STEPS_PER_SECOND` (a floor on the time: faster than any machine
  trains this package), must take at most :data:`LONGEST_SECONDS`.

The sizes of a structure distribution are bounded where it is parsed, before any
structure is generated (:data:`reverse_rl.distributions.MAX_RANDOM_BRICKS`).
Nothing here imports JAX.
"""

from __future__ import annotations

import itertools
import os

from reverse_rl.agents.config import MIXTURE_COMPONENTS, PPOConfig, SACConfig
from reverse_rl.errors import UsageError
from reverse_rl.experiments.config import TrainConfig
from reverse_rl.world import World

__all__ = [
    "FASTEST_STEPS_PER_SECOND",
    "INT32_MAX",
    "LONGEST_SECONDS",
    "bytes_per_seed",
    "check_fits",
    "memory_bytes",
]

INT32_MAX = 2**31 - 1
"""The largest count an int32 counter holds."""
FASTEST_STEPS_PER_SECOND = 10_000_000
"""Environment steps per second (all seeds together) that no training here reaches: 250
times the paper preset's 40 thousand on the 2-core CPU of the speed page
(docs/results/README.md: 8 seeds x 100k steps trained in 20 s), about what the vmapped
environment alone steps there without any learning."""
LONGEST_SECONDS = 30 * 24 * 3600
"""The longest run accepted, at :data:`FASTEST_STEPS_PER_SECOND`: 30 days."""
STEP_SCALARS = 8
"""float32 numbers a rollout stores per step besides its observation and mask."""
STATE_COPIES = 4
"""float32 copies of a learner's parameters while it trains."""
NUM_POSITIONS = 7
"""Positions of a brick on another (as the environment's ``NUM_POSITIONS``)."""


def memory_bytes() -> int | None:
    """The machine's physical memory, or None where the system does not say."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):
        return None


GAUSSIAN_LOGITS = 6
"""The gripper world's three dimensions: a mean and a log-deviation each."""


def _logits(head: str, n: int) -> int:
    """The number of logits of an action head over ``n`` bricks."""
    p = NUM_POSITIONS
    return {
        "factorized": 2 * n + p,
        "joint": n * n * p,
        "autoregressive": n + n * n + n * n * p,
        "brick-conditioned": n + n * n + n * p,
        "brick": n,
        "gaussian": GAUSSIAN_LOGITS,
        "gaussian-mixture": MIXTURE_COMPONENTS * (1 + GAUSSIAN_LOGITS),  # a weight + a Gaussian
    }.get(head, n * n * p)


def _mlp(inputs: int, hidden: tuple[int, ...], outputs: int) -> int:
    widths = (inputs, *hidden, outputs)
    return sum((a + 1) * b for a, b in itertools.pairwise(widths))


def _learner_bytes(ppo: PPOConfig, head: str, n: int, observation: int) -> int:
    logits = _logits(head, n)
    # An entity network reads one token per brick: its weights do not grow with n.
    inputs = observation if ppo.network == "mlp" else observation // max(n, 1)
    outputs = logits if ppo.network == "mlp" else NUM_POSITIONS
    params = _mlp(inputs, ppo.hidden, outputs) + _mlp(inputs, ppo.hidden, 1)
    step = 4 * observation + logits + 4 * STEP_SCALARS
    return ppo.batch_size * step + 4 * STATE_COPIES * params


GRIPPER_FEATURES = (6, 10)
"""The gripper world's observation: 6 numbers, then 10 per brick
(:func:`reverse_rl.gripper.types.feature_size`, which imports JAX)."""


def _sac_bytes(sac: SACConfig, features: int, actions: int) -> int:
    transition = 4 * (2 * features + actions + 1) + 2
    params = _mlp(features, sac.hidden, 2 * actions) + 4 * _mlp(features + actions, sac.hidden, 1)
    return sac.buffer_size * transition + 4 * STATE_COPIES * params


def _bricks(world: World) -> int:
    if world.structures is not None:
        from reverse_rl.distributions import parse

        return parse(world.structures, rules=world.rules or "reference").max_bricks
    return world.load().n_bricks


def bytes_per_seed(cfg: TrainConfig) -> int:
    """A lower bound of the memory one seed of the resolved ``cfg`` trains in (see the
    module docstring)."""
    n = _bricks(cfg.world)
    if cfg.sac is not None:  # the gripper world's: (vx, vz, grip)
        return _sac_bytes(cfg.sac, GRIPPER_FEATURES[0] + GRIPPER_FEATURES[1] * n, 3)
    assert cfg.ppo is not None  # resolved
    goal = cfg.world.structures is not None or cfg.ppo.network != "mlp"
    observation = (6 if goal else 3) * n
    heads: tuple[str, ...] = (cfg.ppo.head,)
    if cfg.algo == "rrl" and cfg.rrl is not None:
        heads = (cfg.rrl.disassembly_head, cfg.rrl.assembly_head)
    return sum(_learner_bytes(cfg.ppo, h, n, observation) for h in heads)


def _steps_per_seed(cfg: TrainConfig) -> int:
    """Environment steps of one seed: whole rollouts (SAC's: whole evaluation periods;
    Reverse RL's SAC assembly learner's beside its disassembly rollouts), fine-tuning's
    included."""
    return cfg.num_updates * cfg.steps_per_update


def _size(n: float) -> str:
    for unit, scale in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{int(n)} bytes"


def _duration(seconds: float) -> str:
    days = seconds / 86400
    return f"{days / 365:.3g} years" if days >= 365 else f"{days:.3g} days"


def _refuse(option: str, value: int, reason: str, most: int) -> UsageError:
    fits = f"at most {most} fits" if most >= 1 else "no value fits"
    return UsageError(f"{option} {value}: {reason}; {fits}")


def check_fits(cfg: TrainConfig) -> None:
    """:class:`UsageError` in one line, naming the option and what would fit, when the
    resolved ``cfg`` would overflow a counter, not fit in memory or not finish (see
    the module docstring)."""
    if cfg.sac is not None:
        _check_sac(cfg, cfg.sac)
        return
    assert cfg.ppo is not None  # resolved
    _check_counters(cfg, cfg.ppo)
    _check_time(cfg, cfg.ppo.total_timesteps)
    _check_memory(cfg, cfg.ppo)


def _check_sac(cfg: TrainConfig, sac: SACConfig) -> None:
    """SAC's counters (steps, the buffer's slots), time and memory (its replay buffer)."""
    counts = [("--checkpoint-every", cfg.checkpoint_every), ("--sac.buffer-size", sac.buffer_size)]
    size = sac.steps_per_update
    _check_counts(cfg, counts, ("--sac.total-timesteps", sac.total_timesteps),
                  f"whole evaluation periods of {size}", size)  # fmt: skip
    _check_time(cfg, sac.total_timesteps, "--sac.total-timesteps")
    memory = memory_bytes()
    one = bytes_per_seed(cfg)
    if memory is not None and cfg.seeds * one > memory:
        why = (f"{cfg.seeds} seeds need at least {_size(cfg.seeds * one)} ({_size(one)} each, "
               f"most of it the replay buffer), more than this machine's {_size(memory)} "
               "of memory")  # fmt: skip
        if one > memory:
            raise _refuse("--sac.buffer-size", sac.buffer_size, why,
                          sac.buffer_size * memory // one)  # fmt: skip
        raise _refuse("--seeds", cfg.seeds, why, memory // one)


def _check_counters(cfg: TrainConfig, ppo: PPOConfig) -> None:
    counts = [("--checkpoint-every", cfg.checkpoint_every),
              ("--ppo.eval-on-train-env", ppo.eval_on_train_env)]  # fmt: skip
    if cfg.rrl is not None:
        counts.append(("--rrl.finetune", cfg.rrl.finetune))
    _check_counts(cfg, counts, ("--total-timesteps", ppo.total_timesteps),
                  f"whole rollouts of {ppo.batch_size}", ppo.batch_size)  # fmt: skip


def _check_counts(
    cfg: TrainConfig, counts: list[tuple[str, int]], total: tuple[str, int], unit: str, size: int
) -> None:
    """Each of ``counts`` (option, value), and the steps of one seed (``total``: the option
    of the budget and its value; ``unit``: what its steps come in, ``size`` steps each),
    within an int32 counter."""
    for option, value in counts:
        if value > INT32_MAX:
            raise _refuse(option, value, "more than an int32 counter holds", INT32_MAX)
    steps = _steps_per_seed(cfg)
    if steps > INT32_MAX:
        most = (INT32_MAX // size) * size
        raise _refuse(*total, f"{steps} env steps per seed ({unit}) overflow the int32 step "
                      "counters", most)  # fmt: skip


def _check_time(cfg: TrainConfig, total: int, option: str = "--total-timesteps") -> None:
    steps = _steps_per_seed(cfg)
    floor = cfg.seeds * steps / FASTEST_STEPS_PER_SECOND
    if floor <= LONGEST_SECONDS:
        return
    budget = FASTEST_STEPS_PER_SECOND * LONGEST_SECONDS
    why = (f"{cfg.seeds} seeds x {steps} env steps would take at least {_duration(floor)} "
           f"(at {FASTEST_STEPS_PER_SECOND:.0e} steps/s, faster than any machine trains; "
           f"the limit is {_duration(LONGEST_SECONDS)})")  # fmt: skip
    if steps <= budget:  # fewer seeds would do
        raise _refuse("--seeds", cfg.seeds, why, budget // steps)
    raise _refuse(option, total, why, budget // cfg.seeds)


def _check_memory(cfg: TrainConfig, ppo: PPOConfig) -> None:
    memory = memory_bytes()
    if memory is None:
        return
    one = bytes_per_seed(cfg)
    if one > memory:
        raise UsageError(
            f"--ppo.num-envs {ppo.num_envs} x --ppo.num-steps {ppo.num_steps}: one seed's "
            f"rollouts and learners need at least {_size(one)}, more than this machine's "
            f"{_size(memory)} of memory; make the rollouts shorter"
        )
    if cfg.seeds * one > memory:
        why = (f"{cfg.seeds} seeds need at least {_size(cfg.seeds * one)} ({_size(one)} each), "
               f"more than this machine's {_size(memory)} of memory")  # fmt: skip
        raise _refuse("--seeds", cfg.seeds, why, memory // one)
