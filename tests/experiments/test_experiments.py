"""Tests of the experiment library: the verdict rule, the evaluation against plain loops,
result files, tables and claims read back from JSON."""

from __future__ import annotations

import csv
import functools
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtouch.core import data
from jaxtouch.core.metrics import mean_vertex_error
from jaxtouch.core.objects import get_object
from jaxtouch.core.touch import random_touches
from jaxtouch.experiments import (
    claims,
    configs,
    estimation,
    occlusion,
    paper,
    results,
    tables,
    verdict,
)
from jaxtouch.experiments.active import paired_reduction

ERROR_ATOL = 1e-6
"""Vectorized vs looped evaluation of the same touch sets (metres, float32)."""
PERCENT_ATOL = 1e-9
"""Percent arithmetic in float64."""


def stat(values):
    return results.stat(values)


# ----------------------------------------------------------------------------- verdict rule

def test_cell_agrees_within_twice_the_std():
    inside = verdict.Cell("x", (10.0, 10.0), 11.9, 1.0, seeds=3)
    outside = verdict.Cell("x", (10.0, 10.0), 12.1, 1.0, seeds=3)
    assert inside.agrees and not outside.agrees
    assert outside.distance == pytest.approx(2.1)


def test_cell_range_and_single_seed():
    assert verdict.Cell("x", (71.0, 80.0), 75.0, 0.0, seeds=1).agrees        # inside the paper's range
    assert not verdict.Cell("x", (71.0, 80.0), 70.0, 5.0, seeds=1).agrees    # one seed: no spread
    assert verdict.Cell("x", (71.0, 80.0), 70.0, 5.0, seeds=2).agrees
    assert verdict.Cell("x", (1.0, 1.0), None, None, 0).agrees is None


@pytest.mark.parametrize("cells_agree,checks,expected", [
    ([True, True], [True], verdict.HOLDS),
    ([True, False], [True], verdict.PARTLY),
    ([False, False], [True], verdict.PARTLY),
    ([True, True], [True, False], verdict.PARTLY),
    ([True, True], [False], verdict.FAILS),
    ([False], [], verdict.FAILS),
    ([True], [None], verdict.PARTLY),
])
def test_verdict_rule(cells_agree, checks, expected):
    cells = [verdict.Cell("c", (0.0, 0.0), 0.0 if ok else 5.0, 1.0, 3) for ok in cells_agree]
    assert verdict.verdict(cells, [verdict.Check("d", c) for c in checks]) == expected


def test_verdict_not_measured():
    cells = [verdict.Cell("c", (0.0, 0.0), None, None, 0)]
    assert verdict.verdict(cells, [verdict.Check("d", None)]) == verdict.UNMEASURED


# ----------------------------------------------------------------------------- configurations

def test_severity_thirds_equal_sizes_even_with_ties():
    severity = np.array([0.0] * 7 + [0.5, 0.9])
    thirds = configs.severity_thirds(severity)
    assert np.bincount(thirds).tolist() == [3, 3, 3]
    assert thirds[-1] == 2 and thirds[-2] == 2


def test_every_prefix_of_the_evaluation_order_is_balanced():
    rng = np.random.default_rng(0)
    severity = rng.uniform(size=31)
    order = configs.evaluation_order(severity)
    assert sorted(order.tolist()) == list(range(31))
    thirds = configs.severity_thirds(severity)
    for m in range(1, 10):
        assert np.bincount(thirds[order[: 3 * m]], minlength=3).tolist() == [m, m, m]


# ----------------------------------------------------------------------------- estimation

def _centroid(_, touches):
    w = touches.mask.astype(jnp.float32)
    centre = jnp.sum(touches.positions * w[:, None], 0) / jnp.maximum(jnp.sum(w), 1.0)
    return jnp.broadcast_to(centre, (40, 3))


def _idw(spec, power, touches):
    from jaxtouch.baselines import idw_reconstruct

    return idw_reconstruct(spec, touches, power)


def test_estimation_errors_equal_a_plain_loop():
    """One jit over seeds x configs x budgets x methods equals evaluating each set alone."""
    spec = get_object("rope")
    vertices = data.synthetic("rope", 5, seed=1).positions
    methods = (estimation.Method("centroid", _centroid), estimation.Method("idw", functools.partial(_idw, spec)))
    params = {"centroid": None, "idw": jnp.float32(2.0)}
    key = jax.random.key(3)
    budgets = (2, 4, 8)
    errors = estimation.estimation_errors(methods, params, vertices, key, budgets, seeds=2, batch_size=2)
    assert errors.shape == (2, 5, 3, 2)
    for s in range(2):
        for b in range(5):
            k = jax.random.fold_in(jax.random.fold_in(key, s), b)
            for j, budget in enumerate(budgets):
                touches = random_touches(k, jnp.asarray(vertices[b]), budget, max(budgets))
                for m, method in enumerate(methods):
                    ref = mean_vertex_error(method.reconstruct(params[method.name], touches), vertices[b])
                    np.testing.assert_allclose(errors[s, b, j, m], ref, atol=ERROR_ATOL)
    # Nested sets: more touches never hurt IDW on average here.
    assert errors[..., 1].mean(axis=(0, 1))[0] > errors[..., 1].mean(axis=(0, 1))[-1]


def test_summarize_is_a_reduction_of_config_means():
    errors = np.array([[[[1.0, 2.0]], [[3.0, 2.0]]], [[[1.0, 4.0]], [[1.0, 4.0]]]])   # (S=2, B=2, K=1, M=2)
    out = estimation.summarize(errors, ("a", "b"), (10,), (("a", "b"),))
    per_seed = [100 * (2 - 2) / 2, 100 * (4 - 1) / 4]
    red = out["reduction"]["a_vs_b"][0]
    np.testing.assert_allclose(red["per_seed"], per_seed, atol=PERCENT_ATOL)
    assert red["mean"] == pytest.approx(np.mean(per_seed))
    assert red["std"] == pytest.approx(np.std(per_seed, ddof=1))


# ----------------------------------------------------------------------------- active / occlusion

def test_paired_reduction_uses_the_policy_s_own_configs_and_seeds():
    rng = np.random.default_rng(0)
    reference = rng.uniform(1, 2, size=(3, 6, 4))
    errors = reference[:2, :4] * 0.9
    red = paired_reduction(errors, reference)
    np.testing.assert_allclose(red, 10.0, atol=1e-9)


def test_third_gains():
    budgets = np.array([1, 2])
    reference = np.ones((2, 6, 2))
    errors = np.ones((2, 6, 2))
    thirds = np.array([0, 1, 2, 0, 1, 2])
    errors[:, thirds == 2] = 0.8                # 20% better on the most occluded third only
    gains, counts = occlusion.third_gains(
        {"errors_random": reference, "errors_oracle": errors, "thirds": thirds, "budgets": budgets}, "oracle")
    assert counts.tolist() == [2, 2, 2]
    np.testing.assert_allclose(gains[0], 0.0, atol=PERCENT_ATOL)
    np.testing.assert_allclose(gains[2], 20.0, atol=PERCENT_ATOL)


# ----------------------------------------------------------------------------- result files

def test_result_roundtrip_and_csv(tmp_path):
    rows = [{"object": "rope", "seed": 0, "error": np.float32(0.5)}, {"object": "rope", "seed": 1, "error": 0.25}]
    results.write_result(tmp_path, "demo", {"x": np.arange(3), "s": stat([1.0, 3.0])}, rows, preset="quick")
    doc = results.read_result(tmp_path, "demo")
    assert doc["x"] == [0, 1, 2] and doc["preset"] == "quick" and doc["s"]["mean"] == 2.0
    assert results.is_current(tmp_path, "demo", "quick") and not results.is_current(tmp_path, "demo", "paper")
    with open(tmp_path / "demo.csv") as f:
        assert [float(r["error"]) for r in csv.DictReader(f)] == [0.5, 0.25]
    (tmp_path / "old.json").write_text(json.dumps({"result_version": -1}))
    with pytest.raises(results.ResultError, match="version"):
        results.read_result(tmp_path, "old")
    assert results.maybe_read(tmp_path, "missing") is None


# ----------------------------------------------------------------------------- tables and claims from JSON

def _table1_doc(offset: float, std: float):
    """A Table I document whose reductions are the paper's plus `offset`, written and read back."""
    objects = {}
    for obj, refs in paper.TABLE1.items():
        budgets = list(get_object(obj).budgets)
        reduction = {f"estimator_vs_{ref}": [stat([v + offset - std, v + offset + std]) for v in values.values()]
                     for ref, values in refs.items()}
        objects[obj] = {"budgets": budgets, "reduction": reduction, "error": {}, "n_configs": 3}
    return {"objects": objects, "seeds": 2}


def test_table1_reads_json_and_marks_differences(tmp_path):
    results.write_result(tmp_path, "table1", _table1_doc(offset=0.0, std=0.5), preset="quick")
    doc = results.read_result(tmp_path, "table1")
    text = tables.table1(doc)
    # cloth K=10 vs GPIS: paper +74.8, ours the same with std sqrt(0.5) = 0.707...
    assert "| low (10 / 4) | +74.8 | +74.8 ± 0.7 |" in text
    assert "†" not in text
    built = claims.table1_claims({"table1": doc})
    assert [c.verdict for c in built] == [verdict.HOLDS] * 4

    results.write_result(tmp_path, "table1", _table1_doc(offset=-10.0, std=0.5), preset="quick")
    doc = results.read_result(tmp_path, "table1")
    assert "+64.8 ± 0.7 †" in tables.table1(doc)
    built = claims.table1_claims({"table1": doc})
    assert [c.verdict for c in built] == [verdict.PARTLY] * 4      # still beats GPIS/IDW, numbers differ
    assert len(built[0].differing_cells) == 4


def test_table2_claims_from_json():
    budgets = list(get_object("cloth").budgets)
    reduction = {p: [stat([v - 0.1, v + 0.1]) for v in values.values()] for p, values in paper.TABLE2.items()}
    doc = {"budgets": budgets, "reduction_vs_random": reduction, "policies": {}}
    by_id = {c.id: c for c in claims.table2_claims({"active_cloth": doc})}
    assert by_id["table2-cloth"].verdict == verdict.HOLDS
    assert by_id["variance-falls"].verdict == verdict.HOLDS
    # The paper's learned-vs-GP gap is smallest at K=30 (5.8 - 5.4).
    assert by_id["learned-vs-gp"].checks[1].passed
    # Learned below random: one of the two ordering checks fails -> partly.
    worse = {**doc, "reduction_vs_random": {**reduction, "learned": [stat([-5.0, -4.0])] * 4}}
    assert {c.id: c for c in claims.table2_claims({"active_cloth": worse})}["table2-cloth"].verdict == verdict.PARTLY
    # ... and the oracle below learned too: no check passes -> does not hold.
    worst = {**doc, "reduction_vs_random": {**worse["reduction_vs_random"], "oracle": [stat([-9.0, -8.0])] * 4}}
    assert {c.id: c for c in claims.table2_claims({"active_cloth": worst})}["table2-cloth"].verdict == verdict.FAILS


def test_missing_results_are_not_measured():
    built = claims.build_claims({})
    assert built and all(c.verdict == verdict.UNMEASURED for c in built)
    assert tables.table1(None).count(tables.MISSING) == 4 * 4


def test_sampled_oracle_scores_equal_the_exact_oracle_on_its_candidates():
    """The CPU-preset oracle scores a random subset of untouched vertices with the library's
    expected oracle errors (the same draws of the step key), and nothing else."""
    from jaxtouch.active.oracle import DEFAULT_DRAWS, oracle_errors
    from jaxtouch.active.rollout import PolicyContext, Truth
    from jaxtouch.core.touch import touch_noise
    from jaxtouch.estimator.ensemble import Ensemble
    from jaxtouch.estimator.model import ModelConfig
    from jaxtouch.experiments.active import SampledOraclePolicy

    spec = get_object("rope")
    ens = Ensemble(ModelConfig(grid_shape=spec.grid_shape, width=16))
    params = ens.init(jax.random.key(0), 2)
    belief_fn = functools.partial(ens.belief, params)
    vertices = jnp.asarray(data.synthetic("rope", 2, seed=0).positions[0])
    touches = random_touches(jax.random.key(1), vertices, 5, 8)
    noise = touch_noise(jax.random.key(2), spec.n_vertices)
    ctx = PolicyContext(belief=belief_fn(touches), touches=touches, grid=jnp.asarray(spec.grid_coords()),
                        belief_fn=belief_fn, truth=Truth(vertices=vertices, noise=noise))
    scores = np.asarray(SampledOraclePolicy(candidates=10).scores(ctx, jax.random.key(3)))
    exact = np.asarray(oracle_errors("expected", belief_fn, touches, vertices, key=jax.random.key(3),
                                     n_draws=DEFAULT_DRAWS))
    picked = np.flatnonzero(np.isfinite(scores))
    assert len(picked) == 10
    assert not np.any(np.asarray(touches.touched(spec.n_vertices))[picked])
    np.testing.assert_allclose(-scores[picked], exact[picked], atol=ERROR_ATOL)


def test_candidate_batch_divides_the_vertices():
    assert configs.candidate_batch(400, 200) == 200
    assert configs.candidate_batch(216, 200) == 108
    assert configs.candidate_batch(40, 200) is None and configs.candidate_batch(216, None) is None


def test_active_rollout_cache_key_changes_with_the_models(tmp_path):
    """Cached rollout chunks (.partial/) are keyed on the models: a retrained policy or estimator is never served stale."""
    import types

    from jaxtouch.active import acquisition
    from jaxtouch.experiments.active import _models_stamp

    config = acquisition.AcquisitionConfig(hidden=(4,))
    path = tmp_path / "acq"
    acquisition.save(path, acquisition.init(jax.random.key(0), config), config, {"object": "rope"})
    est = types.SimpleNamespace(params={"w": np.ones(3, np.float32)})
    assets = types.SimpleNamespace(acquisition_path=lambda obj: path,
                                   baselines=lambda obj: (2.0, {"ls": np.ones(2, np.float32)}))
    first = _models_stamp("learned", "rope", est, assets)
    assert _models_stamp("learned", "rope", est, assets) == first
    acquisition.save(path, acquisition.init(jax.random.key(1), config), config, {"object": "rope"})
    assert _models_stamp("learned", "rope", est, assets) != first
    random_stamp = _models_stamp("random", "rope", est, assets)
    est.params = {"w": np.zeros(3, np.float32)}
    assert _models_stamp("random", "rope", est, assets) != random_stamp
    gp_stamp = _models_stamp("gp", "rope", est, assets)
    assets.baselines = lambda obj: (2.0, {"ls": np.zeros(2, np.float32)})
    assert _models_stamp("gp", "rope", est, assets) != gp_stamp


def test_markdown_cells_escape_pipes():
    text = tables.markdown_table(["a", "b"], [["|x| <= 6", "plain"]])
    rows = [line for line in text.splitlines() if "x" in line]
    assert rows == ["| \\|x\\| <= 6 | plain |"]
    assert tables.markdown_table(["a"], [["already \\| escaped"]]).endswith("| already \\| escaped |")


def test_summary_names_failed_checks(tmp_path):
    """A claim that fails on a check alone (no number beyond the spread) says which check failed."""
    from jaxtouch.experiments import report

    learned, oracle = {"mean": 5.0, "std": 0.5, "per_seed": [4.5, 5.5]}, {"mean": 40.0, "std": 1.0, "per_seed": [39.0, 41.0]}
    doc = {"budgets": [10], "gain_vs_random": {"learned": learned, "oracle": oracle},
           "reduction_vs_random": {"learned": [learned], "oracle": [oracle]}, "policies": {}}
    results.write_result(tmp_path, "vision", doc, [], preset="test")
    text = report.write_report(tmp_path).read_text()
    row = next(line for line in text.splitlines() if line.startswith("| Vision available"))
    assert "does not hold" in row and "fails: oracle placement" in row and "\\|oracle gain\\|" in row


def test_resumed_rollouts_counts_the_saved_chunks_a_rerun_reuses(tmp_path):
    """A rerun's progress bar starts at the rollouts already saved (last chunk shorter),
    so its rate and time left count only the new work."""
    from jaxtouch.experiments.active import resumed_rollouts

    assert resumed_rollouts(None, 10, 4) == 0
    assert resumed_rollouts(tmp_path, 10, 4) == 0
    for start in (0, 8):                                  # chunks of 4, 4 and 2 rollouts
        (tmp_path / f"chunk{start:06d}.npz").write_bytes(b"")
    assert resumed_rollouts(tmp_path, 10, 4) == 6
    (tmp_path / "chunk000004.npz").write_bytes(b"")
    assert resumed_rollouts(tmp_path, 10, 4) == 10


def test_chunk_provenance_names_every_machine_and_sums_seconds(tmp_path):
    """A result assembled from rollout chunks made on several machines lists them all, and
    the report's run-time table gets a row per policy saying where its rollouts ran."""
    from jaxtouch.experiments.active import chunk_provenance, save_raw
    from jaxtouch.experiments.report import _seconds

    errors = np.zeros((2, 3), np.float32)
    save_raw(tmp_path / "chunk000000.npz", {"errors": errors, "machine": np.asarray("gpu host"),
                                            "seconds": np.asarray(1.25)})
    save_raw(tmp_path / "chunk000002.npz", {"errors": errors, "machine": np.asarray("cpu host"),
                                            "seconds": np.asarray(2.5)})
    save_raw(tmp_path / "chunk000004.npz", {"errors": errors})            # an older chunk: no record
    made = chunk_provenance(tmp_path)
    assert made == {"machines": ["cpu host", "gpu host", "not recorded"], "seconds": 3.75}
    assert chunk_provenance(tmp_path / "missing") == {"machines": [], "seconds": None}
    rows = _seconds({"active_cloth": {"preset": "paper", "machine": "cpu host", "seconds": 4.0,
                                      "policies": {"oracle": {"rollouts": made}}}})
    assert rows == [["active_cloth", "paper", "cpu host", "4"],
                    ["active_cloth: oracle rollouts", "paper", "cpu host; gpu host; not recorded", "4"]]
    # Table II's sizes line gives the chunks' compute time, not the assembly's.
    from jaxtouch.experiments.report import _policy_seconds

    assert _policy_seconds({"seconds": 0.1, "rollouts": made}) == 3.75
    assert _policy_seconds({"seconds": 0.1, "rollouts": {"machines": [], "seconds": None}}) == 0.1
    assert _policy_seconds({"seconds": 7.0}) == 7.0


def test_the_report_says_what_a_cpu_presets_oracle_leaves_out():
    from jaxtouch.active.oracle import DEFAULT_DRAWS
    from jaxtouch.experiments.report import _oracle_note

    assert _oracle_note(None) == [] and _oracle_note({"oracle": {"draws": DEFAULT_DRAWS}}) == []
    both = _oracle_note({"oracle_candidates_per_step": 32, "oracle": {"draws": 1}})[0]
    assert "scores 32 random untouched candidates" in both and "over 1 noise draw instead of" in both
    assert "noise draw" not in _oracle_note({"oracle_candidates_per_step": 32})[0]
    assert "expects over 2 noise draws" in _oracle_note({"oracle": {"draws": 2}})[0]


def test_machine_names_the_host_the_device_and_the_cores(monkeypatch):
    import platform

    from jaxtouch.experiments import results

    monkeypatch.setattr(platform, "node", lambda: "bench-host")
    label = results.machine()
    assert label.startswith("bench-host: ") and f"{os.cpu_count()} CPU cores" in label
    if jax.devices()[0].platform == "cpu":
        assert label.startswith("bench-host: CPU only, ") and "cpu cpu" not in label


def test_training_rows_sum_a_resumed_acquisitions_rounds(tmp_path):
    # An acquisition trained in two calls records the last call's wall time; its rounds' seconds
    # cover the whole training. An estimator's wall time (accumulated across resumes) is kept.
    from jaxtouch.experiments import report

    acq = tmp_path / "checkpoints" / "cloth" / "acquisition"
    est = tmp_path / "checkpoints" / "cloth" / "xattn"
    acq.mkdir(parents=True), est.mkdir(parents=True)
    (acq / "config.json").write_text(json.dumps({"wall_time_s": 170.0, "device": "card",
                                                 "history": {"seconds": [200.0, 160.0, 160.0, 170.0]}}))
    (est / "config.json").write_text(json.dumps({"metadata": {"wall_time_s": 38.4, "device": "card"}}))
    assert report.training_times(tmp_path) == [["train cloth/acquisition", "", "card", "690"],
                                               ["train cloth/xattn", "", "card", "38"]]
