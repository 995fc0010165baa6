"""experiments/augmentation_ablation.py: its summary against hand-made rows, the 2 x 2 it scores
from existing checkpoints, and its errors."""

import json

import jax
import pytest

from jaxtouch.core import checkpoint, data
from jaxtouch.core.objects import get_object
from jaxtouch.estimator import train
from jaxtouch.estimator.ensemble import Ensemble
from jaxtouch.estimator.model import ModelConfig

from experiment_scripts import load_experiment


def _script():
    return load_experiment("augmentation_ablation")


def test_summary_reads_the_labelled_row_the_mean_and_idw():
    rows = [{"estimator_error": 0.02, "idw_error": 0.04}, {"estimator_error": 0.04, "idw_error": 0.04}]
    s = _script().summarise({"symmetries": rows, "worst_ratio": 2.0})
    assert s["error"] == 0.02 and s["error_all_labellings"] == pytest.approx(0.03)
    assert s["reduction_vs_idw"] == pytest.approx(50.0) and s["reduction_all_labellings"] == pytest.approx(25.0)
    assert s["worst_ratio"] == 2.0 and s["idw_error"] == 0.04


def test_scores_every_cell_on_both_test_sets_and_the_held_out_family_from_existing_checkpoints(tmp_path, capsys):
    mod = _script()
    old, new = tmp_path / "old.npz", tmp_path / "new.npz"
    data.save_dataset(data.synthetic("rope", 20, seed=1), old)
    data.save_dataset(data.synthetic("rope", 20, seed=2), new)
    held = tmp_path / "held.npz"
    data.save_dataset(data.synthetic("rope", 4, seed=3), held)
    spec = get_object("rope")
    mc, tc = ModelConfig(grid_shape=spec.grid_shape, width=16), train.TrainConfig(steps=1, members=1)
    for d in ("drop-only", "families"):                  # untrained checkpoints: only the scoring runs here
        for aug in (False, True):
            checkpoint.save(tmp_path / "work" / mod.cell_name(d, aug), Ensemble(mc).init(jax.random.key(0), 1),
                            train.checkpoint_config(spec, mc, tc, {}))
    out = tmp_path / "r" / "aug.json"
    assert mod.main(["--object", "rope", "--old-data", str(old), "--data", str(new), "--work", str(tmp_path / "work"),
                     "--held-out", str(held), "--configs", "2", "--seeds", "1", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert [(c["data"], c["augment"]) for c in doc["cells"]] == [
        ("drop-only", False), ("drop-only", True), ("families", False), ("families", True)]
    for c in doc["cells"]:
        assert set(c["test"]) == {"drop-only", "families", "held-out"}
        assert all(r["worst_ratio"] >= 1.0 and r["error"] > 0 for r in c["test"].values())
    # The same weights score the same on each set, whichever cell they sit in.
    assert doc["cells"][0]["test"] == doc["cells"][3]["test"]
    table = capsys.readouterr().out
    assert table.count("| drop-only |") == 2 and table.count("| families |") == 2


def test_refuses_a_dataset_of_another_object_in_one_line(tmp_path, capsys):
    cloth = tmp_path / "cloth.npz"
    data.save_dataset(data.synthetic("cloth", 10), cloth)
    assert _script().main(["--object", "rope", "--old-data", str(cloth), "--work", str(tmp_path / "w")]) == 2
    assert capsys.readouterr().err.strip() == f"error: {cloth} holds cloth configurations, not rope"
