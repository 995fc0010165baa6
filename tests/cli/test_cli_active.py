"""`jaxtouch train-policy` and `jaxtouch evaluate` end to end at tiny size on the CPU."""

import json

import jax
import numpy as np
import pytest

from jaxtouch.baselines import initial_params, save_baselines
from jaxtouch.cli import main
from jaxtouch.core import checkpoint, data
from jaxtouch.core.objects import get_object
from jaxtouch.estimator.ensemble import Ensemble
from jaxtouch.estimator.model import ModelConfig
from jaxtouch.estimator.train import TrainConfig, checkpoint_config

PAIRED_ATOL = 1e-6
"""Initial random touches are shared by all policies: their errors agree to float32 rounding."""


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A synthetic rope dataset, a small (untrained) estimator checkpoint, GP baselines."""
    root = tmp_path_factory.mktemp("active")
    spec = get_object("rope")
    dataset = data.synthetic("rope", 20, seed=5)
    data.save_dataset(dataset, root / "rope.npz")
    model_config = ModelConfig(grid_shape=spec.grid_shape, width=8, heads=2)
    train_config = TrainConfig(members=2)
    params = Ensemble(model_config).init(jax.random.key(0), train_config.members)
    checkpoint.save(root / "estimator", params, checkpoint_config(spec, model_config, train_config, {}))
    save_baselines(root / "baselines.json", 2.0, initial_params(dataset.train, "matern52"), {"object": "rope"})
    return root


def test_train_policy_then_evaluate_all_policies(files, capsys):
    common = ["--object", "rope", "--estimator", str(files / "estimator"), "--data", str(files / "rope.npz")]
    assert main(["train-policy", *common, "--preset", "tiny", "--hidden", "8", "--out", str(files / "acq")]) == 0
    assert (files / "acq" / "config.json").is_file() and (files / "acq" / "params").is_dir()
    out = files / "eval.json"
    assert main(["evaluate", *common, "--policies", "random,gp,variance,learned,oracle", "--budget", "4",
                 "--n-configs", "2", "--seeds", "2", "--json", str(out), "--baselines", str(files / "baselines.json"),
                 "--policy-checkpoint", str(files / "acq")]) == 0
    result = json.loads(out.read_text())
    assert set(result["policies"]) == {"random", "gp", "variance", "learned", "oracle"}
    assert result["budget"] == 4 and result["n_configs"] == 2 and result["seeds"] == 2
    k = get_object("rope").initial_touches
    for name, entry in result["policies"].items():
        raw = np.asarray(entry["errors_raw"])
        assert raw.shape == (2, 2, 4) and len(entry["error"]) == 4 and len(entry["std"]) == 4, name
        np.testing.assert_allclose(entry["error"], raw.mean(axis=(0, 1)), rtol=1e-6)
        np.testing.assert_allclose(entry["std"], raw.mean(axis=1).std(axis=0), rtol=1e-5, atol=1e-9)
        ids = np.asarray(entry["vertex_ids"]).reshape(-1, 4)
        assert all(len(set(row)) == 4 for row in ids.tolist()), name
        np.testing.assert_allclose(raw[..., :k], np.asarray(result["policies"]["random"]["errors_raw"])[..., :k],
                                   atol=PAIRED_ATOL)
    assert result["policies"]["random"]["reduction_vs_random"] == [0.0] * 4
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize("extra, message", [
    (["--policies", "random,greedy"], "unknown policy 'greedy'"),
    (["--n-configs", "999"], "exceeds"),
    (["--budget", "1"], "initial touches"),
    (["--policies", "oracle", "--oracle-impl", "fused"], "powers of two"),    # width 8, 2 heads: no kernel
])
def test_evaluate_bad_input_is_one_line_exit_2(files, capsys, extra, message):
    args = ["evaluate", "--object", "rope", "--estimator", str(files / "estimator"), "--data",
            str(files / "rope.npz"), "--json", str(files / "bad.json"), "--budget", "4", "--policies", "random"]
    assert main(args + extra) == 2
    err = capsys.readouterr().err
    assert err.startswith("jaxtouch: error: ") and message in err and err.count("\n") == 1
    assert not (files / "bad.json").exists()


def test_train_policy_snapshot_holds_each_completed_round(files, monkeypatch):
    """--snapshot rewrites the policy after every round; after the last it equals the final checkpoint."""
    from jaxtouch.active import acquisition

    seen = []
    real_save = acquisition.save

    def spy(path, params, config, meta=None):
        seen.append((str(path), meta["rounds_completed"]))
        return real_save(path, params, config, meta)

    monkeypatch.setattr(acquisition, "save", spy)
    common = ["--object", "rope", "--estimator", str(files / "estimator"), "--data", str(files / "rope.npz")]
    snap, out = files / "acq_snapshot", files / "acq_snap_final"
    assert main(["train-policy", *common, "--preset", "tiny", "--hidden", "8", "--snapshot", str(snap),
                 "--out", str(out)]) == 0
    assert seen == [(str(snap), 1), (str(snap), 2), (str(out), 2)]
    p_snap, _, m_snap = acquisition.load(snap)
    p_out, _, m_out = acquisition.load(out)
    assert m_snap["rounds_completed"] == m_out["rounds_completed"] == m_out["train"]["rounds"] == 2
    for a, b in zip(jax.tree.leaves(p_snap), jax.tree.leaves(p_out)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert main(["train-policy", *common, "--preset", "tiny", "--snapshot", str(out), "--out", str(out),
                 "--overwrite"]) == 2


def test_the_fused_oracle_off_a_gpu_says_it_runs_interpreted():
    from jaxtouch.cli.evaluate import fused_oracle_note

    assert fused_oracle_note("gpu") is None
    note = fused_oracle_note("cpu")
    assert "interpreter on cpu" in note and "far slower" in note and "\n" not in note
