"""The learned acquisition: features, training (loss falls), targets, checkpoint round trip."""

import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtouch.active import acquisition, oracle
from jaxtouch.active.rollout import PolicyContext
from jaxtouch.core import checkpoint, data
from jaxtouch.core.errors import CheckpointError, ConfigError
from jaxtouch.core.metrics import mean_vertex_error
from jaxtouch.core.objects import get_object
from jaxtouch.core.touch import random_touches, touch_noise
from jaxtouch.core.types import Belief, Touches
from jaxtouch.estimator.ensemble import Ensemble
from jaxtouch.estimator.model import ModelConfig

FEATURE_ATOL = 1e-5
"""Features under a rigid shift of the belief (float32 re-centring)."""
TARGET_ATOL = 1e-3
"""Collected percent-change targets vs recomputed from the oracle (percent units)."""
LOSS_DROP = 0.7
"""Training must bring the late regression loss below this fraction of the early loss."""


def _ctx(name, count=4, capacity=8, seed=0):
    spec = get_object(name)
    vertices = jnp.asarray(data.synthetic(name, 1, seed=seed).positions[0])
    touches = random_touches(jax.random.key(seed), vertices, count, capacity)
    rng = np.random.default_rng(seed)
    belief = Belief(mean=vertices + 0.01 * rng.normal(size=vertices.shape).astype(np.float32),
                    variance=jnp.asarray(rng.uniform(0.001, 0.01, spec.n_vertices), jnp.float32))
    return spec, PolicyContext(belief=belief, touches=touches, grid=jnp.asarray(spec.grid_coords()), belief_fn=None)


@pytest.mark.parametrize("name", ["rope", "cloth", "softbody"])
def test_features_are_per_candidate_and_scale_free(name):
    config = acquisition.AcquisitionConfig(local_variance=True)
    spec, ctx = _ctx(name)
    f = np.asarray(acquisition.features(ctx, config))
    assert f.shape == (spec.n_vertices, config.n_features) and np.all(np.isfinite(f))
    col = {n: i for i, n in enumerate(config.feature_names)}
    touched = np.asarray(ctx.touched())
    np.testing.assert_allclose(f[touched, col["nearest_observation"]], 0.0, atol=1e-6)
    assert np.all(f[~touched, col["nearest_observation"]] > 0)
    np.testing.assert_allclose(f[:, col["fraction_observed"]], 4 / spec.n_vertices)
    # Unused grid columns are zero (rope uses 1, cloth 2, soft body 3).
    grid_cols = f[:, col["grid_0"]: col["grid_2"] + 1]
    assert np.all(grid_cols[:, spec.grid_dim:] == 0) and np.all(grid_cols[:, : spec.grid_dim].max(0) == 1)
    # Belief positions enter relative to the centroid: a rigid shift changes nothing.
    shifted = ctx.replace(belief=ctx.belief.replace(mean=ctx.belief.mean + jnp.asarray([0.3, -0.2, 0.1])))
    np.testing.assert_allclose(np.asarray(acquisition.features(shifted, config)), f, atol=FEATURE_ATOL)


@pytest.fixture(scope="module")
def rope():
    spec = get_object("rope")
    ensemble = Ensemble(ModelConfig(grid_shape=spec.grid_shape, width=16, heads=2))
    params = ensemble.init(jax.random.key(0), 3)
    return spec, ensemble, params, jnp.asarray(data.synthetic("rope", 12, seed=4).train.positions)


def test_collected_targets_are_the_oracle_percent_change(rope):
    spec, ensemble, params, vertices = rope
    config = acquisition.AcquisitionConfig(hidden=(8,))
    belief_fn = functools.partial(ensemble.belief, params)
    budget = spec.initial_touches + 2
    run = jax.jit(functools.partial(acquisition.collect, belief_fn=belief_fn, spec=spec, config=config, budget=budget))
    key = jax.random.key(9)
    transitions, errors = run(acquisition.init(jax.random.key(0), config), 0.4, vertices[:2], key)
    assert transitions.targets.shape == (2 * 2, spec.n_vertices)
    # Rebuild the first state of rollout 0 (its initial random touches) and recompute the oracle.
    k0 = jax.random.fold_in(key, 0)
    noise = touch_noise(jax.random.split(k0, 3)[0], spec.n_vertices)
    start = jax.random.permutation(jax.random.split(k0, 3)[1], spec.n_vertices)[: spec.initial_touches]
    touches = Touches.empty(budget)
    for vid in np.asarray(start):
        touches = touches.add(jnp.int32(vid), vertices[0][vid] + noise[vid])
    current = jax.jit(lambda t: mean_vertex_error(belief_fn(t).mean, vertices[0]))(touches)
    # The expected oracle, its draws from the state's own key (never the rollout's noise key).
    state_key = jax.random.fold_in(jax.random.fold_in(k0, 0x5EED), spec.initial_touches)
    candidates = jax.jit(lambda t: oracle.oracle_errors("expected", belief_fn, t, vertices[0], key=state_key,
                                                        n_draws=oracle.DEFAULT_DRAWS))(touches)
    expected = 100 * (candidates - current) / current
    np.testing.assert_allclose(np.asarray(transitions.targets[0]), np.asarray(expected), atol=TARGET_ATOL)
    np.testing.assert_array_equal(np.asarray(transitions.valid[0]), ~np.asarray(touches.touched(spec.n_vertices)))
    assert float(errors[0, spec.initial_touches - 1]) == pytest.approx(float(current), abs=1e-6)


def test_subsampled_oracle_targets_are_the_full_targets_on_the_drawn_candidates(rope):
    """--oracle-candidates: same rollouts, k untouched candidates per state, the full oracle's values there."""
    spec, ensemble, params, vertices = rope
    config = acquisition.AcquisitionConfig(hidden=(8,))
    belief_fn = functools.partial(ensemble.belief, params)
    budget, k = spec.initial_touches + 3, 7
    kwargs = dict(belief_fn=belief_fn, spec=spec, config=config, budget=budget)
    full = jax.jit(functools.partial(acquisition.collect, **kwargs))
    sub = jax.jit(functools.partial(acquisition.collect, oracle_candidates=k, oracle_batch_size=3, **kwargs))
    args = (acquisition.init(jax.random.key(0), config), 0.4, vertices[:3], jax.random.key(5))
    (t_full, e_full), (t_sub, e_sub) = full(*args), sub(*args)
    np.testing.assert_array_equal(np.asarray(e_sub), np.asarray(e_full))  # the rollouts themselves are unchanged
    np.testing.assert_array_equal(np.asarray(t_sub.features), np.asarray(t_full.features))
    valid = np.asarray(t_sub.valid)
    assert np.all(valid.sum(axis=1) == k) and not np.any(valid & ~np.asarray(t_full.valid))  # k untouched each
    np.testing.assert_allclose(np.asarray(t_sub.targets)[valid], np.asarray(t_full.targets)[valid], atol=TARGET_ATOL)
    assert np.all(np.asarray(t_sub.targets)[~valid] == 0)
    assert len({tuple(np.flatnonzero(row)) for row in valid}) > 1  # drawn afresh at every state


def test_oracle_scores_a_given_candidate_subset_like_the_full_sweep(rope):
    spec, ensemble, params, vertices = rope
    belief_fn = functools.partial(ensemble.belief, params)
    touches = random_touches(jax.random.key(2), vertices[0], 3, 6)
    offsets = oracle.draws(jax.random.key(3), 3)
    every = oracle.candidate_errors(belief_fn, touches, vertices[0], offsets)
    ids = jnp.asarray([5, 0, 33, 17], jnp.int32)
    some = oracle.candidate_errors(belief_fn, touches, vertices[0], offsets, batch_size=3, candidates=ids)
    np.testing.assert_allclose(np.asarray(some), np.asarray(every)[np.asarray(ids)], rtol=1e-5, atol=1e-7)


def test_regression_loss_falls_and_checkpoint_round_trips(rope, tmp_path):
    spec, ensemble, params, vertices = rope
    config = acquisition.AcquisitionConfig(hidden=(16, 16))
    # Without augmentation: LOSS_DROP was set on these exact rollouts (augmented, the same
    # schedule lands at 0.72 of the early loss: 8 rollouts are too few for a margin).
    schedule = acquisition.AcquisitionTrainConfig(rounds=2, configs_per_round=4, steps_per_round=60, batch_states=8, budget=6,
                                                  augment_symmetry=False)
    net, history = acquisition.train(spec, ensemble.belief, params, vertices, config, schedule,
                                     jax.random.key(0), log=None)
    losses = np.asarray(history["mse"])
    assert losses.shape == (120,) and np.all(np.isfinite(losses))
    assert losses[-20:].mean() < LOSS_DROP * losses[:20].mean()
    assert len(history["collection_final_error"]) == 2

    path = acquisition.save(tmp_path / "acq", net, config, meta={"object": "rope", "history": history})
    restored, restored_config, meta = acquisition.load(path)
    assert restored_config == config and meta["object"] == "rope"
    for a, b in zip(jax.tree.leaves(net), jax.tree.leaves(restored)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    cfg = json.loads((path / "config.json").read_text())
    assert cfg["kind"] == "acquisition" and cfg["feature_names"] == list(config.feature_names)
    cfg["kind"] = "estimator"
    (path / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="not an acquisition"):
        acquisition.load(path)
    with pytest.raises(CheckpointError):
        acquisition.load(tmp_path / "nowhere")


class _Cut(Exception):
    pass


def test_a_cut_run_resumes_from_its_state_and_ends_as_an_uncut_run(rope, tmp_path):
    spec, ensemble, params, vertices = rope
    config = acquisition.AcquisitionConfig(hidden=(8,))
    schedule = acquisition.AcquisitionTrainConfig(rounds=3, configs_per_round=2, steps_per_round=5, batch_states=4, budget=5)
    run = functools.partial(acquisition.train, spec, ensemble.belief, params, vertices, config, schedule,
                            jax.random.key(4), log=None)
    whole, whole_history = run()

    def cut_after_first(rounds_done, *_):
        if rounds_done == 1:
            raise _Cut
    state = tmp_path / "state"
    with pytest.raises(_Cut):
        run(state=state, on_round=cut_after_first)
    assert checkpoint.read_config(state)["rounds_done"] == 1
    lines = []
    resumed, resumed_history = run(state=state, log=lines.append)
    assert lines[0].startswith("resumed after round 1/3") and len(lines) == 3   # rounds 2 and 3 only
    for a, b in zip(jax.tree.leaves(whole), jax.tree.leaves(resumed)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(whole_history["mse"], resumed_history["mse"])
    assert whole_history["collection_final_error"] == resumed_history["collection_final_error"]

    # A state of other arguments is refused, and so is a file that is not one.
    with pytest.raises(ConfigError, match="other arguments"):
        acquisition.train(spec, ensemble.belief, params, vertices, config, schedule, jax.random.key(5), log=None,
                          state=state)
    bad = tmp_path / "bad"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable acquisition training state"):
        run(state=bad)
