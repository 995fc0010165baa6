"""A trained estimator: touches in, belief (mesh + per-vertex uncertainty) out.

`load('cloth')` returns the shipped cross-attention ensemble for the cloth
(`checkpoints/cloth/xattn`), `load('cloth/deepsets')` the global-pool ablation, and
`load(path)` any checkpoint directory written by `jaxtouch train`.

Example:
    >>> import jaxtouch
    >>> est = jaxtouch.load("cloth")
    >>> belief = est.reconstruct([0, 19, 210], [[0, 0, .1], [.7, 0, .1], [.4, .4, .2]])
    >>> belief.mean.shape, belief.variance.shape
    ((400, 3), (400,))
"""

from __future__ import annotations

import dataclasses
import functools
import os
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxtouch import checkpoint
from jaxtouch.ensemble import Ensemble, members
from jaxtouch.errors import CheckpointError, TouchesError, UnknownNameError
from jaxtouch.model import ARCHS, ModelConfig
from jaxtouch.objects import OBJECTS, ObjectSpec, get_object
from jaxtouch.train import CHECKPOINT_KIND, TrainConfig
from jaxtouch.types import Belief, Touches

CHECKPOINT_ROOT = Path(__file__).resolve().parent.parent / "checkpoints"
"""Shipped checkpoints: checkpoints/<object>/<arch>/."""

MIN_BUCKET = 8
"""Smallest padded touch capacity; capacities are powers of two from here up to N."""


def bucket_capacity(count: int, n_vertices: int) -> int:
    """Padded capacity for `count` touches: the next power of two >= max(count, MIN_BUCKET), at most N.

    Few distinct shapes (8, 16, 32, ...) means few compilations however many touches arrive.
    """
    capacity = MIN_BUCKET
    while capacity < count:
        capacity *= 2
    return int(min(capacity, max(n_vertices, count)))


@dataclasses.dataclass(frozen=True, eq=False)
class Estimator:
    """A trained deep ensemble for one object.

    Attributes:
      spec: the object (grid, budgets).
      ensemble: the member architecture (pure functions).
      params: stacked member parameters, members on axis 0.
      model_config: the member architecture's config.
      train_config: how it was trained.
      metadata: training metadata from config.json (steps, wall time, final losses, dataset).
      path: the checkpoint directory it came from, if any.
    """

    spec: ObjectSpec
    ensemble: Ensemble
    params: Any
    model_config: ModelConfig
    train_config: TrainConfig
    metadata: dict = dataclasses.field(default_factory=dict)
    path: Path | None = None

    @property
    def members(self) -> int:
        return members(self.params)

    def belief_fn(self) -> Callable[[Touches], Belief]:
        """A pure `Touches -> Belief` with the parameters bound, for callers' jit/vmap/scan."""
        return functools.partial(self.ensemble.belief, self.params)

    @functools.cached_property
    def _jitted_belief(self):
        # One compiled program per touch capacity bucket; params are an argument, not a
        # baked-in constant, so compilation stays small.
        return jax.jit(self.ensemble.belief)

    def touches(self, vertex_ids, positions) -> Touches:
        """Validate raw touches and pack them into a padded `Touches` of a bucket capacity.

        A vertex touched more than once counts once, at the average of its touched
        positions (the mean of repeated noisy measurements of one point is its best
        estimate, and the network was trained on distinct vertices).

        Raises:
          TouchesError: wrong shapes, non-integer or out-of-range vertex ids, NaN/inf positions.
        """
        ids = np.asarray(vertex_ids)
        pos = np.asarray(positions, dtype=np.float64) if np.size(positions) else np.zeros((0, 3))
        if ids.size == 0:
            ids = ids.reshape(0)
        if ids.ndim != 1:
            raise TouchesError(f"vertex_ids must be a 1-D list of vertex indices, got shape {ids.shape}")
        if ids.size and not (np.issubdtype(ids.dtype, np.integer) or
                             (np.issubdtype(ids.dtype, np.floating) and np.all(ids == np.round(ids)))):
            raise TouchesError(f"vertex_ids must be integers, got dtype {ids.dtype}")
        if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] != ids.shape[0]:
            raise TouchesError(f"positions must have shape ({ids.shape[0]}, 3) to match vertex_ids, got {pos.shape}")
        if not np.all(np.isfinite(pos)):
            raise TouchesError("positions contain NaN or infinite values")
        ids = ids.astype(np.int64)
        n = self.spec.n_vertices
        bad = ids[(ids < 0) | (ids >= n)]
        if bad.size:
            raise TouchesError(f"vertex id {int(bad[0])} is out of range for {self.spec.name} (0..{n - 1})")
        unique, inverse = np.unique(ids, return_inverse=True)
        averaged = np.zeros((unique.size, 3))
        np.add.at(averaged, inverse, pos)
        averaged /= np.maximum(np.bincount(inverse, minlength=unique.size), 1)[:, None]
        capacity = bucket_capacity(unique.size, n)
        padded_ids = np.zeros(capacity, np.int32)
        padded_pos = np.zeros((capacity, 3), np.float32)
        padded_ids[: unique.size] = unique
        padded_pos[: unique.size] = averaged
        return Touches(vertex_ids=jnp.asarray(padded_ids), positions=jnp.asarray(padded_pos),
                       mask=jnp.asarray(np.arange(capacity) < unique.size))

    def reconstruct(self, vertex_ids, positions) -> Belief:
        """The belief from K touches (any K from 0 to N), as numpy arrays.

        Args:
          vertex_ids: (K,) touched vertex indices (C order over the object's grid).
          positions: (K, 3) measured positions of those vertices.

        Returns:
          Belief with `mean` (N, 3): the ensemble-mean mesh, and `variance` (N,): the
          per-vertex variance across members (squared position units).
        """
        belief = self._jitted_belief(self.params, self.touches(vertex_ids, positions))
        return Belief(mean=np.asarray(belief.mean), variance=np.asarray(belief.variance))

    def next_touch(self, touches_or_belief, policy: str = "learned", **kwargs):
        """Where to touch next: delegates to `jaxtouch.robot.next_touch` (added by issue #6).

        Args:
          touches_or_belief: the touches so far, a `(vertex_ids, positions)` pair (or a
            `jaxtouch.robot.TouchSet`), or a Belief (policy 'variance' only).
          policy: 'learned' (default), 'variance', 'gp' or 'random'.
          **kwargs: `key`, `touches`, `acquisition_path` of `jaxtouch.robot.next_touch`.

        Returns:
          A `jaxtouch.robot.Suggestion`: `.vertex`, `.score`, `.grid_index`, the ranked
          `.candidates` with their `.scores`, and the `.belief` it was decided from.
        """
        from jaxtouch.robot import next_touch

        return next_touch(self, touches_or_belief, policy, **kwargs)

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike) -> "Estimator":
        """Rebuild an estimator from a checkpoint directory: config.json says everything."""
        path = Path(path)
        config = checkpoint.read_config(path)
        if config.get("kind") != CHECKPOINT_KIND:
            raise CheckpointError(f"{path}: a {config.get('kind')!r} checkpoint, not an estimator")
        try:
            spec = get_object(config["object"])
            model_config = ModelConfig.from_dict(config["model"])
            train_config = TrainConfig.from_dict(config["train"])
        except (KeyError, TypeError, ValueError, UnknownNameError) as e:
            raise CheckpointError(f"{path}: config.json is incomplete or invalid ({type(e).__name__}: {e})") from None
        if model_config.grid_shape != spec.grid_shape:
            raise CheckpointError(f"{path}: model grid {model_config.grid_shape} does not match {spec.name}'s {spec.grid_shape}")
        ensemble = Ensemble(model_config)
        abstract = jax.eval_shape(functools.partial(ensemble.init, members=train_config.members), jax.random.key(0))
        params = checkpoint.restore(path, abstract)
        return cls(spec=spec, ensemble=ensemble, params=params, model_config=model_config,
                   train_config=train_config, metadata=config.get("metadata", {}), path=path)


def shipped_path(name: str) -> Path | None:
    """checkpoints/<object>/<arch> for a name 'object' or 'object/arch'; None if not such a name."""
    parts = name.strip("/").split("/")
    if parts[0] in OBJECTS and (len(parts) == 1 or (len(parts) == 2 and parts[1] in ARCHS)):
        return CHECKPOINT_ROOT / parts[0] / (parts[1] if len(parts) == 2 else "xattn")
    return None


def load(name_or_path: str | os.PathLike) -> Estimator:
    """Load a shipped estimator by name ('cloth', 'rope/deepsets', ...) or a checkpoint by path.

    Raises:
      UnknownNameError: neither a known object[/arch] name nor an existing path.
      CheckpointError: the checkpoint is missing, incomplete or corrupt.
    """
    text = os.fspath(name_or_path)
    shipped = shipped_path(text) if isinstance(name_or_path, str) else None
    if shipped is not None:
        if not shipped.is_dir():
            obj, _, arch = text.strip("/").partition("/")
            raise CheckpointError(
                f"no shipped checkpoint for {text!r} at {shipped}; train one with "
                f"`jaxtouch train --object {obj} --arch {arch or 'xattn'} --out {shipped}`")
        return Estimator.from_checkpoint(shipped)
    path = Path(text)
    if path.exists():
        return Estimator.from_checkpoint(path)
    obj, _, arch = text.strip("/").partition("/")
    if obj in OBJECTS and arch and "/" not in arch:
        raise UnknownNameError(f"unknown architecture {arch!r} in {text!r}; known: {', '.join(ARCHS)}")
    looks_like_path = os.sep in text or text.startswith(".") or isinstance(name_or_path, os.PathLike)
    if looks_like_path:
        raise CheckpointError(f"checkpoint not found: {path}")
    names = [f"{o}[/{'|'.join(ARCHS)}]" for o in OBJECTS]
    raise UnknownNameError(f"unknown estimator {text!r}; use one of {', '.join(names)} or a checkpoint directory")
