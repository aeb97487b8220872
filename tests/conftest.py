"""Shared test setup: the package (and with it the safe XLA flag) before JAX.

The suite compiles far more than it runs, so it asks LLVM for its level 1 (XLA's CPU
default is 3) unless ``XLA_FLAGS`` already names a level: on two cores the default suite
took 9 min 26 s instead of 13 min 15 s, every test passing at both levels. The tests
check behaviour and tolerances, not bits; results pages are made at the default level
(``reverse_rl._xla`` says why it stays the default). Subprocesses the tests start
inherit the setting.
"""

from reverse_rl import _xla  # the package sets its own flags; it imports no JAX

_xla.ensure_safe_xla_flags(flags={_xla.OPT_LEVEL_FLAG: "1"})
