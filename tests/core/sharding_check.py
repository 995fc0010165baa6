"""Run one workload sharded over every simulated device and on one device; save both.

Run by tests/test_sharding.py in a subprocess with
`XLA_FLAGS=--xla_force_host_platform_device_count=4 JAX_PLATFORMS=cpu` (the device count
is fixed when JAX starts, so it cannot be changed inside the pytest process):

    python tests/core/sharding_check.py {train,rollout,mjx,simulate,all or a comma list} OUT_DIR

It writes OUT_DIR/<workload>.npz with `sharded_*` and `single_*` arrays and
OUT_DIR/<workload>.json with facts about the sharded outputs (device sets, shard counts,
whether the compiled step communicates). The test file holds the tolerances and asserts.
"""

from __future__ import annotations

import functools
import json
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxtouch.core import sharding


def placement(x: jax.Array) -> dict:
    """How an output array is laid out over devices."""
    return {
        "devices": sorted(d.id for d in x.sharding.device_set),
        "shards": len(x.addressable_shards),
        "shard_rows": sorted({int(s.data.shape[0]) for s in x.addressable_shards}),
        "fully_replicated": bool(x.sharding.is_fully_replicated),
    }


TINY_MODEL = dict(width=16, heads=2, token_depth=1, decoder_depth=1)
"""The smallest model that still has every layer: compile time, not accuracy, matters here."""


def check_train(out: Path):
    """Data-parallel ensemble training vs the plain one-device run, end to end through train()."""
    from jaxtouch.core import data
    from jaxtouch.estimator.ensemble import Ensemble
    from jaxtouch.estimator.model import ModelConfig
    from jaxtouch.estimator.train import (
        TrainConfig,
        Trainer,
        _train_chunk,
        resolve_touch_range,
        split_validation,
        train,
    )

    mesh = sharding.make_mesh(sharding.MeshConfig(devices="auto", distributed="off"))
    ds = data.synthetic("rope", 24, seed=0)
    model_config = ModelConfig(grid_shape=(40, 1), **TINY_MODEL)
    train_config = TrainConfig(steps=6, batch_size=8, members=2, log_every=3, warmup_steps=2)
    with tempfile.TemporaryDirectory() as tmp:
        single = train(ds, model_config, train_config, Path(tmp) / "single", progress=False)
        sharded = train(ds, model_config, train_config, Path(tmp) / "sharded", progress=False, mesh=mesh)

    # The sharded train step itself: params replicated, gradients all-reduced across devices.
    # Same trainer, input shardings and chunk length as inside train(): the cached program.
    trainer = Trainer(Ensemble(model_config), train_config, resolve_touch_range(train_config, ds.spec), mesh)
    state = sharding.replicate(trainer.init(jax.random.key(1)), mesh)
    fit_idx, _ = split_validation(len(ds.train), train_config.val_fraction, train_config.seed)
    positions = sharding.replicate(jnp.asarray(ds.train.positions[fit_idx]), mesh)
    key = sharding.replicate(jax.random.key(2), mesh)
    compiled = _train_chunk.lower(trainer, state, key, positions, length=train_config.log_every).compile()
    hlo = compiled.as_text()
    state, _ = compiled(state, key, positions)
    leaf = jax.tree_util.tree_leaves(state.params)[0]

    arrays = {}
    for name, est in (("single", single), ("sharded", sharded)):
        for i, x in enumerate(jax.tree_util.tree_leaves(est.params)):
            arrays[f"{name}_param{i}"] = np.asarray(x)
        arrays[f"{name}_final_loss"] = np.float64(est.metadata["final_train_loss"])
    np.savez(out / "train.npz", **arrays)
    facts = {"mesh_size": mesh.size, "params": placement(leaf), "all_reduce": "all-reduce" in hlo}
    (out / "train.json").write_text(json.dumps(facts))


def check_rollout(out: Path):
    """Policy and oracle rollouts with the (seed, configuration) rollouts split over devices."""
    from jaxtouch.active.policies import EnsembleVariancePolicy, OraclePolicy
    from jaxtouch.active.rollout import evaluate
    from jaxtouch.core import data
    from jaxtouch.core.objects import get_object
    from jaxtouch.estimator.ensemble import Ensemble
    from jaxtouch.estimator.model import ModelConfig

    mesh = sharding.make_mesh(sharding.MeshConfig(distributed="off"))
    spec = get_object("rope")
    ensemble = Ensemble(ModelConfig(grid_shape=spec.grid_shape, **TINY_MODEL))
    params = ensemble.init(jax.random.key(0), 3)
    vertices = jnp.asarray(data.synthetic("rope", 5, seed=2).positions)
    key = jax.random.key(3)
    # 5 configurations are padded to 8 over 4 devices; 4 divide evenly and stay sharded.
    # The oracle case also chunks rollouts per device (batch_size) and candidates.
    cases = {
        "variance": (EnsembleVariancePolicy(), None, 5),
        "oracle": (OraclePolicy(batch_size=16), 3, 4),
    }

    def single(p, policy, v, k, batch_size):
        return evaluate(policy, functools.partial(ensemble.belief, p), spec, v, k, 4, 2, None, batch_size)

    def sharded(p, policy, v, k, batch_size):
        # Through rollout.evaluate's mesh argument: the path library callers take.
        return evaluate(policy, functools.partial(ensemble.belief, p), spec, v, k, 4, 2, None, batch_size,
                        mesh=mesh)

    arrays, facts = {}, {"mesh_size": mesh.size}
    rep_params, rep_vertices, rep_key = sharding.replicate((params, vertices, key), mesh)
    for name, (policy, batch_size, n_configs) in cases.items():
        ref = jax.jit(single, static_argnums=(4,))(params, policy, vertices[:n_configs], key, batch_size)
        res = jax.jit(sharded, static_argnums=(4,))(rep_params, policy, rep_vertices[:n_configs], rep_key, batch_size)
        arrays[f"single_{name}_errors"] = np.asarray(ref.errors)
        arrays[f"single_{name}_ids"] = np.asarray(ref.vertex_ids)
        arrays[f"sharded_{name}_errors"] = np.asarray(sharding.to_host(res.errors))
        arrays[f"sharded_{name}_ids"] = np.asarray(sharding.to_host(res.vertex_ids))
        facts[name] = placement(res.errors)
    np.savez(out / "rollout.npz", **arrays)
    (out / "rollout.json").write_text(json.dumps(facts))


# A few free spheres dropped on a plane: small enough that MJX-warp compiles fast on a CPU,
# with contacts so the constraint solver (the Warp FFI kernels) really runs.
SPHERES_XML = """
<mujoco>
  <option timestep="0.005"/>
  <worldbody>
    <geom type="plane" size="2 2 0.1"/>
    <body pos="0 0 0.3"><freejoint/><geom type="sphere" size="0.05"/></body>
    <body pos="0.3 0 0.3"><freejoint/><geom type="sphere" size="0.05"/></body>
  </worldbody>
</mujoco>
"""


def sphere_worlds(worlds: int) -> np.ndarray:
    """Initial qpos of `worlds` worlds: the spheres at different heights and offsets."""
    import mujoco

    m = mujoco.MjModel.from_xml_string(SPHERES_XML)
    rng = np.random.default_rng(0)
    qpos = np.tile(m.qpos0, (worlds, 1)).astype(np.float32)
    qpos[:, [0, 1, 7, 8]] += rng.uniform(-0.1, 0.1, size=(worlds, 4))
    qpos[:, [2, 9]] += rng.uniform(0.0, 0.3, size=(worlds, 2))
    return qpos


def make_world_runner(steps: int):
    """(mx, d0, run): run(mx, d0, qpos (B, nq)) steps every world `steps` times, returns qpos."""
    import mujoco
    from mujoco import mjx

    m = mujoco.MjModel.from_xml_string(SPHERES_XML)
    mx = mjx.put_model(m, impl="warp")
    d0 = mjx.make_data(m, impl="warp")

    def run(mx, d0, qpos):
        d = jax.vmap(lambda q: d0.replace(qpos=q))(qpos)
        d, _ = jax.lax.scan(lambda d, _: (jax.vmap(mjx.step, in_axes=(None, 0))(mx, d), None), d, None,
                            length=steps)
        return d.qpos

    return mx, d0, run


def check_mjx(out: Path):
    """MJX-warp worlds stepped under shard_map (each device its own worlds) vs one device."""
    mesh = sharding.make_mesh(sharding.MeshConfig(distributed="off"))
    mx, d0, run = make_world_runner(steps=40)
    qpos = sphere_worlds(6)                     # 6 worlds: padded to 8 for 4 devices
    single = jax.jit(run)(mx, d0, jnp.asarray(qpos))

    padded, n = sharding.pad_batch(qpos, mesh.size)
    step = jax.jit(sharding.shard_worlds(run, mesh, in_axes=(None, None, 0)))
    rep_mx, rep_d0 = sharding.replicate((mx, d0), mesh)
    sharded = step(rep_mx, rep_d0, sharding.shard_batch(padded, mesh))
    np.savez(out / "mjx.npz", single_qpos=np.asarray(single), initial_qpos=qpos,
             sharded_qpos=np.asarray(sharding.to_host(sharded))[:n])
    (out / "mjx.json").write_text(json.dumps({"mesh_size": mesh.size, "qpos": placement(sharded)}))


def check_simulate(out: Path):
    """The dataset generator itself (`simulate(backend='mjx', mesh=...)`) vs one device: a rope
    scene cut to 25 chunks, 6 configurations in one batch of 8 worlds on one device, and sharded
    streamed through 4 slots (1 per device)."""
    from jaxtouch.sim import get_sim_config, simulate

    mesh = sharding.make_mesh(sharding.MeshConfig(distributed="off"))
    cfg = get_sim_config("rope").replace(crumple_time=0.2, max_time=0.4, settle_speed=1e3, settle_chunks=1)
    lines = []
    single = simulate("rope", 6, seed=4, backend="mjx", config=cfg, batch_size=8)
    # Sharded, the 6 worlds stream through 4 slots (one per device): two restart in used slots.
    sharded = simulate("rope", 6, seed=4, backend="mjx", config=cfg, batch_size=4, mesh=mesh, log=lines.append)
    np.savez(out / "simulate.npz", single_positions=single.positions, sharded_positions=sharded.positions,
             single_split=single.split, sharded_split=sharded.split)
    (out / "simulate.json").write_text(json.dumps({
        "mesh_size": mesh.size, "log": lines,
        "rejected": [single.n_rejected, sharded.n_rejected]}))


CHECKS = {"train": check_train, "rollout": check_rollout, "mjx": check_mjx, "simulate": check_simulate}

if __name__ == "__main__":
    workload, out_dir = sys.argv[1], Path(sys.argv[2])
    out_dir.mkdir(parents=True, exist_ok=True)
    # 'all' (or a comma list) runs those checks in this one process: one JAX start-up.
    for name in CHECKS if workload == "all" else workload.split(","):
        t0 = time.perf_counter()
        CHECKS[name](out_dir)
        print(f"{name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
