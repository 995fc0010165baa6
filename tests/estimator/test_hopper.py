"""The Hopper row kernel (jaxtouch.estimator.hopper): its packed weights against the model's
layers, the kernel against that reference in Pallas's GPU interpreter (where this JAX has one),
and its lowering for a GPU (what a Hopper card compiles), checked here without a GPU."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtouch.core.errors import JaxtouchError
from jaxtouch.core.types import Touches
from jaxtouch.estimator import fused, hopper
from jaxtouch.estimator.ensemble import Ensemble
from jaxtouch.estimator.model import ModelConfig

CLOTH = ModelConfig(grid_shape=(20, 20))          # the shipped cloth architecture (width 128)


@pytest.fixture(scope="module")
def member_weights():
    """Two members' tail weights of the cloth architecture, perturbed so that every layer norm
    scale and bias differs from 1 and 0 (a slice or a row read in the wrong place then shows)."""
    ens = Ensemble(CLOTH)
    params = ens.init(jax.random.key(0), 2)
    w = jax.vmap(lambda p: fused.tail_weights(CLOTH, p["params"]))(params)
    keys = iter(jax.random.split(jax.random.key(1), len(w)))
    w = {name: a + 0.1 * jax.random.normal(next(keys), a.shape) if a.ndim == 2 else a for name, a in w.items()}
    w["dw_out"] = w["dw_out"].at[:, :, 3:].set(0.0) * 30.0        # spread the outputs; pads stay zero
    w["db_out"] = w["db_out"].at[:, 3:].set(0.0)
    x = 2.0 * jax.random.normal(jax.random.key(2), (2, 3 * hopper.TILE, 128))
    return w, x


def test_the_packed_reference_equals_the_model_layers(member_weights):
    w, x = member_weights
    want = jax.vmap(lambda wm, xm: fused._rows(CLOTH, wm, xm))(w, x)[..., :3]
    got = hopper.rows_reference(x, *hopper.pack_weights(w))
    assert got.shape == (2, 3 * hopper.TILE, hopper.OUT)
    np.testing.assert_allclose(np.asarray(got[..., :3]), np.asarray(want), atol=2e-5, rtol=0)
    np.testing.assert_array_equal(np.asarray(got[..., 3:]), 0.0)
    assert float(jnp.std(want)) > 0.1                           # the rows give different outputs


@pytest.mark.skipif(hopper.interpreter() is None, reason="this JAX has no Pallas GPU interpreter (jax >= 0.11)")
@pytest.mark.parametrize("parts", [1, 2])
def test_the_kernel_equals_the_reference_in_the_gpu_interpreter(member_weights, parts):
    # 3 tiles per member: one program walks all three (its weight rings wrap twice), or two
    # programs walk two and one (uneven shares).
    w, x = member_weights
    packed = hopper.pack_weights(w)
    got = jax.jit(functools.partial(hopper.rows, parts=parts, interpret=hopper.interpreter()))(x, *packed)
    np.testing.assert_allclose(np.asarray(got), np.asarray(hopper.rows_reference(x, *packed)), atol=2e-5, rtol=0)


def test_the_hopper_tail_lowers_to_mosaic_gpu_for_a_gpu():
    """Every operation of the kernel has a Mosaic GPU lowering, its shared memory fits a Hopper
    SM, and the tail's attention kernel still lowers to Triton."""
    ens = Ensemble(CLOTH)
    params = jax.eval_shape(lambda: ens.init(jax.random.key(0), 5))
    batch = jax.tree.map(lambda x: jnp.stack([x] * 4), Touches.empty(15))
    f = jax.jit(functools.partial(fused.predict_batch, ens, impl="hopper", interpret=False))
    text = f.trace(params, batch).lower(lowering_platforms=("cuda",)).as_text()
    assert "mosaic_gpu" in text and "jaxtouch_estimator_attention" in text


def test_unsupported_shapes_are_one_line_errors(member_weights):
    with pytest.raises(JaxtouchError, match="width 128"):
        hopper.check_supported(ModelConfig(grid_shape=(40, 1), width=32, heads=2))
    with pytest.raises(JaxtouchError, match="two decoder layers"):
        hopper.check_supported(ModelConfig(grid_shape=(40, 1), decoder_depth=3))
    w, x = member_weights
    with pytest.raises(JaxtouchError, match="multiple of 64"):
        hopper.rows(x[:, :100], *hopper.pack_weights(w), interpret=hopper.interpreter())
    if hopper.interpreter() is None:                           # a CPU without the GPU interpreter
        ens = Ensemble(CLOTH)
        params = ens.init(jax.random.key(0), 1)
        batch = jax.tree.map(lambda a: jnp.stack([a]), Touches.empty(3))
        with pytest.raises(JaxtouchError, match="GPU interpreter"):
            fused.predict_batch(ens, params, batch, impl="hopper", interpret=True)


def test_the_fused_oracle_picks_the_hopper_tail_on_hopper_only():
    class Card:
        platform = "gpu"

        def __init__(self, capability):
            self.compute_capability = capability

    assert fused.default_tail(CLOTH, Card("9.0")) == "hopper"
    assert fused.default_tail(CLOTH, Card("8.0")) == "pallas"                     # an A100
    assert fused.default_tail(ModelConfig(grid_shape=(40, 1), width=32, heads=2), Card("9.0")) == "pallas"
    assert fused.default_tail(CLOTH, jax.devices("cpu")[0]) == "pallas"
