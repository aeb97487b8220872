"""Shared test setup: the package (and with it the safe XLA flag) before JAX, and one
compilation cache for the session.

The suite compiles far more than it runs, so it asks LLVM for its level 0 (XLA's CPU
default is 3) unless ``XLA_FLAGS`` already names a level: on two cores the default suite
took 13 min 15 s at level 3, 9 min 26 s at level 1 and, with the cache below, 8 min 54 s
at level 1 and 8 min 10 s at level 0 (user CPU 16 min 39 s and 13 min 44 s), every test
passing at each level. The tests check behaviour and tolerances, not bits; results pages
are made at the default level (``reverse_rl._xla`` says why it stays the default).
Subprocesses the tests start inherit the setting.

Many tests build the same small programs again (a fresh trainer is a fresh closure, so
``jax.jit`` traces and compiles it anew), in this process, in the other test process
and in the command lines they start. A persistent compilation cache in a folder made
for the session, which every one of them inherits through ``JAX_COMPILATION_CACHE_DIR``
(unless it is set already), compiles each only once; the folder goes when the session
ends.
"""

import json
import os
import shutil
import tempfile

import pytest

from reverse_rl import _xla  # the package sets its own flags; it imports no JAX

_xla.ensure_safe_xla_flags(flags={_xla.OPT_LEVEL_FLAG: "0"})

_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "")
if _WORKER.startswith("gw") and hasattr(os, "sched_setaffinity"):
    # One core per test process, set before JAX starts, so XLA sizes its thread pool to
    # that core: the suite runs one process per core already, and two processes each
    # spreading its small ops over both cores only contend (as `rrl reproduce` pins its
    # workers). The command lines a test starts inherit the core.
    _CORES = sorted(os.sched_getaffinity(0))
    if len(_CORES) > 1:
        os.sched_setaffinity(0, {_CORES[int(_WORKER[2:]) % len(_CORES)]})

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    # Set in the first process (pytest itself); its test processes inherit it.
    _CACHE = tempfile.mkdtemp(prefix="reverse-rl-tests-jax-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")
else:
    _CACHE = None


HEAVY_FIRST = (
    "test_entity.py", "test_reversal.py", "test_sac.py", "test_reproduce.py",
    "test_reverse.py", "test_effect_blind.py", "test_identity.py", "test_finetune.py",
    "test_runs.py", "test_faults.py", "test_ppo.py", "test_gaussian.py", "test_env.py",
)  # fmt: skip
"""The test files that take longest (about 110 s down to 25 s of one process each,
summed from one run's ``--durations``), heaviest first. Each file runs whole in one test process
(``--dist loadfile``), so the suite's wall time is its CPU time over two processes plus
the tail where one has finished and the other still runs its last file: handing out the
heavy files first, the small ones last (``--no-loadscope-reorder`` keeps this order;
xdist would otherwise sort files by their number of tests), shortens that tail."""


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(HEAVY_FIRST)))


def pytest_unconfigure(config):
    if _CACHE is not None:
        shutil.rmtree(_CACHE, ignore_errors=True)


@pytest.fixture
def two_bricks(tmp_path):
    """A structure file of two bricks (one to move): the gripper world compiles several
    times faster on it than on the 5 preset."""
    structure = tmp_path / "two.json"
    structure.write_text(json.dumps({"name": "2 bricks", "goal": [None, [0, 3]]}))
    return structure
