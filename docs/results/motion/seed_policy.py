"""One seed's saved policy of a run folder, for the diagnostic scripts beside this file."""

from typing import Any

import jax

from reverse_rl.experiments.checkpoint import load_policy


def seed_policy(run: str, direction: str, seed_index: int) -> tuple[Any, Any, Any, Any]:
    """``(spec, params, network, head)`` of seed ``seed_index`` (its position in the run's
    seeds) of ``RUN/models/last/DIRECTION.msgpack``."""
    spec, params, _ = load_policy(f"{run}/models/last/{direction}.msgpack")
    network, head = spec.build()
    return spec, jax.tree.map(lambda x: x[seed_index], params), network, head
