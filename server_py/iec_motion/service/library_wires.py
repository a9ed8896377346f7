"""Wire forms of library motions, kept in the server's process.

Retrieve shows library clips unchanged, and every retrieve session shows the same few
hundred clips again and again; StreamMotion previews them too. Their wire forms (megabytes
each at the clip's own frame rate) are computed once in a host and kept here, so a
generation of library clips costs the hosts a reference per candidate
(engine_host.LibraryWire), not megabytes through a pipe.
"""

from __future__ import annotations

import asyncio

from ..lru import Lru
from .convert import FLOAT32, WireMotion, encoded
from .hosts import EngineHosts

#: Bytes of wire forms kept (the least recently streamed dropped first).
BUDGET_BYTES = 256 << 20

Key = tuple[str, str, int, int]  # motion id, content hash, frame step, position encoding


class LibraryWires:
    def __init__(self, hosts: EngineHosts, budget_bytes: int = BUDGET_BYTES) -> None:
        self.hosts = hosts
        self.budget_bytes = budget_bytes
        self._kept: Lru[Key, WireMotion] = Lru(budget_bytes, _wire_bytes)
        self._coming: dict[Key, asyncio.Future[WireMotion]] = {}

    async def get(
        self, motion_id: str, content_hash: str, step: int, host: int, encoding: int = FLOAT32
    ) -> WireMotion:
        """The wire form, from `host` (which holds that content) if not kept here; in
        another encoding than float32, encoded here from the float32 form (once)."""
        key = (motion_id, content_hash, step, encoding)
        found = self._kept.get(key)
        if found is not None:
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
        if _wire_bytes(wire) <= self.budget_bytes:  # a larger one is sent, never kept
            self._kept.put(key, wire)


def _wire_bytes(wire: WireMotion) -> int:
    return len(wire.positions)
