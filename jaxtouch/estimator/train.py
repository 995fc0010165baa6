"""Training the deep ensemble: all M members in one jitted, vmapped train step.

Every step, each member draws its own batch of training configurations, its own touch
count per sample (uniform over the object's training range), its own touched vertices
and fresh touch noise (sigma = 0.02), from the key fold_in(fold_in(data_key, step),
member). Nothing else is random, so a run resumed from its last saved state reproduces
the unbroken run exactly. Steps run in `lax.scan` chunks of `log_every` inside one jit.

Only the dataset's train split is used: a seeded `val_fraction` of it is held out for the
validation curve; the test split is never read here.

Output: `out_dir` is written atomically at the end (config.json, params/, metrics.csv,
curves.png). While training, resumable state lives beside it in `.<name>.training/` and
is saved every `checkpoint_every` steps; rerunning the same command continues from there.

Example:
    >>> import tempfile
    >>> from jaxtouch.core import data
    >>> from jaxtouch.estimator.model import ModelConfig
    >>> ds = data.synthetic("rope", 64, seed=0)
    >>> est = train(ds, ModelConfig(grid_shape=(40, 1), width=32),
    ...             TrainConfig(steps=20, batch_size=8, members=2, log_every=10),
    ...             Path(tempfile.mkdtemp()) / "rope-demo", progress=False)
    >>> est.members, est.metadata["steps_done"]
    (2, 20)
    >>> est.reconstruct([0, 39], [[0, 0, 0], [1, 0, 0]]).mean.shape
    (40, 3)
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import io
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any, Callable

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float, PRNGKeyArray

from jaxtouch.core import checkpoint, interrupts, sharding, symmetry
from jaxtouch.core.data import Dataset
from jaxtouch.core.errors import (
    CheckpointError,
    ConfigError,
    DatasetError,
    NonFiniteError,
)
from jaxtouch.core.metrics import mean_vertex_error
from jaxtouch.core.touch import random_touches
from jaxtouch.estimator.config import CHECKPOINT_KIND, TrainConfig
from jaxtouch.estimator.ensemble import Ensemble
from jaxtouch.estimator.load import Estimator
from jaxtouch.estimator.model import ModelConfig

# Independent random streams derived from the seed (fold_in constants, never reused).
_INIT_STREAM, _DATA_STREAM, _VAL_STREAM = 1, 2, 3
_SYMMETRY_STREAM = 0x5E7
"""fold_in constant of a member batch key that draws the batch's grid symmetries."""


@flax.struct.dataclass
class TrainState:
    """Everything that changes during training; members on axis 0 of params/opt_state."""

    step: Array
    params: Any
    opt_state: Any


def make_optimizer(config: TrainConfig) -> optax.GradientTransformation:
    """Adam with warmup + cosine decay and global-norm clipping."""
    schedule = optax.warmup_cosine_decay_schedule(
        init_value=0.0,
        peak_value=config.learning_rate,
        warmup_steps=min(config.warmup_steps, max(config.steps - 1, 1)),
        decay_steps=config.steps,
        end_value=config.learning_rate * config.final_lr_fraction,
    )
    return optax.chain(optax.clip_by_global_norm(config.grad_clip), optax.adam(schedule))


def resolve_touch_range(config: TrainConfig, spec) -> tuple[int, int]:
    lo, hi = config.touch_range if config.touch_range is not None else spec.train_touch_range
    if not 0 <= lo <= hi <= spec.n_vertices:
        raise ValueError(f"touch_range ({lo}, {hi}) must satisfy 0 <= lo <= hi <= {spec.n_vertices}")
    return lo, hi


def euclidean_loss(predicted: Float[Array, "... N 3"], truth: Float[Array, "... N 3"]):
    """Mean per-vertex Euclidean error (the paper's E), with a tiny epsilon for a finite gradient at 0."""
    return jnp.mean(jnp.sqrt(jnp.sum((predicted - truth) ** 2, axis=-1) + 1e-12))


@dataclasses.dataclass(frozen=True)
class Trainer:
    """The pure training functions of one (ensemble, optimiser, sampling) setup.

    Hashable and closed over nothing mutable; `train` jits `chunk`, the benchmark jits
    `member_update` and `step`.
    """

    ensemble: Ensemble
    config: TrainConfig
    touch_range: tuple[int, int]
    mesh: jax.sharding.Mesh | None = None
    """Devices each member's batch is split over (data parallel, params replicated; see
    jaxtouch/sharding.py for why data, not members). None: the plain single-device step."""

    @property
    def optimizer(self) -> optax.GradientTransformation:
        return make_optimizer(self.config)

    def init(self, key: PRNGKeyArray) -> TrainState:
        params = self.ensemble.init(key, self.config.members)
        return TrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=jax.vmap(self.optimizer.init)(params))

    def sample_batch(self, key: PRNGKeyArray, positions: Float[Array, "C N 3"]):
        """One member's batch: configurations, per-sample touch counts, touches with fresh noise."""
        k_cfg, k_count, k_touch = jax.random.split(key, 3)
        lo, hi = self.touch_range
        batch = self.config.batch_size
        truth = positions[jax.random.randint(k_cfg, (batch,), 0, positions.shape[0])]
        truth = self.augment(key, truth)
        counts = jax.random.randint(k_count, (batch,), lo, hi + 1)
        touches = jax.vmap(random_touches, in_axes=(0, 0, 0, None, None))(
            jax.random.split(k_touch, batch), truth, counts, hi, self.config.sigma)
        return touches, truth

    def augment(self, key: PRNGKeyArray, truth: Float[Array, "B N 3"]) -> Float[Array, "B N 3"]:
        """The batch's configurations, each relabelled by a random grid symmetry if
        `config.augment_symmetry` (from a key of its own, so the other draws do not change)."""
        if not self.config.augment_symmetry:
            return truth
        return symmetry.random_relabel_batch(jax.random.fold_in(key, _SYMMETRY_STREAM), truth,
                                             self.ensemble.config.grid_shape)

    def member_loss(self, member_params, key, positions):
        touches, truth = self.sample_batch(key, positions)
        if sharding.is_sharded(self.mesh):
            touches, truth = sharding.constrain_batch((touches, truth), self.mesh)
        predicted = jax.vmap(self.ensemble.apply_member, in_axes=(None, 0))(member_params, touches)
        return euclidean_loss(predicted, truth)

    def member_update(self, member_params, member_opt_state, key, positions):
        """One Adam step of one member on its own batch. Returns (params, opt_state, loss)."""
        loss, grads = jax.value_and_grad(self.member_loss)(member_params, key, positions)
        updates, member_opt_state = self.optimizer.update(grads, member_opt_state, member_params)
        return optax.apply_updates(member_params, updates), member_opt_state, loss

    def member_keys(self, data_key: PRNGKeyArray, step) -> PRNGKeyArray:
        step_key = jax.random.fold_in(data_key, step)
        return jax.vmap(lambda m: jax.random.fold_in(step_key, m))(jnp.arange(self.config.members))

    def step(self, state: TrainState, data_key: PRNGKeyArray, positions) -> tuple[TrainState, Array]:
        """All members' step, vmapped. Returns the new state and the (M,) member losses."""
        keys = self.member_keys(data_key, state.step)
        params, opt_state, losses = jax.vmap(self.member_update, in_axes=(0, 0, 0, None))(
            state.params, state.opt_state, keys, positions)
        return TrainState(step=state.step + 1, params=params, opt_state=opt_state), losses

    def chunk(self, state: TrainState, data_key: PRNGKeyArray, positions, length: int):
        """`length` steps as one lax.scan; returns the state and the (length, M) losses."""
        return jax.lax.scan(lambda s, _: self.step(s, data_key, positions), state, None, length=length)


def validation_touches(key: PRNGKeyArray, positions: Float[Array, "V N 3"], budgets, capacity: int, sigma: float):
    """Fixed validation touch sets: for each budget and configuration, `budget` random touches."""
    def per_budget(k, budget):
        keys = jax.random.split(jax.random.fold_in(key, budget), positions.shape[0])
        return jax.vmap(random_touches, in_axes=(0, 0, None, None, None))(keys, positions, budget, capacity, sigma)

    return [per_budget(key, b) for b in budgets]


def validation_errors(ensemble: Ensemble, params, touch_sets, positions) -> Array:
    """Ensemble-mean error, averaged over configurations, for each budget's touch sets: (len(budgets),)."""
    def error(touches):
        mean = jax.vmap(lambda t: ensemble.belief(params, t).mean)(touches)
        return jnp.mean(mean_vertex_error(mean, positions))

    return jnp.stack([error(t) for t in touch_sets])


# The one jit of each top-level operation: a chunk of train steps, a validation pass.
# Module-level with the (hashable) trainer/ensemble static, so repeated train() calls in
# one process (tests, resumes, sweeps) reuse the compiled programs.
_train_chunk = jax.jit(Trainer.chunk, static_argnums=(0,), static_argnames=("length",), donate_argnums=(1,))
_validate = jax.jit(validation_errors, static_argnums=(0,))


def split_validation(n_train: int, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded split of train-split indices into (fit, validation) index arrays."""
    order = np.random.default_rng(seed + 104729).permutation(n_train)
    n_val = max(1, int(round(n_train * fraction)))
    if n_train - n_val < 1:
        raise DatasetError(f"train split has {n_train} configurations: too few to hold out a validation part")
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def dataset_hash(dataset: Dataset) -> str:
    """SHA-256 of the object name and the train split's positions: identifies the training data."""
    h = hashlib.sha256(dataset.object.encode())
    h.update(np.ascontiguousarray(dataset.train.positions, np.float32).tobytes())
    return h.hexdigest()


def _work_dir(out_dir: Path) -> Path:
    return out_dir.parent / f".{out_dir.name}.training"


def _metrics_csv(rows: list[dict[str, float]], budgets) -> str:
    buf = io.StringIO()
    fields = ["step", "train_loss", "val_error"] + [f"val_error_k{b}" for b in budgets]
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (f"{row[k]:.6g}" if k != "step" else int(row[k])) for k in fields})
    return buf.getvalue()


def _curves_png(rows: list[dict[str, float]], title: str) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [r["step"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    ax.plot(steps, [r["train_loss"] for r in rows], label="train loss (mean vertex error)")
    ax.plot(steps, [r["val_error"] for r in rows], label="validation error (ensemble mean)")
    ax.set_xlabel("step")
    ax.set_ylabel("mean per-vertex error (m)")
    ax.set_yscale("log")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def checkpoint_config(spec, model_config: ModelConfig, train_config: TrainConfig, metadata: dict) -> dict:
    """The config.json content of an estimator checkpoint."""
    return {
        "kind": CHECKPOINT_KIND,
        "object": spec.name,
        "model": model_config.to_dict(),
        "train": train_config.to_dict(),
        "metadata": metadata,
    }


def train(
    dataset: Dataset,
    model_config: ModelConfig,
    train_config: TrainConfig,
    out_dir: str | os.PathLike,
    progress: bool = True,
    *,
    data_source: str | None = None,
    stop_after: int | None = None,
    on_chunk: Callable[[dict[str, float]], None] | None = None,
    mesh: jax.sharding.Mesh | None = None,
):
    """Train an ensemble on `dataset`'s train split and write its checkpoint to `out_dir`.

    Args:
      dataset: configurations of one object; only the 'train' split is used.
      model_config: the member architecture; its grid_shape must be the object's.
      train_config: optimisation and sampling settings.
      out_dir: final checkpoint directory, written atomically when training completes.
      progress: show a tqdm bar with the current loss.
      data_source: path of the dataset file, recorded in the metadata.
      stop_after: stop once this many steps are done (total, counting earlier runs),
        leaving the resumable state for a later call; for time-sliced jobs.
      on_chunk: called with each metrics row (step, train_loss, val_error, ...).
      mesh: devices to split each member's batch over (`jaxtouch.core.sharding.make_mesh`);
        None or one device: the plain single-device path. The batch size must divide
        by the device count.

    Returns:
      The trained `Estimator`, or None if `stop_after` stopped training before the end.
    """

    spec = dataset.spec
    if tuple(model_config.grid_shape) != spec.grid_shape:
        raise ConfigError(f"model grid_shape {model_config.grid_shape} is not {spec.name}'s {spec.grid_shape}")
    train_split = dataset.train
    if len(train_split) < 2:
        raise DatasetError(f"dataset has {len(train_split)} train configurations; need at least 2")
    fit_idx, val_idx = split_validation(len(train_split), train_config.val_fraction, train_config.seed)
    val_idx = val_idx[: train_config.val_configs]
    fit_positions = jnp.asarray(train_split.positions[fit_idx])
    val_positions = jnp.asarray(train_split.positions[val_idx])

    ensemble = Ensemble(model_config)
    touch_range = resolve_touch_range(train_config, spec)
    mesh = mesh if sharding.is_sharded(mesh) else None
    if mesh is not None and train_config.batch_size % mesh.size:
        raise sharding.ShardingError(
            f"batch size {train_config.batch_size} does not split over {mesh.size} devices")
    trainer = Trainer(ensemble, train_config, touch_range, mesh)
    root = jax.random.key(train_config.seed)
    data_key = jax.random.fold_in(root, _DATA_STREAM)
    budgets = tuple(spec.budgets)
    val_sets = validation_touches(jax.random.fold_in(root, _VAL_STREAM), val_positions, budgets,
                                  max(max(budgets), touch_range[1]), train_config.sigma)

    out_dir = Path(out_dir)
    work = _work_dir(out_dir)
    data_hash = dataset_hash(dataset)
    identity = {"model": model_config.to_dict(), "train": train_config.to_dict(), "dataset_sha256": data_hash}

    if mesh is not None:
        fit_positions, val_positions, val_sets, data_key = sharding.replicate(
            (fit_positions, val_positions, val_sets, data_key), mesh)
    chunk_fn = functools.partial(_train_chunk, trainer)
    val_fn = functools.partial(_validate, ensemble, touch_sets=val_sets, positions=val_positions)

    state, rows, wall_before = _resume_or_init(work, trainer, root, identity)
    if mesh is not None:
        state = sharding.replicate(state, mesh)
    start = int(state.step)
    end = train_config.steps if stop_after is None else min(train_config.steps, max(stop_after, start))

    def val_row(step, losses, params):
        val = np.asarray(val_fn(params))
        return {"step": step, "train_loss": float(np.mean(losses)), "val_error": float(np.mean(val)),
                **{f"val_error_k{b}": float(v) for b, v in zip(budgets, val)}}

    state, rows, wall = run_chunks(
        chunk_fn, (data_key, fit_positions), val_row, state, rows, train_config=train_config, end=end,
        work=work, identity=identity, wall_before=wall_before,
        desc=f"train {spec.name}/{model_config.arch}" if progress else None, on_chunk=on_chunk)
    if int(state.step) < train_config.steps:
        return None

    metadata = {
        "steps_done": int(state.step),
        "wall_time_s": round(wall, 2),
        "final_train_loss": rows[-1]["train_loss"] if rows else None,
        "final_val_error": rows[-1]["val_error"] if rows else None,
        "final_val_error_by_budget": {str(b): rows[-1][f"val_error_k{b}"] for b in budgets} if rows else None,
        "dataset": {"path": data_source, "sha256": data_hash, "backend": dataset.backend,
                    "n_fit": int(len(fit_idx)), "n_val": int(len(val_idx))},
        "touch_range": list(touch_range),
        "jax_version": jax.__version__,
        "device": jax.devices()[0].device_kind,
    }
    config = checkpoint_config(spec, model_config, train_config, metadata)
    params = jax.device_get(state.params)
    checkpoint.save(out_dir, params, config, files={
        "metrics.csv": _metrics_csv(rows, budgets),
        "curves.png": _curves_png(rows, f"{spec.name} / {model_config.arch}, M={train_config.members}"),
    })
    shutil.rmtree(work, ignore_errors=True)
    return Estimator(spec=spec, ensemble=ensemble, params=params, model_config=model_config,
                     train_config=train_config, metadata=metadata, path=out_dir)



def run_chunks(chunk_fn, chunk_args, val_row, state, rows: list, *, train_config, end: int, work: Path,
               identity: dict, wall_before: float, desc: str | None = None, on_chunk=None):
    """The chunked training loop shared by `train` and `jaxtouch.vision.train.train_vision`.

    Runs `chunk_fn(state, *chunk_args, length=n)` (one compiled `lax.scan` of n steps) up to
    step `end`, in chunks that end on multiples of `train_config.log_every`; after each chunk
    `val_row(step, losses, params)` gives the metrics row (appended to `rows`, passed to
    `on_chunk`). Saves the resumable state in `work` every `checkpoint_every` steps and when it
    stops before `train_config.steps`, or is interrupted (KeyboardInterrupt, the CLI's SIGTERM):
    the interrupt then propagates once the last completed chunk's state is saved, so the same call
    resumes from there. A non-finite loss raises NonFiniteError.
    `desc` shows a tqdm bar with that title. Returns (state, rows, wall seconds so far).
    """
    start = int(state.step)
    bar = None
    if desc is not None:
        from tqdm.auto import tqdm

        bar = tqdm(total=train_config.steps, initial=start, desc=desc, unit="step", dynamic_ncols=True)
    t0 = time.perf_counter()
    last_saved = start
    committed = (state, len(rows))  # the last state whose metrics row is in `rows`
    try:
        step = start
        while step < end:
            interrupts.check()
            length = min(train_config.log_every - step % train_config.log_every, end - step)
            new_state, losses = chunk_fn(state, *chunk_args, length=length)
            row = val_row(step + length, losses, new_state.params)
            if not np.isfinite(row["train_loss"]):
                raise NonFiniteError(f"training diverged at step {step + length} (loss {row['train_loss']}); "
                                     f"try a smaller learning rate")
            state, step = new_state, step + length
            rows.append(row)
            committed = (state, len(rows))
            if on_chunk is not None:
                on_chunk(row)
            if bar is not None:
                bar.update(length)
                bar.set_postfix(loss=f"{row['train_loss']:.4f}", val=f"{row['val_error']:.4f}")
            if step - last_saved >= train_config.checkpoint_every and step < train_config.steps:
                _save_state(work, state, rows, identity, wall_before + time.perf_counter() - t0)
                last_saved = step
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: keep what was done, then let the interrupt through
        kept, n_rows = committed
        if last_saved < int(kept.step) < train_config.steps:
            del rows[n_rows:]
            _save_state(work, kept, rows, identity, wall_before + time.perf_counter() - t0)
        raise
    finally:
        if bar is not None:
            bar.close()
    wall = wall_before + time.perf_counter() - t0
    if int(state.step) < train_config.steps and int(state.step) > last_saved:
        _save_state(work, state, rows, identity, wall)
    return state, rows, wall

def _save_state(work: Path, state: TrainState, rows, identity: dict, wall: float) -> None:
    config = {"kind": "training_state", **identity, "steps_done": int(state.step), "wall_time_s": wall, "rows": rows}
    checkpoint.save(work, jax.device_get(state.params), config, items={"opt_state": jax.device_get(state.opt_state)})


def _resume_or_init(work: Path, trainer: Trainer, root, identity: dict):
    """The saved state in `work` if it is from the same run, else a fresh one."""
    init_key = jax.random.fold_in(root, _INIT_STREAM)
    if not work.exists():
        return trainer.init(init_key), [], 0.0
    saved = checkpoint.read_config(work)
    key = checkpoint.first_difference(saved, identity)
    if key is not None:
        raise CheckpointError(
            f"{work} holds an interrupted run with a different {key}; rerun with the same settings "
            f"to resume, or delete it to start over")
    abstract = jax.eval_shape(trainer.init, init_key)
    params = checkpoint.restore(work, abstract.params)
    opt_state = checkpoint.restore(work, abstract.opt_state, item="opt_state")
    state = TrainState(step=jnp.asarray(saved["steps_done"], jnp.int32), params=params, opt_state=opt_state)
    return state, list(saved["rows"]), float(saved["wall_time_s"])
