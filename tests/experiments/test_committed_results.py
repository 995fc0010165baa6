"""The committed reports are what the project's renderer makes of the committed result files.

`results/paper/` (the full `paper` run) and `results/quick_report/` hold result JSON files and
the REPORT.md written from them. Rendering the report again from those files must give the same
text (only the generation stamp and the invocation's wall time may differ), so no number in a
committed report can have been typed in or left stale by a later change to the result files.
"""

from pathlib import Path

import pytest

from jaxtouch.experiments import report

ROOT = Path(__file__).resolve().parents[2] / "results"


def _rendered(results_dir: Path) -> str:
    # The run information write_report adds, minus the stamp of the invocation.
    run_info = {"training_rows": report.training_times(results_dir),
                "figures": [k for k, (rel, _) in report.FIGURES.items() if (results_dir / rel).is_file()]}
    return report.render(report.read_all(results_dir), run_info)


def _lines(text: str, stop: str | None = None) -> list[str]:
    out = []
    for line in text.splitlines():
        if stop is not None and line.startswith(stop):
            break
        if not (line.startswith("Preset: ") or line.startswith("This invocation's wall time")):
            out.append(line)
    while out and not out[-1].strip():
        out.pop()
    return out


def test_paper_report_is_rendered_from_its_result_files():
    committed = (ROOT / "paper" / "REPORT.md").read_text()
    assert _lines(_rendered(ROOT / "paper")) == _lines(committed)


# Parts of the committed `paper` run still being computed (their rollouts resume from the
# chunk caches in results/paper/.partial/). Empty once the run is complete.
PENDING: set[str] = set()
PENDING_SENSITIVITY: set[str] = set()   # sensitivity-table columns still running


def test_paper_run_is_complete_at_the_papers_sizes_but_for_its_pending_parts():
    results = report.read_all(ROOT / "paper")
    names = ("table1", "ablation", "softbody", "active_cloth", "active_rope", "active_softbody",
             "occlusion", "sensitivity", "robustness", "qualitative", "vision")
    missing = {n for n in names if not results.get(n)}
    assert missing == PENDING, f"missing {sorted(missing)}; pending {sorted(PENDING)}"
    assert {results[n].get("preset") for n in names if n not in PENDING} == {"paper"}
    text = (ROOT / "paper" / "REPORT.md").read_text()
    assert f"{len(PENDING)} not measured" in text and "not measured yet" not in text
    for figure in ("qualitative.png", "active_budget.png", "occlusion.png"):
        assert (ROOT / "paper" / "figures" / figure).stat().st_size > 10_000


def test_paper_runs_sensitivity_table_runs_every_policy_but_its_pending_ones():
    from jaxtouch.experiments import sensitivity

    doc = report.read_all(ROOT / "paper")["sensitivity"]
    assert set(doc["policy_names"]) == set(sensitivity.POLICIES) - PENDING_SENSITIVITY
    assert set(doc["objects"]) == {"cloth", "rope", "softbody"}
    for name in PENDING_SENSITIVITY:     # what a resumed run starts from
        cached = list((ROOT / "paper" / ".partial").glob(f"paper-sensitivity_*-{name}-200x10-*"))
        assert {c.name.split("-")[1] for c in cached} >= {"sensitivity_rope", "sensitivity_softbody"}


def test_paper_runs_vision_caches_hold_every_rollout():
    # What the report's vision numbers read: 187 eligible configurations x 10 seeds in chunks
    # of 64 for the cheap policies, x 3 seeds in chunks of 8 for the oracle.
    caches = {c.name.split("-")[2]: c for c in (ROOT / "paper" / ".partial").glob("paper-vision_cloth-*")}
    assert set(caches) == {"random", "touch_only", "learned", "oracle"}
    for name in ("random", "touch_only", "learned"):
        assert len(list(caches[name].glob("chunk*.npz"))) == -(-1870 // 64)
    assert len(list(caches["oracle"].glob("chunk*.npz"))) == -(-561 // 8)
    doc = report.read_all(ROOT / "paper")["vision"]
    assert doc["preset"] == "paper"


@pytest.mark.parametrize("obj,chunks", [("cloth", 75), ("rope", 75), ("softbody", 75)])
def test_paper_run_exact_oracle_caches_hold_every_rollout(obj, chunks):
    # 200 test configurations x 3 seeds in chunks of 8: what the report's oracle numbers read.
    (cache,) = (ROOT / "paper" / ".partial").glob(f"paper-active_{obj}-oracle-200x3-c8-*")
    assert len(list(cache.glob("chunk*.npz"))) == chunks


def test_quick_report_numbers_are_rendered_from_its_result_files():
    # Its run-time table predates the machine column; every number and verdict above it is compared.
    committed = (ROOT / "quick_report" / "REPORT.md").read_text()
    assert _lines(_rendered(ROOT / "quick_report"), "## Run time") == _lines(committed, "## Run time")


def test_gp_variants_fitted_row_is_table1s_and_the_variants_are_what_they_say():
    # experiments/gp_variants.py scored the paper run's Table I touch sets again: its `gpis`
    # (fitted) row must be the run's own table1, and each variant the stated change of the fit.
    import json

    import numpy as np

    variants = json.loads((ROOT / "gp_variants" / "gp_variants.json").read_text())
    table1 = json.loads((ROOT / "paper" / "table1.json").read_text())
    g = variants.get("grid_gp", "gpis")               # the grid GP's name in the run's table1
    for obj in ("cloth", "rope"):
        ours, ref = variants["objects"][obj], table1["objects"][obj]
        for method in ("estimator", g, "idw"):
            np.testing.assert_allclose([e["mean"] for e in ours["error"][method]],
                                       [e["mean"] for e in ref["error"][method]], atol=1e-6)
        hp = {n: np.asarray(h["lengthscale"]) for n, h in ours["hyperparameters"].items()}
        np.testing.assert_allclose(hp[f"{g}_smooth3"], 3 * hp[g], rtol=1e-6)
        np.testing.assert_allclose(hp[f"{g}_rough3"], hp[g] / 3, rtol=1e-6)
        assert np.ptp(hp[f"{g}_shared"]) == 0 and np.allclose(hp[f"{g}_initial"], 0.3)
