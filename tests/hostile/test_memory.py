"""Memory a client leaves behind: streams it opened and never read hold the server's
memory only while they are open; once they end (here: cancelled), the server's resident
size falls back (before: 128 cancelled streams left it 400 MB larger, for good). Sessions
of sixty distinct thresholds grow their host by a bounded amount, and what they held goes
back once they are deleted (before: 97 MB -> 782 MB, kept)."""

from __future__ import annotations

import time

import grpc
from probes import chain_bvh, hosts_of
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


#: Distinct thresholds, each a table of its own (issue 25: sixty took a host from 97 MB
#: to 782 MB, kept after the sessions were deleted).
THRESHOLDS = 60
#: Two short walks of one rig: each table builds in a tenth of a second.
WALKS = ("cmu/mb/02_01", "cmu/mb/unidentified_walk")
#: What the host may grow by while the sessions live, and keep once they are deleted
#: (the tables kept for sessions to come are bounded by bytes: shared_tables).
LIVE_MB = 300.0
KEPT_MB = 120.0


def vm_rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for {pid}")


def create_retrying(client: Client, req: pb.CreateSessionRequest) -> pb.CreateSessionResponse:
    """CreateSession, retried while its table is being prepared (UNAVAILABLE, retry)."""
    give_up = time.monotonic() + 120.0
    while True:
        try:
            return client.sessions.CreateSession(req, timeout=120)
        except grpc.RpcError as exc:
            if exc.code() != grpc.StatusCode.UNAVAILABLE or time.monotonic() > give_up:
                raise
            time.sleep(0.2)


def test_sixty_thresholds_neither_grow_a_host_nor_stay_after_their_sessions(
    server: Server,
) -> None:
    assert server.proc is not None
    with Client(server.address) as c:

        def generate(threshold: float) -> pb.CreateSessionResponse:
            options = pb.GenerateOptions(motion_ids=list(WALKS))
            if threshold:
                options.threshold = threshold
            return create_retrying(
                c, pb.CreateSessionRequest(engine=pb.ENGINE_GENERATE, seed=1, generate=options)
            )

        first = generate(0.0)  # the host's library copy, the engine's imports: warm
        (host,) = hosts_of(server.proc.pid)
        time.sleep(0.5)
        before = vm_rss_mb(host)
        made = [first] + [generate(0.2 + 0.05 * i) for i in range(THRESHOLDS)]
        live = vm_rss_mb(host)
        for m in made:
            ref = pb.SessionRef(session_id=m.session.session_id, secret=m.secret)
            c.sessions.DeleteSession(ref)
        until = time.monotonic() + 10.0
        while (after := vm_rss_mb(host)) > before + KEPT_MB and time.monotonic() < until:
            time.sleep(0.5)
    print(f"host VmRSS: {before:.0f} MB before, {live:.0f} MB live, {after:.0f} MB after")
    assert live <= before + LIVE_MB, f"{before:.0f} MB before, {live:.0f} MB with the sessions"
    assert after <= before + KEPT_MB, f"{before:.0f} MB before, {after:.0f} MB after"
