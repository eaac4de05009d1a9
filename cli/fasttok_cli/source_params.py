"""The options of every source-reading command, declared once: :class:`SourceOptions` and :func:`source_options`.

typer cannot share a parameter list between commands, so :func:`source_options`
injects the shared parameters (:data:`SOURCE_PARAMS`) into a command's
signature in place of one placeholder parameter, and hands the command one
:class:`SourceOptions`::

    @app.command("stats")
    @source_options()
    def stats_cmd(sources: List[Path] = ..., opts: SourceOptions = SOURCE, json_out: bool = ...) -> None:
        check_sources(sources, opts)
        episodes = open_cli_source(sources[0], opts)

``@source_options(help={"fps": "…"})`` words an option for one command.
Adding an option (say ``--state-key``): a field of :class:`SourceOptions`, a
row of :data:`SOURCE_PARAMS`, its :class:`~fasttok.readers.ReadOptions` field
in :meth:`SourceOptions.read_options`, and, when it applies to some formats
only, its row in ``fasttok_cli.source_options.APPLIES_TO``.
"""

from __future__ import annotations

import copy
import functools
import inspect
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, Callable, Optional

import typer

from fasttok.errors import InputError
from fasttok_cli.common import (
    DIMS_OPTION,
    FIELD_OPTION,
    FPS_HELP,
    GAP_FACTOR_OPTION,
    JOINTS_OPTION,
    KEY_OPTION,
    PUBLISHER_OPTION,
    SKIP_BAD_FILES_OPTION,
    SKIP_BAD_OPTION,
    STRICT_OPTION,
    TOPIC_OPTION,
    check_fps,
)
from fasttok_cli.options import parse_dims

if TYPE_CHECKING:
    from fasttok.readers import ReadOptions

FPS_OPTION = typer.Option(None, "--fps", help=FPS_HELP)


@dataclass(frozen=True)
class SourceOptions:
    """The source options as given (``key`` comma-separated, ``dims`` in ``0:7,8`` syntax, ``fps`` in Hz).

    ``skip_bad``: a directory or glob of files: skip the bad files (:mod:`fasttok.multisource`); it is no
    :class:`~fasttok.readers.ReadOptions` field (each file is read the same way).

    ``given``: the flags typed on the command line (``--key``…); None outside
    a command, where "given" means a value other than the default.
    """

    fps: Optional[float] = None
    key: str = "action"
    dims: Optional[str] = None
    topic: Optional[str] = None
    field: Optional[str] = None
    gap_factor: float = 5.0
    strict: bool = False
    skip_bad_messages: bool = False
    publisher: Optional[str] = None
    joints: Optional[str] = None
    skip_bad: bool = False
    given: Optional[frozenset] = None

    def values(self) -> dict[str, Any]:
        """The option values by parameter name (``given`` left out)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "given"}

    def given_flags(self) -> list[str]:
        """The format-specific flags given, in ``APPLIES_TO`` order (see :func:`fasttok_cli.source_options.given_options`)."""
        if self.given is None:
            from fasttok_cli.source_options import given_options

            return given_options(**self.values())
        return [flag for flag in _FLAG_ORDER if flag in self.given]

    def read_options(self) -> "ReadOptions":
        """:class:`~fasttok.readers.ReadOptions` from the option strings (each value checked; one line on a bad one)."""
        from fasttok.readers import ReadOptions
        keys = tuple(k.strip() for k in str(self.key or "action").split(",") if k.strip())
        if not keys:
            raise InputError(f"--key '{self.key}' names no feature",
                             hint="e.g. --key action or --key action,observation.state")
        check_fps(self.fps)
        if not self.gap_factor > 1.0:  # also refuses NaN
            raise InputError(f"--gap-factor must be > 1, got {self.gap_factor}")
        parsed = parse_dims(self.dims)
        joints = self.joints
        joint_list = tuple(j.strip() for j in joints.split(",") if j.strip()) if joints is not None else None
        if joint_list is not None and (not joint_list or len(set(joint_list)) != len(joint_list)):
            raise InputError(f"--joints '{joints}' must name distinct joints", hint="e.g. --joints shoulder,elbow,wrist")
        return ReadOptions(
            keys=keys,
            dims=tuple(parsed) if parsed is not None else None,
            topic=self.topic,
            field=self.field,
            fps=self.fps,
            strict=self.strict,
            gap_factor=self.gap_factor,
            skip_bad_messages=self.skip_bad_messages,
            publisher=self.publisher,
            joints=joint_list,
        )


# (parameter name, annotation, typer option): the order they appear in --help
SOURCE_PARAMS: tuple[tuple[str, Any, Any], ...] = (
    ("fps", Optional[float], FPS_OPTION),
    ("key", str, KEY_OPTION),
    ("dims", Optional[str], DIMS_OPTION),
    ("topic", Optional[str], TOPIC_OPTION),
    ("field", Optional[str], FIELD_OPTION),
    ("gap_factor", float, GAP_FACTOR_OPTION),
    ("strict", bool, STRICT_OPTION),
    ("skip_bad_messages", bool, SKIP_BAD_OPTION),
    ("publisher", Optional[str], PUBLISHER_OPTION),
    ("joints", Optional[str], JOINTS_OPTION),
    ("skip_bad", bool, SKIP_BAD_FILES_OPTION),
)
SOURCE_FLAGS = {name: option.param_decls[0] for name, _, option in SOURCE_PARAMS}
"""Parameter name → its flag (``gap_factor`` → ``--gap-factor``)."""
# the format-specific flags, in fasttok_cli.source_options.APPLIES_TO's order
_FLAG_ORDER = ["--key", "--topic", "--field", "--gap-factor", "--skip-bad-messages", "--joints", "--publisher"]

SOURCE: Any = None
"""The placeholder default of a command's :class:`SourceOptions` parameter (replaced by :func:`source_options`)."""


def source_options(into: str = "opts", help: dict[str, str] | None = None) -> Callable:
    """Decorator: replace the command's ``into`` parameter by the shared source options; pass it a :class:`SourceOptions`.

    ``help``: per-command help texts by parameter name (``{"fps": …}``).
    """
    help = help or {}
    unknown = set(help) - set(SOURCE_FLAGS)
    if unknown:
        raise ValueError(f"no source option named {sorted(unknown)}")

    def decorate(fn: Callable) -> Callable:
        sig = inspect.signature(fn, eval_str=True)
        params = list(sig.parameters.values())
        at = [p.name for p in params].index(into)
        shared = []
        for name, annotation, option in SOURCE_PARAMS:
            if name in help:
                option = copy.copy(option)
                option.help = help[name]
            shared.append(inspect.Parameter(name, inspect.Parameter.POSITIONAL_OR_KEYWORD,
                                            default=option, annotation=annotation))
        new_params = params[:at] + shared + params[at + 1:]

        @functools.wraps(fn)
        def command(**kwargs: Any) -> Any:
            values = {name: kwargs.pop(name) for name in SOURCE_FLAGS}
            kwargs[into] = SourceOptions(**values, given=frozenset(_typed_flags()))
            return fn(**kwargs)

        command.__signature__ = sig.replace(parameters=new_params)  # type: ignore[attr-defined]
        command.__annotations__ = {p.name: p.annotation for p in new_params if p.annotation is not inspect.Parameter.empty}
        if sig.return_annotation is not inspect.Signature.empty:
            command.__annotations__["return"] = sig.return_annotation
        return command

    return decorate


def _typed_flags() -> list[str]:
    """The source flags typed on the current command line (even when equal to the default)."""
    try:
        from typer._click.globals import get_current_context
    except ImportError:  # pragma: no cover - older typer uses the click package
        from click import get_current_context  # type: ignore[no-redef]  # same function, the standalone click
    ctx = get_current_context(silent=True)
    if ctx is None:
        return []
    return [flag for name, flag in SOURCE_FLAGS.items()
            if (where := ctx.get_parameter_source(name)) is not None and where.name != "DEFAULT"]
