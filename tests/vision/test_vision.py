"""Depth camera, vision+touch estimator and the vision experiment, at tiny size."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtouch.core import data
from jaxtouch.core.errors import JaxtouchError
from jaxtouch.core.types import Touches
from jaxtouch.estimator.model import ModelConfig
from jaxtouch.vision import depth as vision
from jaxtouch.vision.model import VisionEnsemble

GEOMETRY_TOL = 1e-5
"""Clean depth vs analytic plane depth, metres (float32 ray cast)."""
NOISE_SIGMAS = 4.0
"""Noisy points must lie within this many sigma(z) of the plane."""
DROPOUT_TOL = 0.03
"""|measured - configured| dropout fraction over ~10^4 pixels (binomial std ~0.004)."""
PERMUTATION_TOL = 1e-4
"""Permuting or padding tokens changes the reconstruction by at most this, metres."""
CAMERA = vision.CameraConfig(resolution=32)


@pytest.fixture(scope="module")
def scene_rest():
    from jaxtouch.sim import build_scene, get_sim_config

    return build_scene(get_sim_config("cloth")).rest_positions


def _dataset(positions):
    ds = data.synthetic("cloth", len(positions), seed=0)
    return dataclasses.replace(ds, positions=np.asarray(positions, np.float32))


def _folded(rest, height=0.05, lift=0.04):
    """Flat cloth with the half of grid rows 10..19 folded over rows 0..9, `lift` above them."""
    g = rest.copy().reshape(20, 20, 3)
    g[..., 2] = height
    top = g[10:][::-1].copy()
    top[..., 0] = -top[..., 0]
    top[..., 2] = height + lift
    g[10:] = top
    return g.reshape(-1, 3)


@pytest.fixture(scope="module")
def rendered(scene_rest):
    flat = scene_rest.copy()
    flat[:, 2] = 0.3
    return vision.render_dataset(_dataset([flat, _folded(scene_rest)]), CAMERA, workers=1)


def test_flat_cloth_depth_matches_geometry(rendered):
    dirs = vision.pixel_rays(CAMERA)
    ranges = rendered.ranges[0].reshape(-1)
    hit = ranges > 0
    depth = ranges * -dirs[:, 2]
    assert hit.sum() > 0.3 * hit.size                      # the 0.76 m cloth fills much of the view
    np.testing.assert_allclose(depth[hit], CAMERA.position[2] - 0.3, atol=GEOMETRY_TOL)
    # Pixels that see the cloth are exactly those whose ray crosses the cloth's square.
    t = (CAMERA.position[2] - 0.3) / -dirs[:, 2]
    xy = np.asarray(CAMERA.position[:2]) + dirs[:, :2] * t[:, None]
    inside = np.all(np.abs(xy) < 0.38 - 1e-3, axis=1)
    outside = np.any(np.abs(xy) > 0.38 + 1e-3, axis=1)
    assert hit[inside].all() and not hit[outside].any()
    assert rendered.visible[0].all()


def test_noisy_points_lie_on_the_plane_within_noise(rendered):
    cam = dataclasses.replace(CAMERA, dropout=0.0)
    pts = vision.observe(jax.random.key(0), jnp.asarray(rendered.ranges[0]), cam, points=256)
    z = np.asarray(pts.positions)[np.asarray(pts.mask), 2]
    assert z.size == 256
    sigma = vision.depth_sigma(CAMERA.position[2] - 0.3, cam)
    assert np.all(np.abs(z - 0.3) < NOISE_SIGMAS * sigma)      # axial noise: world z moves by the depth noise
    assert abs(np.std(z) - sigma) < 0.3 * sigma              # noise actually applied, at the model's scale


def test_dropout_fraction_as_configured(rendered):
    cam = dataclasses.replace(CAMERA, dropout=0.3)
    cloth_pixels = int((rendered.ranges[0] > 0).sum())
    keys = jax.random.split(jax.random.key(1), 12)
    pts = jax.vmap(lambda k: vision.observe(k, jnp.asarray(rendered.ranges[0]), cam, points=CAMERA.n_pixels))(keys)
    kept = np.asarray(pts.mask.sum(axis=1)) / cloth_pixels
    assert abs((1.0 - kept.mean()) - 0.3) < DROPOUT_TOL


def test_fold_hides_the_layer_underneath(rendered):
    visible = rendered.visible[1].reshape(20, 20)
    assert visible[10:].all()                                # the folded-over layer is on top
    inner = visible[1:9, 1:19]                               # away from the layer's edges
    assert not inner.any()


def test_jax_flex_cast_matches_mujoco(scene_rest):
    """The vectorised triangle cast against C MuJoCo's mj_rayFlex on a crumpled configuration."""
    from jaxtouch.sim import build_scene, get_sim_config

    x = _folded(scene_rest) + 0.01 * np.random.default_rng(0).normal(size=scene_rest.shape)
    cam = vision.CameraConfig(resolution=12)
    renderer = vision._Renderer(build_scene(get_sim_config("cloth")), cam)
    renderer.pose(x, -1, np.zeros(6))
    dirs = vision.pixel_rays(cam)
    reference = renderer.flex_distance_c(dirs)
    from jaxtouch.sim.severity import surface_triangles

    ours = np.asarray(vision.flex_distance(jnp.asarray(cam.position), jnp.asarray(dirs, jnp.float32),
                                           jnp.asarray(renderer.data.flexvert_xpos, jnp.float32),
                                           jnp.asarray(surface_triangles((20, 20, 1)))))
    assert np.array_equal(np.isfinite(ours), np.isfinite(reference))
    np.testing.assert_allclose(ours[np.isfinite(ours)], reference[np.isfinite(reference)], atol=GEOMETRY_TOL)


def test_cache_round_trip_and_mismatch(tmp_path, rendered, scene_rest):
    path = vision.save_vision(rendered, tmp_path / "v.npz")
    ds = _dataset([scene_rest, scene_rest])                  # other positions than were rendered
    back = vision.load_vision(path)
    np.testing.assert_array_equal(back.ranges, rendered.ranges)
    assert back.camera == rendered.camera
    with pytest.raises(data.DatasetError, match="another dataset"):
        vision.load_vision(path, ds)
    (tmp_path / "bad.npz").write_bytes(b"nope")
    with pytest.raises(data.DatasetError):
        vision.load_vision(tmp_path / "bad.npz")


def test_model_permutation_invariant_and_ignores_masked_points():
    ens = VisionEnsemble(ModelConfig(grid_shape=(20, 20), width=16, heads=2), points=16)
    params = ens.init(jax.random.key(0), members=2)
    rng = np.random.default_rng(0)
    touches = Touches(vertex_ids=jnp.asarray([5, 77, 300, 0], jnp.int32),
                      positions=jnp.asarray(rng.normal(size=(4, 3)) * 0.1, jnp.float32),
                      mask=jnp.asarray([True, True, True, False]))
    pts = vision.VisionPoints(positions=jnp.asarray(rng.normal(size=(16, 3)) * 0.1, jnp.float32),
                              mask=jnp.asarray([True] * 10 + [False] * 6))
    base = np.asarray(ens.predict(params, touches, pts))
    perm = rng.permutation(16)
    permuted = vision.VisionPoints(positions=pts.positions[perm], mask=pts.mask[perm])
    tperm = jnp.asarray([2, 0, 3, 1])
    touches_p = jax.tree.map(lambda a: a[tperm], touches)
    np.testing.assert_allclose(np.asarray(ens.predict(params, touches_p, permuted)), base, atol=PERMUTATION_TOL)
    garbage = pts.replace(positions=jnp.where(pts.mask[:, None], pts.positions, 123.0))
    np.testing.assert_allclose(np.asarray(ens.predict(params, touches, garbage)), base, atol=PERMUTATION_TOL)
    # The points do matter where they are real.
    moved = pts.replace(positions=pts.positions.at[0].add(0.3))
    assert np.abs(np.asarray(ens.predict(params, touches, moved)) - base).max() > 10 * PERMUTATION_TOL


def test_experiment_end_to_end_tiny(tmp_path):
    """Render, train the vision+touch ensemble (2 steps), roll out random and the occluded-error
    oracle, write vision.json in the layout the report reads."""
    from jaxtouch.core import checkpoint
    from jaxtouch.core.objects import get_object
    from jaxtouch.estimator import train
    from jaxtouch.estimator.ensemble import Ensemble
    from jaxtouch.experiments import assets as assets_lib
    from jaxtouch.experiments import presets, results
    from jaxtouch.experiments import vision as vexp

    rc = dataclasses.replace(presets.tiny(), name="vtest", synthetic_configs=30, train_steps=2, members=2,
                             active_configs=2, active_seeds=2, oracle_configs=1, oracle_seeds=1, batch_size=4,
                             oracle_batch_size=1, oracle_candidates=100)
    store = assets_lib.Assets(rc, tmp_path, log=lambda line: None)
    # The touch-only contrast estimator: an untrained checkpoint (training it is tested in test_train).
    spec = get_object("cloth")
    mc = ModelConfig(grid_shape=spec.grid_shape, width=16)
    tc = train.TrainConfig(steps=1, members=2)
    checkpoint.save(tmp_path / "checkpoints" / "cloth" / "xattn", Ensemble(mc).init(jax.random.key(0), 2),
                    train.checkpoint_config(spec, mc, tc, {}))
    cfg = vexp.VisionExperimentConfig(camera=vision.CameraConfig(resolution=16), points=16,
                                      policies=("random", "learned", "oracle"), budgets=(4, 5))
    # A split run's cheap piece does not need the learned policy, so a preset that trains does not train it there.
    assert vexp.run_vision(store, "cloth", cfg, rollouts_only=("random", "touch_only")) is None
    assert not (tmp_path / "checkpoints" / "cloth" / vexp.VISION_POLICY_DIR).exists()
    payload, rows = vexp.run_vision(store, "cloth", cfg)
    results.write_result(tmp_path, "vision", payload, rows, preset=rc.name)
    doc = json.loads((tmp_path / "vision.json").read_text())
    assert set(doc["gain_vs_random"]) == {"learned", "oracle"}
    # The learned policy was trained here against the experiment's own (expected) oracle.
    assert (tmp_path / "checkpoints" / "cloth" / vexp.VISION_POLICY_DIR / "config.json").is_file()
    assert doc["learned_policy"].startswith("acquisition trained on vision+touch rollouts")
    assert doc["registration"] == "symmetry" and doc["oracle"]["variant"] == "expected"
    side = doc["side_by_side"]
    assert len(side["touch_only"]) == len(side["depth_touch"]) == 2 and np.isfinite(side["depth_only"]["mean"])
    # The depth-only error after the best symmetry is never above the plain one.
    assert doc["vision_only"]["occluded_error_aligned"]["mean"] <= doc["vision_only"]["occluded_error"]["mean"] + 1e-9
    assert len(doc["reduction_vs_random"]["random"]) == 2
    assert all(s["mean"] == 0.0 for s in doc["reduction_vs_random"]["random"])
    for entry in doc["policies"].values():
        assert all(np.isfinite(s["mean"]) and s["mean"] > 0 for s in entry["occluded_error"])
    assert np.isfinite(doc["vision_only"]["occluded_error"]["mean"])
    assert len(doc["touch_only"]["occluded_error"]) == 2
    assert doc["claim"]["random_vs_oracle_gap"] is not None
    assert (tmp_path / "checkpoints" / "cloth" / "vision" / "config.json").is_file()
    assert (tmp_path / "vision.csv").read_text().count("\n") == len(rows) + 1
    assert doc["oracle_candidates_per_step"] == rc.oracle_sampled_candidates
    # The report's vision section reads it: the table, the error table, the sampled-oracle note
    # and a measured verdict (the other parts are absent, so their claims are not measured).
    from jaxtouch.experiments import report

    text = report.write_report(tmp_path).read_text().split("## Vision available")[1].split("## Figures")[0]
    assert "Occluded vertices' mean error" in text and "touch only, random" in text
    assert "depth only (aligned)" in text
    assert f"scores {rc.oracle_sampled_candidates} random untouched candidates" in text
    assert "verdict: **not measured**" not in text
    # Finished chunks are kept under .partial/: a rerun past its time limit reuses them, a
    # missing chunk stops it cleanly, and the recomputed chunk gives the same result.
    import time

    def measured(doc):                                   # the payload less its wall times
        if isinstance(doc, dict):
            return {k: measured(v) for k, v in doc.items() if k != "seconds"}
        return [measured(v) for v in doc] if isinstance(doc, list) else doc

    store = assets_lib.Assets(rc, tmp_path, log=lambda line: None)
    store.deadline = time.time() - 1.0
    assert measured(vexp.run_vision(store, "cloth", cfg)[0]) == measured(payload)
    chunks = sorted((tmp_path / ".partial").glob("vtest-vision_cloth-oracle-*/chunk*.npz"))
    assert len(chunks) == 1
    chunks[0].unlink()
    with pytest.raises(assets_lib.TimeLimitReached, match="vision oracle: stopped after 0/1"):
        vexp.run_vision(store, "cloth", cfg)
    store.deadline = None
    assert measured(vexp.run_vision(store, "cloth", cfg)[0]) == measured(payload)


def test_weighted_oracle_matches_a_plain_loop_and_its_sampled_form():
    """The occluded-error oracle of the vision experiment: exact scores equal a Python loop
    over candidates and the expected oracle's draws; the sampled form scores only untouched
    candidates, with the same values."""
    import functools

    from jaxtouch.active import oracle
    from jaxtouch.active.rollout import PolicyContext, Truth
    from jaxtouch.core.metrics import mean_vertex_error
    from jaxtouch.core.objects import get_object
    from jaxtouch.core.touch import random_touches
    from jaxtouch.estimator.ensemble import Ensemble
    from jaxtouch.experiments import vision as vexp

    spec = get_object("rope")
    ens = Ensemble(ModelConfig(grid_shape=spec.grid_shape, width=8, heads=2))
    belief_fn = functools.partial(ens.belief, ens.init(jax.random.key(0), 2))
    truth_v = jnp.asarray(data.synthetic("rope", 2, seed=1).positions[0])
    noise = 0.003 * jax.random.normal(jax.random.key(2), truth_v.shape)
    weights = jnp.asarray(np.random.default_rng(0).random(spec.n_vertices) < 0.3, jnp.float32)
    touches = random_touches(jax.random.key(3), truth_v, 3, 8)
    ctx = PolicyContext(belief=belief_fn(touches), touches=touches, grid=jnp.asarray(spec.grid_coords()),
                        belief_fn=belief_fn, truth=Truth(vertices=truth_v, noise=noise))
    def scores(policy, key):
        return np.asarray(jax.jit(lambda k: policy.scores(ctx, k))(key))

    exact = scores(vexp.WeightedOraclePolicy(weights=weights), jax.random.key(4))
    offsets = oracle.draws(jax.random.fold_in(jax.random.key(4), oracle.DRAW_STREAM), oracle.DEFAULT_DRAWS)
    error = jax.jit(lambda c, o: mean_vertex_error(belief_fn(touches.add(c, truth_v[c] + o)).mean, truth_v, weights))
    loop = [-np.mean([float(error(c, o)) for o in offsets]) for c in range(spec.n_vertices)]  # one at a time
    np.testing.assert_allclose(exact, loop, rtol=1e-5, atol=1e-7)
    batched = scores(vexp.WeightedOraclePolicy(weights=weights, batch_size=7), jax.random.key(4))
    np.testing.assert_allclose(batched, exact, rtol=1e-5, atol=1e-7)
    # The experiment's cap on candidates at once (memory) and the preset's: the smaller wins.
    from jaxtouch.experiments.configs import candidate_batch

    assert candidate_batch(400, 200, 16) == 16 and candidate_batch(400, None, 16) == 16
    assert candidate_batch(400, 200, None) == 200 and candidate_batch(40, 200, 50) is None
    assert candidate_batch(400, None, None) is None
    with pytest.raises(JaxtouchError, match="oracle_candidates must be at least 1"):
        vexp.VisionExperimentConfig(oracle_candidates=0)

    # The same step key: the candidate subset and the noise draws come from separate streams of it.
    sampled = scores(vexp.WeightedOraclePolicy(weights=weights, sampled=10), jax.random.key(4))
    scored = np.isfinite(sampled)
    assert scored.sum() == 10
    assert not np.any(scored & np.asarray(ctx.touched()))
    np.testing.assert_allclose(sampled[scored], exact[scored], rtol=1e-5, atol=1e-7)


def test_grid_symmetries_register_a_relabelled_sheet():
    """The 8 symmetries of a square grid (4 of a rectangle): a sheet relabelled by any of them
    scores zero after alignment, and the ensemble aligns a relabelled member back."""
    from jaxtouch.vision.model import align_members, aligned_error, grid_symmetries

    perms = grid_symmetries((5, 5))
    assert perms.shape == (8, 25) and len({tuple(p) for p in perms}) == 8
    assert all(sorted(p) == list(range(25)) for p in perms) and list(perms[0]) == list(range(25))
    assert grid_symmetries((4, 6)).shape == (4, 24) and grid_symmetries((40, 1)).shape == (1, 40)
    truth = jnp.asarray(np.random.default_rng(0).normal(size=(25, 3)), jnp.float32)
    relabelled = truth[jnp.asarray(perms[3])]
    assert float(mean_vertex_error_plain(relabelled, truth)) > 0.5
    assert float(aligned_error(relabelled, truth, perms)) == pytest.approx(0.0, abs=1e-6)
    aligned = align_members(jnp.stack([truth, relabelled]), perms)
    np.testing.assert_allclose(np.asarray(aligned[1]), np.asarray(truth), atol=1e-6)


def mean_vertex_error_plain(a, b):
    from jaxtouch.core.metrics import mean_vertex_error

    return mean_vertex_error(a, b)


def test_a_policy_stopped_early_says_how_many_rounds_it_had(tmp_path):
    """The vision experiment names a shipped snapshot's rounds (R of N) and says nothing of a
    finished policy."""
    from jaxtouch.experiments import vision as vexp

    path = tmp_path / "config.json"
    path.write_text(json.dumps({"rounds_completed": 3, "train_config": {"rounds": 4}}))
    assert vexp._rounds_note(path) == " (3 of 4 training rounds)"
    path.write_text(json.dumps({"rounds_completed": 4, "train_config": {"rounds": 4}}))
    assert vexp._rounds_note(path) == ""
    path.write_text(json.dumps({"train_config": {"rounds": 4}}))        # written before the key existed
    assert vexp._rounds_note(path) == ""


@pytest.mark.parametrize("flag", ["--oracle-batch-size", "--rollout-batch-size"])
def test_vision_script_refuses_a_batch_size_below_one(flag):
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    r = subprocess.run([sys.executable, str(root / "experiments" / "vision.py"), "--train-policy", "x", flag, "0"],
                       capture_output=True, text=True, cwd=root)
    assert r.returncode == 2 and f"{flag} must be at least 1, got 0" in r.stderr.strip().splitlines()[-1]
