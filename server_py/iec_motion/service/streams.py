"""Server-streaming calls with bounded cost: how many run, and how long one may stall.

A stream holds its candidates' bytes (and gRPC's buffers) until it ends, so a client that
opens streams and never reads pins memory. Three bounds:

- at most `max_streams` streams at once, and `max_streams_per_client` per client
  identity; the next is refused at once (never queued): RESOURCE_EXHAUSTED over the
  client's own share ("read or cancel one"), UNAVAILABLE when others fill the server
  ("retry when one ends");
- each message is handed to gRPC with `context.write` and must be taken within
  `idle_timeout_s` (the client reading, HTTP/2 flow control letting it through): a
  stream whose client stopped reading is ended with DEADLINE_EXCEEDED and its memory
  freed;
- per connection, gRPC's own `max_concurrent_streams` and an idle-connection timeout
  (set in server.py).

When streams end, what their messages took is handed back to the system (heap.py): a
burst of unread streams otherwise left the server at its high-water mark for good.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import Counter
from collections.abc import AsyncIterator, Iterable
from typing import Any

import grpc

from ..errors import Cancelled, DeadlineExceeded, Unavailable
from .auth import Caller
from .heap import give_back_freed
from .sessions import ResourceExhaustedError

#: After a stream failed or was cancelled, freed memory is handed back this long after
#: the last open stream ends (once for a burst), and at most every TRIM_EVERY_S while
#: streams keep running; after streams that ended well, at most every TRIM_EVERY_S (each
#: hand-back walks the heap holding glibc's arena locks, so the event loop's own
#: allocations wait: one after every pause of 50 users' streams cost their health
#: checks and Rates more than a second of every fifteen).
TRIM_AFTER_S = 0.5
TRIM_EVERY_S = 10.0
#: After a failed stream, once the last stream ended, freed memory is handed back again
#: (at 3x longer gaps) until this long after it ended.
TRIM_SETTLE_S = 10.0


class StalledError(DeadlineExceeded):
    """The client stopped reading its stream (DEADLINE_EXCEEDED)."""


class ClientGoneError(Cancelled):
    """The stream was cancelled or reset under a write (CANCELLED; nothing to report)."""


class StreamGate:
    def __init__(
        self,
        max_streams: int = 256,
        max_streams_per_client: int = 128,
        idle_timeout_s: float = 120.0,
        wait_s: float = 5.0,
    ) -> None:
        self.max_streams = max_streams
        self.max_streams_per_client = max_streams_per_client
        self.idle_timeout_s = idle_timeout_s
        self.wait_s = wait_s  # a burst waits this long for a slot before it is refused
        self._open: Counter[str] = Counter()
        self._freed = asyncio.Condition()
        self._trim: asyncio.TimerHandle | None = None  # a hand-back to come (_ended)
        self._trimmed = time.monotonic()  # the last one
        self._last_end = self._trimmed  # when a stream last ended
        # A stream failed or was cancelled since the last hand-back: its garbage cycles
        # (the exception, its traceback's frames, the messages they hold) need a full
        # collection first, and gRPC frees its buffers late (_schedule_trim).
        self._failed = False

    @property
    def open(self) -> int:
        return sum(self._open.values())

    def _full(self, identity: str) -> ResourceExhaustedError | Unavailable | None:
        """Why this client may not open a stream now, as the error it gets if that lasts;
        None: it may."""
        if self._open[identity] >= self.max_streams_per_client:
            # This client's own quota: it reads or cancels one (RESOURCE_EXHAUSTED).
            return ResourceExhaustedError(
                f"this client already has {self.max_streams_per_client} streams open; read "
                "or cancel one first"
            )
        if self.open >= self.max_streams:
            # The server's share is full, this client's is not: retry (UNAVAILABLE).
            return Unavailable(
                f"this server already sends {self.max_streams} streams; retry when one ends"
            )
        return None

    @contextlib.asynccontextmanager
    async def slot(self, caller: Caller) -> AsyncIterator[None]:
        identity = caller.identity
        async with self._freed:
            try:
                await asyncio.wait_for(
                    self._freed.wait_for(lambda: self._full(identity) is None), self.wait_s
                )
            except TimeoutError:
                refusal = self._full(identity)
                if refusal is not None:
                    raise refusal from None
            self._open[identity] += 1
        try:
            yield
        except BaseException:
            self._failed = True
            raise
        finally:
            async with self._freed:
                self._open[identity] -= 1
                if self._open[identity] <= 0:
                    del self._open[identity]
                self._freed.notify_all()
            self._ended()

    def _ended(self) -> None:
        """A stream ended (sent, failed or cancelled): what its messages took is handed
        back to the system, in a thread, not on the event loop: after a failed one
        TRIM_AFTER_S after the first of a burst ends, or every TRIM_EVERY_S while
        streams keep running; after ones that ended well at most every TRIM_EVERY_S
        (their memory is reused by the next streams)."""
        now = time.monotonic()
        self._last_end = now
        if self._trim is not None:
            return  # one is to come already
        burst_over = self._failed and not self.open
        if now - self._trimmed < TRIM_EVERY_S and not burst_over:
            return
        self._schedule_trim(TRIM_AFTER_S)

    def _schedule_trim(self, delay: float) -> None:
        loop = asyncio.get_running_loop()

        def trim() -> None:
            self._trim = None
            self._trimmed = time.monotonic()
            # The full collection only after a failed or cancelled stream: it holds the
            # GIL for 50-200 ms of a loaded server's heap, and after every pause of 50
            # users' streams it made their health checks and Rates wait that long. A
            # stream that ended well leaves no cycles; its memory is freed already.
            loop.run_in_executor(None, give_back_freed, self._failed)
            # gRPC lets go of a cancelled call's buffers a moment after the call ends, and
            # on a busy machine later than the first hand-back: once all streams ended,
            # hand back again, less and less often, until TRIM_SETTLE_S after the last.
            settling = self._trimmed - self._last_end < TRIM_SETTLE_S
            if self._failed and not self.open and settling:
                self._schedule_trim(delay * 3)
            else:
                self._failed = False

        self._trim = loop.call_later(delay, trim)

    async def send(self, context: grpc.aio.ServicerContext, messages: Iterable[Any]) -> None:
        """Write each message, ending the call if one is not taken in time."""
        for message in messages:
            started = time.monotonic()
            try:
                await asyncio.wait_for(context.write(message), self.idle_timeout_s)
            except TimeoutError:
                raise StalledError(
                    f"the client read nothing for {self.idle_timeout_s:g} s; stream ended"
                ) from None
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # noqa: BLE001 - gRPC's ExecuteBatchError and kin
                if time.monotonic() - started >= self.idle_timeout_s:
                    raise StalledError(
                        f"the client read nothing for {self.idle_timeout_s:g} s; stream ended"
                    ) from None
                raise ClientGoneError(f"the stream ended under a write ({exc})") from None
