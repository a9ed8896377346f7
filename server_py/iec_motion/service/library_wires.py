"""Wire forms of library motions, kept in the server's process.

Retrieve shows library clips unchanged, and every retrieve session shows the same few
hundred clips again and again; StreamMotion previews them too. Their wire forms (megabytes
each at the clip's own frame rate) are computed once in a host and kept here, so a
generation of library clips costs the hosts a reference per candidate
(engine_host.LibraryWire), not megabytes through a pipe.
"""

from __future__ import annotations

import asyncio
from collections import OrderedDict

from .convert import FLOAT32, WireMotion, encoded
from .hosts import EngineHosts

#: Bytes of wire forms kept (the least recently streamed dropped first).
BUDGET_BYTES = 256 << 20

Key = tuple[str, str, int, int]  # motion id, content hash, frame step, position encoding


class LibraryWires:
    def __init__(self, hosts: EngineHosts, budget_bytes: int = BUDGET_BYTES) -> None:
        self.hosts = hosts
        self.budget_bytes = budget_bytes
        self._kept: OrderedDict[Key, WireMotion] = OrderedDict()
        self._bytes = 0
        self._coming: dict[Key, asyncio.Future[WireMotion]] = {}

    async def get(
        self, motion_id: str, content_hash: str, step: int, host: int, encoding: int = FLOAT32
    ) -> WireMotion:
        """The wire form, from `host` (which holds that content) if not kept here; in
        another encoding than float32, encoded here from the float32 form (once)."""
        key = (motion_id, content_hash, step, encoding)
        found = self._kept.get(key)
        if found is not None:
            self._kept.move_to_end(key)
            return found
        coming = self._coming.get(key)
        if coming is not None:  # another stream asked for it a moment ago
            return await asyncio.shield(coming)
        future: asyncio.Future[WireMotion] = asyncio.get_running_loop().create_future()
        self._coming[key] = future
        try:
            if encoding == FLOAT32:
                wire: WireMotion = await self.hosts.call(host, "stream_motion", motion_id, step)
            else:
                exact = await self.get(motion_id, content_hash, step, host, FLOAT32)
                wire = encoded(exact, encoding)
        except asyncio.CancelledError:
            future.cancel()
            raise
        except Exception as exc:
            future.set_exception(exc)
            future.exception()  # retrieved: no "never retrieved" warning if none waits
            raise
        finally:
            del self._coming[key]
        future.set_result(wire)
        self._keep(key, wire)
        return wire

    def _keep(self, key: Key, wire: WireMotion) -> None:
        size = len(wire.positions)
        if size > self.budget_bytes:
            return
        self._kept[key] = wire
        self._bytes += size
        while self._bytes > self.budget_bytes:
            _, old = self._kept.popitem(last=False)
            self._bytes -= len(old.positions)
