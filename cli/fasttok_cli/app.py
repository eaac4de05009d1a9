"""The ``fasttok`` app: global options, command registration, one error handler.

Each command lives in ``fasttok_cli.commands.<name>`` and exposes
``register(app)``. Heavy imports (JAX, MuJoCo, transformers) happen inside the
commands that need them, so ``fasttok --help`` stays fast.
"""

from __future__ import annotations

import importlib
import os
import sys
import traceback
import types
import typing
from typing import Any, Optional

import typer
import typer.main

from fasttok import __version__
from fasttok.errors import FasttokError
from fasttok_cli import console

COMMAND_MODULES = [
    "train",
    "re_horizon",
    "info",
    "inspect",
    "stats",
    "convert",
    "build_dp",
    "finetune",
    "policy_bench",
    "serve",
    "record",
    "eval",
]

app = typer.Typer(
    name="fasttok",
    help=(
        "FAST action tokens for real-time autoregressive robot policies.\n\n"
        "Horizons are written 400ms, 0.4s, 6steps or a bare integer (steps); seconds need "
        "the control rate (--fps, in Hz) unless the source records it. Results go to "
        "stdout (--json where offered), progress and warnings to stderr. Exit codes: "
        "0 ok, 2 bad input (one line says what to fix), 1 internal error."
    ),
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode="markdown",
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        console.out.print(f"fasttok {__version__}")
        raise typer.Exit()


@app.callback()
def _global(
    version: Optional[bool] = typer.Option(
        None, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="Only results and warnings."),
    verbose: int = typer.Option(0, "-v", "--verbose", count=True, help="More detail on stderr (-vv: tracebacks)."),
) -> None:
    console.set_verbosity(-1 if quiet else verbose)


for _name in COMMAND_MODULES:
    try:
        _module = importlib.import_module(f"fasttok_cli.commands.{_name}")
    except ModuleNotFoundError as _exc:  # a command not written yet
        if _exc.name != f"fasttok_cli.commands.{_name}":
            raise
        continue
    _module.register(app)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``fasttok`` console script; returns the exit code."""
    from fasttok.artifacts import set_command_line

    args = _global_flags_first(list(sys.argv[1:] if argv is None else argv))
    training = argv is None and next((a for a in args if not a.startswith("-")), None) == "finetune"
    if training:
        from fasttok.allocator import tune_for_training

        tune_for_training()  # a training process of its own, before JAX starts (not for in-process calls)
    set_command_line(["fasttok", *args])
    try:
        command = typer.main.get_command(app)
        set_metavars(command)
        from fasttok.readers.decoded import run_cache

        with run_cache():  # a log is decoded once per run, whatever the passes and workers
            code = command.main(args=args, prog_name="fasttok", standalone_mode=False)
        if code == INTERRUPTED:  # typer turns KeyboardInterrupt into Exit(130) and returns its code
            raise KeyboardInterrupt
    except FasttokError as exc:
        console.err.print(f"fasttok: error: {exc}", markup=False, highlight=False)
        return 2
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except typer.Abort as exc:  # typer turns an EOFError into Abort; fasttok has no prompts, so a file ended early
        return _internal_error(exc.__cause__ or exc)
    except _click_errors() as exc:  # usage errors: bad option, missing argument, no command
        if type(exc).__name__ == "NoArgsIsHelpError":
            exc.show(file=sys.stderr)  # prints the help
            return 2
        ctx = getattr(exc, "ctx", None)
        where = f"'{ctx.command_path} --help'" if ctx is not None else "'fasttok --help'"
        console.err.print(f"fasttok: error: {exc.format_message()} (see {where})", markup=False, highlight=False)
        return 2 if isinstance(exc, _usage_errors()) else int(getattr(exc, "exit_code", 2) or 2)
    except KeyboardInterrupt:
        console.err.print("fasttok: interrupted", markup=False, highlight=False)
        if training and "jax" in sys.modules:
            # finetune's own process, after JAX ran: an XLA compilation still in flight can crash the
            # interpreter's teardown after Ctrl-C (exit 139 in 3 of 4 interrupts during the first compile).
            # Every file it writes is closed by now (a checkpoint is saved synchronously and waited for
            # before the interrupt propagates; staged outputs are removed as it unwinds), and fasttok
            # registers no atexit writers, so leave without the teardown.
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(INTERRUPTED)
        return INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - last line of defence: internal error
        return _internal_error(exc)
    return 0


def _internal_error(exc: BaseException) -> int:
    """One line for an unexpected exception (its traceback at -vv); exit code 1."""
    if console.verbosity() >= 2:
        traceback.print_exception(exc)
    console.err.print(
        f"fasttok: internal error: {type(exc).__name__}: {exc} (rerun with -vv for a traceback)",
        markup=False,
    )
    return 1


INTERRUPTED = 130
"""Exit code after Ctrl-C (128 + SIGINT), with ``fasttok: interrupted`` on stderr."""

_METAVARS = {"int": "INT", "float": "FLOAT", "str": "TEXT", "Path": "PATH", "bool": "FLAG"}


def set_metavars(command) -> None:
    """Metavars for ``--help``: FLAG for boolean flags (and -v's count), INT/FLOAT/TEXT/PATH for values.

    typer 0.29 prints Python types (``<bool>``, ``<list[Path]>``); this sets
    click-style names on every parameter of ``command`` and its subcommands.
    Arguments show their name (``SOURCES...``) in the usage line and their type
    in the table.
    """
    for sub in getattr(command, "commands", {}).values():
        set_metavars(sub)
    names = types.SimpleNamespace(help_option_names=(app.info.context_settings or {})["help_option_names"])
    help_option = command.get_help_option(names)  # created once, cached by the command
    for param in [*command.params, *([help_option] if help_option is not None else [])]:
        if param.metavar is not None:
            continue
        annotation = param.type_descriptor.annotation
        if param.type_descriptor.is_list:
            annotation = typing.get_args(annotation)[0]
        name = getattr(annotation, "__name__", str(annotation))
        if getattr(param, "is_flag", False) or getattr(param, "count", False):
            label = "FLAG"
        else:
            label = _METAVARS.get(name, name.upper())
        if param.param_type_name == "argument":
            shown = label + ("..." if param.nargs != 1 else "")
            param.metavar = (param.name or "arg").upper() + ("..." if param.nargs != 1 else "")
            param.display_type_rich = lambda ctx, shown=shown: shown  # the type column of the help table
        else:
            param.metavar = label


_GLOBAL_FLAGS = {"-q", "--quiet", "-v", "-vv", "-vvv", "--verbose"}


def _global_flags_first(args: list[str]) -> list[str]:
    """Let -q/-v stand anywhere (``fasttok stats F -q``): move them before the subcommand.

    Only whole tokens before a ``--`` move; none of fasttok's options takes such a value.
    """
    end = args.index("--") if "--" in args else len(args)
    flags = [a for a in args[:end] if a in _GLOBAL_FLAGS]
    if not flags:
        return args
    rest = [a for a in args[:end] if a not in _GLOBAL_FLAGS] + args[end:]
    return flags + rest


def _click_module():
    """The click that typer runs on (typer ≥ 0.26 bundles its own copy as ``typer._click``)."""
    try:
        from typer._click import exceptions as click
    except ImportError:  # pragma: no cover - older typer uses the click package
        import click  # type: ignore[no-redef]  # same role, the standalone package
    return click


def _click_classes(name: str) -> tuple[Any, ...]:  # click exception classes
    """``name`` (ClickException, UsageError) from typer's bundled click and the click package, if any."""
    classes = [getattr(_click_module(), name)]
    try:
        import click

        classes.append(getattr(click, name))
    except ImportError:  # pragma: no cover
        pass
    return tuple(classes)


def _click_errors() -> tuple[Any, ...]:  # click exception classes
    return _click_classes("ClickException")


def _usage_errors() -> tuple[Any, ...]:  # click exception classes
    return _click_classes("UsageError")

if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
