"""The distribution comparison of two datasets (MJX-warp against C): its statistics against
independent formulas and loops, and the script's answers and errors."""

import dataclasses
import math

import numpy as np
import pytest

from jaxtouch.core import data
from jaxtouch.core.errors import JaxtouchError
from jaxtouch.sim import agreement

from experiment_scripts import load_experiment


def _script():
    return load_experiment("backend_agreement")


def test_ks_statistic_is_the_largest_cdf_gap_and_p_the_theta_series():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=40), rng.normal(0.4, 1.0, size=55)
    d, p = agreement.ks_two_sample(x, y)
    grid = np.concatenate([x, y])
    loop = max(abs(np.mean(x <= t) - np.mean(y <= t)) for t in grid)   # a plain loop over the pooled sample
    assert d == pytest.approx(loop, abs=1e-12)
    m = x.size * y.size / (x.size + y.size)
    lam = (math.sqrt(m) + 0.12 + 0.11 / math.sqrt(m)) * d
    # The same Q_KS by its other series, 1 - sqrt(2 pi) / lam sum_j exp(-(2j - 1)^2 pi^2 / (8 lam^2)).
    theta = 1 - math.sqrt(2 * math.pi) / lam * sum(math.exp(-(2 * j - 1) ** 2 * math.pi ** 2 / (8 * lam ** 2))
                                                    for j in range(1, 50))
    assert p == pytest.approx(theta, abs=1e-9)
    assert agreement.ks_two_sample(x, x) == (0.0, 1.0)
    d, p = agreement.ks_two_sample(np.zeros(30), np.ones(30))
    assert d == 1.0 and p < 1e-10


def test_a_dataset_agrees_with_itself_and_a_lifted_copy_does_not():
    a = data.synthetic("cloth", 40, seed=0)
    same = agreement.backend_agreement(a, a)
    assert same["settle"]["ratio"] == 1.0 and same["settle"]["z"] == 0.0
    assert all(d["ks"] == 0.0 and d["p"] == 1.0 for d in same["distributions"].values())
    assert same["vertices"]["height_mean_max_diff"] == 0.0 and same["vertices"]["radius_mean_max_diff"] == 0.0
    lifted = dataclasses.replace(a, positions=a.positions + np.float32([0.0, 0.0, 0.05]))
    r = agreement.backend_agreement(lifted, a)
    assert r["vertices"]["height_mean_max_diff"] == pytest.approx(0.05, abs=1e-6)
    assert r["vertices"]["height_mean_max_z"] > 3 and r["vertices"]["height_mean_frac_z_above_3"] > 0.5
    assert r["vertices"]["radius_mean_max_diff"] < 1e-6        # a lift moves no vertex from the centroid
    assert r["distributions"]["face_down"]["ks"] == 0.0


def test_settle_rate_counts_every_rejected_attempt():
    a = data.synthetic("rope", 30, seed=0)
    half = dataclasses.replace(a, n_rejected=30, sim_params=dict(a.sim_params, rejected_by_reason={"unsettled": 30}))
    r = agreement.backend_agreement(half, a)
    assert r["settle"]["a"]["rate"] == 0.5 and r["settle"]["a"]["tried"] == 60
    assert r["settle"]["a"]["stderr"] == pytest.approx(math.sqrt(0.25 / 60))
    assert r["settle"]["a"]["rejected_by_reason"] == {"unsettled": 30}
    assert r["settle"]["ratio"] == 0.5 and r["settle"]["z"] < -5


def test_different_objects_or_meshes_are_refused():
    with pytest.raises(JaxtouchError, match="different objects"):
        agreement.backend_agreement(data.synthetic("cloth", 4), data.synthetic("rope", 4))
    with pytest.raises(JaxtouchError, match="at least 2"):
        a = data.synthetic("rope", 4)
        agreement.backend_agreement(a, a.select(np.arange(1)))


def test_script_prints_draws_and_fails_on_a_low_settle_ratio(tmp_path, capsys):
    a = data.synthetic("cloth", 20, seed=0)
    fa, fb = tmp_path / "a.npz", tmp_path / "b.npz"
    data.save_dataset(dataclasses.replace(a, n_rejected=20), fa)
    data.save_dataset(data.synthetic("cloth", 20, seed=1), fb)
    script = _script()
    fig = tmp_path / "agree.png"
    assert script.main([str(fa), str(fb), "--figure", str(fig), "--labels", "mjx,c", "--out", str(tmp_path / "r.json")]) == 0
    assert fig.stat().st_size > 10_000 and "settle rate  a 0.500" in capsys.readouterr().out
    assert script.main([str(fa), str(fb), "--min-settle-ratio", "0.9"]) == 1
    assert script.main([str(fb), str(fb), "--min-settle-ratio", "0.9"]) == 0
    capsys.readouterr()
    assert script.main([str(fa), str(tmp_path / "missing.npz")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1
    assert script.main([str(fa), str(fb), "--figure", str(tmp_path / "x.jpg")]) == 2
    assert not (tmp_path / "x.jpg").exists()
