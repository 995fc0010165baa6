"""Active-sensing experiments: every policy rolled out on the same test configurations and seeds.

A rollout (`jaxtouch.active.rollout.rollout`) makes the object's initial random touches, then
lets the policy choose up to the largest budget, recording the true error after every
touch; the error at budget K is read after touch K of the same rollout (greedy policies do
not depend on the final budget). The key of (seed s, configuration b) is
`rollout.rollout_keys(key, S, B)[s, b]` for every policy, so the initial touches and the
touch noise are the same for all policies: comparisons with random are paired.

A seed here is an evaluation seed: it picks the initial random touches, the touch noise
and the random policy's choices. The estimator and the learned policy are trained once.

The oracle is costly (N candidate reconstructions per step), so a preset may give it
fewer configurations and seeds than the cheap policies: a prefix of both (see
`configs.py`); each policy's reduction vs random is computed on its own (configurations,
seeds), against random on exactly those.

One jit per policy: a chunk of rollouts vmapped together; chunks of equal size reuse the
compiled program, and the Python loop over chunks only drives the progress bar.
"""

from __future__ import annotations

import functools
import hashlib
import time
from pathlib import Path
from typing import Any, ClassVar

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from jaxtouch.active import oracle, policies, rollout
from jaxtouch.core.errors import UnknownNameError
from jaxtouch.core.fileio import atomic_path
from jaxtouch.core.objects import ObjectSpec
from jaxtouch.experiments import results
from jaxtouch.experiments.assets import TimeLimitReached
from jaxtouch.experiments.configs import candidate_batch, oracle_candidates_per_step, severity_thirds, stable_id
from jaxtouch.experiments.results import mean_std, stat

SEED_MEANING = ("evaluation seed: picks a rollout's initial random touches, the touch noise of every vertex and the "
                "random policy's choices; the same for every policy (paired). Models are trained once.")


@flax.struct.dataclass
class SampledOraclePolicy:
    """The EER oracle restricted to `candidates` random untouched vertices per step.

    Only for presets that cannot afford the full oracle on a CPU (N reconstructions per
    step and draw; about 17 s per step and draw on cloth with the 5-member ensemble on 2
    cores). Its gain is a lower bound on the full oracle's; the report says which oracle a
    result used. Like the full oracle it expects over the touch noise (`jaxtouch.active.oracle`):
    the candidate subset and the noise draws come from separate streams of the step key.
    """

    candidates: int = flax.struct.field(pytree_node=False)
    """Untouched candidates scored per step (at most N - touches)."""
    variant: str = flax.struct.field(pytree_node=False, default=oracle.DEFAULT_VARIANT)
    """'expected', 'noise_free' or 'clairvoyant' (`jaxtouch.active.oracle.VARIANTS`)."""
    draws: int = flax.struct.field(pytree_node=False, default=oracle.DEFAULT_DRAWS)
    """Noise draws D of the expected oracle."""
    name: ClassVar[str] = "oracle"
    needs_truth: ClassVar[bool] = True

    def scores(self, ctx, key):
        draw = jnp.where(ctx.touched(), -1.0, jax.random.uniform(key, (ctx.n_vertices,)))
        _, picked = jax.lax.top_k(draw, self.candidates)
        picked = picked.astype(jnp.int32)
        errors = oracle.oracle_errors(self.variant, ctx.belief_fn, ctx.touches, ctx.truth.vertices, key=key,
                                      n_draws=self.draws, sigma=ctx.truth.sigma, noise=ctx.truth.noise,
                                      candidates=picked)
        return jnp.full((ctx.n_vertices,), -jnp.inf).at[picked].set(-errors)


def _models_stamp(name: str, obj: str, est, assets) -> str:
    """Short fingerprint of the models a policy's rollouts depend on (the estimator's parameters,
    and the acquisition checkpoint or GP parameters where the policy uses them), so cached
    rollout chunks under .partial/ are never reused after a model changes."""
    h = hashlib.sha256()
    for leaf in jax.tree.leaves(est.params):
        h.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
    if name == "learned":
        h.update((Path(assets.acquisition_path(obj)) / "config.json").read_bytes())
        for f in sorted((Path(assets.acquisition_path(obj)) / "params").rglob("*")):
            if f.is_file():
                h.update(f.read_bytes())
    elif name == "gp":
        for leaf in jax.tree.leaves(assets.baselines(obj)[1]):
            h.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
    elif name == "gpis":
        for leaf in jax.tree.leaves(assets.gpis(obj)):
            h.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
    return h.hexdigest()[:12]


def oracle_draws(config) -> int:
    """Noise draws D of the expected oracle under a preset (its `oracle_draws`, else the default)."""
    d = getattr(config, "oracle_draws", None)
    return oracle.DEFAULT_DRAWS if d is None else int(d)


def make_policy(name: str, spec: ObjectSpec, assets, oracle_candidates: int | None):
    """The policy `name` with this run's fitted GP / trained acquisition (a pytree: a jit argument)."""
    if name == "oracle" and oracle_candidates_per_step(spec, assets.config) is not None:
        return SampledOraclePolicy(candidates=oracle_candidates_per_step(spec, assets.config),
                                   draws=oracle_draws(assets.config))
    if name == "gp":
        return policies.make("gp", spec, gp_params=assets.baselines(spec.name)[1])
    if name == "gpis":
        return policies.make("gpis", spec, gpis_params=assets.gpis(spec.name))
    if name == "learned":
        return policies.make("learned", spec, acquisition_path=assets.acquisition_path(spec.name))
    return policies.make(name, spec, oracle_batch_size=oracle_candidates, oracle_draws=oracle_draws(assets.config))


def _rollouts(params, policy, vertices, keys, *, ensemble, spec, budget, initial=None, sigma=None):
    """Rollouts of one policy for a chunk of (configuration, key) pairs, vmapped.

    `initial` (random touches before the policy) and `sigma` (touch noise) default to the
    object's and the paper's; the sensitivity table varies them."""
    belief_fn = functools.partial(ensemble.belief, params)
    sigma = rollout.SIGMA if sigma is None else sigma

    def one(v, k):
        result = rollout.rollout(policy, belief_fn, spec, v, k, budget, initial, sigma=sigma)
        return result.errors, result.vertex_ids

    return jax.vmap(one)(vertices, keys)


def resumed_rollouts(cache_dir, total: int, chunk: int) -> int:
    """How many of `total` rollouts (in chunks of `chunk`) a rerun finds saved under `cache_dir`,
    so its progress bar starts there and its rate and time left count only new work."""
    if cache_dir is None:
        return 0
    return sum(min(chunk, total - start) for start in range(0, total, chunk)
               if (Path(cache_dir) / f"chunk{start:06d}.npz").is_file())


def chunk_provenance(cache_dir) -> dict[str, Any]:
    """Where and how long the cached rollout chunks under `cache_dir` were computed: a run split
    across machines assembles results from chunks made elsewhere, and its result says so.

    Returns {"machines": sorted machine names ('not recorded' for chunks saved without one),
    "seconds": summed compute seconds of the chunks that recorded it (None if none did)}.
    """
    machines, seconds = set(), None
    for f in sorted(Path(cache_dir).glob("chunk*.npz")) if cache_dir is not None else []:
        with np.load(f) as z:
            machines.add(str(z["machine"]) if "machine" in z.files else "not recorded")
            if "seconds" in z.files:
                seconds = (seconds or 0.0) + float(z["seconds"])
    return {"machines": sorted(machines), "seconds": None if seconds is None else round(seconds, 2)}


def run_policy(name: str, policy, estimator, vertices: np.ndarray, keys, budget: int,
               chunk: int, cache_dir=None,
               deadline: float | None = None, initial: int | None = None,
               sigma: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Roll policy `name` out on every (seed, configuration) pair, in chunks with progress.

    Args:
      name: policy name (for the progress bar).
      policy: the policy pytree (`make_policy`).
      estimator: the trained Estimator (its belief drives every policy).
      vertices: (B, N, 3) configurations.
      keys: (S, B) rollout keys.
      budget: touches per rollout.
      chunk: rollouts per compiled call.
      cache_dir: if given, every finished chunk is saved there and reused by a rerun
        (same policy, sizes and keys), so a long evaluation survives interruption.
      deadline: `time.time()` after which no new chunk starts (raises TimeLimitReached).
      initial, sigma: random touches before the policy and the touch noise (None: the
        object's `initial_touches` and `jaxtouch.core.touch.SIGMA`).

    Returns:
      errors (S, B, budget) and vertex_ids (S, B, budget), numpy.
    """
    from tqdm.auto import tqdm

    spec = estimator.spec
    seeds, b = keys.shape[:2]
    flat_keys = keys.reshape((seeds * b,) + keys.shape[2:])
    config_index = np.tile(np.arange(b), seeds)
    fn = jax.jit(functools.partial(_rollouts, ensemble=estimator.ensemble, spec=spec, budget=budget,
                                   initial=initial, sigma=sigma))
    total = seeds * b
    chunk = max(1, min(chunk, total))
    errors, chosen = [], []
    vertices = jnp.asarray(vertices)
    with tqdm(total=total, initial=resumed_rollouts(cache_dir, total, chunk), desc=f"{spec.name} {name}",
              unit="rollout", dynamic_ncols=True) as bar:
        for start in range(0, total, chunk):
            keep = min(chunk, total - start)
            cached = None if cache_dir is None else Path(cache_dir) / f"chunk{start:06d}.npz"
            if cached is not None and cached.is_file():
                with np.load(cached) as z:
                    e, v = z["errors"], z["vertex_ids"]
            else:
                if deadline is not None and time.time() > deadline:
                    raise TimeLimitReached(f"{spec.name} {name}: stopped after {start}/{total} rollouts")
                idx = np.arange(start, start + chunk) % total          # the last chunk wraps; extras dropped
                t0 = time.perf_counter()
                e, v = fn(estimator.params, policy, vertices[config_index[idx]], flat_keys[idx])
                e, v = np.asarray(e)[:keep], np.asarray(v)[:keep]
                if cached is not None:
                    save_raw(cached, {"errors": e, "vertex_ids": v, "machine": np.asarray(rollout_machine()),
                                      "seconds": np.asarray(time.perf_counter() - t0)})
                bar.update(keep)
            errors.append(e)
            chosen.append(v)
    errors = np.concatenate(errors).reshape(seeds, b, budget)
    chosen = np.concatenate(chosen).reshape(seeds, b, budget)
    return errors, chosen


def paired_reduction(errors: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Per-seed % reduction after every touch: 100 (E_ref - E) / E_ref of config-mean errors.

    Args:
      errors: (S, B, K) a policy's errors.
      reference: (S', B', K) random's errors with S' >= S and B' >= B (the same keys).

    Returns:
      (S, K) per-seed reductions on the policy's own seeds and configurations.
    """
    s, b = errors.shape[:2]
    ref = reference[:s, :b].mean(axis=1)
    return 100.0 * (ref - errors.mean(axis=1)) / ref


def only_rollouts(names: list[str], rollouts_only: tuple[str, ...] | None, where: str, among: str) -> list[str]:
    """The policies of `names` a split run's piece rolls out: all of them (`rollouts_only` None),
    else those named; a name not in `names` is an UnknownNameError ('WHERE: policies [...] are
    not AMONG a, b')."""
    if rollouts_only is None:
        return list(names)
    unknown = sorted(set(rollouts_only) - set(names))
    if unknown:
        raise UnknownNameError(f"{where}: policies {unknown} are not {among} {', '.join(names)}")
    return [n for n in names if n in rollouts_only]


def run_active(assets, obj: str, rollouts_only: tuple[str, ...] | None = None
               ) -> tuple[dict, list[dict], dict[str, np.ndarray]] | None:
    """Active sensing on `obj`: every policy of the preset, paired with random.

    Args:
      rollouts_only: if given, roll out only these policies into the run's `.partial/`
        chunk caches and return None (no result): a run split across machines (the oracle
        on a GPU, the cheap policies on a CPU) then assembles from the caches with a plain
        `run_active`, which recomputes nothing that is cached.

    Returns:
      (payload, csv rows, raw arrays): the raw arrays (per-configuration errors at each
      budget, the evaluated test ids) feed the occlusion experiment and the figures.
    """
    cfg = assets.config
    dataset = assets.dataset(obj)
    spec = dataset.spec
    est = assets.estimator(obj, "xattn")
    budget = spec.max_budget
    budgets = list(spec.budgets)
    ids = assets.test_subset(obj, cfg.active_configs)
    vertices = dataset.test.positions[ids]
    thirds = severity_thirds(dataset.test.severity)[ids]
    key = jax.random.fold_in(jax.random.key(cfg.seed), stable_id(f"active/{obj}"))
    all_keys = rollout.rollout_keys(key, cfg.active_seeds, len(ids))

    raw: dict[str, np.ndarray] = {"test_ids": ids, "thirds": thirds, "budgets": np.asarray(budgets)}
    policies_out: dict[str, Any] = {}
    errors_by_policy: dict[str, np.ndarray] = {}
    names = only_rollouts(["random"] + [p for p in cfg.policies if p != "random"], rollouts_only,
                          f"active/{obj}", "in the preset's")
    for name in names:
        n_configs, seeds = cfg.policy_size(name)
        n_configs = len(ids) if n_configs is None else min(n_configs, len(ids))
        chunk = cfg.oracle_batch_size if name == "oracle" else cfg.batch_size
        candidates = candidate_batch(spec.n_vertices, cfg.oracle_candidates)
        t0 = time.perf_counter()
        assets.log(f"active/{obj}: {name} on {n_configs} configs x {seeds} seeds, {budget} touches")
        policy = make_policy(name, spec, assets, candidates)
        stamp = _models_stamp(name, obj, est, assets)
        if name == "oracle":  # the oracle's variant and draws change its rollouts: never reuse another's chunks
            stamp += f"-{policy.variant}{policy.draws}"
        cache = Path(assets.out_dir) / ".partial" / f"{cfg.name}-active_{obj}-{name}-{n_configs}x{seeds}-c{chunk}-{stamp}"

        errors, chosen = run_policy(name, policy, est, vertices[:n_configs], all_keys[:seeds, :n_configs], budget,
                                    chunk, cache_dir=cache, deadline=getattr(assets, "deadline", None))
        seconds = time.perf_counter() - t0
        errors_by_policy[name] = errors
        raw[f"errors_{name}"] = errors
        raw[f"vertex_ids_{name}"] = chosen
        curve_mean, curve_std = mean_std(errors.mean(axis=1))
        policies_out[name] = {
            "n_configs": int(n_configs), "seeds": int(seeds), "seconds": round(seconds, 2),
            "rollouts": chunk_provenance(cache),
            "error": [stat(errors.mean(axis=1)[:, k - 1]) for k in budgets],
            "curve": {"mean": curve_mean.tolist(), "std": curve_std.tolist()},
        }
        assets.log(f"active/{obj}: {name} done in {seconds:.1f}s "
                   f"({seconds / max(1, n_configs * seeds):.2f}s per rollout)")
    if rollouts_only is not None:
        return None

    reduction: dict[str, list] = {}
    reduction_curve: dict[str, dict] = {}
    rows = []
    for name, errors in errors_by_policy.items():
        red = paired_reduction(errors, errors_by_policy["random"])             # (S, K)
        reduction[name] = [stat(red[:, k - 1]) for k in budgets]
        m, s = mean_std(red)
        reduction_curve[name] = {"mean": m.tolist(), "std": s.tolist()}
        for seed in range(errors.shape[0]):
            for k in budgets:
                rows.append({"object": obj, "policy": name, "seed": seed, "budget": k,
                             "n_configs": errors.shape[1], "error": float(errors[seed, :, k - 1].mean()),
                             "reduction_vs_random": float(red[seed, k - 1])})
    payload = {
        "object": obj, "budgets": budgets, "initial_touches": spec.initial_touches, "max_budget": budget,
        "seed_meaning": SEED_MEANING, "config_ids": ids.tolist(), "policies": policies_out,
        "oracle_candidates_per_step": oracle_candidates_per_step(spec, cfg),
        "oracle": {"variant": oracle.DEFAULT_VARIANT, "draws": oracle_draws(cfg)},
        "reduction_vs_random": reduction, "reduction_curve": reduction_curve,
        "models": assets.provenance(obj),
    }
    return payload, rows, raw


def rollout_machine() -> str:
    return results.machine()


def save_raw(path, raw: dict[str, np.ndarray]) -> None:
    """Atomic .npz of an experiment's raw arrays."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **raw)
