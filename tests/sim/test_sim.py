"""Tests of jaxtouch.sim with the C MuJoCo backend (tiny batches, short horizons)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxtouch.cli import main
from jaxtouch.core import data
from jaxtouch.core.errors import DatasetError
from jaxtouch.sim import (
    backend_c,
    build_scene,
    get_sim_config,
    sample_worlds,
    simulate,
    status,
)
from jaxtouch.sim.core import SimulationError
from jaxtouch.sim.forces import grab_velocity
from jaxtouch.sim.severity import severity_batch

SPACING_TOL = 1e-9
"""Rest mesh spacing vs the config, metres (exact up to float rounding)."""
XP_TOL = 1e-6
"""numpy vs jax.numpy evaluation of the shared grab formula (float32 vs float64)."""
SEVERITY_TOL = 0.03
"""Occluded fraction of an analytic half-fold vs its exact value (boundary rows)."""


def _world(params, i):
    return jax.tree_util.tree_map(lambda a: a[i], params)


@pytest.mark.parametrize("name", ["rope", "cloth", "softbody"])
def test_scene_rest_mesh_matches_grid(name):
    cfg = get_sim_config(name)
    scene = build_scene(cfg)
    rest = scene.rest_positions.reshape(*cfg.count, 3)
    assert rest.shape[:3] == cfg.count
    # Vertex ids are C order over the grid: neighbours along the first axis differ in x only.
    step = rest[1] - rest[0]
    np.testing.assert_allclose(step[..., 0], cfg.spacing, atol=SPACING_TOL)
    np.testing.assert_allclose(step[..., 1:], 0.0, atol=SPACING_TOL)
    assert np.isclose(scene.vertex_mass.sum(), cfg.mass)


@pytest.mark.parametrize("name", ["rope", "cloth", "softbody"])
def test_c_backend_steps_each_object(name):
    cfg = get_sim_config(name).replace(crumple_time=0.2, max_time=0.2)
    scene = build_scene(cfg)
    params = sample_worlds(cfg, scene.rest_positions, seed=3, slots=[0], attempts=[0])
    m = scene.model()
    d = mujoco.MjData(m)
    x, code, chunks, _ = backend_c.run_world(m, d, scene, _world(params, 0))
    assert chunks == cfg.max_chunks
    assert code == status.UNSETTLED            # 0.2 s is too short to settle: detected, not assumed
    assert np.all(np.isfinite(x))
    start = scene.rest_positions + params.qpos0[0].reshape(-1, 3)
    assert np.max(np.linalg.norm(x - start, axis=-1)) > 0.01   # it moved (fell, was pushed)


def test_rope_twist_dofs_follow_the_vertex_dofs_and_are_reset():
    """MuJoCo >= 4.0 gives an open elastic 1D flex one twist hinge per edge after its 3N vertex
    dofs: the scene reads and resets only the vertex dofs, and a world starts with zero twist
    whatever the previous world on the same MjData left behind."""
    cfg = get_sim_config("rope").replace(crumple_time=0.08, max_time=0.08)
    scene = build_scene(cfg)
    n = cfg.n_vertices
    assert scene.vertex_dofs == 3 * n == 120
    m = scene.model()
    hinges = np.flatnonzero(m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE)
    assert scene.nq == scene.nv == 3 * n + hinges.size
    np.testing.assert_array_equal(m.jnt_dofadr[hinges], 3 * n + np.arange(hinges.size))   # after the vertices
    if int(mujoco.__version__.split(".")[0]) >= 4:
        assert hinges.size == n - 1 and scene.nq == 159                  # one per edge
    full = scene.full_qpos(np.ones(3 * n))
    assert full.shape == (scene.nq,) and np.all(full[3 * n:] == 0) and np.all(full[: 3 * n] == 1)
    params = sample_worlds(cfg, scene.rest_positions, seed=3, slots=[0], attempts=[0])
    d = mujoco.MjData(m)
    fresh, code, chunks, _ = backend_c.run_world(m, d, scene, _world(params, 0))
    d.qpos[3 * n:] = 0.7                                               # a previous world's leftovers
    d.qvel[:] = 5.0
    again, code2, chunks2, _ = backend_c.run_world(m, d, scene, _world(params, 0))
    np.testing.assert_array_equal(again, fresh)
    assert (code2, chunks2) == (code, chunks)
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))


def test_c_arena_exhaustion_rejects_the_world_and_replaces_it(monkeypatch):
    """A world whose contacts exhaust C MuJoCo's arena (mj_step raises FatalError, seen on
    cloth with ~18,000 contacts) is rejected as an overflow and re-sampled; the run goes on."""
    real_step = mujoco.mj_step
    calls = {"n": 0}

    def step(m, d, nstep=1):
        calls["n"] += 1
        if calls["n"] == 3:                      # the first world, third chunk
            raise mujoco.FatalError("mj_stackAlloc: out of memory, stack overflow at PrimalAllocate")
        return real_step(m, d, nstep=nstep)

    monkeypatch.setattr(mujoco, "mj_step", step)
    ds = simulate("rope", 2, seed=11, backend="c", workers=1)
    assert ds.n_rejected == 1
    assert ds.sim_params["rejected_by_reason"] == {"overflow": 1}
    assert ds.positions.shape == (2, 40, 3) and np.all(np.isfinite(ds.positions))


def test_rope_settles_slow_finite_and_deterministic():
    ds = simulate("rope", 2, seed=11, backend="c", workers=1)
    cfg = get_sim_config("rope")
    assert ds.positions.shape == (2, 40, 3)
    assert np.all(np.isfinite(ds.positions))
    assert np.all(ds.positions[..., 2] > 0.0)                          # on or above the floor
    # Re-run the accepted worlds: at the reported settling point every vertex is slow.
    scene = build_scene(cfg)
    m = scene.model()
    d = mujoco.MjData(m)
    attempts = np.zeros(2, np.int64)   # n_rejected == 0 below, so every slot used attempt 0
    assert ds.n_rejected == 0
    params = sample_worlds(cfg, scene.rest_positions, 11, np.arange(2), attempts)
    for i in range(2):
        x, code, _, _ = backend_c.run_world(m, d, scene, _world(params, i))
        assert code == status.OK
        speed = np.linalg.norm(d.qvel[: scene.vertex_dofs].reshape(-1, 3), axis=-1).max()
        assert speed < cfg.settle_speed
        np.testing.assert_array_equal(x.astype(np.float32), ds.positions[i])
    again = simulate("rope", 2, seed=11, backend="c", workers=2)
    np.testing.assert_array_equal(again.positions, ds.positions)


def test_rejected_worlds_are_replaced(monkeypatch):
    real = backend_c.simulate_c
    calls = []

    def flaky(scene, params, workers=1, progress=None):
        x, codes, chunks = real(scene, params, workers=workers, progress=progress)
        if not calls:                                  # the first batch: world 0 "blows up"
            codes = codes.copy()
            codes[0] = status.UNSTABLE
        calls.append(len(codes))
        return x, codes, chunks

    monkeypatch.setattr(backend_c, "simulate_c", flaky)
    ds = simulate("rope", 2, seed=5, backend="c", workers=1)
    assert calls == [2, 1]                             # only the rejected slot was re-simulated
    assert ds.n_rejected == 1 and ds.sim_params["rejected_by_reason"] == {"unstable": 1}
    assert len(ds) == 2 and np.all(np.isfinite(ds.positions))


def test_worlds_that_never_settle_raise():
    cfg = get_sim_config("rope").replace(crumple_time=0.1, max_time=0.1, max_attempts=2)
    with pytest.raises(SimulationError, match="failed 2 times"):
        simulate("rope", 1, seed=0, backend="c", config=cfg)


def test_grab_formula_same_in_numpy_and_jax():
    cfg = get_sim_config("cloth")
    scene = build_scene(cfg)
    params = sample_worlds(cfg, scene.rest_positions, 0, [0], [0])
    world = _world(params, 0)
    qvel = np.random.default_rng(0).normal(size=3 * cfg.n_vertices)
    for t in (0.0, float(world.t0[0]) + 0.3 * float(world.duration[0]), float(world.t0[1]) + 0.7 * float(world.duration[1])):
        ref = grab_velocity(world, t, qvel)
        jw = jax.tree_util.tree_map(jnp.asarray, world)
        out = grab_velocity(jw, t, jnp.asarray(qvel), xp=jnp)
        np.testing.assert_allclose(np.asarray(out), ref, atol=XP_TOL)
    assert not np.allclose(grab_velocity(world, float(world.t0[0]) + 0.3 * float(world.duration[0]), qvel), qvel)


def test_severity_higher_for_folded_sheet():
    cfg = get_sim_config("cloth")
    rest = build_scene(cfg).rest_positions
    flat = rest.copy()
    flat[:, 2] = 0.01
    # Fold the sheet in half along x: the far half is mirrored on top of the near half.
    folded = flat.copy()
    far = folded[:, 0] > 0
    folded[far, 0] = -folded[far, 0]
    folded[far, 2] = 0.01 + 4 * cfg.radius
    occluded, area = severity_batch(np.stack([flat, folded]), rest, cfg)
    occluded, area = np.asarray(occluded), np.asarray(area)
    assert occluded[0] == 0.0
    np.testing.assert_allclose(occluded[1], 0.5, atol=SEVERITY_TOL)   # the bottom half is hidden
    np.testing.assert_allclose(area[0], 1.0, atol=1e-6)
    assert area[1] < 0.6


def test_cli_simulate_and_bad_file(tmp_path, capsys):
    out = tmp_path / "rope.npz"
    assert main(["simulate", "--object", "rope", "--n", "2", "--seed", "1", "--backend", "c",
                 "--workers", "1", "--out", str(out)]) == 0
    ds = data.load(out)
    assert len(ds) == 2 and ds.backend == "c" and ds.object == "rope"
    assert set(ds.split) <= {"train", "test"}
    # The file records what made it and what its seed guarantees.
    assert ds.determinism == data.DETERMINISM["c"]
    assert ds.provenance["backend"] == "c" and ds.provenance["mujoco"] == mujoco.__version__
    assert {"mujoco_mjx", "jax", "device"} <= set(ds.provenance)
    assert main(["simulate", "--object", "rope", "--n", "0", "--backend", "c", "--out", str(out)]) == 2
    assert "jaxtouch: error: --n must be an integer >= 1" in capsys.readouterr().err
    bad = tmp_path / "bad.npz"
    bad.write_bytes(out.read_bytes()[:200])
    with pytest.raises(DatasetError, match="not a readable"):
        data.load(bad)


CURL_TOL = 0.03
"""Total turning of a discretized U (39 segments) vs the exact half turn; the polygon's
turning equals the curve's up to the two end segments' half-steps."""


def test_dataset_without_provenance_fields_still_loads(tmp_path):
    """Files written before `determinism` and `provenance` existed load with both unknown; a
    round trip keeps them; a malformed provenance is a one-line DatasetError."""
    ds = data.synthetic("rope", 4, seed=0)
    path = tmp_path / "new.npz"
    data.save_dataset(ds, path)
    back = data.load(path)
    assert back.determinism == ds.determinism == data.DETERMINISM["synthetic"]
    assert back.provenance == ds.provenance == {"backend": "synthetic"}
    with np.load(path) as z:
        raw = {k: z[k] for k in z.files}
    old = tmp_path / "old.npz"
    np.savez(old, **{k: v for k, v in raw.items() if k not in ("determinism", "provenance")})
    legacy = data.load(old)
    assert legacy.determinism == "" and legacy.provenance == {}
    np.testing.assert_array_equal(legacy.positions, ds.positions)
    bad = tmp_path / "bad_provenance.npz"
    np.savez(bad, **dict(raw, provenance=np.str_("[1, 2]")))
    with pytest.raises(DatasetError, match="provenance is not a JSON object"):
        data.load(bad)


def test_rope_curl_straight_u_and_loop():
    from jaxtouch.sim.severity import rope_curl

    s = np.linspace(0.0, 1.0, 40)
    straight = np.stack([s, 0 * s, 0 * s], -1)
    u = np.stack([np.cos(np.pi * s), np.sin(np.pi * s), 0 * s], -1)            # a half circle
    loop = np.stack([np.cos(2 * np.pi * s), np.sin(2 * np.pi * s), 0.01 * s], -1)
    assert float(rope_curl(jnp.asarray(straight))) == pytest.approx(0.0, abs=1e-3)
    assert float(rope_curl(jnp.asarray(u))) == pytest.approx(1.0 - 1.0 / 39, abs=CURL_TOL)
    assert float(rope_curl(jnp.asarray(loop))) == pytest.approx(2.0 - 2.0 / 39, abs=CURL_TOL)
    # Nearly straight: 38 bends of 1e-4 rad, in float32 (arccos of the dot product reads each as
    # about 3e-4 or 0, whatever the rounding gives; atan2 of cross and dot resolves it).
    theta = 1e-4 * np.arange(39)
    bent = np.concatenate([[[0.0, 0.0, 0.0]], np.cumsum(0.025 * np.stack(
        [np.cos(theta), np.sin(theta), 0 * theta], -1), axis=0)]).astype(np.float32)
    assert float(rope_curl(jnp.asarray(bent))) == pytest.approx(38e-4 / np.pi, rel=1e-2)


def test_pieces_merge_into_the_one_run_dataset(tmp_path, capsys):
    from jaxtouch.sim.merge import merge_datasets

    whole = simulate("rope", 3, seed=11, backend="c", workers=1)
    paths = []
    for a, b in ((1, 3), (0, 1)):                       # out of order on purpose
        out = tmp_path / f"piece{a}.npz"
        assert main(["simulate", "--object", "rope", "--n", "3", "--seed", "11", "--backend", "c",
                     "--workers", "1", "--slots", f"{a}:{b}", "--out", str(out)]) == 0
        paths.append(out)
    merged_path = tmp_path / "merged.npz"
    assert main(["merge-datasets", *map(str, paths), "--out", str(merged_path)]) == 0
    merged = data.load(merged_path)
    for key in ("positions", "severity", "area_ratio", "split", "obstacle_type", "obstacle_params"):
        np.testing.assert_array_equal(getattr(merged, key), getattr(whole, key), err_msg=key)
    assert merged.n_rejected == whole.n_rejected and merged.sim_params["slots"] == [0, 3]
    assert merged.determinism == whole.determinism == data.DETERMINISM["c"]
    assert merged.provenance == whole.provenance
    pieces = [data.load(p) for p in paths]
    with pytest.raises(DatasetError, match="gap at 0"):
        merge_datasets(pieces[:1])
    with pytest.raises(DatasetError, match="overlap"):
        merge_datasets([pieces[0], pieces[1], pieces[1]])
    import dataclasses

    older = dataclasses.replace(pieces[0], provenance=dict(pieces[0].provenance, mujoco="3.17.0"))
    with pytest.raises(DatasetError, match="differ in mujoco version"):
        merge_datasets([older, pieces[1]])                            # made with another MuJoCo
    with pytest.raises(DatasetError, match="use --prefix"):
        merge_datasets([p for p in pieces if p.sim_params["slots"][0] == 0])
    head = merge_datasets([p for p in pieces if p.sim_params["slots"][0] == 0], prefix=True)
    np.testing.assert_array_equal(head.positions, whole.positions[:1])    # the first slot of the run
    np.testing.assert_array_equal(head.split, whole.split[:1])
    assert head.sim_params["slots"] == [0, 1]
    capsys.readouterr()
    assert main(["merge-datasets", str(paths[0]), "--out", str(tmp_path / "x.npz")]) == 2
    assert "jaxtouch: error: slots have a gap at 0" in capsys.readouterr().err
    assert main(["simulate", "--object", "rope", "--n", "3", "--slots", "2:5", "--backend", "c",
                 "--out", str(tmp_path / "y.npz")]) == 2
    assert "slots 2:5 must satisfy" in capsys.readouterr().err


def test_show_dataset_png(tmp_path, capsys):
    import matplotlib.image

    ds = data.synthetic("cloth", 6, seed=0)
    path = tmp_path / "ds.npz"
    data.save_dataset(ds, path)
    out = tmp_path / "cloth.png"
    assert main(["show-dataset", "--data", str(path), "--out", str(out), "--n", "4"]) == 0
    img = matplotlib.image.imread(out)
    assert img.shape[0] > 200 and img.shape[1] > 600          # 4 panels in one row
    assert img[..., :3].std() > 0.05                          # something was drawn
    assert main(["show-dataset", "--data", str(path), "--out", str(tmp_path / "x.jpg")]) == 2
    assert "use .png" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["rope", "softbody", "cloth"])
def test_a_worlds_params_do_not_depend_on_the_batch_it_is_drawn_in(name):
    """A world's params are a function of (seed, slot, attempt) alone, to the bit: drawn in one
    batch of 12, alone, or in shuffled batches of 4 and 7 (a vmapped sampler differed in the
    last bit between batch sizes, for every object), so `--slots` pieces and retry rounds draw
    exactly the worlds one run draws."""
    cfg = get_sim_config(name)
    rest = build_scene(cfg).rest_positions
    slots, attempts = np.arange(100, 112), np.array([0, 1, 2] * 4)
    whole = jax.tree_util.tree_leaves(sample_worlds(cfg, rest, 5, slots, attempts))
    order = np.random.default_rng(0).permutation(12)
    for part in (order[:1], order[1:5], order[5:]):
        leaves = jax.tree_util.tree_leaves(sample_worlds(cfg, rest, 5, slots[part], attempts[part]))
        for a, b in zip(leaves, whole):
            np.testing.assert_array_equal(a, b[part])


def test_spare_attempts_give_the_one_at_a_time_result(monkeypatch):
    """A padded MJX batch filled with further attempts picks, per slot, the first attempt that
    settles: the dataset and rejection counts equal those of trying attempts one at a time."""
    from jaxtouch.sim import backend_mjx

    cfg = get_sim_config("rope")
    rest = build_scene(cfg).rest_positions

    def fake(params):      # a world "settles" iff its first vertex starts at y > 0 (random yaw)
        x = rest[None] + params.qpos0.reshape(len(params.qpos0), -1, 3)
        codes = np.where(params.qpos0[:, 1] > 0, status.OK, status.ESCAPED)
        return x, codes, np.full(len(codes), 7)

    class FakeRunner:
        def __init__(self, scene, batch_size, log=None, mesh=None):
            self.batch_size = batch_size

        def capacity(self, n):                           # as MjxRunner's: a bucket, or n streamed
            return n if n > self.batch_size else backend_mjx.bucket_size(n, self.batch_size)

        def run(self, params, progress=None):
            n = len(params.qpos0)
            assert n > self.batch_size or n & (n - 1) == 0     # a power-of-two bucket
            return fake(params)

    monkeypatch.setattr(backend_mjx, "MjxRunner", FakeRunner)
    monkeypatch.setattr(backend_c, "simulate_c", lambda scene, params, workers=1, progress=None: fake(params))
    mjx = simulate("rope", 5, seed=2, backend="mjx", batch_size=16)
    one = simulate("rope", 5, seed=2, backend="c")
    assert one.n_rejected > 0                            # the fake rejects about half the worlds
    np.testing.assert_array_equal(mjx.positions, one.positions)
    assert mjx.n_rejected == one.n_rejected
    assert mjx.sim_params["rejected_by_reason"] == one.sim_params["rejected_by_reason"]


def test_auto_backend_is_c_without_gpu():
    from jaxtouch.sim import resolve_backend

    has_gpu = any(d.platform == "gpu" for d in jax.devices())
    assert resolve_backend("auto") == ("mjx" if has_gpu else "c")
    assert resolve_backend("mjx") == "mjx"
    with pytest.raises(SimulationError, match="unknown backend"):
        resolve_backend("cuda")


def test_c_backend_routes_mujoco_warnings_to_the_log_not_to_a_file_in_the_cwd(tmp_path, monkeypatch, caplog):
    """An unstable step inside the backend's scope warns through logging; MUJOCO_LOG.TXT is not written."""
    import logging

    import mujoco

    from jaxtouch.sim.backend_c import mujoco_warnings_to_log

    monkeypatch.chdir(tmp_path)
    m = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint name="j" type="slide"/><geom size=".1"/></body></worldbody>'
        '<actuator><motor joint="j" gear="1e30"/></actuator></mujoco>')
    d = mujoco.MjData(m)
    d.ctrl[:] = 1e30
    before = mujoco.get_mju_user_warning()
    with caplog.at_level(logging.DEBUG, logger="jaxtouch.sim.backend_c"), mujoco_warnings_to_log():
        mujoco.mj_step(m, d)
    assert any("unstable" in r.getMessage() for r in caplog.records)
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert mujoco.get_mju_user_warning() is before
