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
import numpy as np

from jaxtouch.core import assets, checkpoint
from jaxtouch.core.errors import CheckpointError, NonFiniteError, UnknownNameError
from jaxtouch.core.objects import OBJECTS, ObjectSpec, get_object
from jaxtouch.core.touchset import touch_set
from jaxtouch.core.types import Belief, Touches
from jaxtouch.estimator.config import CHECKPOINT_KIND, TrainConfig
from jaxtouch.estimator.ensemble import Ensemble, members
from jaxtouch.estimator.model import ARCHS, ModelConfig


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
        """Validate raw touches and pack them into a padded `Touches` (`jaxtouch.core.touchset`).

        A vertex touched more than once counts once, at the average of its touched positions.

        Raises:
          TouchesError: wrong shapes, non-integer or out-of-range vertex ids, NaN/inf positions.
        """
        return touch_set(self.spec, vertex_ids, positions).padded(n_vertices=self.spec.n_vertices)

    def reconstruct(self, vertex_ids, positions) -> Belief:
        """The belief from K touches (any K from 0 to N), as numpy arrays.

        Args:
          vertex_ids: (K,) touched vertex indices (C order over the object's grid).
          positions: (K, 3) measured positions of those vertices.

        Returns:
          Belief with `mean` (N, 3): the ensemble-mean mesh, and `variance` (N,): the
          per-vertex variance across members (squared position units).

        Raises:
          TouchesError: invalid touches (see `touches`).
          NonFiniteError: the network's output is NaN or infinite (never returned).
        """
        belief = self._jitted_belief(self.params, self.touches(vertex_ids, positions))
        belief = Belief(mean=np.asarray(belief.mean), variance=np.asarray(belief.variance))
        check_belief(self.spec, belief)
        return belief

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
        # On the default device once, or every jitted call would copy the host arrays there again.
        params = jax.device_put(checkpoint.restore(path, abstract))
        return cls(spec=spec, ensemble=ensemble, params=params, model_config=model_config,
                   train_config=train_config, metadata=config.get("metadata", {}), path=path)


def check_belief(spec: ObjectSpec, belief) -> None:
    """Refuse a belief whose mean or variance holds a NaN or infinite value: NonFiniteError."""
    mean, variance = np.asarray(belief.mean), np.asarray(belief.variance)
    bad = ~np.all(np.isfinite(mean), axis=-1) | ~np.isfinite(variance)
    if bad.any():
        raise NonFiniteError(
            f"the {spec.name} belief is not finite at {int(bad.sum())} of {bad.size} vertices (the network's "
            f"output overflowed on these touches); no result is returned")


def shipped_path(name: str) -> Path | None:
    """checkpoints/<object>/<arch> for a name 'object' or 'object/arch'; None if not such a name."""
    parts = name.strip("/").split("/")
    if parts[0] in OBJECTS and (len(parts) == 1 or (len(parts) == 2 and parts[1] in ARCHS)):
        return assets.checkpoint_dir(parts[0], parts[1] if len(parts) == 2 else "xattn")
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
            raise assets.missing(f"checkpoint for {text!r}", shipped)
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
