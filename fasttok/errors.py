"""The one family of errors fasttok raises for problems a user can fix.

The CLI turns any :class:`FasttokError` into a single line on stderr and exit
code 2. Every message says what is wrong and, where possible, how to fix it.
"""

from __future__ import annotations


class FasttokError(Exception):
    """Base class: a problem with the user's input, files or settings (exit 2)."""

    def __init__(self, message: str, hint: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.hint = hint

    def __reduce__(self):
        """Pickle by class, message and hint (worker processes send errors back; subclasses' own
        ``__init__`` signatures, like :class:`MissingExtraError`'s, are bypassed)."""
        return (_rebuild, (type(self), self.message, self.hint))

    def __str__(self) -> str:
        if self.hint:
            return f"{self.message} ({self.hint})"
        return self.message


def _rebuild(cls: "type[FasttokError]", message: str, hint: str | None) -> "FasttokError":
    exc = cls.__new__(cls)
    Exception.__init__(exc, message)
    exc.message, exc.hint = message, hint
    return exc


class InputError(FasttokError):
    """Bad values: NaN actions, wrong shapes, unparseable options."""


class HorizonError(InputError):
    """A horizon string that cannot be parsed or is not a whole number of steps."""


class TokenizerError(FasttokError):
    """A tokenizer directory that is missing, incomplete or inconsistent."""


class ArtifactError(FasttokError):
    """An artifact of the wrong format version or for another tokenizer."""


class SourceError(FasttokError):
    """A data source (dataset, log, bag, array file) that cannot be read as episodes."""


class ServeError(FasttokError):
    """A policy server that cannot be reached, closed the connection, or sent (or was sent) a malformed frame."""


class MissingExtraError(FasttokError):
    """An optional extra (``policy``, ``sim``) is needed but not installed."""

    def __init__(self, extra: str, module: str) -> None:
        super().__init__(
            f"this needs the '{extra}' extra ({module} is not installed)",
            hint=f"pip install 'fasttok[{extra}]'",
        )


def require_extra(extra: str, module: str):
    """Import ``module`` or raise :class:`MissingExtraError` naming ``extra``."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingExtraError(extra, module) from exc
