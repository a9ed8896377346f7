"""Memory a client leaves behind: streams it opened and never read hold the server's
memory only while they are open; once they end (here: cancelled), the server's resident
size falls back (before: 128 cancelled streams left it 400 MB larger, for good)."""

from __future__ import annotations

import time

from probes import chain_bvh
from service_harness import Client, Server, pb

#: Unread streams at once: most of one client's 128.
STREAMS = 120
#: How far above its size before the streams the server may stay once they ended
#: (generous: what a burst of thread stacks and gRPC's pools keep is megabytes).
SLACK_MB = 100.0


def resident_mb(pid: int) -> float:
    with open(f"/proc/{pid}/statm") as f:
        return int(f.read().split()[1]) * 4096 / 1e6


def test_unread_streams_leave_nothing_once_they_end(server: Server) -> None:
    assert server.proc is not None
    pid = server.proc.pid
    with Client(server.address) as c:
        # 20,000 frames of 40 joints: 9.6 MB a stream, in 1 MB messages (of a stream not
        # read, gRPC holds the first few: with shorter motions, too few to tell).
        info = c.library.UploadMotion(
            pb.UploadMotionRequest(name="long-stream", bvh=chain_bvh(40, 20_000)), timeout=120
        )
        req = pb.StreamMotionRequest(motion_id=info.id)
        list(c.library.StreamMotion(req, timeout=120))  # its wire form made and kept
        time.sleep(1.0)
        before = resident_mb(pid)
        calls = [c.library.StreamMotion(req, timeout=120) for _ in range(STREAMS)]
        # Until the server holds their first messages (or a while, on a busy machine).
        until = time.monotonic() + 15.0
        while resident_mb(pid) < before + 2.5 * SLACK_MB and time.monotonic() < until:
            time.sleep(0.2)
        for call in calls:
            call.cancel()
        until = time.monotonic() + 15.0
        while (after := resident_mb(pid)) > before + SLACK_MB and time.monotonic() < until:
            time.sleep(0.5)
        assert after <= before + SLACK_MB, f"{before:.0f} MB before, {after:.0f} MB after"
