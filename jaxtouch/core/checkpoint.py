"""Checkpoints that rebuild themselves: orbax pytrees with a `config.json` beside them.

A checkpoint is a directory:

    config.json      {"format_version": 1, "kind": ..., ...}: everything needed to rebuild
                     the abstract pytree (model config, train config, metadata)
    params/          orbax StandardCheckpointer tree of the parameters
    <item>/          optional further trees, e.g. `opt_state/` of a resumable training run

The helpers are generic (any pytree, any JSON config), so estimator checkpoints and the
acquisition policy's checkpoints share them. Restoring needs the path and an abstract
tree (`jax.eval_shape` of the init that built it); callers rebuild that from config.json.
Every failure a user can cause (missing, truncated or mismatched files) raises
`CheckpointError` with one line.

Example:
    >>> import tempfile
    >>> params = {"w": np.ones((2, 3), np.float32), "b": np.zeros(3, np.float32)}
    >>> path = save(Path(tempfile.mkdtemp()) / "ck", params, {"kind": "demo"})
    >>> read_config(path)["kind"]
    'demo'
    >>> restored = restore(path, jax.eval_shape(lambda: params))
    >>> restored["w"].shape, restored["b"].dtype
    ((2, 3), dtype('float32'))
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
from pathlib import Path
from typing import Any

import jax
import numpy as np

from jaxtouch.core.errors import CheckpointError
from jaxtouch.core.fileio import atomic_path

FORMAT_VERSION = 1
CONFIG_FILE = "config.json"


def _checkpointer():
    import orbax.checkpoint as ocp

    return ocp.StandardCheckpointer()


@contextlib.contextmanager
def _quiet_restore():
    """Keep a failed restore's aftermath off stderr: the CheckpointError says what failed.

    On a corrupt tree orbax logs its parse failures through absl (before the error is raised),
    and the reads still in flight when it gives up complete later, on threads, against its
    closed event loop: each prints a "RuntimeError: Event loop is closed" traceback through
    sys.unraisablehook. Both are silenced here (that exact RuntimeError only, from then on);
    every other unraisable exception still reaches the previous hook.
    """
    absl = logging.getLogger("absl")
    level = absl.level
    absl.setLevel(logging.CRITICAL)
    previous = sys.unraisablehook
    if not getattr(previous, "_jaxtouch_filter", False):
        sys.unraisablehook = _closed_loop_filter(previous)
    try:
        yield
    finally:
        absl.setLevel(level)
    # Only after a successful restore (after a failure the stray callbacks may still come).
    if getattr(sys.unraisablehook, "_jaxtouch_filter", False):
        sys.unraisablehook = previous


def _closed_loop_filter(previous):
    def hook(unraisable):
        exc = unraisable.exc_value
        if isinstance(exc, RuntimeError) and str(exc) == "Event loop is closed":
            return
        previous(unraisable)

    hook._jaxtouch_filter = True
    return hook


def _write_tree(path: Path, tree) -> None:
    with _checkpointer() as ckptr:
        ckptr.save(path.resolve(), tree)
        ckptr.wait_until_finished()


def save(
    path: str | os.PathLike,
    params,
    config: dict[str, Any],
    *,
    items: dict[str, Any] | None = None,
    files: dict[str, str | bytes] | None = None,
) -> Path:
    """Write a checkpoint directory atomically: `config.json`, `params/`, `items` and `files`.

    Args:
      path: checkpoint directory; replaced as a whole if it exists.
      params: parameter pytree (arrays).
      config: JSON-serialisable dict; `format_version` is added.
      items: further named pytrees (e.g. {"opt_state": ...}), each stored in its own folder.
      files: further plain files by name (e.g. {"metrics.csv": text}), written in the same
        atomic step so the directory is complete or absent.

    Returns:
      The checkpoint path.
    """
    path = Path(path)
    config = {"format_version": FORMAT_VERSION, **config}
    text = json.dumps(config, indent=2, sort_keys=True)
    with atomic_path(path, directory=True) as tmp:
        (tmp / CONFIG_FILE).write_text(text + "\n")
        _write_tree(tmp / "params", params)
        for name, tree in (items or {}).items():
            _write_tree(tmp / name, tree)
        for name, content in (files or {}).items():
            mode = "wb" if isinstance(content, bytes) else "w"
            with open(tmp / name, mode) as f:
                f.write(content)
    return path


def read_config(path: str | os.PathLike) -> dict[str, Any]:
    """The checkpoint's config.json, checked for presence, JSON validity and format version."""
    path = Path(path)
    if not path.is_dir():
        raise CheckpointError(f"checkpoint not found: {path} is not a directory")
    file = path / CONFIG_FILE
    if not file.is_file():
        raise CheckpointError(f"{path}: no {CONFIG_FILE} (not a jaxtouch checkpoint?)")
    try:
        config = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError, ValueError) as e:
        why = str(e) if isinstance(e, json.JSONDecodeError) else "nested too deeply" if isinstance(e, RecursionError) else type(e).__name__
        raise CheckpointError(f"{file}: corrupt JSON ({why})") from None
    except OSError as e:
        raise CheckpointError(f"{file}: cannot read ({e.strerror or type(e).__name__})") from None
    if not isinstance(config, dict):
        raise CheckpointError(f"{file}: expected a JSON object")
    version = config.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format version {version!r}, this jaxtouch reads {FORMAT_VERSION}")
    return config


def first_difference(saved: dict[str, Any], identity: dict[str, Any]) -> str | None:
    """The first key of `identity` whose value differs (as JSON) in `saved`, a saved state's
    config; None when the state was made by the same run and may be resumed."""
    for key in identity:
        if json.dumps(saved.get(key), sort_keys=True) != json.dumps(identity[key], sort_keys=True):
            return key
    return None


def restore(path: str | os.PathLike, abstract_params, *, item: str = "params"):
    """Restore the pytree `item` of a checkpoint into the structure of `abstract_params`.

    Args:
      path: checkpoint directory.
      abstract_params: pytree of jax.ShapeDtypeStruct (from jax.eval_shape) or arrays.
      item: which stored tree ('params', 'opt_state', ...).

    Returns:
      The restored pytree, with the shapes and dtypes of `abstract_params`.

    Raises:
      CheckpointError: missing folder, truncated or corrupt files, or a tree that does not
        match `abstract_params` (another model config).
    """
    path = Path(path)
    tree_dir = path / item
    if not tree_dir.is_dir():
        raise CheckpointError(f"{path}: missing {item}/ (incomplete checkpoint)")
    abstract = jax.tree_util.tree_map(
        lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype) if not isinstance(x, jax.ShapeDtypeStruct) else x,
        abstract_params)
    try:
        with _quiet_restore(), _checkpointer() as ckptr:
            _check_stored_shapes(path, item, ckptr, tree_dir, abstract)
            tree = ckptr.restore(tree_dir.resolve(), abstract)
    except CheckpointError:
        raise
    except Exception as e:  # orbax raises many types (ValueError, KeyError, tensorstore errors)
        reason = str(e).strip().splitlines()[0][:200] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"{path}: cannot restore {item}/ ({type(e).__name__}: {reason})") from None
    _check_structure(path, item, tree, abstract)
    return tree


def _check_stored_shapes(path: Path, item: str, ckptr, tree_dir: Path, abstract) -> None:
    """Compare the stored arrays' names and shapes (orbax metadata) with `abstract` before restoring.

    A restore into other shapes fails inside orbax's asynchronous reads, and their callbacks
    then print tracebacks ("Event loop is closed") after the error is raised; checking first
    keeps the error to one line. Metadata that cannot be read, or names that do not line up
    (another pytree representation), are left to the restore itself.
    """
    try:
        meta = ckptr.metadata(tree_dir.resolve())
        meta = getattr(meta, "item_metadata", meta)
        stored = {jax.tree_util.keystr(k): tuple(v.shape)
                  for k, v in jax.tree_util.tree_leaves_with_path(meta) if hasattr(v, "shape")}
    except Exception:  # noqa: BLE001 (old or partial metadata: the restore reports it)
        return
    wanted = {jax.tree_util.keystr(k): tuple(v.shape) for k, v in jax.tree_util.tree_leaves_with_path(abstract)}
    if set(stored) != set(wanted):
        return
    for key in sorted(wanted):
        if stored[key] != wanted[key]:
            raise CheckpointError(f"{path}: {item}/ holds an array of shape {stored[key]} at {key} "
                                  f"where its config describes {wanted[key]}")


def _check_structure(path: Path, item: str, tree, abstract) -> None:
    got = jax.tree_util.tree_structure(tree)
    want = jax.tree_util.tree_structure(abstract)
    if got != want:
        raise CheckpointError(f"{path}: {item}/ has a different tree structure than its config describes")
    leaves = jax.tree_util.tree_leaves_with_path(tree)
    for (key, x), a in zip(leaves, jax.tree_util.tree_leaves(abstract)):
        where = jax.tree_util.keystr(key)
        if x.shape != a.shape:
            raise CheckpointError(f"{path}: {item}/ holds an array of shape {x.shape} at {where} "
                                  f"where its config describes {a.shape}")
        values = np.asarray(x)
        if values.dtype.kind in "fc" and not np.all(np.isfinite(values)):
            bad = int(np.size(values) - np.count_nonzero(np.isfinite(values)))
            raise CheckpointError(f"{path}: {item}/ holds {bad} NaN or infinite value(s) in the array at {where} "
                                  f"(corrupt weights)")


def directory_size(path: str | os.PathLike) -> int:
    """Total size in bytes of the files under a checkpoint directory."""
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())
