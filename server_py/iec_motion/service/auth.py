"""Who is calling: tokens, client identities, and the interceptor at the door.

- Tokens: `--token` (repeatable) are client tokens, `--admin-token` an admin's. Each is at
  least 16 visible characters (no spaces). Without any token the server binds only
  loopback (127.0.0.0/8, ::1, localhost).
- Identity: a caller with a token is "token:<first 16 hex of its SHA-256>" (the token
  itself is never stored). Without tokens (loopback only) it is "peer:loopback", every
  local program alike, whichever 127.x address it comes from; a program that names
  itself (metadata `iec-client: NAME`) is "peer:loopback/NAME", so local programs that
  name themselves get quotas of their own. Sessions and uploads record their creator's
  identity: quotas count by it, and only it (or an admin) removes an upload.
- The interceptor checks the token in constant time, refuses over-long metadata, and
  wraps each handler's request decoding so a request protobuf cannot parse (invalid
  UTF-8 in a string field) is INVALID_ARGUMENT instead of gRPC's UNKNOWN.
"""

from __future__ import annotations

import hashlib
import hmac
import inspect
import ipaddress
import re
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import Any
from urllib.parse import unquote

import grpc

MIN_TOKEN_CHARS = 16
#: The metadata key a local program names itself with (no tokens: loopback only).
CLIENT_NAME_KEY = "iec-client"
MAX_CLIENT_NAME_CHARS = 64
MAX_TOKEN_CHARS = 4096
_VISIBLE = re.compile(r"[\x21-\x7e]+\Z")


def check_token(token: str, what: str = "token") -> None:
    """ValueError unless the token is at least 16 visible ASCII characters."""
    if len(token) < MIN_TOKEN_CHARS or not _VISIBLE.match(token):
        raise ValueError(
            f"the {what} must be at least {MIN_TOKEN_CHARS} visible characters (letters, "
            "digits, punctuation; no spaces); e.g. python -c 'import secrets; "
            "print(secrets.token_urlsafe(24))'"
        )
    if len(token) > MAX_TOKEN_CHARS:
        raise ValueError(f"the {what} is longer than {MAX_TOKEN_CHARS} characters")


def is_loopback(host: str) -> bool:
    """127.0.0.0/8, ::1 and localhost: the addresses only this machine reaches."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def token_identity(token: str) -> str:
    return "token:" + hashlib.sha256(token.encode("utf-8")).hexdigest()[:16]


@dataclass(frozen=True)
class Caller:
    identity: str
    admin: bool = False
    by_token: bool = False  # an identity no other client shares


class Tokens:
    def __init__(self, tokens: Sequence[str], admin_tokens: Sequence[str] = ()) -> None:
        self.client = [f"Bearer {t}".encode() for t in tokens]
        self.admin = [f"Bearer {t}".encode() for t in admin_tokens]

    @property
    def enabled(self) -> bool:
        return bool(self.client or self.admin)

    def match(self, given: bytes) -> tuple[bool, bool]:
        """(known, admin). Compares with every token, in constant time each."""
        known = admin = False
        for expected in self.client:
            known |= hmac.compare_digest(given, expected)
        for expected in self.admin:
            hit = hmac.compare_digest(given, expected)
            known |= hit
            admin |= hit
        return known, admin

    def caller(self, context: grpc.aio.ServicerContext) -> Caller:
        metadata = context.invocation_metadata() or ()
        given = _authorization(metadata)
        if self.enabled:
            known, admin = self.match(given)
            if known:
                token = given.decode("utf-8", "replace").removeprefix("Bearer ")
                return Caller(token_identity(token), admin=admin, by_token=True)
        host = _peer_host(context.peer() or "")
        if is_loopback(host):
            host = "loopback"  # 127.0.0.2 is the same machine as 127.0.0.1
        name = _client_name(metadata)
        return Caller(f"peer:{host}/{name}" if name else f"peer:{host}")


def _authorization(metadata: Any) -> bytes:
    for key, value in metadata:
        if key == "authorization":
            return value.encode() if isinstance(value, str) else bytes(value)
    return b""


def _client_name(metadata: Any) -> str:
    """A program's own name for itself (`iec-client`), if it is a short visible one."""
    for key, value in metadata:
        if key == CLIENT_NAME_KEY and isinstance(value, str):
            if len(value) <= MAX_CLIENT_NAME_CHARS and _VISIBLE.match(value):
                return value
    return ""


def _peer_host(peer: str) -> str:
    """'ipv4:127.0.0.1:5555' -> '127.0.0.1'; 'ipv6:[::1]:5555' (or gRPC's URI form,
    'ipv6:%5B::1%5D:5555') -> '::1'."""
    kind, _, rest = unquote(peer).partition(":")
    if kind == "ipv6":
        return rest.rsplit(":", 1)[0].strip("[]")
    if kind == "ipv4":
        return rest.rsplit(":", 1)[0]
    return peer or "unknown"


class Undecodable:
    """Stands in for a request whose bytes did not parse."""

    def __init__(self, error: Exception) -> None:
        self.error = error


class GuardInterceptor(grpc.aio.ServerInterceptor):
    """Token check (when the server has tokens) and undecodable requests, for every
    call (health and reflection included)."""

    def __init__(self, tokens: Tokens) -> None:
        self.tokens = tokens

    async def intercept_service(
        self,
        continuation: Callable[[grpc.HandlerCallDetails], Awaitable[grpc.RpcMethodHandler]],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> grpc.RpcMethodHandler:
        handler = await continuation(handler_call_details)
        if self.tokens.enabled:
            given = _authorization(handler_call_details.invocation_metadata or ())
            known, _ = self.tokens.match(given[: MAX_TOKEN_CHARS + 16])
            if not known or len(given) > MAX_TOKEN_CHARS + 16:
                return refusal(
                    handler,
                    grpc.StatusCode.UNAUTHENTICATED,
                    "missing or wrong token: send metadata 'authorization: Bearer <token>' "
                    "with one of the server's tokens",
                )
        if handler is None:
            return handler
        return _guarded(handler)


def _guarded(handler: grpc.RpcMethodHandler) -> grpc.RpcMethodHandler:
    if handler.request_streaming or handler.request_deserializer is None:
        return handler
    decode = handler.request_deserializer

    def deserialize(data: bytes) -> Any:
        try:
            return decode(data)
        except Exception as exc:  # noqa: BLE001 - DecodeError, UnicodeDecodeError
            return Undecodable(exc)

    message = (
        "the request could not be decoded (a string field that is not valid UTF-8, or "
        "bytes that are not this method's message)"
    )
    kw = dict(request_deserializer=deserialize, response_serializer=handler.response_serializer)
    if handler.response_streaming:
        inner_stream = handler.unary_stream
        if inspect.isasyncgenfunction(inner_stream):

            async def stream(request: Any, context: grpc.aio.ServicerContext) -> Any:
                if isinstance(request, Undecodable):
                    await context.abort(grpc.StatusCode.INVALID_ARGUMENT, message)
                async for item in inner_stream(request, context):
                    yield item

            return grpc.unary_stream_rpc_method_handler(stream, **kw)

        async def writer(request: Any, context: grpc.aio.ServicerContext) -> Any:
            # A handler that sends with context.write (streams.py) and returns None.
            if isinstance(request, Undecodable):
                await context.abort(grpc.StatusCode.INVALID_ARGUMENT, message)
            await inner_stream(request, context)

        return grpc.unary_stream_rpc_method_handler(writer, **kw)
    inner = handler.unary_unary

    async def unary(request: Any, context: grpc.aio.ServicerContext) -> Any:
        if isinstance(request, Undecodable):
            await context.abort(grpc.StatusCode.INVALID_ARGUMENT, message)
        result = inner(request, context)
        return await result if hasattr(result, "__await__") else result

    return grpc.unary_unary_rpc_method_handler(unary, **kw)


def refusal(
    handler: grpc.RpcMethodHandler | None, code: grpc.StatusCode, message: str
) -> grpc.RpcMethodHandler:
    async def deny(request: Any, context: grpc.aio.ServicerContext) -> Any:
        await context.abort(code, message)

    async def deny_stream(request: Any, context: grpc.aio.ServicerContext) -> Any:
        await context.abort(code, message)
        yield  # pragma: no cover - makes this an async generator

    if handler is None:
        return grpc.unary_unary_rpc_method_handler(deny)
    kw = dict(
        request_deserializer=handler.request_deserializer,
        response_serializer=handler.response_serializer,
    )
    if handler.request_streaming and handler.response_streaming:
        return grpc.stream_stream_rpc_method_handler(deny_stream, **kw)
    if handler.request_streaming:
        return grpc.stream_unary_rpc_method_handler(deny, **kw)
    if handler.response_streaming:
        return grpc.unary_stream_rpc_method_handler(deny_stream, **kw)
    return grpc.unary_unary_rpc_method_handler(deny, **kw)
