"""Touch-selection policies behind one interface, and their registry.

Each policy is a small frozen pytree with

    needs_truth: bool                                # True only for the oracle
    def scores(self, ctx: PolicyContext, key) -> (N,)  # higher = touch sooner

`jaxtouch.active.rollout.choose` masks touched vertices to -inf and takes the argmax, so no
policy can choose a touched vertex. Parameters (GP hyperparameters, network weights) are
pytree leaves, so a policy can be passed through `jax.jit` as an argument and swapping
weights does not recompile. The oracle reconstructs through the rollout's own belief
function (`ctx.belief_fn`), so it always scores with the estimator being evaluated.

| name | chooses | after |
|---|---|---|
| random | a uniformly random untouched vertex | |
| gpis | the largest GPIS predictive variance at the GPIS estimate (`baselines.gpis`) | Yi et al. 2016 |
| gp | the largest posterior variance of the GP over the grid, given correspondences | |
| variance | the largest ensemble variance | |
| learned | the lowest predicted error after the touch (`jaxtouch.active.acquisition`) | the paper |
| oracle | the lowest expected true error after the touch, over its noise (`jaxtouch.active.oracle`), uses ground truth | EER upper bound (Roy and McCallum 2001) |

Example:
    >>> import jax.numpy as jnp
    >>> import jaxtouch
    >>> from jaxtouch.active.rollout import rollout
    >>> est = jaxtouch.load("rope")
    >>> policy = make("variance", est.spec)
    >>> vertices = jnp.asarray(jaxtouch.core.data.load("rope").test.positions[0])
    >>> result = rollout(policy, est.belief_fn(), est.spec, vertices, jax.random.key(0), budget=8)
    >>> result.errors.shape, result.vertex_ids.shape
    ((8,), (8,))
"""

from __future__ import annotations

from typing import Any, ClassVar

import flax.struct
import jax
from jaxtyping import Array, Float, PRNGKeyArray

from jaxtouch import baselines
from jaxtouch.active import acquisition, oracle
from jaxtouch.active.rollout import PolicyContext
from jaxtouch.core.errors import JaxtouchError, UnknownNameError
from jaxtouch.core.objects import ObjectSpec


@flax.struct.dataclass
class RandomPolicy:
    """Touch a uniformly random untouched vertex."""

    name: ClassVar[str] = "random"
    needs_truth: ClassVar[bool] = False

    def scores(self, ctx: PolicyContext, key: PRNGKeyArray) -> Float[Array, "N"]:
        return jax.random.uniform(key, (ctx.n_vertices,))


@flax.struct.dataclass
class EnsembleVariancePolicy:
    """Touch where the ensemble members disagree most (largest per-vertex variance)."""

    name: ClassVar[str] = "variance"
    needs_truth: ClassVar[bool] = False

    def scores(self, ctx: PolicyContext, key: PRNGKeyArray) -> Float[Array, "N"]:
        return ctx.belief.variance


@flax.struct.dataclass
class GPISVariancePolicy:
    """Touch where the GPIS's predictive variance is largest (the GP active baseline, after Yi et al. 2016).

    The GPIS (`jaxtouch.baselines.gpis`, fitted on the train split) is conditioned on the
    touches so far; every vertex is placed on its zero level set and the variance of f is
    read there. It sees the same touches as the ensemble, not the ensemble's belief.
    """

    gpis_params: Any
    spec: ObjectSpec = flax.struct.field(pytree_node=False)
    name: ClassVar[str] = "gpis"
    needs_truth: ClassVar[bool] = False

    def scores(self, ctx: PolicyContext, key: PRNGKeyArray) -> Float[Array, "N"]:
        _, variance = baselines.gpis_posterior(self.gpis_params, self.spec, ctx.touches)
        return variance


@flax.struct.dataclass
class GPVariancePolicy:
    """Touch where the GP over the grid (given correspondences) has the largest posterior variance.

    The GP is the grid-GP estimation baseline of `jaxtouch.baselines.gp`, fitted on the train
    split; it sees the same touches as the ensemble, not the ensemble's belief. Not an implicit
    surface: the GPIS policy ('gpis') is the one after Yi et al. 2016.
    """

    gp_params: Any
    spec: ObjectSpec = flax.struct.field(pytree_node=False)
    name: ClassVar[str] = "gp"
    needs_truth: ClassVar[bool] = False

    def scores(self, ctx: PolicyContext, key: PRNGKeyArray) -> Float[Array, "N"]:
        _, variance = baselines.gp_posterior(self.gp_params, self.spec, ctx.touches)
        return variance


@flax.struct.dataclass
class LearnedPolicy:
    """Touch where the learned acquisition predicts the lowest error after the touch.

    One belief (already in ctx) plus one cheap MLP pass over the N candidates per step.
    """

    params: Any
    config: acquisition.AcquisitionConfig = flax.struct.field(pytree_node=False)
    name: ClassVar[str] = "learned"
    needs_truth: ClassVar[bool] = False

    def scores(self, ctx: PolicyContext, key: PRNGKeyArray) -> Float[Array, "N"]:
        return -acquisition.predict(self.params, self.config, ctx)


@flax.struct.dataclass
class OraclePolicy:
    """The EER oracle: for every candidate at once, reconstruct with its touch added and
    measure the true error, in expectation over the touch's noise; touch the best. Uses
    ground truth (ctx.truth) and reconstructs with the rollout's own belief function
    (ctx.belief_fn). See `jaxtouch.active.oracle` for the variants."""

    batch_size: int | None = flax.struct.field(pytree_node=False, default=None)
    """Candidates reconstructed at once; None: all N."""
    variant: str = flax.struct.field(pytree_node=False, default=oracle.DEFAULT_VARIANT)
    """'expected' (the EER oracle), 'noise_free' or 'clairvoyant' (`jaxtouch.active.oracle.VARIANTS`)."""
    draws: int = flax.struct.field(pytree_node=False, default=oracle.DEFAULT_DRAWS)
    """Noise draws D of the expected oracle (common to all candidates, fresh every step)."""
    impl: str = flax.struct.field(pytree_node=False, default="xla")
    """How the candidates are reconstructed: 'xla' or 'fused' (`jaxtouch.active.oracle.IMPLS`)."""
    name: ClassVar[str] = "oracle"
    needs_truth: ClassVar[bool] = True

    def __post_init__(self):
        oracle.check_variant(self.variant, self.draws, self.impl)

    def scores(self, ctx: PolicyContext, key: PRNGKeyArray) -> Float[Array, "N"]:
        if ctx.truth is None:
            raise JaxtouchError("the oracle policy needs ground truth in its context")
        errors = oracle.oracle_errors(self.variant, ctx.belief_fn, ctx.touches, ctx.truth.vertices, key=key,
                                      n_draws=self.draws, sigma=ctx.truth.sigma, noise=ctx.truth.noise,
                                      batch_size=self.batch_size, impl=self.impl)
        return -errors


POLICIES: dict[str, type] = {
    cls.name: cls for cls in (RandomPolicy, GPISVariancePolicy, GPVariancePolicy, EnsembleVariancePolicy, LearnedPolicy, OraclePolicy)
}


def make(
    name: str,
    spec: ObjectSpec,
    *,
    gp_params: Any = None,
    gpis_params: Any = None,
    acquisition_path=None,
    oracle_batch_size: int | None = None,
    oracle_variant: str = oracle.DEFAULT_VARIANT,
    oracle_draws: int = oracle.DEFAULT_DRAWS,
    oracle_impl: str = "xla",
):
    """Build a policy by registry name with its default parameters.

    Args:
      name: one of `POLICIES` ('random', 'gpis', 'gp', 'variance', 'learned', 'oracle').
      spec: the object.
      gp_params: GP hyperparameters for 'gp'; None loads the object's fitted baselines
        (`checkpoints/<object>/baselines.json`).
      gpis_params: GPIS hyperparameters for 'gpis'; None loads them from the same file.
      acquisition_path: checkpoint directory for 'learned'; None loads the shipped
        `checkpoints/<object>/acquisition/`.
      oracle_batch_size: candidates the oracle reconstructs at once (None: all).
      oracle_variant: 'expected' (default), 'noise_free' or 'clairvoyant' (`jaxtouch.active.oracle`).
      oracle_draws: noise draws D of the expected oracle.
      oracle_impl: 'xla' or 'fused' (the same errors; 'fused' is the fast one on a GPU).

    Returns:
      The policy.
    """
    if name not in POLICIES:
        raise UnknownNameError(f"unknown policy {name!r}; known policies: {', '.join(POLICIES)}")
    if name == "random":
        return RandomPolicy()
    if name == "variance":
        return EnsembleVariancePolicy()
    if name == "gpis":
        if gpis_params is None:
            gpis_params = baselines.load_baselines(spec.name).gpis_params
            if gpis_params is None:
                raise JaxtouchError(f"the {spec.name} baselines file has no GPIS section; run "
                                    f"`jaxtouch fit-baselines --object {spec.name}`")
        return GPISVariancePolicy(gpis_params=gpis_params, spec=spec)
    if name == "gp":
        if gp_params is None:
            gp_params = baselines.load_baselines(spec.name).gp_params
        return GPVariancePolicy(gp_params=gp_params, spec=spec)
    if name == "learned":
        params, config, _ = acquisition.load(acquisition_path or acquisition.default_path(spec.name), spec=spec)
        return LearnedPolicy(params=params, config=config)
    return OraclePolicy(batch_size=oracle_batch_size, variant=oracle_variant, draws=oracle_draws, impl=oracle_impl)


def parse_names(text: str) -> list[str]:
    """Comma-separated policy names, validated against the registry, duplicates removed in order."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise UnknownNameError(f"no policy named; known policies: {', '.join(POLICIES)}")
    for n in names:
        if n not in POLICIES:
            raise UnknownNameError(f"unknown policy {n!r}; known policies: {', '.join(POLICIES)}")
    return list(dict.fromkeys(names))
