"""Reverse Reinforcement Learning for assembly, in JAX.

Importing the package sets a safe XLA flag (see ``reverse_rl._xla``) and
registers the Gymnasium ids; it does not import JAX itself.
"""

from reverse_rl._xla import ensure_safe_xla_flags

ensure_safe_xla_flags()

__version__ = "0.1.0"


def _register_gymnasium() -> None:
    try:
        import gymnasium
    except ImportError:  # Gymnasium is a dependency, but keep the core usable without it.
        return
    for env_id, entry_point in (
        ("reverse_rl/BrickAssembly-v0", "reverse_rl.env.gym:BrickAssemblyGymEnv"),
        ("reverse_rl/BrickDisassembly-v0", "reverse_rl.env.gym:BrickDisassemblyGymEnv"),
    ):
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point)


_register_gymnasium()
