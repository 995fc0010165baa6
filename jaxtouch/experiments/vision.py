"""Vision available: active touch on top of a noisy depth camera and a learned shape prior.

SPEC: "active touch lowers occluded-region error by only about 4 to 6%, and random and
oracle placement perform almost the same." Protocol:

- Each cloth test configuration is rendered by the overhead depth camera
  (`jaxtouch.vision.depth`); its *occluded* vertices are those with another surface more than
  the camera's `occlusion_gap` in front of them. Configurations with no occluded vertex
  are left out (their occluded error is undefined).
- Per (evaluation seed, configuration), one noisy depth frame is drawn (key
  fold_in(rollout key, FRAME_STREAM)) and held fixed through the rollout; the
  vision+touch ensemble's belief closes over it (`VisionEnsemble.belief_fn`, built inside
  the vmapped rollout, so the per-configuration points are ordinary traced values and the
  rollout, policies and oracle of `jaxtouch.active.rollout` / `jaxtouch.active.policies` run unchanged).
- Policies: random; learned (trained on vision+touch rollouts against this experiment's own
  expected oracle, `train_vision_policy`, `<checkpoints>/<obj>/vision_acquisition`; where no
  such checkpoint is shipped, the touch-only acquisition applied to the vision+touch belief,
  and the result says which); oracle (the expected EER upper bound, `jaxtouch.active.oracle`, that
  minimises the true error of the OCCLUDED vertices by default, the quantity measured here;
  `oracle_objective="total"` uses the library's all-vertex oracle instead).
- Registration: the depth points are anonymous and a square sheet's yaw is uniform, so
  depth alone knows the surface only up to the grid's 8 symmetries; the vision+touch
  ensemble is trained and averaged modulo them (`jaxtouch.vision.model`, registration
  "symmetry") and the depth-only error is also reported after the best symmetry
  (`vision_only.*_aligned`). `side_by_side`: depth only, touch only and depth+touch.
- Every policy starts from the object's `initial_touches` random touches and the same keys
  (paired with random). The occluded error after K touches is recorded through the
  rollout's `record` hook, which sees the belief before each policy step, so rollouts run
  to max budget + 1 (the last touch is chosen but not scored).
- Contrast: the touch-only estimator (`checkpoints/<obj>/xattn`) with random touches on the
  same configurations and keys, and the vision-only error (no touch at all).

Output `vision.json` (+ `vision.csv`): per policy and budget the mean/std over seeds of
the occluded-vertex error and its % reduction vs random; `gain_vs_random` (mean over
budgets, per seed) for learned and oracle, which `claims.vision_claims` reads; and a
`claim` block with the active-gain range and the random-vs-oracle gap.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import time
from pathlib import Path
from typing import Any, ClassVar

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from jaxtouch.active import acquisition, oracle, policies, rollout
from jaxtouch.active.rollout import PolicyContext
from jaxtouch.core.assets import display_path
from jaxtouch.core.errors import JaxtouchError
from jaxtouch.core.metrics import mean_vertex_error
from jaxtouch.core.objects import get_object
from jaxtouch.core.types import Touches
from jaxtouch.experiments.active import (
    SampledOraclePolicy,
    chunk_provenance,
    oracle_draws,
    only_rollouts,
    resumed_rollouts,
    rollout_machine,
    save_raw,
)
from jaxtouch.experiments.assets import TimeLimitReached
from jaxtouch.experiments.configs import candidate_batch, oracle_candidates_per_step, stable_id
from jaxtouch.experiments.results import stat
from jaxtouch.vision.depth import (
    CameraConfig,
    VisionData,
    load_vision,
    observe,
    render_dataset,
    save_vision,
    vision_path,
)
from jaxtouch.vision.model import aligned_error, grid_symmetries

FRAME_STREAM = 0x5EE
"""fold_in constant of a rollout key that gives its depth frame (distinct from the rollout's own split)."""
POLICIES = ("random", "learned", "oracle")
OBJECTIVES = ("occluded", "total")
SEED_MEANING = ("evaluation seed: picks the depth frame's noise, dropout and subsample, the initial random touches, "
                "the touch noise and the random policy's choices; the same for every policy (paired). Models are "
                "trained once.")


@dataclasses.dataclass(frozen=True)
class VisionExperimentConfig:
    """What the vision experiment adds to the reproduction preset (sizes come from the preset)."""

    camera: CameraConfig = CameraConfig()
    """The depth camera (renders, noise, dropout)."""
    points: int = 256
    """Depth points per frame given to the vision+touch estimator."""
    policies: tuple[str, ...] = POLICIES
    """Touch-placement policies; 'random' is the reference and always runs."""
    oracle_objective: str = "occluded"
    """'occluded': the oracle minimises the occluded vertices' true error (what is measured);
    'total': the library's oracle, minimising the error of all vertices."""
    budgets: tuple[int, ...] | None = None
    """Budgets K reported; None: the object's (cloth 10/15/20/30)."""
    min_occluded: int = 1
    """A test configuration is evaluated only with at least this many occluded vertices."""
    render_workers: int | None = None
    """Threads for the obstacle ray casts when rendering (None: all cores)."""
    oracle_candidates: int | None = 16
    """Candidates the vision oracle reconstructs at once (the smaller of this and the preset's
    `oracle_candidates`; None: the preset's). Its memory grows with rollouts x candidates x noise
    draws x members x (depth points + touches)^2: the preset's 200 at 8 rollouts and D = 4 asked
    55 GiB at once of an H100. The scores do not depend on it."""

    def __post_init__(self):
        if self.oracle_objective not in OBJECTIVES:
            raise JaxtouchError(f"oracle_objective must be one of {OBJECTIVES}, got {self.oracle_objective!r}")
        unknown = sorted(set(self.policies) - set(POLICIES))
        if unknown:
            raise JaxtouchError(f"unknown vision policies {unknown}; known: {', '.join(POLICIES)}")
        if "random" not in self.policies:
            object.__setattr__(self, "policies", ("random",) + tuple(self.policies))
        if self.oracle_candidates is not None and self.oracle_candidates < 1:
            raise JaxtouchError(f"oracle_candidates must be at least 1 (or None), got {self.oracle_candidates}")


@flax.struct.dataclass
class WeightedOraclePolicy:
    """EER oracle on a weighted error: touch the candidate whose tentative touch minimises the
    true error averaged with `weights` over vertices (here: the occluded vertices), in
    expectation over the touch's noise (`jaxtouch.active.oracle`, variant `expected` by default)."""

    weights: Float[Array, "N"]
    batch_size: int | None = flax.struct.field(pytree_node=False, default=None)
    """Candidates reconstructed at once; None: all scored candidates."""
    sampled: int | None = flax.struct.field(pytree_node=False, default=None)
    """None: score every vertex (the exact oracle). A number: score that many untouched
    candidates drawn at random each step (a cheaper lower bound, as the CPU presets'
    active-sensing oracle); the others get -inf."""
    variant: str = flax.struct.field(pytree_node=False, default=oracle.DEFAULT_VARIANT)
    """'expected', 'noise_free' or 'clairvoyant' (`jaxtouch.active.oracle.VARIANTS`)."""
    draws: int = flax.struct.field(pytree_node=False, default=oracle.DEFAULT_DRAWS)
    """Noise draws D of the expected oracle."""
    name: ClassVar[str] = "oracle"
    needs_truth: ClassVar[bool] = True

    def scores(self, ctx: PolicyContext, key: PRNGKeyArray) -> Float[Array, "N"]:
        truth = ctx.truth
        if self.sampled is not None and self.sampled < ctx.n_vertices:
            draw = jnp.where(ctx.touched(), -1.0, jax.random.uniform(key, (ctx.n_vertices,)))
            _, candidates = jax.lax.top_k(draw, self.sampled)
            candidates = candidates.astype(jnp.int32)
        else:
            candidates = jnp.arange(ctx.n_vertices, dtype=jnp.int32)
        errors = oracle.oracle_errors(self.variant, ctx.belief_fn, ctx.touches, truth.vertices, key=key,
                                      n_draws=self.draws, sigma=truth.sigma, noise=truth.noise,
                                      batch_size=self.batch_size, candidates=candidates, weights=self.weights)
        return jnp.full((ctx.n_vertices,), -jnp.inf).at[candidates].set(-errors)


def _policy(name, weights, policy_params, acq_config, oracle_candidates, objective, sampled=None,
            draws=oracle.DEFAULT_DRAWS):
    if name == "random":
        return policies.RandomPolicy()
    if name == "learned":
        return policies.LearnedPolicy(params=policy_params, config=acq_config)
    if objective == "occluded":
        return WeightedOraclePolicy(weights=weights, batch_size=oracle_candidates, sampled=sampled, draws=draws)
    if sampled is not None:
        return SampledOraclePolicy(candidates=sampled, draws=draws)
    return policies.OraclePolicy(batch_size=oracle_candidates, draws=draws)


def _rollouts(vision_params, touch_params, policy_params, vertices, keys, occluded, ranges, *, vision_ensemble,
              touch_ensemble, spec, name, budget, camera, points, acq_config, oracle_candidates, objective,
              sampled=None, draws=oracle.DEFAULT_DRAWS):
    """One chunk of rollouts, vmapped over (configuration, key). Jit this.

    Returns per rollout: occluded error after initial..budget touches, total error after the
    same touches, the occluded and total error from vision alone (no touch), and the same two
    after aligning the vision-only estimate by the best of the grid's symmetries
    (`jaxtouch.vision.model.aligned_error`: the depth points cannot fix the labelling).
    """
    initial = spec.initial_touches
    perms = jnp.asarray(grid_symmetries(spec.grid_shape))

    def one(v, k, occ, r):
        if name == "touch_only":
            belief_fn = functools.partial(touch_ensemble.belief, touch_params)
            policy = policies.RandomPolicy()
        else:
            frame = observe(jax.random.fold_in(k, FRAME_STREAM), r, camera, points)
            belief_fn = vision_ensemble.belief_fn(vision_params, frame)
            policy = _policy(name, occ, policy_params, acq_config, oracle_candidates, objective, sampled, draws)
        record = lambda ctx: mean_vertex_error(ctx.belief.mean, ctx.truth.vertices, occ)  # noqa: E731
        result = rollout.rollout(policy, belief_fn, spec, v, k, budget + 1, record=record)
        prior = belief_fn(Touches.empty(1)).mean
        return (result.records, result.errors[initial - 1:budget],
                mean_vertex_error(prior, v, occ), mean_vertex_error(prior, v),
                aligned_error(prior, v, perms, occ), aligned_error(prior, v, perms))

    return jax.vmap(one)(vertices, keys, occluded, ranges)


def vision_data(assets, obj: str, camera: CameraConfig, workers: int | None = None) -> VisionData:
    """Clean renders of the object's dataset: the shipped cache, or rendered (and cached) now.

    Shipped data reads `data/<obj>_vision.npz`, rendering it there first if it is missing
    or was made with another camera; synthetic data renders into `<out>/cache/`.
    """
    dataset = assets.dataset(obj)
    path = (vision_path(obj) if assets.config.data == "shipped"
            else Path(assets.out_dir) / "cache" / f"{obj}_vision_{assets.config.name}.npz")
    if path.is_file():
        try:
            cached = load_vision(path, dataset)
            if cached.camera == camera:
                return cached
        except JaxtouchError as e:
            assets.log(f"vision/{obj}: re-rendering ({e})")
    t0 = time.perf_counter()
    rendered = render_dataset(dataset, camera, workers=workers)
    save_vision(rendered, path)
    assets.log(f"vision/{obj}: rendered {len(rendered)} depth frames in {time.perf_counter() - t0:.1f}s -> {path}")
    return rendered


def vision_estimator(assets, obj: str, vd: VisionData, cfg: VisionExperimentConfig):
    """The vision+touch ensemble: shipped `checkpoints/<obj>/vision`, or trained at the preset's size."""
    from jaxtouch.estimator.model import ModelConfig
    from jaxtouch.estimator.train import TrainConfig
    from jaxtouch.vision import train as vision_train

    if not assets.config.train:
        return vision_train.load(vision_train.default_path(obj))
    path = Path(assets.checkpoint_root) / obj / "vision"
    if path.is_dir():
        return vision_train.load(path)
    rc = assets.config
    spec = get_object(obj)
    model_config = ModelConfig.for_object(spec.name, **({} if rc.model_width is None else {"width": rc.model_width}))
    train_kwargs: dict[str, Any] = {"members": rc.members, "seed": rc.training_seed}
    if rc.train_steps is not None:
        train_kwargs.update(steps=rc.train_steps, log_every=max(1, min(50, rc.train_steps)))
    t0 = time.perf_counter()
    est = vision_train.train_vision(assets.dataset(obj), vd, model_config, TrainConfig(**train_kwargs), path,
                                    points=cfg.points, progress=True, data_source=assets.data_source(obj))
    assets.log(f"trained {obj}/vision in {time.perf_counter() - t0:.1f}s")
    return est


VISION_POLICY_DIR = "vision_acquisition"
"""Checkpoint directory name (beside `vision/`) of the learned policy trained for this experiment."""


def _rounds_note(config_path: Path) -> str:
    """' (R of N training rounds)' for a policy whose training stopped early (a snapshot), else ''."""
    meta = json.loads(config_path.read_text())
    done, planned = meta.get("rounds_completed"), (meta.get("train_config") or {}).get("rounds")
    return f" ({done} of {planned} training rounds)" if done is not None and planned and done < planned else ""


def vision_policy_path(assets, obj: str, vd: VisionData, vest, cfg: VisionExperimentConfig):
    """(checkpoint, description) of the experiment's learned policy.

    Presets that train: `<checkpoints>/<obj>/vision_acquisition`, trained here (if missing)
    against this experiment's own expected oracle (`train_vision_policy`). Shipped models:
    `checkpoints/<obj>/vision_acquisition` when it is shipped, else the touch-only acquisition
    applied to the vision+touch belief (its features are belief-only), which the result says.
    """
    if assets.config.train:
        path = Path(assets.checkpoint_root) / obj / VISION_POLICY_DIR
        if not (path / "config.json").is_file():
            train_vision_policy(assets, obj, vd, vest, cfg, path)
        return path, "acquisition trained on vision+touch rollouts against this experiment's expected oracle"
    shipped = acquisition.default_path(obj).parent / VISION_POLICY_DIR
    if (shipped / "config.json").is_file():
        return shipped, ("acquisition trained on vision+touch rollouts against this experiment's expected oracle"
                         + _rounds_note(shipped / "config.json"))
    return (Path(assets.acquisition_path(obj)),
            "touch-only acquisition network applied to the vision+touch belief (no vision policy shipped)")


def train_vision_policy(assets, obj: str, vd: VisionData, vest, cfg: VisionExperimentConfig, out,
                        train_config: acquisition.AcquisitionTrainConfig | None = None, snapshot=None,
                        state=None):
    """Train the learned acquisition on vision+touch rollouts against the experiment's own oracle.

    The library's trainer (`jaxtouch.active.acquisition.train`), with a belief per training
    configuration: the vision+touch ensemble closed over one noisy depth frame of it (key
    fold_in(rollout key, FRAME_STREAM), as in the evaluation), and targets from the expected
    oracle of the experiment's objective (occluded vertices by default, `oracle_objective`).
    Configurations without an occluded vertex are left out, as in the evaluation. With
    `snapshot` (a directory) the policy of the rounds completed so far is written there after
    each round, atomically, with `rounds_completed` in its meta. With `state` (a directory) the
    whole training state is kept there and a rerun resumes from it (`acquisition.train`).
    """
    import dataclasses as dc

    rc = assets.config
    dataset = assets.dataset(obj)
    spec = dataset.spec
    train = dataset.split == "train"
    positions = dataset.positions[train]
    train_vd = vd.select(train)
    weights = (train_vd.occluded.astype(np.float32) if cfg.oracle_objective == "occluded"
               else np.ones(train_vd.occluded.shape, np.float32))
    keep = train_vd.occluded.sum(axis=1) >= cfg.min_occluded
    if not keep.any():
        raise JaxtouchError(f"no {obj} train configuration has {cfg.min_occluded} or more occluded vertices")
    ranges = train_vd.ranges.reshape(len(train_vd), -1)
    tc = train_config or acquisition.train_preset(rc.acquisition_preset)
    tc = dc.replace(tc, oracle_draws=oracle_draws(rc),
                    oracle_candidates=tc.oracle_candidates or oracle_candidates_per_step(spec, rc),
                    oracle_batch_size=tc.oracle_batch_size or rc.oracle_candidates,
                    rollout_batch_size=tc.rollout_batch_size or rc.oracle_batch_size)
    camera, points, ensemble = cfg.camera, vest.points, vest.ensemble

    def belief_for(params, extra, key):
        r, w = extra
        return ensemble.belief_fn(params, observe(jax.random.fold_in(key, FRAME_STREAM), r, camera, points)), w

    t0 = time.perf_counter()

    def meta(history, rounds_done):
        return {"object": obj, "estimator": display_path(vest.path) if vest.path else None,
                "objective": cfg.oracle_objective, "train_config": dc.asdict(tc), "camera": camera.to_dict(),
                "device": jax.devices()[0].device_kind, "wall_time_s": round(time.perf_counter() - t0, 2),
                "rounds_completed": rounds_done,
                "history": {k: [float(x) for x in v] for k, v in history.items()}}

    def on_round(rounds_done, params, history):
        acquisition.save(snapshot, params, acquisition.AcquisitionConfig(), meta(history, rounds_done))
        assets.log(f"  {obj} vision acquisition snapshot after round {rounds_done}/{tc.rounds}: {snapshot}")

    params, history = acquisition.train(
        spec, ensemble.belief, vest.params, positions[keep], acquisition.AcquisitionConfig(), tc,
        jax.random.key(rc.training_seed), log=lambda line: assets.log(f"  {obj} vision acquisition {line}"),
        extras=(jnp.asarray(ranges[keep]), jnp.asarray(weights[keep])), belief_for=belief_for,
        on_round=on_round if snapshot is not None else None, state=state)
    acquisition.save(out, params, acquisition.AcquisitionConfig(), meta(history, tc.rounds))
    assets.log(f"trained the {obj} vision acquisition in {time.perf_counter() - t0:.1f}s -> {out}")
    return Path(out)


_OUTPUTS = ("occluded", "total", "vision_occluded", "vision_total", "vision_occluded_aligned", "vision_total_aligned")


def _evaluate(name, fn_kwargs, params, vertices, keys, occluded, ranges, chunk, log, cache_dir=None, deadline=None):
    """Roll `name` out on every (seed, configuration) in chunks of one compiled shape.

    Args (beyond the rollout's own):
      cache_dir: if given, every finished chunk is saved there and reused by a rerun (the
        directory name carries the models' fingerprint), so a cut-off run keeps its chunks.
      deadline: `time.time()` after which no new chunk starts (raises TimeLimitReached).

    Returns numpy arrays: occluded (S, B, budget - initial + 1), total (same), vision-only
    occluded (S, B) and total (S, B), and those two after symmetry alignment.
    """
    from tqdm.auto import tqdm

    seeds, b = keys.shape[:2]
    total = seeds * b
    flat_keys = keys.reshape((total,) + keys.shape[2:])
    index = np.tile(np.arange(b), seeds)
    fn = jax.jit(functools.partial(_rollouts, name=name, **fn_kwargs))
    chunk = max(1, min(chunk, total))
    outs = []
    with tqdm(total=total, initial=resumed_rollouts(cache_dir, total, chunk), desc=f"vision {name}",
              unit="rollout", dynamic_ncols=True) as bar:
        for start in range(0, total, chunk):
            keep = min(chunk, total - start)
            cached = None if cache_dir is None else Path(cache_dir) / f"chunk{start:06d}.npz"
            if cached is not None and cached.is_file():
                with np.load(cached) as z:
                    outs.append([z[k] for k in _OUTPUTS])
            else:
                if deadline is not None and time.time() > deadline:
                    raise TimeLimitReached(f"vision {name}: stopped after {start}/{total} rollouts")
                idx = np.arange(start, start + chunk) % total       # the last chunk wraps; extras dropped
                cfg_idx = index[idx]
                t0 = time.perf_counter()
                out = fn(*params, vertices[cfg_idx], flat_keys[idx], occluded[cfg_idx], ranges[cfg_idx])
                outs.append([np.asarray(x)[:keep] for x in jax.device_get(out)])
                if cached is not None:
                    save_raw(cached, {**dict(zip(_OUTPUTS, outs[-1])), "machine": np.asarray(rollout_machine()),
                                      "seconds": np.asarray(time.perf_counter() - t0)})
                bar.update(keep)
    stacked = [np.concatenate([o[i] for o in outs]) for i in range(len(_OUTPUTS))]
    return [x.reshape((seeds, b) + x.shape[1:]) for x in stacked]


def _stamp(*trees) -> str:
    """Short fingerprint of the models and settings a policy's vision rollouts depend on, so
    cached chunks under .partial/ are never reused after any of them changes."""
    h = hashlib.sha256()
    for tree in trees:
        for leaf in jax.tree.leaves(tree):
            h.update(np.ascontiguousarray(np.asarray(leaf)).tobytes() if hasattr(leaf, "shape") else repr(leaf).encode())
        h.update(repr(jax.tree.structure(tree)).encode())
    return h.hexdigest()[:12]


def run_vision(assets, obj: str = "cloth", config: VisionExperimentConfig | None = None,
               rollouts_only: tuple[str, ...] | None = None):
    """The vision experiment on `obj` (cloth): returns (payload, csv rows) for `write_result`.

    `rollouts_only` (as in `jaxtouch.experiments.active.run_active`): train or load the
    vision+touch ensemble, roll out only these policies ('touch_only' included) into the
    `.partial/` chunk caches and return None; `()` only trains the ensemble.
    """
    cfg = config or VisionExperimentConfig()
    rc = assets.config
    dataset = assets.dataset(obj)
    spec = dataset.spec
    budgets = list(cfg.budgets or spec.budgets)
    budget = max(budgets)
    initial = spec.initial_touches
    if min(budgets) < initial:
        raise JaxtouchError(f"budgets {budgets} must be at least the {initial} initial touches")
    vd = vision_data(assets, obj, cfg.camera, cfg.render_workers)
    is_test = dataset.split == "test"
    test_vision = vd.select(is_test)
    vest = vision_estimator(assets, obj, vd, cfg)
    if vest.camera != cfg.camera:
        raise JaxtouchError(f"the vision estimator at {vest.path} was trained with another camera than the experiment's")
    test = dataset.test
    occluded_all = test_vision.occluded
    eligible = set(np.flatnonzero(occluded_all.sum(axis=1) >= cfg.min_occluded).tolist())
    order = [int(i) for i in assets.test_order(obj) if int(i) in eligible]
    if not order:
        raise JaxtouchError(f"no {obj} test configuration has {cfg.min_occluded} or more occluded vertices")
    n_cheap, seeds_cheap = rc.policy_size("random")
    ids = np.asarray(order if n_cheap is None else order[:n_cheap], np.int64)
    vertices = jnp.asarray(test.positions[ids])
    occluded = jnp.asarray(occluded_all[ids], jnp.float32)
    ranges = jnp.asarray(test_vision.ranges[ids].reshape(len(ids), -1))
    key = jax.random.fold_in(jax.random.key(rc.seed), stable_id(f"vision/{obj}"))
    all_keys = rollout.rollout_keys(key, seeds_cheap, len(ids))
    touch_est = assets.estimator(obj, "xattn")
    sampled = oracle_candidates_per_step(spec, rc)
    draws = oracle_draws(rc)
    fn_kwargs = dict(vision_ensemble=vest.ensemble, touch_ensemble=touch_est.ensemble, spec=spec, budget=budget,
                     camera=cfg.camera, points=vest.points, objective=cfg.oracle_objective, sampled=sampled,
                     draws=draws)
    columns = [k - initial for k in budgets]                     # record index of "after K touches"

    results: dict[str, dict[str, np.ndarray]] = {}
    meta: dict[str, dict[str, Any]] = {}
    names = only_rollouts(["random"] + [p for p in cfg.policies if p != "random"] + ["touch_only"], rollouts_only,
                          f"vision/{obj}", "among")
    # Only a run that rolls the learned policy out needs it (and a preset that trains would train it
    # here): a split run's cheap pieces go on without it.
    policy_path, policy_kind = (vision_policy_path(assets, obj, vd, vest, cfg) if "learned" in names
                                else (None, None))
    for name in names:
        n_configs, seeds = rc.policy_size("oracle" if name == "oracle" else "random")
        n_configs = len(ids) if n_configs is None else min(n_configs, len(ids))
        policy_params, acq_config = None, None
        if name == "learned":
            policy_params, acq_config, _ = acquisition.load(policy_path)
        candidates = candidate_batch(spec.n_vertices, rc.oracle_candidates, cfg.oracle_candidates)
        kwargs = {**fn_kwargs, "acq_config": acq_config, "oracle_candidates": candidates}
        chunk = rc.oracle_batch_size if name == "oracle" else rc.batch_size
        assets.log(f"vision/{obj}: {name} on {n_configs} configs x {seeds} seeds, {budget} touches")
        t0 = time.perf_counter()
        cache = Path(assets.out_dir) / ".partial" / (
            f"{rc.name}-vision_{obj}-{name}-{n_configs}x{seeds}-c{chunk}-s{sampled}-d{draws}-o{len(_OUTPUTS)}-"
            f"{_stamp(vest.params, touch_est.params, policy_params, acq_config, cfg, vest.ensemble.registration)}")
        occ, tot, v_occ, v_tot, v_occ_al, v_tot_al = _evaluate(name, kwargs, (vest.params, touch_est.params, policy_params),
                                           vertices[:n_configs], all_keys[:seeds, :n_configs], occluded[:n_configs],
                                           ranges[:n_configs], chunk, assets.log, cache_dir=cache,
                                           deadline=getattr(assets, "deadline", None))
        seconds = time.perf_counter() - t0
        results[name] = {"occluded": occ[..., columns], "total": tot[..., columns], "vision_occluded": v_occ,
                         "vision_total": v_tot, "vision_occluded_aligned": v_occ_al, "vision_total_aligned": v_tot_al}
        meta[name] = {"n_configs": int(n_configs), "seeds": int(seeds), "seconds": round(seconds, 2),
                      "rollouts": chunk_provenance(cache)}
        assets.log(f"vision/{obj}: {name} done in {seconds:.1f}s, occluded error at K={budget} "
                   f"{occ[..., -1].mean() * 1000:.2f} mm")

    if rollouts_only is not None:
        return None
    return _summarize(results, meta, budgets, cfg, vest, touch_est, ids, occluded_all, assets, obj,
                      policy_kind=policy_kind, draws=draws)


def _reduction(errors: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Per-seed % reduction (S, K) of config-mean errors vs the reference on the same seeds/configs."""
    s, b = errors.shape[:2]
    ref = reference[:s, :b].mean(axis=1)
    return 100.0 * (ref - errors.mean(axis=1)) / ref


def _summarize(results, meta, budgets, cfg, vest, touch_est, ids, occluded_all, assets, obj,
               policy_kind="touch-only acquisition network applied to the vision+touch belief (not retrained)",
               draws=oracle.DEFAULT_DRAWS):
    random = results["random"]
    policies_out, reduction, gain, rows = {}, {}, {}, []
    for name, r in results.items():
        if name == "touch_only":
            continue
        red = _reduction(r["occluded"], random["occluded"])       # (S, K)
        reduction[name] = [stat(red[:, j]) for j in range(len(budgets))]
        gain[name] = stat(red.mean(axis=1))
        policies_out[name] = {**meta[name],
                              "occluded_error": [stat(r["occluded"].mean(axis=1)[:, j]) for j in range(len(budgets))],
                              "total_error": [stat(r["total"].mean(axis=1)[:, j]) for j in range(len(budgets))]}
        for seed in range(red.shape[0]):
            for j, k in enumerate(budgets):
                rows.append({"object": obj, "estimator": "vision+touch", "policy": name, "seed": seed, "budget": k,
                             "n_configs": r["occluded"].shape[1],
                             "occluded_error": float(r["occluded"][seed, :, j].mean()),
                             "total_error": float(r["total"][seed, :, j].mean()),
                             "occluded_reduction_vs_random": float(red[seed, j])})
    touch = results["touch_only"]
    vision_gain = _reduction(random["occluded"], touch["occluded"])  # vision+touch random vs touch-only random
    for seed in range(touch["occluded"].shape[0]):
        for j, k in enumerate(budgets):
            rows.append({"object": obj, "estimator": "touch", "policy": "random", "seed": seed, "budget": k,
                         "n_configs": touch["occluded"].shape[1],
                         "occluded_error": float(touch["occluded"][seed, :, j].mean()),
                         "total_error": float(touch["total"][seed, :, j].mean()),
                         "occluded_reduction_vs_random": float("nan")})
    learned_means = [s["mean"] for s in reduction.get("learned", [])]
    oracle_means = [s["mean"] for s in reduction.get("oracle", [])]
    claim = {
        "statement": "with vision, active touch lowers occluded-region error by only about 4 to 6%, and random and "
                     "oracle placement perform almost the same",
        "paper_active_gain_range": [4.0, 6.0],
        "active_gain_range": [min(learned_means), max(learned_means)] if learned_means else None,
        "oracle_gain_range": [min(oracle_means), max(oracle_means)] if oracle_means else None,
        "random_vs_oracle_gap": max(abs(m) for m in oracle_means) if oracle_means else None,
        "vision_vs_touch_only_occluded_reduction": [stat(vision_gain[:, j])["mean"] for j in range(len(budgets))],
    }
    n_occ = occluded_all[ids].sum(axis=1)
    payload = {
        "object": obj, "budgets": budgets, "initial_touches": get_object(obj).initial_touches,
        "seed_meaning": SEED_MEANING, "config_ids": ids.tolist(),
        "oracle_objective": cfg.oracle_objective,
        "oracle_candidates_per_step": oracle_candidates_per_step(get_object(obj), assets.config),
        "learned_policy": policy_kind,
        "oracle": {"variant": oracle.DEFAULT_VARIANT, "draws": draws},
        "registration": vest.ensemble.registration,
        "camera": cfg.camera.to_dict(), "points": vest.points,
        "occluded_vertices": {"mean_fraction": float(n_occ.mean() / occluded_all.shape[1]),
                              "min": int(n_occ.min()), "max": int(n_occ.max())},
        "policies": policies_out,
        "reduction_vs_random": reduction,
        "gain_vs_random": {k: v for k, v in gain.items() if k != "random"},
        "vision_only": {"occluded_error": stat(random["vision_occluded"].mean(axis=1)),
                        "total_error": stat(random["vision_total"].mean(axis=1)),
                        "occluded_error_aligned": stat(random["vision_occluded_aligned"].mean(axis=1)),
                        "total_error_aligned": stat(random["vision_total_aligned"].mean(axis=1))},
        "side_by_side": {
            "meaning": "occluded-vertex error (m): depth only (after symmetry alignment), touch only (random "
                       "touches), depth+touch (random touches), per budget",
            "depth_only": stat(random["vision_occluded_aligned"].mean(axis=1)),
            "touch_only": [stat(touch["occluded"].mean(axis=1)[:, j]) for j in range(len(budgets))],
            "depth_touch": [stat(random["occluded"].mean(axis=1)[:, j]) for j in range(len(budgets))]},
        "touch_only": {**meta["touch_only"],
                       "occluded_error": [stat(touch["occluded"].mean(axis=1)[:, j]) for j in range(len(budgets))],
                       "total_error": [stat(touch["total"].mean(axis=1)[:, j]) for j in range(len(budgets))]},
        "vision_vs_touch_only": [stat(vision_gain[:, j]) for j in range(len(budgets))],
        "claim": claim,
        "models": {"vision": {"path": display_path(vest.path), "members": int(jax.tree_util.tree_leaves(vest.params)[0].shape[0]),
                              "steps": vest.train_config.steps, "width": vest.ensemble.config.width},
                   **assets.provenance(obj)},
    }
    return payload, rows
