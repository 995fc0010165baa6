"""The sensitivity table at tiny size: shipped rope models, 2 configurations, one seed."""

import json

import numpy as np
import pytest

from jaxtouch.core.errors import JaxtouchError
from jaxtouch.experiments import report, sensitivity
from jaxtouch.experiments.assets import Assets
from jaxtouch.experiments.presets import ReproduceConfig
from jaxtouch.experiments.results import write_result


def test_extent_is_the_median_largest_bounding_box_side():
    a = np.zeros((3, 4, 3))
    a[0, 1] = [0.5, 0.1, 0.0]      # largest side 0.5
    a[1, 1] = [0.1, 0.2, 0.3]      # 0.3
    a[2, 1] = [0.0, -1.0, 0.0]     # 1.0
    assert sensitivity.extent(a) == pytest.approx(0.5)
    with pytest.raises(JaxtouchError):
        sensitivity.extent(np.zeros((0, 4, 3)))


TINY = ReproduceConfig(name="sens-tiny", data="shipped", train=False, active_objects=("rope",),
                       policies=("random", "oracle"), active_configs=2, active_seeds=1,
                       oracle_configs=2, oracle_seeds=1, sensitivity_oracle_size=(1, 1),
                       oracle_sampled_candidates=4, oracle_draws=1, batch_size=2, oracle_batch_size=1)
TINY_REGIMES = (sensitivity.Regime(3, 0.01), sensitivity.Regime(3, 0.02), sensitivity.Regime(5, 0.02))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("sensitivity")
    payload, rows = sensitivity.run_sensitivity(Assets(TINY, out, log=lambda line: None), regimes=TINY_REGIMES)
    return out, payload, rows


def test_sensitivity_grid_is_paired_and_rendered(tiny):
    out, payload, rows = tiny
    rope = payload["objects"]["rope"]
    assert [r["name"] for r in rope["regimes"]] == ["3 initial, sigma 1%", "3 initial, sigma 2%", "5 initial, sigma 2%"]
    size = rope["extent_m"]
    for reg in rope["regimes"]:
        assert reg["sigma_m"] == pytest.approx(reg["sigma_fraction"] * size)
        # Random against itself is exactly 0; budgets not above the initial touches are not reported.
        for j, k in enumerate(rope["budgets"]):
            cell = reg["reduction_vs_random"]["random"][j]
            assert (cell is None) == (k <= reg["initial"])
            if cell is not None:
                assert cell["mean"] == 0.0
        # The table's own oracle size caps the active experiment's (2 configurations here).
        assert reg["policies"]["oracle"]["n_configs"] == 1 and reg["policies"]["random"]["n_configs"] == 2
    # More noise, larger error for random at the same initial touches and keys of their own.
    low, high = rope["regimes"][0]["random_error"][-1]["mean"], rope["regimes"][1]["random_error"][-1]["mean"]
    assert high > low
    assert {r["regime"] for r in rows} == {r["name"] for r in rope["regimes"]}
    write_result(out, "sensitivity", payload, rows, preset="sens-tiny")
    text = report.render(report.read_all(out))
    section = text.split("## Sensitivity")[1].split("\n## ")[0]
    assert "### rope" in section and "5 initial, sigma 2%" in section and "oracle" in section
    assert "Not run" in report.render({}).split("## Sensitivity")[1].split("\n## ")[0]
    assert json.loads((out / "sensitivity.json").read_text())["preset"] == "sens-tiny"


def test_the_table_names_each_gp_policy_as_table_ii_does(tiny):
    # 'gpis' is Table II's GP (the GPIS variance, after Yi 2016); 'gp' the GP over the grid's variance.
    import copy

    _, payload, _ = tiny
    doc = copy.deepcopy(payload)
    doc["policy_names"] = ["random", "gpis", "gp", "oracle"]
    for reg in doc["objects"]["rope"]["regimes"]:
        for name in ("gpis", "gp"):
            reg["reduction_vs_random"][name] = reg["reduction_vs_random"]["oracle"]
            reg["policies"][name] = reg["policies"]["random"]
    header = next(line for line in sensitivity.table(doc).splitlines() if line.startswith("| regime"))
    assert header.split(" | ")[4:] == ["GPIS variance (Yi 2016)", "GP over the grid (variance)", "oracle |"]
    assert sensitivity.POLICIES[:3] == ("random", "gpis", "gp")


def test_the_preset_names_the_sensitivity_objects_and_policies(tmp_path):
    config = ReproduceConfig(name="sens-pick", data="shipped", train=False, active_objects=("cloth", "rope"),
                             policies=("random", "oracle"), sensitivity_objects=("rope",),
                             sensitivity_policies=("random",), active_configs=1, active_seeds=1, batch_size=1)
    payload, _ = sensitivity.run_sensitivity(Assets(config, tmp_path, log=lambda line: None),
                                             regimes=(sensitivity.Regime(3, 0.02),))
    assert list(payload["objects"]) == ["rope"] and payload["policy_names"] == ["random"]
    with pytest.raises(JaxtouchError, match="unknown policies"):
        ReproduceConfig(name="sens-bad", sensitivity_policies=("psychic",))


def test_a_split_sensitivity_run_assembles_the_same_table(tiny, tmp_path):
    """The oracle's regimes rolled out alone (as on a GPU), the rest then assembled (as on a CPU):
    the same table as the run in one piece, the cached rollouts not recomputed."""
    out, payload, _ = tiny
    config, regimes = TINY, TINY_REGIMES
    assets = Assets(config, tmp_path, log=lambda line: None)
    assert sensitivity.run_sensitivity(assets, regimes=regimes, rollouts_only=("oracle",)) is None
    assert {p.name.split("-")[5] for p in (tmp_path / ".partial").iterdir()} == {"oracle"}
    with pytest.raises(JaxtouchError, match="not in the table"):
        sensitivity.run_sensitivity(assets, regimes=regimes, rollouts_only=("psychic",))
    chunks = {f: f.stat().st_mtime_ns for f in (tmp_path / ".partial").rglob("*.npz")}
    assert chunks
    split, _ = sensitivity.run_sensitivity(Assets(config, tmp_path, log=lambda line: None), regimes=regimes)
    assert {f: f.stat().st_mtime_ns for f in chunks} == chunks          # read, not rewritten

    def measured(doc):                                   # the payload less wall times and provenance
        if isinstance(doc, dict):
            return {k: measured(v) for k, v in doc.items() if k not in ("seconds", "rollouts")}
        return [measured(v) for v in doc] if isinstance(doc, list) else doc

    assert measured(split) == measured(payload)
