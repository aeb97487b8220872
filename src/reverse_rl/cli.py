"""The ``rrl`` command: one subcommand per config dataclass, its options made by tyro.

Every option of a subcommand is a field of its config in
:mod:`reverse_rl.experiments.config`: tyro takes the name, type, default and
the docstring under the field (nested configs give prefixed options such as
``--ppo.learning-rate``). The subcommand's function in
:mod:`reverse_rl.commands` then runs the parsed config. Bad input is refused
in one line, ``rrl <command>: error: <what is wrong>``, with exit code 2,
before anything compiles: parsing and every check import no JAX.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Annotated, Any, Union

import tyro

from reverse_rl.agents.config import PPOConfig, RRLSettings, SACConfig
from reverse_rl.commands import evaluate, pictures, playback, reproduce, sweep, train
from reverse_rl.errors import StructureError, UsageError
from reverse_rl.experiments import config as C
from reverse_rl.experiments.resolve import expand_aliases

__all__ = ["COMMANDS", "EXIT_USAGE", "StructureError", "UsageError", "main", "parse"]

EXIT_USAGE = 2
"""Exit code of bad input: arguments, structures, configs, checkpoints."""
EXIT_INTERRUPTED = 130
"""Exit code of a command stopped by Ctrl-C (SIGINT), as a shell reports it."""


@dataclasses.dataclass(frozen=True)
class Command:
    """One subcommand of ``rrl``."""

    config: type
    """Its config dataclass, which tyro makes the options of."""
    run: Callable[[Any, Sequence[str]], int]
    """``run(config, argv)``: runs it and returns the exit code; ``argv`` is the command
    line after ``rrl`` (recorded beside results)."""
    summary: str
    """One line for ``rrl --help``."""
    start: Any = None
    """The config whose values the options start from; the class's defaults when None."""
    rewrite: Callable[[Sequence[str]], list[str]] | None = None
    """Spells out short option names before the command line is parsed (``rrl train``'s
    aliases of nested options)."""


COMMANDS = {
    "train": Command(
        C.TrainConfig, train.train_command, "train PPO, Reverse RL or SAC into a run folder",
        # With learner configs to start from, the --ppo.*, --rrl.* and --sac.* options exist
        # and show their classes' defaults; the preset's values are laid under them after
        # parsing.
        start=C.TrainConfig(ppo=PPOConfig(), rrl=RRLSettings(), sac=SACConfig()),
        rewrite=expand_aliases,
    ),
    "evaluate": Command(
        C.EvaluateConfig, evaluate.evaluate_command,
        "evaluate a saved policy on a direction and structure",
    ),
    "reproduce": Command(
        C.ReproduceConfig, reproduce.reproduce_command,
        "reproduce the paper's Table 1 and Figure 3",
    ),
    "sweep": Command(
        C.SweepConfig, sweep.sweep_command, "train a grid of runs on Ray (see docs/sweeps.md)"
    ),
    "render": Command(
        C.RenderConfig, pictures.render_command, "draw a structure (image, LDraw model or text)"
    ),
    "play": Command(
        C.PlayConfig, playback.play_command,
        "play the optimal sequence of a structure, or a trained policy, and draw it",
    ),
    "structure": Command(
        C.StructureConfig, pictures.structure_command, "validate, convert or generate a structure"
    ),
}  # fmt: skip
"""The subcommands by name."""

MARKERS = (tyro.conf.DisallowNone, tyro.conf.AvoidSubcommands)
"""How every field becomes options: ``None`` is only a default, never typed (so
``X | None`` takes an X, and ``bool | None`` is a ``--flag/--no-flag`` pair), and a
nested config is always a group of prefixed options, never a subcommand."""


def _parse_int(text: str) -> int:
    """An integer, also written as ``100_000`` or ``1e5`` (the way budgets are written)."""
    try:
        return int(text)
    except ValueError:
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not value.is_integer():
            raise ValueError(f"invalid int value: {text!r}") from None
        return int(value)


REGISTRY = tyro.constructors.ConstructorRegistry()


@REGISTRY.primitive_rule
def _integers(
    info: tyro.constructors.PrimitiveTypeInfo,
) -> tyro.constructors.PrimitiveConstructorSpec | None:
    if info.type is not int:
        return None
    return tyro.constructors.PrimitiveConstructorSpec(
        nargs=1,
        metavar="INT",
        instance_from_str=lambda args: _parse_int(args[0]),
        is_instance=lambda x: isinstance(x, int) and not isinstance(x, bool),
        str_from_instance=lambda x: [str(x)],
    )


# --------------------------------------------------------------------------------------------
# One-line errors
# --------------------------------------------------------------------------------------------


class _Refused(UsageError):
    """The command line, refused by tyro; the message is one line."""


def _option(argument: Any) -> str:
    """The option (or positional's name) of one of tyro's argument definitions."""
    lowered = argument.lowered
    if argument.is_positional():
        metavar = str(lowered.metavar)
        return metavar if re.fullmatch(r"[A-Z][A-Z_-]*", metavar) else argument.field.extern_name
    flags = list(lowered.name_or_flags)
    return next((f for f in flags if f.startswith("--")), flags[0])


def _event_line(event: Any) -> str | None:
    """One line for one of tyro's parse-error events, or None for an event not known here.

    tyro's error events are its private interface (``tyro._errors``); anything
    unexpected about them falls back to :func:`_box_line`.
    """
    errors = tyro._errors
    if isinstance(event, errors.InvalidChoice):
        choices = ", ".join(event.choices)
        return f"{_option(event.argument)}: invalid choice {event.value!r} (choose from {choices})"
    if isinstance(event, errors.UnrecognizedArgs):
        return f"unrecognized arguments: {' '.join(event.tokens)}"
    if isinstance(event, errors.MissingArgs):
        names = ", ".join(_option(a.arg) for a in event.missing_arguments)
        return f"the following arguments are required: {names}"
    if isinstance(event, errors.MissingSubcommand):
        return f"choose a command: {', '.join(COMMANDS)} (see rrl --help)"
    if isinstance(event, errors.BadValue):
        return f"{_option(event.argument)}: expected a value"
    if isinstance(event, errors.InstantiationFailure):
        message = " ".join(str(event.message).split("\n\n")[0].split())
        unparsed = re.match(r"no type matching (.+?) could be instantiated from \[(.*)\]", message)
        if unparsed:  # tyro's words for a value of an `X | None` field
            message = f"invalid value {unparsed[2]} (expected {unparsed[1]})"
        return f"{_option(event.argument)}: {message}" if event.argument is not None else message
    return None


def _box_line(text: str) -> str:
    """tyro's printed error box as one line: its text up to the first rule."""
    words = []
    for line in text.splitlines()[1:]:
        inner = line.strip().strip("│╭╮╰╯").strip()
        if not inner or set(inner) <= set("─"):
            break
        words.append(inner)
    return " ".join(" ".join(words).split()) or "invalid arguments (see --help)"


@contextlib.contextmanager
def _one_line_errors() -> Iterator[None]:
    """tyro's refusals as :class:`_Refused`, one line each, instead of its printed box."""

    def hook(event: Any) -> None:
        try:
            line = _event_line(event)
        except Exception:  # the private event interface changed: use the printed box
            line = None
        if line is not None:
            raise _Refused(line)

    captured = io.StringIO()
    register = getattr(getattr(tyro, "_errors", None), "on_parse_error", None)
    refused = False
    try:
        with (
            contextlib.redirect_stderr(captured),
            register(hook) if register is not None else contextlib.nullcontext(),
        ):
            yield
    except _Refused:
        refused = True
        raise
    except SystemExit as exc:
        if exc.code not in (0, None):
            refused = True
            raise _Refused(_box_line(captured.getvalue())) from None
        raise
    finally:
        if not refused:
            sys.stderr.write(captured.getvalue())  # warnings, not errors: pass them on


# --------------------------------------------------------------------------------------------
# Parsing and running
# --------------------------------------------------------------------------------------------


def _tyro(
    target: Any, argv: Sequence[str], prog: str, default: Any = None, description: str | None = None
) -> Any:
    kwargs = {} if default is None else {"default": default}
    return tyro.cli(
        target,
        args=list(argv),
        prog=prog,
        description=description,
        config=MARKERS,
        registry=REGISTRY,
        **kwargs,
    )


def parse(argv: Sequence[str]) -> tuple[str, Any]:
    """The subcommand that ``argv`` names and its config, from the options after it.

    Raises :class:`UsageError` (one line) for a bad command line; ``--help``
    prints the help and raises ``SystemExit(0)``. Imports no JAX.
    """
    argv = list(argv)
    if argv and not argv[0].startswith("-") and argv[0] not in COMMANDS:
        raise UsageError(f"invalid command {argv[0]!r} (choose from {', '.join(COMMANDS)})")
    with _one_line_errors():
        if not argv or argv[0] not in COMMANDS:  # no command: tyro lists them, or refuses
            _tyro(
                _choices(), argv, "rrl", description="Reverse Reinforcement Learning for assembly."
            )
        name, command = argv[0], COMMANDS[argv[0]]
        options = command.rewrite(argv[1:]) if command.rewrite is not None else argv[1:]
        config = _tyro(command.config, options, f"rrl {name}", default=command.start)
    return name, config


def _choices() -> Any:
    """Every subcommand as one union, for tyro's listing (``rrl --help``)."""
    return Union[  # type: ignore[valid-type]  # noqa: UP007  (built at run time, for tyro)
        tuple(
            Annotated[command.config, tyro.conf.subcommand(name, description=command.summary)]
            for name, command in COMMANDS.items()
        )
    ]


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``rrl``; returns the exit code (also used by the console script)."""
    from reverse_rl import __version__

    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--version"]:
        print(f"reverse-rl {__version__}")
        return 0
    prog = f"rrl {argv[0]}" if argv and argv[0] in COMMANDS else "rrl"
    try:
        try:
            name, config = parse(argv)
        except SystemExit as exc:  # --help, printed
            return exc.code if isinstance(exc.code, int) else 0
        return int(COMMANDS[name].run(config, argv) or 0)
    except UsageError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:  # Ctrl-C before a run's own handlers, or a second one
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
