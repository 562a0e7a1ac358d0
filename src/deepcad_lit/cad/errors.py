"""The two ways a CAD model can be bad, each naming the file (or model) and the reason."""

from __future__ import annotations


class CADError(Exception):
    """Base of the project's CAD errors: ``source`` names the file or model, ``reason`` why."""

    def __init__(self, reason: str, source: str | None = None):
        self.reason = reason
        self.source = source
        super().__init__(f"{source}: {reason}" if source else reason)

    def with_source(self, source: str) -> "CADError":
        """The same error, now naming ``source`` (kept if one is named already)."""
        if self.source is None:
            self.source = source
            self.args = (f"{source}: {self.reason}",)
        return self


class CADFormatError(CADError, ValueError):
    """Malformed or unsupported input: missing keys, other curve types, over the limits."""


class InvalidSolidError(CADError, RuntimeError):
    """The kernel cannot build the solid, or what it built is not a valid solid."""


class UsageError(Exception):
    """A mistake in how a job was asked for (a path with no data, a checkpoint that does not
    fit the run, an option the machine cannot honour), with the fix.

    Any layer may raise it; ``python -m deepcad_lit`` prints ``error: <message>`` and
    ``fix: <fix>`` on stderr and exits with status 2, no stack trace.
    """

    def __init__(self, message: str, fix: str | None = None):
        self.message = message
        self.fix = fix
        super().__init__(message if not fix else f"{message} (fix: {fix})")
