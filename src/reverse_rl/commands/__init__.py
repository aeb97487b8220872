"""Subcommands of ``rrl``; see :mod:`reverse_rl.cli`."""
