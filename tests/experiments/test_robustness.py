"""The scene-robustness targets: each check passes on numbers that meet it and fails on numbers that miss it."""

import copy

from jaxtouch.experiments import robustness


def _doc(in_dist: float, held_out: float, worst: float) -> dict:
    def part(reduction):
        stat = {"mean": 0.05, "std": 0.0, "per_seed": [0.05]}
        return {"n_configs": 4, "families": {}, "error": {"estimator": [stat], "idw": [stat]},
                "reduction": {"estimator_vs_idw": [{"mean": reduction, "std": 0.0, "per_seed": [reduction]}]}}

    sym = {"budget": 10, "n_configs": 4, "seeds": 1, "worst_ratio": worst,
           "symmetries": [{"symmetry": "(i, j)", "estimator_ratio": 1.0, "estimator_error": 0.05, "idw_error": 0.1,
                           "reduction_vs_idw": 50.0, "proper": True}]}
    return {"objects": {"cloth": {"held_out_source": "data/cloth_edge.npz", "models": {},
                                  "ood": {"budgets": [10], "seeds": 1,
                                          "sets": {"in_distribution": part(in_dist), "held_out": part(held_out)}},
                                  "symmetry": sym},
                        "rope": {"skipped": "no held-out set"}}}


def test_targets_pass_when_met():
    results = robustness.checks(_doc(45.0, 36.0, 1.05))
    assert [passed for _, passed in results] == [True, True, True]


def test_each_target_fails_on_its_own_edited_number():
    assert [p for _, p in robustness.checks(_doc(39.9, 36.0, 1.05))] == [False, True, True]
    assert [p for _, p in robustness.checks(_doc(45.0, 34.9, 1.05))] == [True, False, True]
    assert [p for _, p in robustness.checks(_doc(45.0, 36.0, 1.11))] == [True, True, False]


def test_unmeasured_targets_say_so_and_the_section_renders():
    assert [p for _, p in robustness.checks(None)] == [None, None]
    doc = _doc(45.0, 36.0, 1.05)
    text = "\n".join(robustness.section(copy.deepcopy(doc)))
    assert "rope: not measured: no held-out set" in text
    assert "| 10 | 50.0 | 50.0 | +45.0 | 50.0 | 50.0 | +36.0 |" in text
    assert "at least 35 % below IDW (measured +36.0 %): yes" in text
