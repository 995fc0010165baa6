"""The datasets and trained models an experiment reads, shipped or trained from scratch.

With `config.train == False` everything is the shipped file: `data/<object>.npz`,
`checkpoints/<object>/{xattn,deepsets,acquisition}/`, `checkpoints/<object>/baselines.json`.
With `config.train == True` every model is trained here, by the project's own library
functions, into `<out>/checkpoints/<object>/...`; a model whose directory exists is
loaded, not retrained, so an interrupted reproduction continues where it stopped (the
ensemble trainer itself also resumes mid-run).

`Assets` caches what it loaded: one dataset or estimator is read once per process.
"""

from __future__ import annotations

import functools
import time
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np

from jaxtouch.core import data as data_lib
from jaxtouch.core.assets import display_path
from jaxtouch.core.data import Dataset
from jaxtouch.core.errors import CheckpointError
from jaxtouch.core.objects import get_object
from jaxtouch.experiments.configs import candidate_batch, evaluation_order, oracle_candidates_per_step, prefix
from jaxtouch.experiments.presets import ReproduceConfig

Log = Callable[[str], None]


class TimeLimitReached(Exception):
    """The run's time limit passed; what is done is saved and the same command continues."""


class Assets:
    """Datasets and models for one reproduction run (see the module docstring).

    Args:
      config: the preset.
      out_dir: the run's output directory; trained models go to `out_dir/checkpoints`.
      log: progress lines.
    """

    def __init__(self, config: ReproduceConfig, out_dir: str | Path, log: Log = print):
        self.config = config
        self.out_dir = Path(out_dir)
        self.log = log
        self.deadline: float | None = None
        """`time.time()` after which long loops start no new work (set by the reproduce command)."""

    @property
    def checkpoint_root(self) -> Path:
        return self.out_dir / "checkpoints"

    # ---------------------------------------------------------------- data

    @functools.lru_cache(maxsize=None)
    def dataset(self, obj: str) -> Dataset:
        """The object's dataset (train and test splits)."""
        get_object(obj)
        if self.config.data == "synthetic":
            return data_lib.synthetic(obj, self.config.synthetic_configs, seed=self.config.seed)
        return data_lib.load(obj)

    def data_source(self, obj: str) -> str:
        if self.config.data == "synthetic":
            return f"synthetic({obj}, n={self.config.synthetic_configs}, seed={self.config.seed})"
        return display_path(data_lib.dataset_path(obj))

    @functools.lru_cache(maxsize=None)
    def held_out(self, obj: str) -> tuple[Dataset | None, str]:
        """(the object's held-out scene-family dataset, where it came from), or (None, why not).

        Shipped data: `data/<object>_edge.npz` if the install has it. Synthetic data: a synthetic
        set of another seed (no families: only the pipeline is exercised)."""
        from jaxtouch.core.assets import dataset_file

        if self.config.data == "synthetic":
            n = max(2, self.config.synthetic_configs // 3)
            return (data_lib.synthetic(obj, n, seed=self.config.seed + 1),
                    f"synthetic({obj}, n={n}, seed={self.config.seed + 1})")
        path = dataset_file(obj, "edge")
        if not path.is_file():
            return None, f"no held-out set {display_path(path)}"
        return data_lib.load(path), display_path(path)

    @functools.lru_cache(maxsize=None)
    def test_order(self, obj: str) -> np.ndarray:
        """Indices into the test split, every prefix balanced over the severity thirds."""
        return evaluation_order(self.dataset(obj).test.severity, seed=self.config.seed)

    def test_subset(self, obj: str, n: int | None) -> np.ndarray:
        """The first `n` test configurations of the evaluation order (indices into the test split)."""
        return prefix(self.test_order(obj), n)

    # ---------------------------------------------------------------- estimators

    def _estimator_dir(self, obj: str, arch: str) -> Path:
        return self.checkpoint_root / obj / arch

    @functools.lru_cache(maxsize=None)
    def estimator(self, obj: str, arch: str = "xattn"):
        """The trained ensemble of `obj` with architecture `arch` (trained here if the preset says so)."""
        from jaxtouch.estimator import load as estimator_lib

        if not self.config.train:
            return estimator_lib.load(f"{obj}/{arch}")
        path = self._estimator_dir(obj, arch)
        if path.is_dir():
            return estimator_lib.load(path)
        return self.train_estimator(obj, arch)

    def train_estimator(self, obj: str, arch: str):
        """Train an ensemble with the library's trainer at the preset's size; returns it."""
        from jaxtouch.estimator.model import ModelConfig
        from jaxtouch.estimator.train import TrainConfig, train

        cfg = self.config
        spec = get_object(obj)
        model_kwargs = {} if cfg.model_width is None else {"width": cfg.model_width}
        train_kwargs: dict[str, Any] = {"members": cfg.members, "seed": cfg.training_seed}
        if cfg.train_steps is not None:
            train_kwargs["steps"] = cfg.train_steps
            train_kwargs["log_every"] = max(1, min(50, cfg.train_steps))
        if cfg.train_batch_size is not None:
            train_kwargs["batch_size"] = cfg.train_batch_size
            train_kwargs["val_configs"] = cfg.train_batch_size
        model_config = ModelConfig.for_object(spec.name, arch=arch, **model_kwargs)
        train_config = TrainConfig(**train_kwargs)
        self.log(f"training {obj}/{arch}: {train_config.members} members x {train_config.steps} steps")
        t0 = time.perf_counter()
        est = train(self.dataset(obj), model_config, train_config, self._estimator_dir(obj, arch),
                    progress=True, data_source=self.data_source(obj))
        self.log(f"trained {obj}/{arch} in {time.perf_counter() - t0:.1f}s")
        return est

    # ---------------------------------------------------------------- baselines

    def _baselines_file(self, obj: str) -> Path:
        return self.checkpoint_root / obj / "baselines.json"

    @functools.lru_cache(maxsize=None)
    def baselines(self, obj: str) -> tuple[float, Any]:
        """(IDW power, GP hyperparameters) of `obj`, fitted on its train split."""
        from jaxtouch import baselines as baselines_lib

        if not self.config.train:
            fitted = baselines_lib.load_baselines(obj)
            return float(fitted.idw_power), fitted.gp_params
        path = self._baselines_file(obj)
        if path.is_file():
            fitted = baselines_lib.load_baselines(path)
            return float(fitted.idw_power), fitted.gp_params
        return self.fit_baselines(obj)

    @functools.lru_cache(maxsize=None)
    def gpis(self, obj: str) -> Any:
        """GPIS hyperparameters of `obj`, fitted on its train split (shipped, or fitted here and
        added to this run's baselines file)."""
        from jaxtouch import baselines as baselines_lib

        if not self.config.train:
            fitted = baselines_lib.load_baselines(obj)
            if fitted.gpis_params is None:
                raise CheckpointError(f"the shipped {obj} baselines have no GPIS; run "
                                      f"`jaxtouch fit-baselines --object {obj} --gpis-only`")
            return fitted.gpis_params
        power, gp_params = self.baselines(obj)
        path = self._baselines_file(obj)
        fitted = baselines_lib.load_baselines(path)
        if fitted.gpis_params is not None:
            return fitted.gpis_params
        import dataclasses

        cfg = self.config
        t0 = time.perf_counter()
        gpis_config = baselines_lib.GPISFitConfig(seed=cfg.training_seed)
        if cfg.baseline_fit_sets is not None:
            gpis_config = dataclasses.replace(gpis_config, n_sets=min(gpis_config.n_sets, cfg.baseline_fit_sets))
        if cfg.gpis_candidate is not None:
            ls, off, amp = cfg.gpis_candidate
            gpis_config = dataclasses.replace(gpis_config, lengthscales=(ls,), offsets=(off,), amplitudes=(amp,))
        params = baselines_lib.fit_gpis(self.dataset(obj), power, gpis_config)
        meta = {**fitted.meta, "gpis_fit": dataclasses.asdict(gpis_config)}
        baselines_lib.save_baselines(path, power, gp_params, meta, gpis_params=params)
        self.log(f"fitted the {obj} GPIS in {time.perf_counter() - t0:.1f}s")
        return params

    def fit_baselines(self, obj: str) -> tuple[float, Any]:
        """Fit the IDW power and the GP on the train split with the library's fits; saves them."""
        import dataclasses

        from jaxtouch import baselines as baselines_lib

        cfg = self.config
        t0 = time.perf_counter()
        dataset = self.dataset(obj)
        idw_config, gp_config = baselines_lib.IDWFitConfig(seed=cfg.training_seed), baselines_lib.GPFitConfig()
        if cfg.baseline_fit_sets is not None:
            idw_config = dataclasses.replace(idw_config, n_sets=cfg.baseline_fit_sets)
            gp_config = dataclasses.replace(gp_config, n_sets=cfg.baseline_fit_sets)
        if cfg.gp_kernels is not None:
            gp_config = dataclasses.replace(gp_config, kernels=cfg.gp_kernels)
        if cfg.gp_fit_steps is not None:
            gp_config = dataclasses.replace(gp_config, steps=cfg.gp_fit_steps)
        power = baselines_lib.fit_idw_power(dataset, idw_config)
        gp_params = baselines_lib.fit_gp(dataset, jax.random.key(cfg.training_seed), gp_config)
        baselines_lib.save_baselines(self._baselines_file(obj), power, gp_params, {
            "object": obj, "data": self.data_source(obj),
            "idw_fit": dataclasses.asdict(idw_config), "gp_fit": dataclasses.asdict(gp_config)})
        self.log(f"fitted {obj} baselines in {time.perf_counter() - t0:.1f}s (IDW power {power:g})")
        return float(power), gp_params

    # ---------------------------------------------------------------- acquisition

    def _acquisition_dir(self, obj: str) -> Path:
        return self.checkpoint_root / obj / "acquisition"

    def acquisition_path(self, obj: str) -> Path:
        """Checkpoint directory of the learned acquisition of `obj` (trained here if needed)."""
        from jaxtouch.active import acquisition

        if not self.config.train:
            return acquisition.default_path(obj)
        path = self._acquisition_dir(obj)
        if not path.is_dir():
            self.train_acquisition(obj)
        return path

    def train_acquisition(self, obj: str) -> Path:
        """Train the learned acquisition against the oracle with the library's trainer."""
        import dataclasses

        from jaxtouch.active import acquisition

        cfg = self.config
        spec = get_object(obj)
        est = self.estimator(obj, "xattn")
        train_config = acquisition.train_preset(cfg.acquisition_preset)
        if train_config.oracle_batch_size is None and cfg.oracle_candidates is not None:
            # Bound the oracle's memory as in the evaluation (the result does not change).
            train_config = dataclasses.replace(train_config, oracle_batch_size=candidate_batch(spec.n_vertices, cfg.oracle_candidates))
        if getattr(cfg, "oracle_draws", None) is not None:
            train_config = dataclasses.replace(train_config, oracle_draws=int(cfg.oracle_draws))
        sampled = oracle_candidates_per_step(spec, cfg)
        if train_config.oracle_candidates is None and sampled is not None:
            # A preset whose oracle scores a random subset of candidates per step (a CPU preset)
            # trains its acquisition on the same subset-scored targets.
            train_config = dataclasses.replace(train_config, oracle_candidates=sampled)
        if train_config.rollout_batch_size is None:
            # Collection rollouts at once: each holds its oracle's candidate reconstructions.
            train_config = dataclasses.replace(train_config, rollout_batch_size=cfg.oracle_batch_size)
        t0 = time.perf_counter()
        self.log(f"training the {obj} acquisition: {train_config.rounds} rounds x {train_config.configs_per_round} configs")
        params, history = acquisition.train(
            spec, est.ensemble.belief, est.params, self.dataset(obj).train.positions, acquisition.AcquisitionConfig(),
            train_config, jax.random.key(cfg.training_seed), log=lambda line: self.log(f"  {obj} acquisition {line}"))
        meta = {"object": obj, "estimator": str(est.path), "train_config": dataclasses.asdict(train_config),
                "device": jax.devices()[0].device_kind, "wall_time_s": round(time.perf_counter() - t0, 2),
                "history": {k: [float(x) for x in v] for k, v in history.items()}}
        acquisition.save(self._acquisition_dir(obj), params, acquisition.AcquisitionConfig(), meta)
        self.log(f"trained the {obj} acquisition in {time.perf_counter() - t0:.1f}s")
        return self._acquisition_dir(obj)

    # ---------------------------------------------------------------- provenance

    def provenance(self, obj: str, archs=("xattn",)) -> dict[str, Any]:
        """Where the data and models of `obj` came from, for the result files."""
        out: dict[str, Any] = {"data": self.data_source(obj), "n_test": int(len(self.dataset(obj).test))}
        for arch in archs:
            est = self.estimator(obj, arch)
            out[arch] = {"path": display_path(est.path), "members": est.members, "steps": est.train_config.steps,
                         "training_seed": est.train_config.seed, "width": est.model_config.width}
        return out

