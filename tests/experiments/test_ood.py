"""Out-of-distribution evaluation and scene-family bookkeeping at tiny size."""

import dataclasses

import jax
import numpy as np
import pytest

from jaxtouch.core import data
from jaxtouch.core.errors import DatasetError
from jaxtouch.estimator.ensemble import Ensemble
from jaxtouch.estimator.load import Estimator
from jaxtouch.estimator.model import ModelConfig
from jaxtouch.estimator.train import TrainConfig
from jaxtouch.experiments.estimation import baseline_methods, estimation_errors
from jaxtouch.experiments.ood import format_ood, ood_comparison

CONFIG = ModelConfig(grid_shape=(40, 1), width=16, heads=2, token_depth=1, decoder_depth=1, ffn_multiplier=1)


def _with_family(ds, names):
    return dataclasses.replace(ds, family=np.asarray(names))


@pytest.fixture(scope="module")
def setup():
    ens = Ensemble(CONFIG)
    est = Estimator(spec=data.synthetic("rope", 1).spec, ensemble=ens, params=ens.init(jax.random.key(0), 2),
                    model_config=CONFIG, train_config=TrainConfig(members=2))
    train = data.synthetic("rope", 10, seed=1)
    train = _with_family(train, ["drop", "hang"] * 5)
    held = _with_family(data.synthetic("rope", 3, seed=2), ["edge"] * 3)
    return est, train, held


def test_ood_reports_both_sets_as_the_estimation_code_computes_them(setup):
    est, train, held = setup
    key = jax.random.key(4)
    out = ood_comparison(est, 2.0, train, held, key, budgets=(4, 8))
    assert out["sets"]["in_distribution"]["n_configs"] == len(train.test)
    assert out["sets"]["held_out"] == {**out["sets"]["held_out"], "n_configs": 3, "families": {"edge": 3}}
    # The held-out numbers are Table I's evaluation of those configurations: recompute IDW's.
    idw = [m for m in baseline_methods(est.spec, 2.0, None, None) if m[0].name == "idw"][0]
    errors = estimation_errors((idw[0],), {"idw": idw[1]}, held.positions, jax.random.fold_in(key, 1), (4, 8), 1)
    np.testing.assert_allclose([s["mean"] for s in out["sets"]["held_out"]["error"]["idw"]],
                               errors.mean(axis=1)[0, :, 0], rtol=1e-6)
    for name in ("in_distribution", "held_out"):
        s = out["sets"][name]
        est_e = np.array([v["mean"] for v in s["error"]["estimator"]])
        idw_e = np.array([v["mean"] for v in s["error"]["idw"]])
        np.testing.assert_allclose([v["mean"] for v in s["reduction"]["estimator_vs_idw"]],
                                   100 * (idw_e - est_e) / idw_e, rtol=1e-5)
    text = format_ood(out)
    assert "held out 3 (edge)" in text and len(text.splitlines()) == 4


def test_a_held_out_set_sharing_a_training_family_is_refused(setup):
    est, train, held = setup
    with pytest.raises(DatasetError, match="occur in the training split"):
        ood_comparison(est, 2.0, train, _with_family(held, ["edge", "hang", "edge"]), jax.random.key(0))
    with pytest.raises(DatasetError, match="must record scene families"):
        ood_comparison(est, 2.0, train, dataclasses.replace(held, family=None), jax.random.key(0))


def test_family_survives_save_load_select_and_old_files_have_none(setup, tmp_path):
    _, train, _ = setup
    path = data.save_dataset(train, tmp_path / "rope.npz")
    back = data.load(path)
    np.testing.assert_array_equal(back.family, train.family)
    np.testing.assert_array_equal(back.test.family, train.family[train.split == "test"])
    old = data.save_dataset(dataclasses.replace(train, family=None), tmp_path / "old.npz")
    assert data.load(old).family is None
    with pytest.raises(DatasetError, match="family has shape"):
        data.validate(dataclasses.replace(train, family=np.asarray(["drop"])))


def test_given_test_ids_choose_the_in_distribution_configurations(setup):
    est, train, held = setup
    key = jax.random.key(4)
    ids = np.array([1, 0])[: len(train.test)]
    picked = ood_comparison(est, 2.0, train, held, key, budgets=(4,), test_ids=ids)
    assert picked["sets"]["in_distribution"]["n_configs"] == len(ids)
    idw = [m for m in baseline_methods(est.spec, 2.0, None, None) if m[0].name == "idw"][0]
    errors = estimation_errors((idw[0],), {"idw": idw[1]}, train.test.positions[ids], jax.random.fold_in(key, 0), (4,), 1)
    assert picked["sets"]["in_distribution"]["error"]["idw"][0]["mean"] == pytest.approx(float(errors.mean(axis=1)[0, 0, 0]), rel=1e-6)
    assert picked["sets"]["held_out"] == ood_comparison(est, 2.0, train, held, key, budgets=(4,))["sets"]["held_out"]
