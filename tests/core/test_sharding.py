"""Sharding: mesh construction, padding, and the three workloads sharded vs one device.

The multi-device tests run tests/core/sharding_check.py in a subprocess with 4 simulated CPU
devices (XLA's device count is fixed when JAX starts, so this pytest process, which has
one CPU device, cannot host them), then compare its sharded and one-device results here.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtouch.core import sharding

SIMULATED_DEVICES = 4

TRAIN_PARAM_ATOL = 1e-4
"""Data-parallel vs one-device params after 6 Adam steps: the gradient is the same mean,
summed in a different order across devices (float32 rounding, amplified a little by
Adam's normalisation of small second moments)."""
TRAIN_LOSS_RTOL = 1e-4
"""Final train loss of both runs: the same batches, summed in a different order."""
ROLLOUT_ERROR_ATOL = 1e-5
"""Sharded vs one-device rollout errors: identical rollouts, differently batched matmuls."""
MJX_QPOS_ATOL = 1e-5
"""MJX-warp worlds stepped on their own device vs all on one: the same per-world kernels."""

HELPER = Path(__file__).with_name("sharding_check.py")


TEST_ONLY_FLAGS = ("--xla_backend_optimization_level", "--xla_llvm_disable_expensive_passes")
"""XLA flags tests/conftest.py adds to shorten compiles. The dataset-generation check runs
without them: the crumpling rollout is chaotic, and with LLVM's optimisation off the sharded
and one-device programs round a few contact steps differently (measured 4.9e-5 m on 7 of 720
coordinates), while the production build agrees to SIM_POSITION_ATOL."""


def run_helper(workloads: str, out: Path, production_flags: bool = False):
    flags = os.environ.get("XLA_FLAGS", "").split()
    if production_flags:
        flags = [f for f in flags if not f.startswith(TEST_ONLY_FLAGS)]
    flags.append(f"--xla_force_host_platform_device_count={SIMULATED_DEVICES}")
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=" ".join(flags))
    proc = subprocess.run([sys.executable, str(HELPER), workloads, str(out)], env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"sharding helper failed ({workloads}):\n{proc.stderr[-4000:]}"


@pytest.fixture(scope="module")
def sharded_results(tmp_path_factory) -> Path:
    """Run every workload of the helper once, on 4 simulated devices (two subprocesses)."""
    out = tmp_path_factory.mktemp("sharding")
    run_helper("train,rollout,mjx", out)
    run_helper("simulate", out, production_flags=True)
    return out


def load_results(out: Path, workload: str) -> tuple[dict, dict]:
    """(arrays, facts) the helper saved for one workload."""
    with np.load(out / f"{workload}.npz") as z:
        arrays = {k: z[k] for k in z.files}
    return arrays, json.loads((out / f"{workload}.json").read_text())


# ---------------------------------------------------------------- single process (1 device)


def test_default_mesh_on_one_device_is_not_sharded():
    mesh = sharding.make_mesh()
    assert mesh.axis_names == (sharding.AXIS,)
    assert mesh.size == len(jax.devices())
    assert sharding.is_sharded(mesh) == (len(jax.devices()) > 1)
    assert not sharding.is_sharded(None)
    assert not sharding.is_sharded(sharding.make_mesh(sharding.MeshConfig(devices=1)))


def test_mesh_config_rejects_bad_requests():
    with pytest.raises(sharding.ShardingError, match="devices must be"):
        sharding.MeshConfig(devices=0)
    with pytest.raises(sharding.ShardingError, match="distributed must be"):
        sharding.MeshConfig(distributed="maybe")
    with pytest.raises(sharding.ShardingError, match="positive integer"):
        sharding.MeshConfig.parse("two")
    assert sharding.MeshConfig.parse("3").devices == 3
    with pytest.raises(sharding.ShardingError, match="requested but only"):
        sharding.make_mesh(sharding.MeshConfig(devices=len(jax.devices()) + 1, distributed="off"))


def test_multihost_environment_detection(monkeypatch):
    for var in ("JAX_COORDINATOR_ADDRESS", "SLURM_NTASKS", "SLURM_JOB_ID", "OMPI_MCA_orte_hnp_uri"):
        monkeypatch.delenv(var, raising=False)
    assert not sharding.multihost_environment()
    monkeypatch.setenv("SLURM_JOB_ID", "1")
    monkeypatch.setenv("SLURM_NTASKS", "1")
    assert not sharding.multihost_environment()          # a one-task Slurm job is one process
    monkeypatch.setenv("SLURM_NTASKS", "2")
    assert sharding.multihost_environment()
    monkeypatch.delenv("SLURM_NTASKS")
    monkeypatch.setenv("JAX_COORDINATOR_ADDRESS", "10.0.0.1:1234")
    assert sharding.multihost_environment()
    # 'off' never initializes, even with the environment present.
    assert sharding.initialize_distributed(sharding.MeshConfig(distributed="off")) is False


def test_pad_and_unpad_batch():
    tree = {"a": np.arange(10).reshape(5, 2), "b": jnp.arange(5.0)}
    padded, n = sharding.pad_batch(tree, 4)
    assert n == 5 and padded["a"].shape == (8, 2) and padded["b"].shape == (8,)
    np.testing.assert_array_equal(padded["a"][5:], np.tile(tree["a"][-1:], (3, 1)))   # copies of the last
    restored = sharding.unpad_batch(padded, n)
    np.testing.assert_array_equal(restored["a"], tree["a"])
    np.testing.assert_array_equal(restored["b"], tree["b"])
    same, n = sharding.pad_batch(tree["a"][:4], 4)
    assert n == 4 and same.shape == (4, 2)
    with pytest.raises(sharding.ShardingError, match="disagree"):
        sharding.pad_batch((np.zeros(3), np.zeros(4)), 2)
    assert sharding.padded_size(9, 4) == 12 and sharding.padded_size(8, 4) == 8


def test_shard_batch_requires_divisible_batch():
    mesh = sharding.make_mesh()
    if mesh.size == 1:
        x = sharding.shard_batch(np.ones((3, 2)), mesh)      # one device: anything divides
        assert x.shape == (3, 2)
    with pytest.raises(sharding.ShardingError, match="in_axes"):
        sharding.shard_worlds(lambda x: x, mesh, in_axes=1)(jnp.ones((2, 2)))


def test_keys_replicate():
    mesh = sharding.make_mesh()
    key = jax.random.key(7)
    replicated = sharding.replicate(key, mesh)
    np.testing.assert_array_equal(jax.random.key_data(replicated), jax.random.key_data(key))


# ------------------------------------------------------------- 4 simulated devices (subprocess)


def test_sharded_training_matches_one_device(sharded_results):
    arrays, facts = load_results(sharded_results, "train")
    assert facts["mesh_size"] == SIMULATED_DEVICES
    # Data parallel: params replicated on all 4 devices, gradients all-reduced across them.
    assert facts["params"]["devices"] == list(range(SIMULATED_DEVICES))
    assert facts["params"]["fully_replicated"] and facts["all_reduce"]
    n_params = sum(1 for k in arrays if k.startswith("single_param"))
    assert n_params > 0
    for i in range(n_params):
        np.testing.assert_allclose(arrays[f"sharded_param{i}"], arrays[f"single_param{i}"],
                                   atol=TRAIN_PARAM_ATOL, err_msg=f"param leaf {i}")
    np.testing.assert_allclose(arrays["sharded_final_loss"], arrays["single_final_loss"], rtol=TRAIN_LOSS_RTOL)


def test_sharded_rollouts_match_one_device(sharded_results):
    arrays, facts = load_results(sharded_results, "rollout")
    for name in ("variance", "oracle"):
        np.testing.assert_array_equal(arrays[f"sharded_{name}_ids"], arrays[f"single_{name}_ids"], err_msg=name)
        np.testing.assert_allclose(arrays[f"sharded_{name}_errors"], arrays[f"single_{name}_errors"],
                                   atol=ROLLOUT_ERROR_ATOL, err_msg=name)
        assert arrays[f"sharded_{name}_errors"].shape[:2] == (2, 5 if name == "variance" else 4)
    # 4 configurations over 4 devices: each device holds its own configuration's rollouts.
    oracle = facts["oracle"]
    assert oracle["devices"] == list(range(SIMULATED_DEVICES)) and oracle["shards"] == SIMULATED_DEVICES
    assert not oracle["fully_replicated"]


def test_sharded_mjx_worlds_match_one_device(sharded_results):
    arrays, facts = load_results(sharded_results, "mjx")
    assert np.all(np.isfinite(arrays["sharded_qpos"]))
    # The spheres really fell (the physics ran), and each world on its device matches.
    assert np.all(arrays["single_qpos"][:, 2] < arrays["initial_qpos"][:, 2])
    np.testing.assert_allclose(arrays["sharded_qpos"], arrays["single_qpos"], atol=MJX_QPOS_ATOL)
    qpos = facts["qpos"]
    assert qpos["devices"] == list(range(SIMULATED_DEVICES)) and qpos["shards"] == SIMULATED_DEVICES
    assert qpos["shard_rows"] == [2] and not qpos["fully_replicated"]     # 8 padded worlds, 2 per device


SIM_POSITION_ATOL = 1e-5
"""Rope dataset positions, sharded MJX generation vs one device, metres: the same per-world
kernels; only the contact buffer is split (each device its own), so no cross-world effect."""


def test_sharded_dataset_generation_matches_one_device(sharded_results):
    arrays, facts = load_results(sharded_results, "simulate")
    assert facts["mesh_size"] == SIMULATED_DEVICES
    assert any(f"over {SIMULATED_DEVICES} devices" in line for line in facts["log"])   # the sharded program ran
    assert facts["rejected"][0] == facts["rejected"][1]
    np.testing.assert_array_equal(arrays["sharded_split"], arrays["single_split"])
    x = arrays["sharded_positions"]
    assert x.shape == (6, 40, 3) and np.all(np.isfinite(x))
    assert np.max(np.abs(x - x.mean(axis=1, keepdims=True))) > 0.1                    # a real rope
    np.testing.assert_allclose(x, arrays["single_positions"], atol=SIM_POSITION_ATOL, rtol=0)
    assert any("of 4 slots running" in line for line in facts["log"])              # streamed through 4 slots
