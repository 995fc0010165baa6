"""The CLI's one error boundary and the API's own checks (issue: harden every entry point).

Every expected failure is one stderr line `jaxtouch: error: ...` with exit status 2 (130 for
Ctrl-C, 143 for SIGTERM), nothing written; an unexpected exception keeps its traceback and
says it is a bug. The API raises the library's own errors for the same inputs.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import signal
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from robot_models import session_models

import jaxtouch
from jaxtouch.active import acquisition
from jaxtouch.cli import main
from jaxtouch.core import assets, checkpoint, data, mesh
from jaxtouch.core.errors import (
    CheckpointError,
    ConfigError,
    JaxtouchError,
    NonFiniteError,
    OutputError,
    Terminated,
    TouchesError,
)
from jaxtouch.core.objects import get_object
from jaxtouch.estimator.config import TrainConfig


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    return session_models(tmp_path_factory, objects=("cloth", "rope"))


@pytest.fixture(scope="module")
def model(models):
    return str(models["cloth"]["estimator"])


@pytest.fixture()
def touches(tmp_path):
    path = tmp_path / "touches.csv"
    path.write_text("vertex,x,y,z\n0,0.0,0.0,0.1\n19,0.7,0.0,0.1\n")
    return path


def run_cli(capsys, *argv):
    status = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jaxtouch: error: "), err
    return lines[0]


def entries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# ----------------------------------------------------------------- output paths, checked first


def test_evaluate_json_that_is_a_directory_fails_before_the_evaluation(tmp_path, capsys):
    status, out, err = run_cli(capsys, "evaluate", "--object", "rope", "--policies", "random", "--budget", 8,
                               "--n-configs", 1, "--seeds", 1, "--json", tmp_path)
    assert status == 2 and "is a directory" in one_error_line(err) and "--json" in err
    assert out == "", "the evaluation started before the output path was checked"


@pytest.mark.parametrize("where, message", [
    ("under a file", "is not a directory"),
    ("a directory", "is a directory"),
    ("wrong suffix", r"unknown format '\.stl'; use \.ply or \.obj"),
])
def test_reconstruct_output_path_is_checked_up_front(tmp_path, capsys, model, touches, where, message):
    (tmp_path / "plain").write_text("a regular file")
    (tmp_path / "folder.ply").mkdir()
    out = {"under a file": tmp_path / "plain" / "sub" / "m.ply", "a directory": tmp_path / "folder.ply",
           "wrong suffix": tmp_path / "m.stl"}[where]
    before = entries(tmp_path)
    status, stdout, err = run_cli(capsys, "reconstruct", "--model", model, "--touches", touches, "--out", out)
    assert status == 2 and stdout == ""
    assert re.search(message, one_error_line(err)), err
    assert entries(tmp_path) == before


def test_an_uncreatable_output_folder_is_one_line(tmp_path, capsys, model, touches):
    status, _, err = run_cli(capsys, "reconstruct", "--model", model, "--touches", touches,
                             "--out", "/proc/jaxtouch-no-such-dir/m.ply")
    assert status == 2 and "jaxtouch-no-such-dir" in one_error_line(err)


def test_train_out_that_is_a_file_fails_up_front(tmp_path, capsys):
    (tmp_path / "ck").write_text("")
    status, out, err = run_cli(capsys, "train", "--object", "rope", "--out", tmp_path / "ck", "--overwrite")
    assert status == 2 and "exists and is not a directory" in one_error_line(err) and out == ""


def test_simulate_refuses_a_non_npz_name_before_any_work(tmp_path, capsys):
    status, out, err = run_cli(capsys, "simulate", "--object", "rope", "--n", 2, "--out", tmp_path / "x.csv")
    assert status == 2 and "use .npz" in one_error_line(err) and out == ""
    assert entries(tmp_path) == []
    with pytest.raises(JaxtouchError, match="does not end in .npz"):
        data.save_dataset(data.synthetic("rope", 2), tmp_path / "x.csv")
    assert entries(tmp_path) == []


def test_simulate_bad_slots_print_no_progress_bar(tmp_path, capsys):
    status, _, err = run_cli(capsys, "simulate", "--object", "rope", "--n", 4, "--slots", "3:2", "--out", tmp_path / "x.npz")
    assert status == 2 and "--slots 3:2" in one_error_line(err)  # one line: no empty bar before it


def test_simulate_refuses_a_zero_mjx_iteration_cap_and_a_cap_for_c(tmp_path, capsys):
    status, _, err = run_cli(capsys, "simulate", "--object", "cloth", "--n", 2, "--mjx-iterations", 0,
                             "--out", tmp_path / "x.npz")
    assert status == 2 and "--mjx-iterations" in one_error_line(err)
    status, _, err = run_cli(capsys, "simulate", "--object", "cloth", "--n", 2, "--mjx-iterations", 20,
                             "--backend", "c", "--out", tmp_path / "x.npz")
    assert status == 2 and "use it with --backend mjx" in one_error_line(err)
    assert entries(tmp_path) == []


def test_simulate_hands_the_mjx_iteration_cap_to_the_simulation(tmp_path, capsys, monkeypatch):
    import jaxtouch.sim

    seen = {}

    def fake_simulate(object_name, n, seed, backend, *, config=None, **kwargs):
        seen.update(backend=backend, config=config)
        return data.synthetic(object_name, n)

    monkeypatch.setattr(jaxtouch.sim, "simulate", fake_simulate)
    status, _, _ = run_cli(capsys, "simulate", "--object", "cloth", "--n", 2, "--backend", "mjx",
                           "--mjx-iterations", 7, "--out", tmp_path / "x.npz")
    assert status == 0 and seen["backend"] == "mjx" and seen["config"].mjx_iterations == 7
    assert seen["config"].replace(mjx_iterations=20) == jaxtouch.sim.get_sim_config("cloth")


# ------------------------------------------------------------------ multi-file output, whole


def test_obj_and_sidecar_are_all_or_nothing(tmp_path, monkeypatch):
    spec = get_object("cloth")
    positions, variance = spec.grid_coords().repeat(2, axis=1)[:, :3], np.full(spec.n_vertices, 0.01)
    (tmp_path / "m.variance.csv").mkdir()  # the sidecar cannot be written: the OBJ must not appear either
    with pytest.raises(OutputError, match="is a directory"):
        mesh.export(tmp_path / "m.obj", spec, positions, variance)
    assert entries(tmp_path) == ["m.variance.csv"]
    (tmp_path / "m.variance.csv").rmdir()

    mesh.export(tmp_path / "m.obj", spec, positions, variance)  # old pair in place
    old = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    real_replace, calls = os.replace, []

    def failing_second_move(src, dst):
        calls.append(dst)
        if len(calls) == 4 and str(dst).endswith(".variance.csv"):  # 2 backups + the OBJ moved, then fail
            raise PermissionError(13, "Permission denied", str(dst))
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", failing_second_move)
    with pytest.raises(OutputError, match="Permission denied"):
        mesh.export(tmp_path / "m.obj", spec, positions + 1.0, variance)
    monkeypatch.undo()
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == old, "the old pair was not restored whole"


# ------------------------------------------------------------------ non-finite results


@pytest.mark.parametrize("command, out", [("reconstruct", "m.ply"), ("render", "v.png"), ("next-touch", "n.json")])
def test_huge_touch_positions_are_refused_with_the_limit(tmp_path, capsys, models, command, out):
    for value in ("3e38", "1e300", "-2e3"):
        bad = tmp_path / "t.csv"
        bad.write_text(f"vertex,x,y,z\n3,{value},0,0\n")
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no RuntimeWarning (overflow in a cast) on the way
            status, _, err = run_cli(capsys, command, "--model", models["cloth"]["estimator"], "--touches", bad,
                                     "--out", tmp_path / out, *([] if command == "reconstruct" else
                                                                ["--acquisition", models["cloth"]["acquisition"]]))
        line = one_error_line(err)
        assert status == 2 and "beyond the limit 1000" in line and "corrupt" not in line, err
        assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv"]


def poisoned(estimator):
    return dataclasses.replace(estimator, params=jax.tree_util.tree_map(lambda a: a * jnp.nan, estimator.params))


def test_a_non_finite_belief_is_never_returned_or_written(tmp_path, model):
    est = poisoned(jaxtouch.load(model))
    with pytest.raises(NonFiniteError, match="not finite"):
        est.reconstruct([0], [[0.0, 0.0, 0.1]])
    with pytest.raises(NonFiniteError, match="belief is not finite"):
        jaxtouch.next_touch(est, ([0], [[0.0, 0.0, 0.1]]), "variance")
    spec = est.spec
    nan_mesh = np.full((spec.n_vertices, 3), np.nan)
    with pytest.raises(NonFiniteError):
        mesh.export(tmp_path / "m.ply", spec, nan_mesh, np.zeros(spec.n_vertices))
    from jaxtouch.robot.render import render

    with pytest.raises(NonFiniteError):
        render(tmp_path / "v.png", spec, nan_mesh, np.zeros(spec.n_vertices))
    assert entries(tmp_path) == []


def test_corrupt_weights_are_named_as_such(tmp_path):
    params = {"w": np.array([[1.0, np.nan]], np.float32)}
    path = checkpoint.save(tmp_path / "ck", params, {"kind": "demo"})
    with pytest.raises(CheckpointError) as info:
        checkpoint.restore(path, jax.eval_shape(lambda: params))
    message = str(info.value)
    assert "NaN or infinite" in message and "['w']" in message and "expected" not in message


# ------------------------------------------------------------------ input types and ranges


@pytest.mark.parametrize("ids, positions, message", [
    ([0], [["0.1", "0", "0"]], "real numbers, got strings"),
    ([0], [[1j, 0, 0]], "real numbers, got complex"),
    (["0"], [[0, 0, 0]], "real numbers, got strings"),
    ([0], [[0, [1], 0]], "rectangular"),
])
def test_touch_values_of_the_wrong_type(model, ids, positions, message):
    with pytest.raises(TouchesError, match=message):
        jaxtouch.load(model).reconstruct(ids, positions)


def test_a_non_key_is_refused(model):
    est = jaxtouch.load(model)
    for key in ("abc", 3, np.zeros(3, np.float32)):
        with pytest.raises(ConfigError, match="PRNG key"):
            jaxtouch.next_touch(est, ([0], [[0.0, 0.0, 0.1]]), "random", key=key)


def test_time_limit_nan_is_refused(tmp_path, capsys):
    status, _, err = run_cli(capsys, "reproduce", "--preset", "tiny", "--out", tmp_path / "r", "--time-limit", "nan")
    assert status == 2 and "--time-limit must be a finite number > 0" in one_error_line(err)
    assert not (tmp_path / "r").exists()


def test_seeds_beyond_the_prng_range(tmp_path, capsys, model, touches):
    big = 10**20
    status, _, err = run_cli(capsys, "next-touch", "--model", model, "--touches", touches, "--policy", "random",
                             "--seed", big)
    assert status == 2 and one_error_line(err).startswith("jaxtouch: error: --seed must be an integer in 0..")
    status, _, err = run_cli(capsys, "simulate", "--object", "rope", "--n", 2, "--seed", big, "--out", tmp_path / "d.npz")
    assert status == 2 and "--seed" in one_error_line(err)
    from jaxtouch.sim import simulate

    with pytest.raises(ConfigError, match="seed"):
        simulate("rope", 2, seed=big)


@pytest.mark.parametrize("field, value", [("learning_rate", math.nan), ("learning_rate", -1.0), ("grad_clip", math.inf),
                                          ("seed", 2**40), ("final_lr_fraction", 2.0), ("steps", 0)])
def test_train_config_validates_at_once(field, value):
    with pytest.raises(ConfigError, match=field):
        TrainConfig(**{field: value})


@pytest.mark.parametrize("field, value", [("learning_rate", math.nan), ("epsilon", 1.5), ("rounds", 0),
                                          ("rank_weight", -1.0), ("budget", 0)])
def test_acquisition_train_config_validates_at_once(field, value):
    with pytest.raises(ConfigError, match=field):
        acquisition.AcquisitionTrainConfig(**{field: value})


def test_lr_nan_fails_before_training(tmp_path, capsys):
    dataset = data.save_dataset(data.synthetic("rope", 12, seed=3), tmp_path / "rope.npz")
    status, out, err = run_cli(capsys, "train", "--object", "rope", "--data", dataset, "--steps", 5, "--members", 1,
                               "--lr", "nan", "--out", tmp_path / "ck", "--no-progress", "--devices", "1")
    assert status == 2 and "--lr must be a finite number > 0, got nan" in one_error_line(err)
    assert not (tmp_path / "ck").exists() and not (tmp_path / ".ck.training").exists()


# ------------------------------------------------------------------ checkpoints for another object


def test_a_policy_for_another_object_is_refused(capsys, models, touches):
    status, _, err = run_cli(capsys, "next-touch", "--model", models["cloth"]["estimator"], "--touches", touches,
                             "--acquisition", models["rope"]["acquisition"])
    assert status == 2 and "for 'rope', not for 'cloth'" in one_error_line(err)


def test_shipped_policies_know_their_object(tmp_path, capsys, touches):
    status, _, err = run_cli(capsys, "next-touch", "--model", "cloth", "--touches", touches,
                             "--acquisition", assets.checkpoint_dir("rope", "acquisition"))
    assert status == 2 and "for 'rope', not for 'cloth'" in one_error_line(err)
    status, out, err = run_cli(capsys, "evaluate", "--object", "rope", "--policies", "learned", "--budget", 8,
                               "--n-configs", 1, "--seeds", 1, "--json", tmp_path / "r.json",
                               "--policy-checkpoint", assets.checkpoint_dir("cloth", "acquisition"))
    assert status == 2 and "for 'cloth', not for 'rope'" in one_error_line(err)
    assert not (tmp_path / "r.json").exists()


def test_an_old_checkpoint_without_an_object_field_is_judged_by_its_estimator(tmp_path):
    config = acquisition.AcquisitionConfig(hidden=(4,))
    path = acquisition.save(tmp_path / "acq", acquisition.init(jax.random.key(0), config), config,
                            meta={"estimator": "checkpoints/rope/xattn"})
    raw = json.loads((path / "config.json").read_text())
    assert "object" not in raw
    with pytest.raises(CheckpointError, match="for 'rope', not for 'cloth'"):
        acquisition.load(path, spec=get_object("cloth"))
    acquisition.load(path, spec=get_object("rope"))
    new = acquisition.save(tmp_path / "acq2", acquisition.init(jax.random.key(0), config), config, spec=get_object("rope"))
    raw = json.loads((new / "config.json").read_text())
    assert raw["object"] == "rope" and raw["grid_shape"] == [40, 1]


# ------------------------------------------------------------------ parser limits and OS errors on inputs


def test_a_directory_as_touches_file(tmp_path, capsys, model):
    status, _, err = run_cli(capsys, "reconstruct", "--model", model, "--touches", tmp_path, "--out", tmp_path / "m.ply")
    assert status == 2 and "is a directory" in one_error_line(err) and "not found" not in err


@pytest.mark.parametrize("name, text", [
    ("long.csv", "vertex,x,y,z\n1," + "9" * 200_000 + ",0,0\n"),
    ("deep.json", "[" * 200_000 + "]" * 200_000),
    ("deep_touches.json", '{"touches": [' + '{"a":' * 100_000 + "1" + "}" * 100_000 + "]}"),
], ids=["csv-field-limit", "deep-json", "deep-json-touch"])
def test_parser_limits_are_one_line(tmp_path, capsys, model, name, text):
    bad = tmp_path / name
    bad.write_text(text)
    status, _, err = run_cli(capsys, "reconstruct", "--model", model, "--touches", bad, "--out", tmp_path / "m.ply")
    assert status == 2 and str(bad) in one_error_line(err)
    assert not (tmp_path / "m.ply").exists()


# ------------------------------------------------------------------ interrupts and bugs


@pytest.mark.parametrize("raised, status, word", [(KeyboardInterrupt, 130, "interrupted"),
                                                  (Terminated, 143, "terminated")])
def test_interrupts_exit_130_and_143(monkeypatch, capsys, tmp_path, raised, status, word):
    from jaxtouch.cli import show_dataset

    def interrupted(args):
        raise raised()

    monkeypatch.setattr(show_dataset, "run", interrupted)
    got, out, err = run_cli(capsys, "show-dataset", "--data", "rope", "--out", tmp_path / "p.png")
    assert got == status and err.strip().splitlines() == [f"jaxtouch: {word}" + ("" if raised is KeyboardInterrupt else " (SIGTERM)")]
    assert signal.getsignal(signal.SIGINT) is not signal.SIG_IGN  # in-process: the handlers are restored


def test_a_real_sigterm_is_turned_into_exit_143(monkeypatch, capsys, tmp_path):
    from jaxtouch.cli import show_dataset

    previous_int, previous_term = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)

    class Unhandled(Exception):
        pass

    def not_handled_by_the_cli(signum, frame):  # without the CLI's own handler: fail, do not kill pytest
        raise Unhandled("SIGTERM reached the default handler")

    signal.signal(signal.SIGTERM, not_handled_by_the_cli)

    def sigterm_self(args):
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(1000):  # the handler raises at the next bytecode boundary
            pass
        return 0

    monkeypatch.setattr(show_dataset, "run", sigterm_self)
    try:
        got, _, err = run_cli(capsys, "show-dataset", "--data", "rope", "--out", tmp_path / "p.png")
    finally:
        signal.signal(signal.SIGINT, previous_int)
        signal.signal(signal.SIGTERM, previous_term)
    assert got == 143 and err.strip() == "jaxtouch: terminated (SIGTERM)"


def test_an_unexpected_exception_keeps_its_traceback_and_says_bug(monkeypatch, capsys, tmp_path):
    from jaxtouch.cli import show_dataset

    def broken(args):
        return 1 / 0

    monkeypatch.setattr(show_dataset, "run", broken)
    got, _, err = run_cli(capsys, "show-dataset", "--data", "rope", "--out", tmp_path / "p.png")
    assert got == 1 and "Traceback" in err and "ZeroDivisionError" in err
    assert err.strip().splitlines()[-1].startswith("jaxtouch: internal error: this is a bug")


def test_a_missing_dependency_is_one_line_naming_what_to_install(monkeypatch, capsys, tmp_path):
    """A host without MuJoCo (a GPU image whose site folder lacks it) gets the pinned install
    line, not a traceback; a missing jaxtouch module is still a bug."""
    import re as _re

    from jaxtouch import cli
    from jaxtouch.cli import render_vision

    def no_module(name):
        def run(args):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return run

    monkeypatch.setattr(render_vision, "run", no_module("mujoco"))
    got, _, err = run_cli(capsys, "render-vision", "--out", tmp_path / "v.npz")
    assert got == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("jaxtouch: error: this command needs MuJoCo") and cli.MUJOCO_STACK in err
    monkeypatch.setattr(render_vision, "run", no_module("trimesh"))
    got, _, err = run_cli(capsys, "render-vision", "--out", tmp_path / "v.npz")
    assert got == 2 and "'trimesh'" in err and "Traceback" not in err
    monkeypatch.setattr(render_vision, "run", no_module("jaxtouch.nowhere"))
    got, _, err = run_cli(capsys, "render-vision", "--out", tmp_path / "v.npz")
    assert got == 1 and "Traceback" in err and "internal error" in err
    # The message names exactly the stack pyproject.toml pins.
    pins = _re.findall(r'"((?:mujoco|mujoco-mjx|warp-lang)==[0-9.]+)"', (Path(__file__).parents[2] / "pyproject.toml").read_text())
    assert " ".join(pins) == cli.MUJOCO_STACK


def test_os_errors_on_paths_are_one_line(monkeypatch, capsys, tmp_path):
    from jaxtouch.cli import show_dataset

    def denied(args):
        raise PermissionError(13, "Permission denied", str(tmp_path / "x"))

    monkeypatch.setattr(show_dataset, "run", denied)
    got, _, err = run_cli(capsys, "show-dataset", "--data", "rope", "--out", tmp_path / "p.png")
    assert got == 2 and one_error_line(err) == f"jaxtouch: error: {tmp_path / 'x'}: Permission denied"
