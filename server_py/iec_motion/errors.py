"""Errors that say, by their type, whose fault they are and what the caller can do.

A `ClientError` is a refusal: the request (or the moment) is wrong, and its message is
what the person reads; it never quotes more than an excerpt of what they sent. Its
`status` is the gRPC status name the service answers with (the engines import no gRPC).
Everything else that escapes a handler is a bug: the service logs it under a log id and
answers INTERNAL with that id only (service/errors.py).

The subclasses are also the built-in errors a plain Python caller would expect
(`InvalidArgument` is a ValueError, `NotFound` a LookupError), so library code and the
command line can catch them as such.
"""

from __future__ import annotations

from typing import ClassVar

__all__ = [
    "AlreadyExists",
    "Cancelled",
    "ClientError",
    "DeadlineExceeded",
    "FailedPrecondition",
    "InvalidArgument",
    "NotFound",
    "PermissionDenied",
    "ResourceExhausted",
    "Unavailable",
]


class ClientError(Exception):
    """A refusal with the status it is answered with (a gRPC status name)."""

    status: ClassVar[str] = "INVALID_ARGUMENT"


class InvalidArgument(ClientError, ValueError):
    """The request itself is wrong (a bad option, file or rating): change it."""


class NotFound(ClientError, LookupError):
    """What the request names does not exist (or no longer)."""

    status = "NOT_FOUND"

    def __str__(self) -> str:
        # LookupError's str of one argument is its repr for KeyError only; keep plain.
        return str(self.args[0]) if self.args else ""


class AlreadyExists(ClientError):
    """The request reuses an id for something else."""

    status = "ALREADY_EXISTS"


class FailedPrecondition(ClientError):
    """The request is fine but not in this state (a generation already rated, an upload
    this engine cannot use)."""

    status = "FAILED_PRECONDITION"


class PermissionDenied(ClientError):
    """Another client's (or a wrong secret)."""

    status = "PERMISSION_DENIED"


class ResourceExhausted(ClientError):
    """Over a limit or a quota: ask for less, or remove something first."""

    status = "RESOURCE_EXHAUSTED"


class Unavailable(ClientError):
    """Not the request's fault and not lasting (a worker restarted, a table still being
    built): the same request again, a little later, works."""

    status = "UNAVAILABLE"


class DeadlineExceeded(ClientError):
    """The request's deadline (or the server's time limit for a stalled stream) passed."""

    status = "DEADLINE_EXCEEDED"


class Cancelled(ClientError):
    """The client went away."""

    status = "CANCELLED"
