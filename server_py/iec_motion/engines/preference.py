"""A model of what the person likes, learnt from every rating of the session so far.

Pure numpy. Gaussian-process regression of the ratings on descriptors of what was shown
(engines supply the descriptors: band weights for Edit, the sub-motions' LMA features for
Generate, the shown entries' motion descriptors for Retrieve). People rate relatively:
the best of a generation gets the top score whether or not it beats last generation's
best (the simulated rater does exactly this). So each generation gets its own offset,
a shared random level with variance `offset_var` added to the kernel; only differences
within a generation and the candidates shown in several generations (the kept best) tie
the generations together.

Each generation the GA breeds many more offspring than are shown; `select` picks the ones
to show by an upper confidence bound, mean + beta * sd, one at a time, each pick
conditioning the model as if it had been rated (its sd drops, and so does that of
everything close to it), which is the diversity term: the next pick goes elsewhere
unless the mean there is clearly higher (batch UCB, Desautels et al. 2014).
docs/iec-core.md has the figures.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "IdealPoint",
    "Posterior",
    "fit",
    "lengthscale",
    "ordinal_loglik",
    "select",
    "utility_from_levels",
    "utility_from_scores",
]

#: Observation noise variance of a standardised rating (people are not exact).
NOISE_VAR = 0.1
#: Variance of a generation's own rating level (ratings are relative to what is shown).
OFFSET_VAR = 1.0
#: The kernel's signal variance (ratings standardised to unit variance).
SIGNAL_VAR = 1.0


def utility_from_scores(scores: Sequence[int]) -> np.ndarray:
    return (np.asarray(scores, dtype=np.float64) - 3.0) / 2.0


def utility_from_levels(levels: Sequence[str]) -> np.ndarray:
    table = {"bad": -1.0, "normal": 0.0, "good": 1.0}
    return np.array([table[str(x)] for x in levels], dtype=np.float64)


def _sqdist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = (a**2).sum(axis=1)[:, None] + (b**2).sum(axis=1)[None, :] - 2.0 * a @ b.T
    return np.maximum(d, 0.0)


#: The kernel's lengthscale as a share of the median distance: half of it lets the model
#: tell two close candidates apart (Retrieve's near variants of one take; docs/iec-core.md).
LENGTHSCALE_FACTOR = 0.5


def lengthscale(x: np.ndarray) -> float:
    """Half the median pairwise distance of the rows (the median heuristic, narrowed by
    LENGTHSCALE_FACTOR; no labels needed)."""
    x = np.asarray(x, dtype=np.float64)
    if len(x) > 400:  # a fixed, evenly spaced subset: deterministic and cheap
        x = x[np.linspace(0, len(x) - 1, 400).astype(int)]
    d = np.sqrt(_sqdist(x, x)[np.triu_indices(len(x), 1)])
    d = d[d > 1e-12]
    return LENGTHSCALE_FACTOR * float(np.median(d)) if len(d) else 1.0


@dataclass
class Posterior:
    """A GP fitted on rated descriptors; predicts the rating's shared part f(x)."""

    x: np.ndarray  # (N, D) rated descriptors
    alpha: np.ndarray  # (N,) K^-1 (y - mean)
    chol: np.ndarray  # (N, N) Cholesky factor of K
    mean: float
    scale: float  # lengthscale
    signal: float

    def kernel(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return self.signal * np.exp(-0.5 * _sqdist(a, b) / self.scale**2)

    def predict(self, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mean (M,), covariance (M, M)) of f at the rows xs."""
        xs = np.asarray(xs, dtype=np.float64)
        if len(self.x) == 0:
            return np.full(len(xs), self.mean), self.kernel(xs, xs)
        ks = self.kernel(self.x, xs)
        mu = self.mean + ks.T @ self.alpha
        v = _solve_lower(self.chol, ks)
        return mu, self.kernel(xs, xs) - v.T @ v

    def marginals(self, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mean (M,), standard deviation (M,)) of f at each row of xs alone: what
        predict gives without the (M, M) covariance, for many rows at once."""
        xs = np.asarray(xs, dtype=np.float64)
        if len(self.x) == 0:
            return np.full(len(xs), self.mean), np.full(len(xs), np.sqrt(self.signal))
        ks = self.kernel(self.x, xs)
        v = _solve_lower(self.chol, ks)
        var = self.signal - (v**2).sum(axis=0)
        return self.mean + ks.T @ self.alpha, np.sqrt(np.maximum(var, 0.0))


def _solve_lower(chol: np.ndarray, b: np.ndarray) -> np.ndarray:
    from scipy.linalg import solve_triangular

    return np.asarray(solve_triangular(chol, b, lower=True, check_finite=False))


def fit(
    x: np.ndarray,
    y: np.ndarray,
    groups: np.ndarray,
    *,
    scale: float | None = None,
    noise_var: float = NOISE_VAR,
    offset_var: float = OFFSET_VAR,
) -> Posterior:
    """GP regression of y on x, with a random level shared within each group (generation).
    y is standardised first; scale None = the median distance of the rows."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    groups = np.asarray(groups)
    sd = float(y.std()) if len(y) > 1 else 1.0
    sd = sd if sd > 1e-9 else 1.0
    mean = float(y.mean()) / sd if len(y) else 0.0
    y = y / sd
    ell = scale if scale is not None else lengthscale(x)
    post = Posterior(x, np.zeros(len(x)), np.zeros((0, 0)), mean, max(ell, 1e-6), SIGNAL_VAR)
    if len(x) == 0:
        return post
    same = (groups[:, None] == groups[None, :]).astype(np.float64)
    k = post.kernel(x, x) + offset_var * same + noise_var * np.eye(len(x))
    chol = np.linalg.cholesky(k)
    post.chol = chol
    from scipy.linalg import cho_solve

    post.alpha = cho_solve((chol, True), y - mean, check_finite=False)
    return post


def select(
    mu: np.ndarray,
    cov: np.ndarray,
    count: int,
    *,
    beta: float,
    given: Sequence[int] = (),
    noise_var: float = NOISE_VAR,
) -> list[int]:
    """`count` distinct indices, `given` ones first, then by batch UCB: the largest
    mu + beta * sd, after which the covariance is conditioned on that pick being observed
    (so what lies close to it loses its uncertainty bonus), and so on."""
    mu = np.asarray(mu, dtype=np.float64)
    cov = np.array(cov, dtype=np.float64)
    chosen: list[int] = []
    free = np.ones(len(mu), dtype=bool)

    def take(i: int) -> None:
        nonlocal cov
        chosen.append(i)
        free[i] = False
        c = cov[:, i].copy()
        cov = cov - np.outer(c, c) / (c[i] + noise_var)

    for i in given:
        take(int(i))
    while len(chosen) < min(count, len(mu)):
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        take(int(np.argmax(np.where(free, mu + beta * sd, -np.inf))))
    return chosen


# ------------------------------------------------------------ the ideal-point model

#: Chance that a person orders two shown motions against their own taste (a slip, or
#: the noise of a quick click); it bounds what one contradicting comparison costs a
#: hypothesis, so a few slips never rule the right one out.
SLIP = 0.1
#: How soft a comparison is: the distance difference (as a share of the space's median
#: distance) at which a person tells two motions apart with 73 % certainty.
SOFTNESS = 0.01


def ordinal_loglik(
    dist: np.ndarray, utility: np.ndarray, tau: float, slip: float = SLIP
) -> np.ndarray:
    """(E,) log-likelihood that each of E candidate ideal points explains one generation's
    ratings. dist (E, n): distances of every candidate to the n motions shown; utility
    (n,): their ratings as numbers. Each pair rated u_i > u_j says the ideal lies closer
    to i than to j: P = slip + (1 - 2 slip) * sigmoid((d_j - d_i) / tau). Only the order
    within a generation counts, as people rate relatively."""
    from scipy.special import log_expit

    utility = np.asarray(utility, dtype=np.float64)
    i, j = np.nonzero(utility[:, None] > utility[None, :])
    if len(i) == 0:
        return np.zeros(len(dist))
    z = (dist[:, j] - dist[:, i]) / tau
    # log(slip + (1 - 2 slip) * expit(z)), computed without underflow for large |z|
    return np.logaddexp(np.log(slip), np.log1p(-2 * slip) + log_expit(z)).sum(axis=1)


class IdealPoint:
    """The person has one motion in mind; every rating says which shown motions are
    closer to it. Over a finite set of candidates (Retrieve: every library entry) the
    posterior of "candidate e is the one" is the sum, over the rated generations, of
    ordinal_loglik; in which space "closer" is measured is itself unknown, so each of
    several spaces is a hypothesis too and the posterior of e sums over them (a person
    whose notion of similar matches one space makes that space win within a few
    generations). Plain data: rows and per-generation arrays, no open resources."""

    LIKELIHOOD = "ordinal"

    def __init__(self, spaces: Sequence[np.ndarray]) -> None:
        self.spaces = [np.ascontiguousarray(x, dtype=np.float64) for x in spaces]
        self.norms = [(x**2).sum(axis=1) for x in self.spaces]
        self.taus = [SOFTNESS * _median_distance(x) for x in self.spaces]
        self._terms: dict[object, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.spaces[0])

    def term(self, key: object, shown: np.ndarray, utility: np.ndarray) -> np.ndarray:
        """(S, E) log-likelihood of one rated generation (cached by `key`): shown holds
        the candidate numbers shown, utility their ratings."""
        if key not in self._terms:
            out = []
            for x, nx, tau in zip(self.spaces, self.norms, self.taus, strict=True):
                d2 = nx[:, None] + nx[shown][None, :] - 2.0 * x @ x[shown].T
                out.append(ordinal_loglik(np.sqrt(np.maximum(d2, 0.0)), utility, tau))
            self._terms[key] = np.array(out)
        return self._terms[key]

    def log_posterior(self, terms: Sequence[np.ndarray]) -> np.ndarray:
        """(E,) log posterior (unnormalised) of each candidate from the given terms,
        a uniform prior over candidates and spaces."""
        from scipy.special import logsumexp

        if not terms:
            return np.zeros(len(self))
        total = np.sum(terms, axis=0)  # (S, E)
        return np.asarray(logsumexp(total, axis=0))

    def discrimination(self, terms: Sequence[np.ndarray], logp: np.ndarray, top: int) -> np.ndarray:
        """(E,) how well showing each candidate would tell the `top` likeliest ones apart,
        in the space the ratings favour: the posterior-weighted mean over pairs of those
        of |d_a - d_b| / (d_a + d_b) (1: the candidate is one of them or lies next to
        one and far from the other; 0: equally far from both)."""
        from scipy.special import logsumexp

        total = np.sum(terms, axis=0)
        s = int(np.argmax(logsumexp(total, axis=1)))
        best = np.argsort(-logp, kind="stable")[:top]
        w = np.exp(logp[best] - logp[best].max())
        x, nx = self.spaces[s], self.norms[s]
        d = np.sqrt(np.maximum(nx[:, None] + nx[best][None, :] - 2.0 * x @ x[best].T, 0.0))
        out = np.zeros(len(x))
        weight = 0.0
        for a in range(len(best)):
            for b in range(a + 1, len(best)):
                wab = w[a] * w[b]
                out += wab * np.abs(d[:, a] - d[:, b]) / (d[:, a] + d[:, b] + 1e-12)
                weight += wab
        return out / max(weight, 1e-300)


def _median_distance(x: np.ndarray) -> float:
    if len(x) > 400:  # a fixed, evenly spaced subset: deterministic and cheap
        x = x[np.linspace(0, len(x) - 1, 400).astype(int)]
    d = np.sqrt(_sqdist(x, x)[np.triu_indices(len(x), 1)])
    d = d[d > 1e-12]
    return float(np.median(d)) if len(d) else 1.0
