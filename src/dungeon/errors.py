"""One exception tree for the whole product.

Library code raises these; only the CLI (exit codes) and the HTTP layer (statuses) format them.
Every error says *where* (file, line, field) and *what was expected*.
"""

from __future__ import annotations

from pathlib import Path


class DungeonError(Exception):
    """Base of every error the product raises on purpose."""

    exit_code: int = 1
    http_status: int = 400

    def __init__(
        self,
        message: str,
        *,
        path: str | Path | None = None,
        line: int | None = None,
        field: str | None = None,
    ) -> None:
        self.message = message
        self.path = str(path) if path is not None else None
        self.line = line
        self.field = field
        super().__init__(self.describe())

    def describe(self) -> str:
        """The message with its location prefixed: `file:line: field: message`."""
        where = []
        if self.path:
            where.append(self.path if self.line is None else f"{self.path}:{self.line}")
        elif self.line is not None:
            where.append(f"line {self.line}")
        if self.field:
            where.append(f"field {self.field!r}")
        return (": ".join(where) + ": " if where else "") + self.message


class InputError(DungeonError):
    """A file or request does not match its format (bad value, truncated, wrong layout)."""

    exit_code = 2
    http_status = 422


class WalkRefused(InputError):
    """A phone walk that cannot be placed (:func:`dungeon.tracking.place.place_walk`); ``reason`` is
    one of ``no_scans``, ``no_fixes``, ``no_motion``, ``unknown_floor``, ``outside_walls``."""

    def __init__(self, reason: str, message: str, *, path: str | Path | None = None,
                 field: str | None = None) -> None:
        self.reason = reason
        super().__init__(message, path=path, field=field)


class UnknownFormatError(InputError):
    """A format name or file layout that no reader handles."""


class ConfigError(DungeonError):
    """A setting or command-line option out of its range."""

    exit_code = 2
    http_status = 400


class NotFoundError(DungeonError):
    """A site, survey, version or file that does not exist."""

    exit_code = 3
    http_status = 404


class ConflictError(DungeonError):
    """The request contradicts the current state (e.g. survey already imported, not aligned)."""

    exit_code = 4
    http_status = 409


class AlignmentError(DungeonError):
    """A registration that failed its quality check and was refused."""

    exit_code = 5
    http_status = 422


class AuthError(DungeonError):
    """A missing or wrong token."""

    exit_code = 6
    http_status = 401


class EmptyDatabaseError(DungeonError):
    """A site that has no fingerprints to localize against."""

    exit_code = 3
    http_status = 409


class ForbiddenError(AuthError):
    """A valid token whose role or site scope does not allow the request."""

    exit_code = 6
    http_status = 403


class StageError(DungeonError):
    """A pipeline stage that could not run on its input (the workflow reports it and may fall back)."""

    exit_code = 1
    http_status = 422


class UnavailableError(DungeonError):
    """A backing service (e.g. the shared session store) cannot be reached right now; retry later."""

    exit_code = 1
    http_status = 503
