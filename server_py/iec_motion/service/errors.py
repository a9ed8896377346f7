"""Exceptions -> gRPC statuses, and the handler wrappers that apply them.

Every error a handler raises gets a real status and a short message: client mistakes
say what to change, quoting at most an excerpt of the input; a full disk says what to
do; anything unexpected is INTERNAL with a log id (the traceback is in the server's log
under that id), never the exception's own text, which can be a numpy internal.
"""

from __future__ import annotations

import functools
import logging
import secrets
import sqlite3
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

import grpc

from .. import bvh
from ..engines import ga
from . import limits
from .blame import from_a_library
from .engine_host import HostInternalError
from .preparation import Unavailable
from .sessions import (
    DeadlineError,
    NotFoundError,
    PermissionDeniedError,
    ResourceExhaustedError,
)
from .store import DiskFullError
from .streams import ClientGoneError, StalledError
from .workers import BusyError

log = logging.getLogger("iec_motion.service")

R = TypeVar("R")


class ClientError(Exception):
    def __init__(self, code: grpc.StatusCode, message: str) -> None:
        super().__init__(message)
        self.code = code


def status_of(exc: BaseException) -> tuple[grpc.StatusCode, str]:
    code, message = _classify(exc)
    return code, limits.clip_message(message)


def _classify(exc: BaseException) -> tuple[grpc.StatusCode, str]:
    if isinstance(exc, ClientError):
        return exc.code, str(exc)
    if isinstance(exc, HostInternalError):
        return grpc.StatusCode.INTERNAL, str(exc)  # logged in the host, with its id
    if isinstance(exc, Unavailable):  # being prepared: the message says how far
        return grpc.StatusCode.UNAVAILABLE, str(exc)
    if isinstance(exc, ClientGoneError):
        return grpc.StatusCode.CANCELLED, str(exc)
    if isinstance(exc, (DeadlineError, StalledError)):
        return grpc.StatusCode.DEADLINE_EXCEEDED, str(exc)
    if isinstance(exc, ga.PreconditionError):
        return grpc.StatusCode.FAILED_PRECONDITION, str(exc)
    if isinstance(exc, PermissionDeniedError):
        return grpc.StatusCode.PERMISSION_DENIED, str(exc)
    if isinstance(exc, (ResourceExhaustedError, limits.CostError, BusyError, DiskFullError)):
        return grpc.StatusCode.RESOURCE_EXHAUSTED, str(exc)
    if isinstance(exc, MemoryError):
        return (
            grpc.StatusCode.RESOURCE_EXHAUSTED,
            "the request needs more memory than this server gives one request; ask for less",
        )
    if isinstance(exc, (NotFoundError, ga.UnknownGenerationError, KeyError)):
        return grpc.StatusCode.NOT_FOUND, str(exc.args[0] if exc.args else exc)
    if isinstance(exc, sqlite3.Error):
        return _internal(exc, "the session store failed")
    if isinstance(exc, ValueError) and not from_a_library(exc):
        return grpc.StatusCode.INVALID_ARGUMENT, str(exc)
    return _internal(exc, "internal error")


def _internal(exc: BaseException, what: str) -> tuple[grpc.StatusCode, str]:
    log_id = secrets.token_hex(4)
    log.error("%s [log id %s]", what, log_id, exc_info=exc)
    return grpc.StatusCode.INTERNAL, f"{what} (log id {log_id}: the server's log has the details)"


async def abort(context: grpc.aio.ServicerContext, exc: BaseException) -> None:
    code, message = status_of(exc)
    if isinstance(exc, bvh.BvhError) and exc.line is not None:
        context.set_trailing_metadata(
            (("bvh-line", str(exc.line)), ("bvh-column", str(exc.column or 0)))
        )
    await context.abort(code, message)


def unary(
    fn: Callable[[Any, Any, grpc.aio.ServicerContext], Awaitable[R]],
) -> Callable[[Any, Any, grpc.aio.ServicerContext], Awaitable[R]]:
    @functools.wraps(fn)
    async def wrapper(self: Any, request: Any, context: grpc.aio.ServicerContext) -> R:
        try:
            return await fn(self, request, context)
        except Exception as exc:  # noqa: BLE001 - every error gets a real status
            await abort(context, exc)
            raise  # unreachable: abort raises

    return wrapper
