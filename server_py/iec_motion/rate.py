"""`iec-motion rate`: a simulated user that rates over gRPC towards what it wants.

It speaks only the public API, exactly as a remote evaluation server would (client/:
the gRPC driver): it creates a session, streams each generation's candidates (world
positions in metres), rates every candidate by its similarity to what the rater wants,
and prints one JSON line per generation shown:

    {"generation": 3, "best_similarity": 0.81, "ratings": 24, "target_rank": 2, ...}

Similarity is in 0..1, 1 = what it wants. Raters (client/raters.py, --rater):

- laban (default): a hidden library clip; similarity of the paper's 18 Laban features,
  computed here from the streamed positions, z-scored with the library's own spread.
- pose: a hidden library clip; similarity of plain pose-and-speed histograms (limb
  angles and extensions, root speed) that no engine computes.
- labels: a wanted class (--want walk,elderly; default drawn from the seed) given by a
  labels file (--labels FILE: JSON {motion id: [label, ...]}): good when all wanted
  labels match, normal when some, bad when none.
- edit: always the result of hidden band weights on the session's motion.

For Retrieve, target_rank is the place of the first wanted result (the target clip or a
member of the class; absent when none is shown) and share the share of results wanted.
`ratings` counts rating actions (scores given; levels clicked, i.e. not normal).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from .client import (
    ENGINES,
    RATERS,
    Api,
    GrpcDriver,
    LocalServer,
    Settings,
    load_labels,
    run,
    tls_credentials,
)

# ------------------------------------------------------------------ CLI


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--engine", required=True, choices=ENGINES, help="the engine to rate in")
    p.add_argument(
        "--target",
        default=None,
        help="generate / retrieve: a library motion id; edit: comma-separated band "
        "weights. Default: drawn from --seed",
    )
    p.add_argument("--motion", default=None, help="edit: the motion to edit (default: drawn)")
    p.add_argument(
        "--server",
        default=None,
        metavar="HOST:PORT",
        help="the server to rate on (default: a local one, started and stopped here)",
    )
    p.add_argument(
        "--token", default=None, metavar="T", help="the client token (default: $IEC_MOTION_TOKEN)"
    )
    p.add_argument(
        "--tls-ca",
        type=Path,
        default=None,
        metavar="FILE",
        help="talk TLS to --server, verifying its certificate against this PEM file",
    )
    p.add_argument("--tls", action="store_true", help="TLS with the system's root certificates")
    p.add_argument(
        "--tls-cert", type=Path, default=None, metavar="FILE", help="client certificate (optional)"
    )
    p.add_argument(
        "--tls-key", type=Path, default=None, metavar="FILE", help="the private key of --tls-cert"
    )
    p.add_argument(
        "--rater",
        default="laban",
        choices=RATERS,
        help="generate / retrieve: what the simulated person judges by (see above)",
    )
    p.add_argument(
        "--labels",
        type=Path,
        default=None,
        metavar="FILE",
        help="--rater labels: the labels file",
    )
    p.add_argument(
        "--want",
        default=None,
        help="--rater labels: the wanted labels, comma-separated (default: drawn from --seed)",
    )
    p.add_argument(
        "--generations", type=int, default=10, metavar="N", help="generations shown (default 10)"
    )
    p.add_argument(
        "--preset",
        default="",
        choices=("", "default", "paper"),
        help="the GA's settings: paper (the paper's GA) or default (ours, also when omitted)",
    )
    p.add_argument(
        "--population",
        type=int,
        default=0,
        metavar="N",
        help="candidates a generation (default 0: the engine's own)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=1,
        metavar="S",
        help="seeds the session, the hidden target and the rater's noise (default 1)",
    )
    p.add_argument(
        "--window-seconds",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="retrieve: search overlapping windows of this length",
    )
    p.add_argument(
        "--stop-at",
        type=float,
        default=None,
        metavar="SIM",
        help="stop once the best candidate is this similar to the target (0..1)",
    )
    p.add_argument(
        "--noise",
        type=float,
        default=0.0,
        metavar="P",
        help="an honest but imprecise rater: a rating is off by one with probability P "
        "and random with probability P/4 (0..0.8)",
    )
    p.add_argument(
        "--library",
        type=Path,
        default=None,
        metavar="DIR",
        help="without --server: the local server's library folder (default: the bundled one)",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object a generation (default: one line of text a generation)",
    )


def cmd_rate(args: argparse.Namespace) -> int:
    import grpc

    settings = Settings(
        engine=args.engine,
        generations=args.generations,
        preset=args.preset,
        seed=args.seed,
        target=args.target,
        motion=args.motion,
        population=args.population,
        stop_at=args.stop_at,
        window_seconds=args.window_seconds,
        noise=args.noise,
        rater=args.rater,
        labels=args.labels,
        want=[x for x in (args.want or "").split(",") if x],
    )
    if not 0.0 <= args.noise <= 0.8:
        print("iec-motion rate: --noise must be within 0..0.8", file=sys.stderr)
        return 2
    if args.rater == "labels":
        try:  # before a server starts: a wrong file is the caller's to fix
            if args.labels is None:
                raise ValueError("--rater labels needs --labels FILE")
            load_labels(args.labels)
        except ValueError as exc:
            print(f"iec-motion rate: {exc}", file=sys.stderr)
            return 2
    local = None if args.server else LocalServer(library=args.library)
    address = args.server or (local.address if local else "")
    try:
        tls = None
        if args.tls or args.tls_ca or args.tls_cert:
            tls = tls_credentials(args.tls_ca, args.tls_cert, args.tls_key)
    except ValueError as exc:
        print(f"iec-motion rate: {exc}", file=sys.stderr)
        return 2
    api = Api(address, args.token or os.environ.get("IEC_MOTION_TOKEN"), tls=tls)
    try:
        for record in run(GrpcDriver(api), settings):
            if args.json:
                print(json.dumps(record), flush=True)
            else:
                rank = record.get("target_rank")
                extra = f", target shown at {rank}" if rank else ""
                print(
                    f"generation {record['generation']}: best similarity "
                    f"{record['best_similarity']:.3f} after {record['ratings']} ratings{extra}",
                    flush=True,
                )
    except grpc.RpcError as exc:
        print(f"iec-motion rate: {exc.code().name}: {exc.details()}", file=sys.stderr)
        return 1
    except ValueError as exc:
        print(f"iec-motion rate: {exc}", file=sys.stderr)
        return 2
    finally:
        api.channel.close()
        if local is not None:
            local.close()
    return 0
