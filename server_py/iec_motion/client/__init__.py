"""The client side of the API, in one place: the gRPC wrapper (api), one local-server
launcher (server), the simulated raters' policies (raters, on the features of
features.py), and two drivers that run the same policies against a server over gRPC or
against the engines in this process (drivers). `iec-motion rate`, the benchmarks and
the tests use it."""

from .api import Api, Shown, collect, rate_with_retries, tls_credentials
from .drivers import ENGINES, RATERS, GrpcDriver, InProcessDriver, Settings, run
from .raters import (
    EditRater,
    LabelRater,
    ProfileRater,
    Rater,
    levels_for,
    load_labels,
    noise_rng,
    noisy_levels,
    noisy_scores,
    scores_for,
)
from .server import LocalServer

__all__ = [
    "ENGINES",
    "RATERS",
    "Api",
    "EditRater",
    "GrpcDriver",
    "InProcessDriver",
    "LabelRater",
    "LocalServer",
    "ProfileRater",
    "Rater",
    "Settings",
    "Shown",
    "collect",
    "levels_for",
    "load_labels",
    "noise_rng",
    "noisy_levels",
    "noisy_scores",
    "rate_with_retries",
    "run",
    "scores_for",
    "tls_credentials",
]
