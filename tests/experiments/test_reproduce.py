"""End to end: the tiny preset (synthetic data, tiny models trained here) through the whole
reproduce pipeline, the report, skipping finished parts, and the CLI's errors."""

from __future__ import annotations

import json
import re

import pytest

from jaxtouch.cli import main
from jaxtouch.core.errors import UnknownNameError
from jaxtouch.experiments.presets import get_preset
from jaxtouch.experiments.reproduce import build_parts, reproduce, select

SECTIONS = (
    "## Verdict rule", "## Summary", "## What a seed is", "## Table I", "## Ablation", "## Soft body",
    "## Table II", "## Active sensing on rope and soft body", "## Occlusion", "## Scene robustness", "## Vision available", "## Figures",
    "## Run time",
)
RESULTS = ("table1", "ablation", "softbody", "active_cloth", "active_rope", "active_softbody", "occlusion",
           "robustness", "qualitative")


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    lines: list[str] = []
    report = reproduce(get_preset("tiny"), out, log=lines.append)
    return out, report, lines


@pytest.mark.slow
def test_tiny_preset_writes_a_full_report(tiny_run):
    out, report, lines = tiny_run
    assert report == out / "REPORT.md"
    text = report.read_text()
    for section in SECTIONS:
        assert section in text, section
    for name in RESULTS:
        doc = json.loads((out / f"{name}.json").read_text())
        assert doc["preset"] == "tiny"
    for png in ("qualitative", "active_budget", "occlusion"):
        assert (out / "figures" / f"{png}.png").stat().st_size > 10_000
        assert f"(figures/{png}.png)" in text
    # Every claim but the vision one (a separate experiment) is measured.
    verdicts = re.findall(r"verdict: \*\*(.+?)\*\*", text)
    assert len(verdicts) >= 15
    assert verdicts.count("not measured") == 1
    assert "| — |" not in text.split("## Vision available")[0]
    assert all(re.match(r"\[ *\d+\.\d+s\]", line) for line in lines)    # progress with elapsed time
    # The preset's oracle scores a random subset of candidates, so its acquisitions' targets do too.
    for obj in ("cloth", "softbody"):
        meta = json.loads((out / "checkpoints" / obj / "acquisition" / "config.json").read_text())
        assert meta["train_config"]["oracle_candidates"] == get_preset("tiny").oracle_sampled_candidates


@pytest.mark.slow
def test_rerun_skips_finished_parts(tiny_run):
    out, _, _ = tiny_run
    before = (out / "table1.json").read_text()
    lines: list[str] = []
    reproduce(get_preset("tiny"), out, log=lines.append)
    skipped = [line for line in lines if "done already, skipped" in line]
    assert len(skipped) == len(build_parts(get_preset("tiny"))) - 2          # all but figures and report
    assert (out / "table1.json").read_text() == before


@pytest.mark.slow
def test_a_split_run_assembles_the_same_result(tiny_run, tmp_path):
    """experiments/split_rollouts.py rolls out some policies into the chunk caches (the oracle on
    one machine); the plain part then assembles the result from them (the cheap policies on
    another): the same numbers as the run in one piece, the cached rollouts not recomputed."""
    import shutil

    from experiment_scripts import load_experiment

    out, _, _ = tiny_run
    shutil.copytree(out / "checkpoints", tmp_path / "checkpoints")
    split = load_experiment("split_rollouts")
    assert split.main(["--preset", "tiny", "--out", str(tmp_path), "active:rope:oracle+learned"]) == 0
    assert {p.name.split("-")[2] for p in (tmp_path / ".partial").iterdir()} == {"oracle", "learned"}
    assert split.main(["--preset", "tiny", "--out", str(tmp_path), "active:rope:nonsense"]) == 2
    # The sensitivity table's regimes split the same way (its oracle alone here: 4 regimes).
    assert split.main(["--preset", "tiny", "--out", str(tmp_path), "sensitivity:rope:oracle"]) == 0
    regimes = [p.name for p in (tmp_path / ".partial").iterdir() if "sensitivity_rope" in p.name]
    assert len(regimes) == 4 and all("-oracle-" in name for name in regimes)
    assert split.main(["--preset", "tiny", "--out", str(tmp_path), "sensitivity:rope:nonsense"]) == 2
    lines: list[str] = []
    reproduce(get_preset("tiny"), tmp_path, only=["active_rope"], log=lines.append)
    assert any("oracle done in 0.0s" in line for line in lines)

    def measured(doc):                                   # the payload less wall times and host
        if isinstance(doc, dict):
            return {k: measured(v) for k, v in doc.items() if k not in ("seconds", "machine", "path")}
        return [measured(v) for v in doc] if isinstance(doc, list) else doc

    def read(d):
        return measured(json.loads((d / "active_rope.json").read_text()))

    assert read(tmp_path) == read(out)


def test_select_parts_by_name_and_group():
    parts = build_parts(get_preset("paper"))
    assert [p.name for p in select(parts, ["table1", "report"])] == ["table1", "report"]
    assert all(p.group == "train" for p in select(parts, ["train"]))
    assert "train-cloth-deepsets" in [p.name for p in select(parts, ["train"])]
    with pytest.raises(UnknownNameError, match="unknown part"):
        select(parts, ["tabel1"])
    assert not any(p.group == "train" for p in build_parts(get_preset("quick")))


def test_protocol_preset_is_paper_without_training():
    import dataclasses

    paper, protocol = get_preset("paper"), get_preset("protocol")
    assert not protocol.train and not any(p.group == "train" for p in build_parts(protocol))
    assert dataclasses.replace(protocol, name="paper", train=True) == paper
    assert [p.name for p in build_parts(protocol)] == [p.name for p in build_parts(paper) if p.group != "train"]


def test_cli_errors(tmp_path, capsys):
    assert main(["reproduce", "--preset", "nope", "--out", str(tmp_path)]) == 2
    assert "jaxtouch: error: unknown preset 'nope'" in capsys.readouterr().err
    assert main(["reproduce", "--preset", "quick", "--out", str(tmp_path), "--only", "tabel1"]) == 2
    assert main(["reproduce", "--preset", "paper", "--out", str(tmp_path), "--list"]) == 0
    assert "acquisition-softbody" in capsys.readouterr().out


def test_report_alone_from_no_results(tmp_path):
    """The report part reads whatever results exist; with none, every claim is 'not measured'."""
    report = reproduce(get_preset("quick"), tmp_path, only=["figures", "report"], log=lambda _: None)
    text = report.read_text()
    assert "not measured" in text and "## Table II" in text
    assert not list(tmp_path.glob("*.json"))


def test_a_part_with_missing_input_fails_alone(tmp_path, monkeypatch):
    """A dataset or checkpoint that is not there fails its part with a clear error; the
    other parts still run and the report is written, marking it not measured."""
    from jaxtouch.core.errors import DatasetError, JaxtouchError
    from jaxtouch.experiments.assets import Assets

    def missing(self, obj):
        raise DatasetError(f"dataset file not found: data/{obj}.npz")

    monkeypatch.setattr(Assets, "dataset", missing)
    with pytest.raises(JaxtouchError, match=r"1 part\(s\) failed: softbody \(dataset file not found"):
        reproduce(get_preset("quick"), tmp_path, only=["softbody", "report"], log=lambda _: None)
    text = (tmp_path / "REPORT.md").read_text()
    assert "Soft body: +71 to +80% vs GPIS | not measured" in text
    # No figures part ran, so the report links no picture that is not there.
    assert "](figures/" not in text and "Not drawn in this directory" in text


def test_device_out_of_memory_stops_with_one_line(tmp_path, monkeypatch, capsys):
    """XLA failing to allocate (the paper preset's batches on a small machine) ends the run
    with one clear line and exit 2, naming the part; any other error is not swallowed."""
    import jax

    from jaxtouch.experiments.assets import Assets

    def oom(self, obj):
        raise jax.errors.JaxRuntimeError("RESOURCE_EXHAUSTED: Out of memory allocating 30719454136 bytes.\nmore")

    monkeypatch.setattr(Assets, "dataset", oom)
    assert main(["reproduce", "--preset", "quick", "--out", str(tmp_path), "--only", "softbody,report"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("jaxtouch: error: softbody: the device ran out of memory")
    assert "Out of memory allocating 30719454136 bytes" in err and "--preset quick" in err
    assert not (tmp_path / "softbody.json").exists()

    def other(self, obj):
        raise jax.errors.JaxRuntimeError("INTERNAL: something else")

    monkeypatch.setattr(Assets, "dataset", other)
    with pytest.raises(jax.errors.JaxRuntimeError, match="INTERNAL"):
        reproduce(get_preset("quick"), tmp_path, only=["softbody"], log=lambda _: None)
