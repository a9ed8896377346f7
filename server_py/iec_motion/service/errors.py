"""Exceptions -> gRPC statuses, and the handler wrappers that apply them.

What an error is decides its status, not where it was raised: a refusal is an
`iec_motion.errors.ClientError` and carries its status and the message a user reads
(what to change, quoting at most an excerpt of the input). Anything else is a bug: it
is logged with its traceback under a log id, and the client gets INTERNAL with that id
only, never the exception's own text (which can be a numpy internal).
"""

from __future__ import annotations

import functools
import logging
import secrets
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

import grpc

from .. import bvh
from ..errors import ClientError
from . import limits
from .engine_host import HostInternalError

log = logging.getLogger("iec_motion.service")

R = TypeVar("R")


def status_of(exc: BaseException) -> tuple[grpc.StatusCode, str]:
    code, message = _classify(exc)
    return code, limits.clip_message(message)


def _classify(exc: BaseException) -> tuple[grpc.StatusCode, str]:
    if isinstance(exc, ClientError):
        return grpc.StatusCode[exc.status], str(exc)
    if isinstance(exc, HostInternalError):
        return grpc.StatusCode.INTERNAL, str(exc)  # logged in the host, with its id
    if isinstance(exc, MemoryError):
        # A worker's capped address space refused this request's allocation.
        return (
            grpc.StatusCode.RESOURCE_EXHAUSTED,
            "the request needs more memory than this server gives one request; ask for less",
        )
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
