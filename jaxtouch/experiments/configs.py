"""Which test configurations an experiment evaluates, and the severity thirds.

Experiments evaluate a prefix of one fixed ordering of the test split. The ordering
interleaves the three severity thirds (least, middle, most occluded), each third in a
fixed random order, so every prefix of length 3m holds m configurations of each third:
a cheap policy can run on many configurations and the oracle on a prefix of them, and
both stay paired (same configurations, same keys) and spread over the severity range.
"""

from __future__ import annotations

import numpy as np

THIRD_NAMES = ("least", "middle", "most")
"""Names of the severity thirds, least to most occluded."""


def severity_thirds(severity: np.ndarray) -> np.ndarray:
    """Third (0 least, 1 middle, 2 most occluded) of every configuration, by severity rank.

    Ranks, not thresholds: with n configurations, the n // 3 (+1) lowest are third 0 and so
    on, ties broken by position, so the thirds have equal size even where many
    configurations share a severity (flat cloths all have severity 0).
    """
    severity = np.asarray(severity)
    order = np.argsort(severity, kind="stable")
    thirds = np.empty(len(severity), np.int64)
    for t, chunk in enumerate(np.array_split(order, 3)):
        thirds[chunk] = t
    return thirds


def evaluation_order(severity: np.ndarray, seed: int = 0) -> np.ndarray:
    """A permutation of the configurations whose every prefix is balanced over thirds.

    Args:
      severity: (n,) severity of the test configurations.
      seed: seed of the random order inside each third (a fixed choice, not an
        experiment seed: every experiment and policy uses the same order).

    Returns:
      (n,) indices into the test split.
    """
    rng = np.random.default_rng(seed + 104729)
    thirds = severity_thirds(severity)
    groups = [rng.permutation(np.flatnonzero(thirds == t)) for t in range(3)]
    order = []
    for i in range(max(len(g) for g in groups)):
        order.extend(int(g[i]) for g in groups if i < len(g))
    return np.asarray(order, np.int64)


def prefix(order: np.ndarray, n: int | None) -> np.ndarray:
    """The first `n` of `order` (all of it for None or n beyond its length)."""
    return order if n is None else order[: min(int(n), len(order))]


def stable_id(name: str) -> int:
    """A stable integer of a name, to fold into PRNG keys (Python's hash() is salted per process)."""
    import zlib

    return zlib.crc32(name.encode()) & 0x7FFFFFFF


def candidate_batch(n_vertices: int, *limits: int | None) -> int | None:
    """Candidates reconstructed at once: the largest divisor of N that is <= the smallest given
    limit (None: no limit; all N at once where none is below N).

    A divisor, so `lax.map(..., batch_size)` has no remainder batch (its remainder path
    deadlocked XLA:CPU in jax 0.10 with LAPACK calls inside the mapped function).
    """
    given = [limit for limit in limits if limit is not None]
    limit = min(given) if given else None
    if limit is None or n_vertices <= limit:
        return None
    return max(d for d in range(1, limit + 1) if n_vertices % d == 0)


def oracle_candidates_per_step(spec, config) -> int | None:
    """Candidates the oracle scores per step under `config` (None: all untouched vertices)."""
    k = config.oracle_sampled_candidates
    return None if k is None or k >= spec.n_vertices - spec.max_budget else int(k)
