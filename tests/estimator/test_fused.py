"""The split estimator and its fused tail against the plain model, and the fused oracle against
the vectorized one. On the CPU the Pallas kernel runs in Pallas's interpreter (the same program,
interpreted); its Triton lowering for a GPU is checked by lowering without running."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtouch.active import oracle
from jaxtouch.active.policies import OraclePolicy
from jaxtouch.active.rollout import rollout
from jaxtouch.core import data
from jaxtouch.core.errors import JaxtouchError
from jaxtouch.core.objects import get_object
from jaxtouch.core.touch import random_touches
from jaxtouch.core.types import Touches
from jaxtouch.estimator import fused
from jaxtouch.estimator.ensemble import Ensemble
from jaxtouch.estimator.model import ModelConfig

FUSED_ATOL = 1e-5
"""Split or fused vs plain model positions (metres; outputs of order 1 m here): float32 sums in
another order, amplified by the scaled output layer."""
ORACLE_ATOL = 1e-6
"""Fused vs vectorized candidate errors (metres)."""


@pytest.fixture(scope="module")
def rope():
    ens = Ensemble(ModelConfig(grid_shape=(40, 1), width=32, heads=2))
    params = ens.init(jax.random.key(0), 3)
    # Random weights give outputs near the mean shape; scale the decoder's output layer so the
    # positions spread (a kernel bug in a layer then shows far above the tolerance).
    params = jax.tree_util.tree_map_with_path(
        lambda path, x: x * 50.0 if "decoder" in str(path) and "Dense_2" in str(path) else x, params)
    vertices = jnp.asarray(data.synthetic("rope", 1, seed=3).positions[0])
    return ens, params, vertices


def _batch(vertices, counts, capacity):
    sets = [random_touches(jax.random.key(i), vertices, k, capacity) for i, k in enumerate(counts)]
    return jax.tree.map(lambda *x: jnp.stack(x), *sets)


@pytest.mark.parametrize("impl,block_rows,tiling", [("reference", 16, {}), ("gemm", 16, {}),
                                                    ("pallas", 16, {"chunk": 16}), ("pallas", 32, {"chunk": 64}),
                                                    ("pallas", 16, {"chunk": 16, "num_stages": 2}),
                                                    ("pallas_rows", 32, {"chunk": 16}),
                                                    ("pallas_rows", 64, {"chunk": 64, "num_stages": 2}),
                                                    ("pallas_rows", 32, {"attention_tile": 32})])
def test_split_model_equals_the_plain_model(rope, impl, block_rows, tiling):
    ens, params, vertices = rope
    # No touches (only the null token), some, and a full set; capacity 5 -> 6 tokens, padded to 16;
    # 40 vertices are not a multiple of 16 or 32 rows; a chunk of 16 slices the feed-forward
    # layer (64 wide) in four and the decoder's first layer (32) in two, 64 means whole; two
    # pipeline stages run the slices as a loop. The two-kernel tail's second kernel runs over the
    # 3 x 48 attended rows (40 padded to the attention's 16-row tiles) in tiles that straddle two
    # sets and pad the last one (32 rows: 144 -> 160; 64: 144 -> 192); with 32-row attention
    # tiles each set's 40 vertices pad to 64.
    batch = _batch(vertices, [0, 2, 5], capacity=5)
    plain = jnp.moveaxis(jax.vmap(ens.predict, in_axes=(None, 0))(params, batch), 0, 1)
    predict = functools.partial(fused.predict_batch, ens, impl=impl, block_rows=block_rows, **tiling)
    out = jax.jit(predict)(params, batch)
    assert out.shape == plain.shape == (3, 3, 40, 3)
    np.testing.assert_allclose(np.asarray(out), np.asarray(plain), atol=FUSED_ATOL, rtol=0)
    # The sets must give different shapes, or equality says nothing about the attention.
    assert float(jnp.max(jnp.abs(plain[:, 0] - plain[:, 2]))) > 1000 * FUSED_ATOL


def test_the_attention_kernel_tiles_pad_the_vertices_least():
    # cloth 400 = 25 x 16; 441 pads to 448 by 16, 32 or 64 rows (the largest wins); 125 -> 128.
    assert [fused.attention_rows(n) for n in (400, 441, 125, 40, 128)] == [16, 64, 128, 16, 128]


def test_fused_oracle_equals_the_vectorized_oracle(rope):
    ens, params, vertices = rope
    belief_fn = functools.partial(ens.belief, params)
    touches = random_touches(jax.random.key(7), vertices, 3, 6)
    offsets = oracle.draws(jax.random.key(8), 2)
    errors = jax.jit(lambda t: oracle.candidate_errors(belief_fn, t, vertices, offsets))(touches)
    for batch_size in (None, 7):                         # 7 does not divide 40: a padded last chunk
        got = jax.jit(lambda t, b=batch_size: oracle.candidate_errors(
            belief_fn, t, vertices, offsets, b, impl="fused"))(touches)
        np.testing.assert_allclose(np.asarray(got), np.asarray(errors), atol=ORACLE_ATOL, rtol=0)
    assert float(jnp.ptp(errors)) > 100 * ORACLE_ATOL
    for tail in ("reference", "gemm"):                   # the split model without the kernel
        got = jax.jit(lambda t, tail=tail: oracle.candidate_errors_fused(belief_fn, t, vertices, offsets,
                                                                         tail=tail))(touches)
        np.testing.assert_allclose(np.asarray(got), np.asarray(errors), atol=ORACLE_ATOL, rtol=0)
    by_name = oracle.oracle_errors("expected", belief_fn, touches, vertices, key=jax.random.key(9), impl="fused")
    same = oracle.oracle_errors("expected", belief_fn, touches, vertices, key=jax.random.key(9))
    np.testing.assert_allclose(np.asarray(by_name), np.asarray(same), atol=ORACLE_ATOL, rtol=0)


def test_a_rollout_with_the_fused_oracle_makes_the_same_touches(rope):
    ens, params, vertices = rope
    spec = get_object("rope")
    belief_fn = functools.partial(ens.belief, params)
    runs = {impl: rollout(OraclePolicy(impl=impl, draws=2), belief_fn, spec, vertices, jax.random.key(4), budget=6)
            for impl in oracle.IMPLS}
    np.testing.assert_array_equal(np.asarray(runs["fused"].vertex_ids), np.asarray(runs["xla"].vertex_ids))
    np.testing.assert_allclose(np.asarray(runs["fused"].errors), np.asarray(runs["xla"].errors), atol=ORACLE_ATOL)


def test_unsupported_models_and_beliefs_are_one_line_errors(rope):
    ens, params, vertices = rope
    with pytest.raises(JaxtouchError, match="'xattn' architecture"):
        fused.check_supported(ModelConfig(grid_shape=(40, 1), arch="deepsets"))
    with pytest.raises(JaxtouchError, match="powers of two"):
        fused.check_supported(ModelConfig(grid_shape=(40, 1), width=48, heads=2))
    touches = Touches.empty(3)
    with pytest.raises(JaxtouchError, match="needs an ensemble's belief"):
        oracle.candidate_errors(lambda t: ens.belief(params, t), touches, vertices, jnp.zeros((1, 3)), impl="fused")
    with pytest.raises(JaxtouchError, match="unknown oracle implementation"):
        oracle.oracle_errors("noise_free", functools.partial(ens.belief, params), touches, vertices, impl="cuda")
    assert fused.ensemble_of(functools.partial(ens.belief, params))[0] is ens
    assert fused.ensemble_of(lambda t: ens.belief(params, t)) is None


@pytest.mark.parametrize("impl,kernels", [("pallas", ["jaxtouch_estimator_tail"]),
                                          ("pallas_rows", ["jaxtouch_estimator_attention", "jaxtouch_estimator_rows"])])
def test_the_kernel_lowers_to_triton_for_a_gpu(impl, kernels):
    """The kernels' Triton lowering (what a GPU compiles) runs here without a GPU: every
    operation of a kernel has a Triton lowering and the block shapes are legal."""
    ens = Ensemble(ModelConfig(grid_shape=(20, 20)))                    # the shipped cloth architecture
    params = jax.eval_shape(lambda: ens.init(jax.random.key(0), 5))
    batch = jax.tree.map(lambda x: jnp.stack([x] * 4), Touches.empty(15))
    f = jax.jit(functools.partial(fused.predict_batch, ens, impl=impl, interpret=False))
    text = f.trace(params, batch).lower(lowering_platforms=("cuda",)).as_text()
    assert all(k in text for k in kernels) and "triton" in text.lower()
