"""The package's error types. A leaf: every layer may import it, it imports nothing.

Library code raises these for bad input; the ``rrl`` command prints their message
as one line and exits with code 2.
"""

from __future__ import annotations


class UsageError(Exception):
    """Bad input (an option, a config, a run folder, a checkpoint); the message is one
    line naming what is wrong."""


class StructureError(UsageError, ValueError):
    """A structure that cannot be used; the message is one line naming the fault."""
