"""Scene families: valid worlds from every family, the mixture, face-down by design, held-out guard."""

import jax
import numpy as np
import pytest

from jaxtouch.cli import main
from jaxtouch.core import data
from jaxtouch.sim import build_scene, get_sim_config, sample_worlds
from jaxtouch.sim.core import SimulationError, resolve_families, simulate
from jaxtouch.sim.families import FAMILY_NAMES, get_family
from jaxtouch.sim.severity import face_down_batch

FAMILIES = {"cloth": ("drop", "hang", "drag", "pile", "edge"), "rope": ("drop", "hang", "drag", "pile", "edge"),
            "softbody": ("drop", "hang", "drag", "edge")}
FLIP_TOL = 0.08
"""Face-down share of 400 initial poses vs flip_prob 0.5 (binomial std 0.025, about 3 sigma)."""


def _initial(cfg, params, rest):
    return rest[None] + params.qpos0.reshape(params.qpos0.shape[0], -1, 3)


@pytest.mark.parametrize("name", list(FAMILIES))
def test_every_family_gives_valid_worlds_above_the_floor(name):
    base = get_sim_config(name)
    rest = build_scene(base).rest_positions
    for family in FAMILIES[name]:
        cfg = resolve_families(base, (family,))
        p = sample_worlds(cfg, rest, 0, np.arange(16), np.zeros(16, int))
        x = _initial(cfg, p, rest)
        assert np.all(np.isfinite(x)) and np.all(np.isfinite(p.weights)) and np.all(np.isfinite(p.displacement))
        assert np.all(p.family == FAMILY_NAMES.index(family))
        assert x[..., 2].min() > 0 and np.abs(x[..., :2]).max() < base.scene_bound and x[..., 2].max() < base.scene_bound
        if family != "drop":                          # (the original squeeze may grab nothing)
            assert np.all(p.weights[:, 0].sum(-1) > 0), f"{family}: the first action grabs nothing"
        assert np.all((p.weights >= 0) & (p.weights <= 1)) and np.all(p.duration > 0)
        assert np.all(p.t0 + p.duration <= cfg.crumple_time + 1e-6)
        if family == "edge":                          # a table under the object's centre line
            assert np.all(p.obstacle_type == 1) and np.all(p.obstacle_size[:, :2] >= 0.5 * (max(cfg.count) - 1) * cfg.spacing - 1e-6)


def test_a_one_family_mixture_is_that_family_of_the_key():
    cfg = resolve_families(get_sim_config("cloth"), ("pile",))
    rest = build_scene(cfg).rest_positions
    p = sample_worlds(cfg, rest, 3, [5], [0])
    from jaxtouch.sim.randomize import world_keys

    direct = get_family("pile")(world_keys(3, np.array([5]), np.array([0]))[0], cfg, rest)
    np.testing.assert_allclose(p.qpos0[0], np.asarray(direct.qpos0), atol=1e-6)
    np.testing.assert_allclose(p.displacement[0], np.asarray(direct.displacement), atol=1e-6)


def test_the_preset_mixture_draws_its_weights_and_no_held_out_family():
    cfg = get_sim_config("cloth")
    p = sample_worlds(cfg, build_scene(cfg).rest_positions, 0, np.arange(800), np.zeros(800, int))
    counts = np.bincount(p.family, minlength=len(FAMILY_NAMES)) / 800
    for family, weight in cfg.families:
        assert abs(counts[FAMILY_NAMES.index(family)] - weight) < 0.06, (family, counts)
    for family in cfg.heldout_families:
        assert counts[FAMILY_NAMES.index(family)] == 0


@pytest.mark.parametrize("family", ["drop", "drag", "pile", "edge"])
def test_half_the_sheets_start_face_down(family):
    base = get_sim_config("cloth")
    cfg = resolve_families(base, (family,))
    rest = build_scene(cfg).rest_positions
    p = sample_worlds(cfg, rest, 1, np.arange(400), np.zeros(400, int))
    down = np.asarray(face_down_batch(_initial(cfg, p, rest), cfg))
    assert abs(np.mean(down > 0.5) - cfg.flip_prob) < FLIP_TOL
    legacy = resolve_families(base.replace(flip_prob=0.0), (family,))
    q = sample_worlds(legacy, rest, 1, np.arange(400), np.zeros(400, int))
    assert np.mean(np.asarray(face_down_batch(_initial(cfg, q, rest), cfg)) > 0.5) == 0.0


def test_held_out_families_are_made_only_on_request():
    cfg = get_sim_config("rope")
    with pytest.raises(SimulationError, match="held-out"):
        resolve_families(cfg.replace(families=(("drop", 1.0), ("edge", 1.0))))
    with pytest.raises(SimulationError, match="unknown scene family 'fold'"):
        resolve_families(cfg, ("fold",))
    with pytest.raises(SimulationError, match="sum to zero"):
        resolve_families(cfg, {"drop": 0.0})
    assert resolve_families(cfg, ("edge",)).families == (("edge", 1.0),)


def test_cli_simulates_a_held_out_family_as_an_all_test_set(tmp_path, capsys):
    out = tmp_path / "rope_edge.npz"
    assert main(["simulate", "--object", "rope", "--n", "2", "--seed", "1", "--backend", "c", "--workers", "1",
                 "--family", "edge", "--out", str(out)]) == 0
    ds = data.load(out)
    assert list(ds.family) == ["edge", "edge"] and set(ds.split) == {"test"}
    assert ds.sim_params["families"] == [["edge", 1.0]] and np.all(ds.obstacle_type == 1)
    assert "'edge': 2" in capsys.readouterr().out
    assert main(["simulate", "--object", "rope", "--n", "2", "--backend", "c", "--family", "drop",
                 "--test-fraction", "1", "--out", str(tmp_path / "x.npz")]) == 2
    assert "--test-fraction must be in [0, 1)" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["rope", "softbody"])
def test_the_shipped_data_records_the_worlds_the_sampler_draws(name):
    """A shipped dataset's recorded families and obstacles are attempt 0 of its slots under the
    object's config (rope: 1 rejection in 1,000 slots, soft body 4, so nearly every slot kept
    attempt 0). A file made before scene families (it records none) was drawn by the original
    randomizer, which survives as 'drop' with flip_prob 0."""
    from jaxtouch.sim.families import FAMILY_NAMES

    ds = data.load(name)
    cfg = get_sim_config(name)
    if ds.family is None:
        cfg = cfg.replace(families=(("drop", 1.0),), flip_prob=0.0)
    p = sample_worlds(cfg, build_scene(cfg).rest_positions, ds.seed, np.arange(100), np.zeros(100, int))
    got = np.concatenate([p.obstacle_pos, p.obstacle_size], 1)
    match = np.all(np.abs(got - ds.obstacle_params[:100]) < 1e-6, axis=1) & (p.obstacle_type == ds.obstacle_type[:100])
    if ds.family is not None:
        match &= np.array([FAMILY_NAMES[i] for i in np.asarray(p.family)]) == ds.family[:100]
    assert match.mean() >= 0.95


def test_c_backend_collides_with_a_resized_obstacle_far_from_its_centre():
    """A table-sized box: a sheet resting on it 0.2-0.58 m from its centre touches it (the
    obstacle body's bounding-volume node is resized with the geom)."""
    import mujoco

    from jaxtouch.sim.backend_c import _place_obstacle

    cfg = get_sim_config("cloth")
    scene = build_scene(cfg)
    m, d = scene.model(), None
    d = mujoco.MjData(m)
    p = sample_worlds(resolve_families(cfg, ("edge",)), scene.rest_positions, 0, [0], [0])
    world = jax.tree_util.tree_map(lambda a: a[0], p)
    world = world.replace(obstacle_pos=np.array([0.0, 0.0, 0.1]), obstacle_size=np.array([0.6, 0.6, 0.1]))
    mujoco.mj_resetData(m, d)
    _place_obstacle(m, d, scene, world)
    x = scene.rest_positions * 0.5 + np.array([0.39, 0.39, 0.2 + 0.5 * cfg.radius])   # x, y in 0.2..0.58
    d.qpos[:] = (x - scene.rest_positions).reshape(-1)
    mujoco.mj_forward(m, d)
    box = scene.obstacle_geoms[1]
    touching = sum(1 for c in d.contact[: d.ncon] if box in (c.geom1, c.geom2))
    assert touching > 100


@pytest.mark.parametrize("family", ["hang", "drag", "pile", "edge"])
def test_a_short_crumple_phase_still_gives_positive_windows(family):
    cfg = resolve_families(get_sim_config("cloth").replace(crumple_time=0.2, max_time=0.2), (family,))
    p = sample_worlds(cfg, build_scene(cfg).rest_positions, 3, np.arange(8), np.zeros(8, int))
    assert np.all(p.duration > 0) and np.all(p.t0 >= 0) and np.all(p.t0 + p.duration <= cfg.crumple_time + 1e-6)
