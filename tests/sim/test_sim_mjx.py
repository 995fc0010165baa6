"""MJX-warp backend against C MuJoCo (tiny batches on CPU; one compile per object fixture).

MJX-warp compiles its Warp kernels on first use (~40 s on an idle CPU, cached in
~/.cache/warp), so each object's runner is built once per module and shared by its tests.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from jaxtouch.sim import (
    backend_c,
    build_scene,
    get_sim_config,
    sample_worlds,
    simulate,
    status,
)
from jaxtouch.sim.backend_mjx import MjxRunner, bucket_size

pytest.importorskip("warp")

ROPE_TOL = 2e-6
"""Rope vertex positions, MJX-warp (float32) vs C (float64) after 200 steps with grabs and
floor/obstacle contact, metres (MuJoCo 4.2 on the CPU: measured 2.4e-7; the positions are stored as float32)."""
CLOTH_TOL = 2e-6
"""Self-colliding cloth after 40 steps (10 chunks of 4), metres (measured 1.4e-7); contact is
chaotic, so only a short horizon is compared to a tight tolerance."""

CONTACT_TOL = 2e-6
"""Cloth pressed into the floor (400 contacts), MJX-warp with CG vs C with Newton after 40 steps,
metres (measured 2.0e-7)."""

SOFTBODY_TOL = 2e-6
"""Soft body after 80 steps (5 chunks of 16), metres (measured 1.7e-7)."""

WORLDS = 2

ROPE_ACCEPT_AFTER_CRUMPLE = dict(crumple_time=0.2, max_time=0.4, settle_speed=1e3, settle_chunks=1)
"""A rope schedule of 25 chunks of 8 steps (falls, throws, floor and obstacle contact) whose huge
settle speed accepts each world right after the crumple phase, so both backends stop at the
same chunk."""


def _setup(name, **changes):
    # The drop family (in any orientation): the worlds these tolerances were measured on. In the
    # hang family the grab holds the sheet from the first step and its folds touch each other
    # within 40 steps, where MJX-warp's CG and C's Newton part by up to 1.7 cm (2 worlds, seed 3):
    # contact makes the comparison chaotic, so there the backends are compared by settle rate.
    cfg = get_sim_config(name).replace(families=(("drop", 1.0),), **changes)
    scene = build_scene(cfg)
    params = sample_worlds(cfg, scene.rest_positions, seed=3, slots=np.arange(WORLDS), attempts=np.zeros(WORLDS, int))
    return scene, params, MjxRunner(scene, batch_size=WORLDS, segment_chunks=5)


@pytest.fixture(scope="module")
def cloth():
    return _setup("cloth", crumple_time=0.08, max_time=0.08)


@pytest.fixture(scope="module")
def softbody():
    return _setup("softbody", crumple_time=0.04, max_time=0.04)


@pytest.mark.timeout(600)
@pytest.mark.parametrize("which, tol", [("cloth", CLOTH_TOL), ("softbody", SOFTBODY_TOL)])
def test_mjx_matches_c_from_identical_worlds(which, tol, request):
    scene, params, runner = request.getfixturevalue(which)
    x, codes, chunks = runner.run_batch(params)
    xc, codes_c, chunks_c = backend_c.simulate_c(scene, params)
    assert np.all(np.isfinite(x))
    np.testing.assert_array_equal(codes, codes_c)
    np.testing.assert_array_equal(chunks, chunks_c)
    np.testing.assert_allclose(x, xc, atol=tol, rtol=0)
    start = scene.rest_positions + params.qpos0.reshape(WORLDS, -1, 3)
    assert np.max(np.linalg.norm(x - start, axis=-1)) > 0.001      # it fell: not a still state


@pytest.mark.timeout(600)
def test_mjx_cg_matches_c_newton_in_floor_contact(cloth):
    import mujoco

    scene, params, runner = cloth
    # The cloth's MJX-warp solver is CG (its Newton factorizes a dense 1200 x 1200 Hessian);
    # C MuJoCo runs Newton. With every vertex pressed into the floor both find one solution.
    assert scene.config.mjx_solver == "cg" and runner._mj_model.opt.solver == mujoco.mjtSolver.mjSOL_CG
    qpos = params.qpos0.reshape(WORLDS, -1, 3).copy()
    start = scene.rest_positions[None] + qpos
    qpos[..., 2] += 0.9 * scene.config.radius - start[..., 2]
    far = np.array(params.obstacle_pos, copy=True)
    far[:, 0] += 1.5                                                 # the obstacle out of the way
    pressed = params.replace(qpos0=qpos.reshape(WORLDS, -1), obstacle_pos=far)
    x, codes, chunks = runner.run_batch(pressed)
    xc, codes_c, chunks_c = backend_c.simulate_c(scene, pressed)
    np.testing.assert_array_equal(codes, codes_c)
    np.testing.assert_allclose(x, xc, atol=CONTACT_TOL, rtol=0)
    start = scene.rest_positions[None] + qpos
    assert np.max(np.linalg.norm(x - start, axis=-1)) > 1e-4         # the contacts pushed it


def test_mjx_iterations_caps_the_mjx_solver_only():
    scene = build_scene(get_sim_config("softbody").replace(mjx_iterations=7))
    runner = MjxRunner(scene, batch_size=1)
    assert runner._mj_model.opt.iterations == 7 and int(runner.model.opt.iterations) == 7
    assert scene.model().opt.iterations == 100          # C MuJoCo's model keeps MuJoCo's default
    with pytest.raises(ValueError, match="mjx_iterations must be at least 1, got 0"):
        MjxRunner(build_scene(get_sim_config("softbody").replace(mjx_iterations=0)), batch_size=1)


def test_unknown_mjx_solver_is_refused():
    scene = build_scene(get_sim_config("rope").replace(mjx_solver="sor"))
    with pytest.raises(ValueError, match="unknown mjx_solver 'sor'"):
        MjxRunner(scene, batch_size=1)


@pytest.mark.timeout(600)
def test_mjx_overflow_bit_rejects_world(cloth):
    from mujoco import mjx

    scene, params, runner = cloth
    # Every cloth vertex starts on the floor, so the first step needs ~400 contacts per world;
    # a buffer of 2 contacts for the batch overflows and must reject both worlds.
    qpos = params.qpos0.reshape(WORLDS, -1, 3).copy()
    x0 = scene.rest_positions[None] + qpos
    qpos[..., 2] += 0.5 * scene.config.radius - x0[..., 2]
    on_floor = params.replace(qpos0=qpos.reshape(WORLDS, -1))
    runner._templates[WORLDS] = mjx.make_data(scene.model(), impl="warp", naconmax=2, njmax=scene.config.njmax)
    try:
        _, codes, chunks = runner.run_batch(on_floor)
    finally:
        del runner._templates[WORLDS]
    np.testing.assert_array_equal(codes, status.OVERFLOW)
    np.testing.assert_array_equal(chunks, 1)                          # caught after the first chunk


@pytest.mark.timeout(600)
def test_failed_world_is_flagged_and_isolated(softbody):
    scene, params, runner = softbody
    # World 0 starts outside the scene bounds; world 1 is untouched and must not notice.
    qpos = params.qpos0.reshape(WORLDS, -1, 3).copy()
    qpos[0, :, 0] += 2.5 * scene.config.scene_bound
    mixed = params.replace(qpos0=qpos.reshape(WORLDS, -1))
    x, codes, chunks = runner.run_batch(mixed)
    xc, codes_c, chunks_c = backend_c.simulate_c(scene, mixed)
    np.testing.assert_array_equal(codes, [status.ESCAPED, codes_c[1]])
    np.testing.assert_array_equal(codes_c[0], status.ESCAPED)
    np.testing.assert_array_equal(chunks, chunks_c)
    np.testing.assert_allclose(x[1], xc[1], atol=SOFTBODY_TOL, rtol=0)


@pytest.mark.timeout(600)
def test_simulate_mjx_equals_c_rope_dataset():
    # The whole pipeline on both backends from the same seed.
    cfg = get_sim_config("rope").replace(**ROPE_ACCEPT_AFTER_CRUMPLE)
    lines = []
    ds_mjx = simulate("rope", WORLDS, seed=4, backend="mjx", config=cfg, batch_size=WORLDS, log=lines.append)
    ds_c = simulate("rope", WORLDS, seed=4, backend="c", config=cfg, workers=1)
    assert ds_mjx.backend == "mjx" and ds_mjx.n_rejected == ds_c.n_rejected == 0
    # What the file says about how it was made and what its seed guarantees.
    import mujoco
    import warp

    from jaxtouch.core.data import DETERMINISM

    assert ds_mjx.determinism == DETERMINISM["mjx-cpu"] and ds_c.determinism == DETERMINISM["c"]
    assert ds_mjx.provenance["device"].startswith("cpu") and ds_mjx.provenance["backend"] == "mjx"
    assert ds_mjx.provenance["warp_lang"] == warp.__version__ and ds_c.provenance["mujoco"] == mujoco.__version__
    # On a CPU a second MJX-warp run gives the same bytes (what DETERMINISM["mjx-cpu"] reports).
    again = simulate("rope", WORLDS, seed=4, backend="mjx", config=cfg, batch_size=WORLDS)
    np.testing.assert_array_equal(again.positions, ds_mjx.positions)
    np.testing.assert_allclose(ds_mjx.positions, ds_c.positions, atol=ROPE_TOL, rtol=0)
    np.testing.assert_allclose(ds_mjx.severity, ds_c.severity, atol=1e-3)
    np.testing.assert_array_equal(ds_mjx.split, ds_c.split)
    assert any("finished" in line for line in lines)                 # per-batch progress lines
    assert np.max(np.abs(ds_c.positions - ds_c.positions.mean(axis=1, keepdims=True))) > 0.1   # a real rope


@pytest.mark.timeout(600)
def test_streamed_worlds_get_what_a_batch_of_their_own_gets():
    """`run` streams 5 rope worlds through 2 slots: worlds 0 and 3 escape at their first chunk,
    so their slots take worlds 2 and 4 part-way through the others' schedules. Each world keeps
    its own clock (the grab schedule depends on it) and starts from a fresh state (the flex's
    plastic strain included): outcomes and chunks equal C's, positions equal those of a plain
    batch of the same worlds bit for bit (CPU), and C's within the rope tolerance."""
    cfg = get_sim_config("rope").replace(**ROPE_ACCEPT_AFTER_CRUMPLE)
    scene = build_scene(cfg)
    n = 5
    params = sample_worlds(cfg, scene.rest_positions, seed=4, slots=np.arange(n), attempts=np.zeros(n, int))
    qpos = params.qpos0.reshape(n, -1, 3).copy()
    qpos[[0, 3], :, 0] += 2.5 * cfg.scene_bound
    params = params.replace(qpos0=qpos.reshape(n, -1))
    told, lines = [], []
    runner = MjxRunner(scene, batch_size=2, segment_chunks=5, log=lines.append)
    assert runner.capacity(n) == n and runner.capacity(1) == 1       # streamed: no padding past one batch
    x, codes, chunks = runner.run(params, progress=told.append)
    xc, codes_c, chunks_c = backend_c.simulate_c(scene, params, workers=1)
    np.testing.assert_array_equal(codes, codes_c)
    np.testing.assert_array_equal(codes, [status.ESCAPED, status.OK, status.OK, status.ESCAPED, status.OK])
    np.testing.assert_array_equal(chunks, chunks_c)
    assert sum(told) == n and any("slots running" in line for line in lines)
    ok = codes == status.OK
    np.testing.assert_allclose(x[ok], xc[ok], atol=ROPE_TOL, rtol=0)
    # Worlds 2 and 4 (restarted in a used slot) against a plain batch of the two (same compiled size).
    xb, codes_b, _ = runner.run_batch(jax.tree_util.tree_map(lambda a: a[np.array([2, 4])], params))
    np.testing.assert_array_equal(x[[2, 4]], xb)
    np.testing.assert_array_equal(codes_b, codes[[2, 4]])


def test_bucket_sizes():
    assert [bucket_size(n, 1024) for n in (1, 3, 50, 65, 1000, 1024, 4000)] == [64, 64, 64, 128, 1024, 1024, 1024]
    assert [bucket_size(n, 2) for n in (1, 2, 3)] == [1, 2, 2]
    assert bucket_size(300, 256) == 256


def _folded_cloth(scene):
    """qpos of the cloth folded in half on the floor: the x > 0 half mirrored over the other, 1.8 r above it."""
    r = scene.config.radius
    x = scene.rest_positions.copy()
    upper = x[:, 0] > 0
    x[:, 2] = 0.9 * r
    x[upper, 0] *= -1
    x[upper, 2] += 1.8 * r
    return (x - scene.rest_positions).ravel()


@pytest.mark.timeout(600)
def test_mjx_warp_keeps_every_cloth_self_contact_of_c():
    """On a cloth folded in half MJX-warp finds exactly C MuJoCo's contacts, self and floor.

    Under mujoco-mjx 3.17 the embedded MuJoCo Warp kept at most mjMAXCONPAIR (50) contacts of a
    flex with itself, so a folded cloth lost its self-support and MJX-warp settled few cloth
    worlds; from 4.2 the cap applies only to rigid or interpolated flexes. The remaining limit is
    the broadphase pair buffer, `naconmax`: the config's must hold this fold with no overflow bit.
    """
    import jax.numpy as jnp
    import mujoco
    from mujoco import mjx

    cfg = get_sim_config("cloth")
    scene = build_scene(cfg)
    qpos = _folded_cloth(scene)
    m = scene.model()
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    flex = np.asarray(d.contact.flex)[: d.ncon]
    c_self = int(np.sum((flex[:, 0] >= 0) & (flex[:, 1] >= 0)))

    mx = mjx.put_model(m, impl="warp")
    dx = mjx.make_data(m, impl="warp", naconmax=cfg.naconmax, njmax=cfg.njmax)
    dx = mjx.forward(mx, dx.replace(qpos=jnp.asarray(qpos, jnp.float32)))
    n = int(np.asarray(dx._impl.nacon).ravel()[0])
    flex = np.asarray(dx._impl.contact__flex)[:n]
    mjx_self = int(np.sum((flex[:, 0] >= 0) & (flex[:, 1] >= 0)))
    assert c_self > 1000                                              # measured 1,268 (C 4.2)
    assert mjx_self == c_self
    assert n - mjx_self == d.ncon - c_self == 200                     # floor: one per lower vertex
    assert int(np.asarray(dx._impl.overflow).ravel()[0]) == 0         # nothing dropped at naconmax
    # (4,440 broadphase pairs: at naconmax 4,000 the BROADPHASE bit is set and 139 contacts are lost.)


@pytest.mark.timeout(600)
def test_the_cloths_capped_cg_stays_near_c_newton_on_a_folded_cloth():
    """The cloth caps MJX-warp's CG at `mjx_iterations` (20) for speed. On a cloth folded in half
    (1,268 self-contacts, the hardest case) every step uses the whole cap, and over 10 steps the
    capped solve stays within 3 mm of C MuJoCo's Newton (measured 1.2 mm; at 100 iterations
    0.02 mm): an approximate contact solve, not a broken one."""
    import jax.numpy as jnp
    import mujoco
    from mujoco import mjx

    cfg = get_sim_config("cloth")
    assert cfg.mjx_iterations == 20
    scene = build_scene(cfg)
    qpos = _folded_cloth(scene)
    m = scene.model()
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    mujoco.mj_step(m, d, nstep=10)

    runner = MjxRunner(scene, batch_size=1)
    dx = mjx.make_data(runner._mj_model, impl="warp", naconmax=cfg.naconmax, njmax=cfg.njmax)
    dx = mjx.forward(runner.model, dx.replace(qpos=jnp.asarray(qpos, jnp.float32)))
    step = jax.jit(mjx.step)
    iterations = []
    for _ in range(10):
        dx = step(runner.model, dx)
        iterations.append(int(np.asarray(dx._impl.solver_niter).ravel()[0]))
    assert iterations == [20] * 10                                   # the cap binds at every step
    gap = np.linalg.norm(np.asarray(dx._impl.flexvert_xpos) - d.flexvert_xpos, axis=-1)
    assert 1e-5 < gap.max() < 3e-3


def test_overflow_bits_split_into_buffer_and_badqacc():
    from mujoco.mjx.third_party.mujoco_warp import OverflowType as O

    from jaxtouch.sim.backend_mjx import _overflow_bits

    buffer, bad = _overflow_bits()
    assert bad == int(O.BADQACC)
    for bit in (O.NEFC, O.NJMAX_NNZ, O.BROADPHASE, O.NARROWPHASE, O.CCD, O.EPA_HORIZON):
        assert buffer & int(bit)
    assert not buffer & (int(O.ITERATIONS) | int(O.LS_ITERATIONS) | bad)
    assert buffer | bad | int(O.ITERATIONS) | int(O.LS_ITERATIONS) == int(O.ALL)


@pytest.mark.timeout(600)
@pytest.mark.parametrize("bit, expected", [("BADQACC", status.UNSTABLE), ("BROADPHASE", status.OVERFLOW),
                                           ("ITERATIONS", status.UNSETTLED)])
def test_overflow_mask_bit_rejects_world(softbody, bit, expected):
    """A bit already in the (sticky) per-world mask when the batch starts: BADQACC rejects the world
    as UNSTABLE, a buffer bit as OVERFLOW, both after the first chunk; the solver's iteration-limit
    bit rejects nothing (C MuJoCo does not reject an unconverged solve either)."""
    import jax.numpy as jnp
    from mujoco import mjx
    from mujoco.mjx.third_party.mujoco_warp import OverflowType

    scene, params, runner = softbody
    template = mjx.make_data(scene.model(), impl="warp", naconmax=WORLDS * scene.config.naconmax,
                             njmax=scene.config.njmax)
    flagged = jnp.full_like(template._impl.overflow, int(getattr(OverflowType, bit)))
    runner._templates[WORLDS] = template.replace(_impl=template._impl.replace(overflow=flagged))
    try:
        _, codes, chunks = runner.run_batch(params)
    finally:
        del runner._templates[WORLDS]
    np.testing.assert_array_equal(codes, expected)
    np.testing.assert_array_equal(chunks, 1 if expected != status.UNSETTLED else scene.config.max_chunks)


SETTLE_WORLDS = 8
"""Worlds of the settle-rate comparison (MJX-warp on a CPU is 20-100x slower than one C core)."""
SETTLE_SEED = 5
SETTLE_MAX_TIME = 0.8
"""Step limit of the short rope schedule, seconds: C settles 2 of the 8 seed-5 worlds by it (at
chunks 97 and 87 of 100; seeds 0 to 4 settle 0 or 1), so a world can land on either side of the
limit."""
SETTLE_CHUNK_TOL = 2.0
"""Mean settle chunk of the worlds both backends settle, MJX-warp vs C (measured 0: the same 2
worlds settle on both, at chunks 97 and 87)."""


@pytest.mark.timeout(900)
def test_settle_rates_of_mjx_and_c_agree_on_the_same_seeds():
    """The whole settle test of a short rope schedule on both backends, the same worlds: the
    settled fractions agree within sampling error (two binomial standard errors), and so do the
    mean settle chunks of the worlds both settle. The schedule is short (one throw, 0.8 s in
    all), so that about half the worlds settle in time and the comparison can fail."""
    cfg = get_sim_config("rope").replace(n_actions=1, crumple_time=0.4, max_time=SETTLE_MAX_TIME)
    scene = build_scene(cfg)
    n = SETTLE_WORLDS
    params = sample_worlds(cfg, scene.rest_positions, seed=SETTLE_SEED, slots=np.arange(n), attempts=np.zeros(n, int))
    _, codes, chunks = MjxRunner(scene, batch_size=n).run_batch(params)
    _, codes_c, chunks_c = backend_c.simulate_c(scene, params, workers=2)
    p, p_c = np.mean(codes == status.OK), np.mean(codes_c == status.OK)
    assert 0 < p_c < 1                                                # a rate, not all-or-nothing
    pooled = (p + p_c) / 2
    assert abs(p - p_c) <= 2 * np.sqrt(pooled * (1 - pooled) * 2 / n) + 1e-9
    both = (codes == status.OK) & (codes_c == status.OK)
    assert both.any()
    assert abs(np.mean(chunks[both]) - np.mean(chunks_c[both])) <= SETTLE_CHUNK_TOL
