"""experiments/cg_cap_proxy.py refuses bad caps before simulating anything."""

import pytest

from experiment_scripts import load_experiment


@pytest.mark.parametrize("argv", [["--caps", "20,x"], ["--caps", "0"], ["--n", "0"]])
def test_bad_caps_are_one_line_and_exit_2(tmp_path, capsys, argv):
    script = load_experiment("cg_cap_proxy")
    assert script.main(argv + ["--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:")
    assert not (tmp_path / "o").exists()
