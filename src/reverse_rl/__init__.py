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
    # Entry points are strings, so registering imports no JAX; ``vector_entry_point`` is
    # what ``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")`` builds.
    for env_id, package, kind in (
        ("reverse_rl/BrickAssembly-v0", "env", "BrickAssembly"),
        ("reverse_rl/BrickDisassembly-v0", "env", "BrickDisassembly"),
        ("reverse_rl/GripperAssembly-v0", "gripper", "GripperAssembly"),
        ("reverse_rl/GripperDisassembly-v0", "gripper", "GripperDisassembly"),
    ):
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point=f"reverse_rl.{package}.gym:{kind}GymEnv",
                vector_entry_point=f"reverse_rl.{package}.vector:{kind}VectorEnv",
            )


_register_gymnasium()
