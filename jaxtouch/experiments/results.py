"""Result files: every experiment writes `<name>.json` (+ `<name>.csv`, long format) here.

The JSON is the source of truth that the tables, figures and report read; the CSV holds
the same per-seed numbers, one row per measurement, for spreadsheets and pandas. Both are
written atomically, so a crashed experiment leaves its previous result (or nothing), never
half a file. A result records the preset that produced it; `is_current` lets the
reproduce command skip a finished piece only when it was made by the same preset.

Summary statistics over seeds are mean and sample standard deviation (ddof=1; 0 for one
seed) of the per-seed values.
"""

from __future__ import annotations

import csv
import json
import math
import os
import platform
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from jaxtouch.core.errors import JaxtouchError
from jaxtouch.core.fileio import atomic_path

RESULT_VERSION = 1
"""Bumped when the JSON layout changes; older results are recomputed, not misread."""


class ResultError(JaxtouchError):
    """A result file is missing or was not written by this version of the experiments."""


def mean_std(per_seed: Sequence[float] | np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean and sample std (ddof=1, zero for a single seed) over `axis`."""
    x = np.asarray(per_seed, np.float64)
    n = x.shape[axis]
    mean = x.mean(axis=axis)
    std = x.std(axis=axis, ddof=1) if n > 1 else np.zeros_like(mean)
    return mean, std


def stat(per_seed: Sequence[float] | np.ndarray) -> dict[str, Any]:
    """{'mean', 'std', 'per_seed'} of one measured quantity (per_seed over seeds)."""
    x = np.asarray(per_seed, np.float64).reshape(-1)
    mean, std = mean_std(x)
    return {"mean": float(mean), "std": float(std), "per_seed": [float(v) for v in x]}


def _jsonable(x):
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def result_path(out_dir: str | os.PathLike, name: str, suffix: str = ".json") -> Path:
    return Path(out_dir) / f"{name}{suffix}"


def write_result(
    out_dir: str | os.PathLike,
    name: str,
    payload: Mapping[str, Any],
    rows: Iterable[Mapping[str, Any]] = (),
    *,
    preset: str,
) -> Path:
    """Write `<out_dir>/<name>.json` (payload + bookkeeping) and `<name>.csv` (rows).

    Args:
      out_dir: the results directory.
      name: experiment name, e.g. 'table1'.
      payload: the experiment's numbers (numpy arrays and scalars are converted).
      rows: long-format records, one per measurement; all share the first row's keys.
      preset: the preset that produced it (recorded, checked by `is_current`).

    Returns:
      The JSON path.
    """
    doc = {"experiment": name, "result_version": RESULT_VERSION, "preset": preset, **payload}
    rows = list(rows)
    json_path = result_path(out_dir, name)
    if rows:
        with atomic_path(result_path(out_dir, name, ".csv")) as tmp:
            with open(tmp, "w", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=list(rows[0]))
                writer.writeheader()
                for row in rows:
                    writer.writerow({k: _jsonable(v) for k, v in row.items()})
    with atomic_path(json_path) as tmp:
        tmp.write_text(json.dumps(_jsonable(doc), indent=1) + "\n")
    return json_path


def read_result(out_dir: str | os.PathLike, name: str) -> dict[str, Any]:
    """The JSON of experiment `name`; ResultError if it is missing or of another version."""
    path = result_path(out_dir, name)
    if not path.is_file():
        raise ResultError(f"result {path} not found (run `jaxtouch reproduce --only {name}` first)")
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ResultError(f"{path}: not valid JSON ({e})") from None
    if doc.get("result_version") != RESULT_VERSION:
        raise ResultError(f"{path}: result version {doc.get('result_version')}, expected {RESULT_VERSION}")
    return doc


def maybe_read(out_dir: str | os.PathLike, name: str) -> dict[str, Any] | None:
    """The JSON of `name`, or None when it is not there (an experiment not run yet)."""
    try:
        return read_result(out_dir, name)
    except ResultError:
        return None


def is_current(out_dir: str | os.PathLike, name: str, preset: str) -> bool:
    """True when `name`'s result exists, is readable, and was made by `preset`."""
    doc = maybe_read(out_dir, name)
    return doc is not None and doc.get("preset") == preset


def machine() -> str:
    """The machine a result was computed on: host, first device, CPU cores, jax version."""
    import jax

    device = jax.devices()[0]
    # A CPU device's kind is just "cpu": name the platform once ("CPU only"), a card by its kind.
    what = "CPU only" if device.platform == "cpu" else f"{device.platform} {device.device_kind}"
    return f"{platform.node() or 'unknown host'}: {what}, {os.cpu_count()} CPU cores, jax {jax.__version__}"
