"""The expected-error-reduction (EER) oracle: the upper bound of active touch selection.

For every candidate vertex c at once, tentatively add c's touch, reconstruct with the
ensemble, and measure the true mean vertex error; the oracle touches the candidate with
the lowest error. It uses ground truth (the configuration), so it is not deployable: it
is the target the learned acquisition regresses onto and the headroom every policy is
measured against.

What the touch of c will return is not known before it is made: o_c = x_c + e with
e ~ N(0, sigma^2 I). Expected error reduction (Roy and McCallum 2001) therefore scores c
by the expectation of the true error over that observation. Three variants, by name:

| variant | tentative observation of candidate c | score |
|---|---|---|
| `expected` (default) | x_c + e_d, d = 1..D, D common draws | mean over the D draws (Monte Carlo EER) |
| `noise_free` | x_c (the true position) | the error of one tentative touch |
| `clairvoyant` | x_c + noise_c, the noise the rollout's real touch of c gets | not an expectation: it knows the future noise |

The D draws are the same for every candidate (common random numbers: candidates are
compared on the same draws, so the differences between their scores are not draw noise)
and independent of the rollout's own noise: they come from the policy's per-step key
(`jax.random.fold_in(key, DRAW_STREAM)`, a fresh key every step), never from the key that
drew the touch noise. `clairvoyant` prefers candidates whose real noise happens to be small
(an over-optimistic bound); it is kept only as an explicitly named variant for comparison.

All candidates x draws are one compiled computation (vmap over candidates of a vmap over
draws), chunked over candidates with `jax.lax.map(..., batch_size=...)` where all of them
at once would not fit in memory. `impl='fused'` computes the same errors with the estimator
split at its per-vertex tail and the tail as fused kernels over every candidate x draw x
member (`jaxtouch.estimator.fused`; a cross-attention ensemble's belief only): on a GPU the
XLA program is bound by the memory traffic of its per-vertex intermediates, which the kernels
keep on chip; on a Hopper GPU the row-wise layers run on its tensor cores
(`jaxtouch.estimator.hopper`), 1.7x faster than XLA's step on an H200, 2.1x on an H100
(docs/active.md). `candidate_errors_loop` is the same computation as a plain Python loop over
candidates and draws, the reference of the tests and benchmark.

Example:
    >>> import jaxtouch
    >>> from jaxtouch.active.rollout import choose
    >>> from jaxtouch.core.touch import random_touches
    >>> est = jaxtouch.load("rope")
    >>> vertices = jnp.asarray(jaxtouch.core.data.load("rope").test.positions[0])
    >>> touches = random_touches(jax.random.key(2), vertices, 3, capacity=8)
    >>> offsets = draws(jax.random.key(1), 4)                       # (D, 3) common draws
    >>> errors = jax.jit(candidate_errors, static_argnums=0)(est.belief_fn(), touches, vertices, offsets)
    >>> errors.shape
    (40,)
    >>> best = choose(-errors, touches.touched(est.spec.n_vertices))   # the lowest error, untouched
    >>> bool(touches.touched(est.spec.n_vertices)[best])
    False
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int, PRNGKeyArray

from jaxtouch.core.errors import JaxtouchError
from jaxtouch.core.metrics import mean_vertex_error
from jaxtouch.core.types import Touches

VARIANTS = ("expected", "noise_free", "clairvoyant")
IMPLS = ("xla", "fused")
"""How the candidates' reconstructions are computed (`candidate_errors`); the same numbers."""
"""Oracle variants (see the module docstring); `expected` is the EER oracle."""
DEFAULT_VARIANT = "expected"
DEFAULT_DRAWS = 4
"""Noise draws D of the `expected` oracle (chosen from experiments/oracle_draws.py; docs/active.md)."""
DRAW_STREAM = 0x0D7A
"""fold_in constant that derives the oracle's draw key from a policy's per-step key."""


def check_impl(impl: str) -> None:
    """Raise JaxtouchError for an unknown implementation (`IMPLS`)."""
    if impl not in IMPLS:
        raise JaxtouchError(f"unknown oracle implementation {impl!r}; known: {', '.join(IMPLS)}")


def check_variant(variant: str, n_draws: int, impl: str = "xla") -> None:
    """Raise JaxtouchError for an unknown variant or implementation, or a non-positive number of draws."""
    if variant not in VARIANTS:
        raise JaxtouchError(f"unknown oracle variant {variant!r}; known: {', '.join(VARIANTS)}")
    check_impl(impl)
    if int(n_draws) < 1:
        raise JaxtouchError(f"the oracle needs at least one noise draw, got {n_draws}")


def draws(key: PRNGKeyArray, n_draws: int, sigma=None) -> Float[Array, "D 3"]:
    """D touch-noise offsets e_d ~ N(0, sigma^2 I), shared by all candidates of one step."""
    from jaxtouch.core.touch import SIGMA

    sigma = SIGMA if sigma is None else sigma
    return sigma * jax.random.normal(key, (int(n_draws), 3), jnp.float32)


def tentative_error(
    belief_fn,
    touches: Touches,
    vertices: Float[Array, "N 3"],
    observation: Float[Array, "3"],
    candidate: Int[Array, ""],
    weights: Float[Array, "N"] | None = None,
) -> Float[Array, ""]:
    """The true error E(S + {candidate}) when the tentative touch of `candidate` returns `observation`.

    `touches` needs a free slot (a full set is returned unchanged by `Touches.add`).
    `weights` (N,) averages the error over vertices with those weights (None: all equal).
    """
    tentative = touches.add(candidate, observation)
    return mean_vertex_error(belief_fn(tentative).mean, vertices, weights)


def candidate_errors(
    belief_fn,
    touches: Touches,
    vertices: Float[Array, "N 3"],
    offsets: Float[Array, "D 3"] | Float[Array, "C D 3"],
    batch_size: int | None = None,
    candidates: Int[Array, "C"] | None = None,
    weights: Float[Array, "N"] | None = None,
    impl: str = "xla",
) -> Float[Array, "C"]:
    """The mean over draws d of E(S + {c observed at x_c + offsets[d]}), for every candidate c at once.

    Touched vertices get the error of touching them again; callers mask them (the
    rollout's `choose` does), so the oracle never picks one.

    Args:
      belief_fn: pure `Touches -> Belief`.
      touches: the current touches, with at least one free slot.
      vertices: the true configuration.
      offsets: (D, 3) observation offsets common to every candidate (`draws`; zeros for
        the noise-free touch), or (C, D, 3) per candidate (the clairvoyant variant).
      batch_size: candidates reconstructed at once (static); None vmaps all of them (and
        all their draws), a smaller value chunks the candidates through `jax.lax.map`.
      candidates: the vertex ids to score (C,); None: every vertex.
      weights: (N,) per-vertex weights of the error (None: the plain mean over vertices).
      impl: 'xla' (vmap of `belief_fn`) or 'fused' (`jaxtouch.estimator.fused`; needs
        `belief_fn` to be a cross-attention ensemble's `functools.partial(Ensemble.belief, params)`).

    Returns:
      (N,) (or (C,) with `candidates`) expected true mean vertex error after touching each candidate.
    """
    check_impl(impl)
    if impl == "fused":
        return candidate_errors_fused(belief_fn, touches, vertices, offsets, batch_size, candidates, weights)
    xs = _per_candidate(vertices, offsets, candidates)

    def one(args):
        c, offs = args
        return jnp.mean(jax.vmap(lambda o: tentative_error(belief_fn, touches, vertices, vertices[c] + o, c,
                                                           weights))(offs))

    if batch_size is None or batch_size >= xs[0].shape[0]:
        return jax.vmap(one)(xs)
    return jax.lax.map(one, xs, batch_size=batch_size)


def _per_candidate(vertices, offsets, candidates):
    """(candidates (C,), offsets (C, D, 3)): every vertex when `candidates` is None, common
    (D, 3) offsets broadcast to each candidate."""
    if candidates is None:
        candidates = jnp.arange(vertices.shape[0], dtype=jnp.int32)
    offsets = jnp.asarray(offsets, jnp.float32)
    if offsets.ndim == 2:
        offsets = jnp.broadcast_to(offsets, (candidates.shape[0],) + offsets.shape)
    return candidates, offsets


def candidate_errors_fused(belief_fn, touches, vertices, offsets, batch_size=None, candidates=None, weights=None,
                           *, block_rows: int | None = None, num_warps: int | None = None,
                           chunk: int | None = None, num_stages: int | None = None, tail: str = "auto",
                           attention_tile: int | None = None):
    """`candidate_errors(..., impl='fused')`: every (candidate, draw) touch set reconstructed
    by `jaxtouch.estimator.fused.predict_batch` (`block_rows`, `num_warps`, `chunk`, `num_stages`: its kernel's
    tiling, None: the defaults there; `tail`: 'auto' (`fused.default_tail`: 'hopper' on a
    Hopper GPU, else 'pallas'), 'pallas' (one kernel), 'pallas_rows' (two: the attention,
    `attention_tile` vertex rows per program, then the row-wise layers), 'hopper' (those two,
    the second on Hopper's tensor cores: `jaxtouch.estimator.hopper`), or the split model's tail
    in plain XLA, 'reference' (one touch set at a time) or 'gemm' (large products over every set))."""
    from jaxtouch.estimator import fused

    found = fused.ensemble_of(belief_fn)
    if found is None:
        raise JaxtouchError("the fused oracle needs an ensemble's belief (functools.partial(Ensemble.belief, "
                            "params)); use impl='xla' for any other belief function")
    ensemble, params = found           # predict_batch checks that the ensemble has the fused tail
    if tail == "auto":
        tail = fused.default_tail(ensemble.config)
    tiling = {k: v for k, v in (("block_rows", block_rows), ("num_warps", num_warps), ("chunk", chunk),
                                ("num_stages", num_stages), ("attention_tile", attention_tile)) if v is not None}
    candidates, offsets = _per_candidate(vertices, offsets, candidates)

    def chunk(args):
        c, offs = args                                        # (C',), (C', D, 3)
        n_c, n_d = offs.shape[:2]
        obs = vertices[c][:, None, :] + offs                  # (C', D, 3)
        ids = jnp.repeat(c, n_d)
        sets = jax.vmap(touches.add)(ids, obs.reshape(-1, 3))
        mean = jnp.mean(fused.predict_batch(ensemble, params, sets, impl=tail, **tiling), axis=0)      # (C' D, N, 3)
        errors = jax.vmap(lambda m: mean_vertex_error(m, vertices, weights))(mean)
        return jnp.mean(errors.reshape(n_c, n_d), axis=1)

    n = candidates.shape[0]
    if batch_size is None or batch_size >= n:
        return chunk((candidates, offsets))
    pad = -n % batch_size                                     # whole chunks; the padding is dropped
    c = jnp.pad(candidates, (0, pad), mode="edge").reshape(-1, batch_size)
    o = jnp.pad(offsets, ((0, pad), (0, 0), (0, 0)), mode="edge").reshape((-1, batch_size) + offsets.shape[1:])
    return jax.lax.map(chunk, (c, o)).reshape(-1)[:n]


def variant_offsets(
    variant: str,
    key: PRNGKeyArray | None,
    n_draws: int,
    sigma,
    noise: Float[Array, "N 3"] | None,
    candidates: Int[Array, "C"] | None,
) -> Float[Array, "D 3"] | Float[Array, "C D 3"]:
    """The observation offsets of an oracle variant (see `candidate_errors`).

    `expected`: `draws(fold_in(key, DRAW_STREAM), n_draws, sigma)`; `noise_free`: one zero
    offset; `clairvoyant`: the rollout's own noise of each candidate (needs `noise`).
    """
    check_variant(variant, n_draws)
    if variant == "expected":
        if key is None:
            raise JaxtouchError("the expected oracle needs a key for its noise draws")
        return draws(jax.random.fold_in(key, DRAW_STREAM), n_draws, sigma)
    if variant == "noise_free":
        return jnp.zeros((1, 3), jnp.float32)
    if noise is None:
        raise JaxtouchError("the clairvoyant oracle needs the rollout's touch noise")
    ids = jnp.arange(noise.shape[0], dtype=jnp.int32) if candidates is None else candidates
    return noise[ids][:, None, :]


def oracle_errors(
    variant: str,
    belief_fn,
    touches: Touches,
    vertices: Float[Array, "N 3"],
    *,
    key: PRNGKeyArray | None = None,
    n_draws: int = DEFAULT_DRAWS,
    sigma=None,
    noise: Float[Array, "N 3"] | None = None,
    batch_size: int | None = None,
    candidates: Int[Array, "C"] | None = None,
    weights: Float[Array, "N"] | None = None,
    impl: str = "xla",
) -> Float[Array, "C"]:
    """Candidate errors of the named oracle variant (`candidate_errors` with `variant_offsets`).

    Args:
      variant: 'expected', 'noise_free' or 'clairvoyant'.
      key: the policy's per-step key ('expected': the draws come from fold_in(key, DRAW_STREAM)).
      n_draws: D ('expected' only).
      sigma: touch noise standard deviation of the draws (None: `jaxtouch.core.touch.SIGMA`).
      noise: the rollout's per-vertex noise ('clairvoyant' only).
      batch_size, candidates, weights, impl: as in `candidate_errors`.
    """
    check_variant(variant, n_draws, impl)
    offsets = variant_offsets(variant, key, n_draws, sigma, noise, candidates)
    return candidate_errors(belief_fn, touches, vertices, offsets, batch_size, candidates, weights, impl)


def candidate_errors_loop(
    belief_fn,
    touches: Touches,
    vertices: Float[Array, "N 3"],
    offsets: Float[Array, "D 3"] | Float[Array, "N D 3"],
    weights: Float[Array, "N"] | None = None,
) -> np.ndarray:
    """The same as `candidate_errors` over every vertex, as a Python loop over candidates and draws.

    One jitted single reconstruction per (candidate, draw), averaged in float64 on the host.
    The reference for tests and the benchmark's baseline; not for use in rollouts.
    """
    offsets = np.asarray(offsets, np.float32)
    single = jax.jit(lambda c, obs: tentative_error(belief_fn, touches, vertices, obs, c, weights))
    out = []
    for c in range(vertices.shape[0]):
        offs = offsets[c] if offsets.ndim == 3 else offsets
        out.append(np.mean([float(single(jnp.int32(c), vertices[c] + jnp.asarray(o))) for o in offs]))
    return np.asarray(out, np.float32)
