"""Sensitivity of Table II's gains to the regime: the initial random touches and the touch noise.

Table II and the active-sensing sections run the paper's regime (the object's initial
random touches, sigma = 0.02 m). This experiment reruns random, the GP policies (Table II's
GPIS variance after Yi 2016, and the GP over the grid's variance) and learned (and the
oracle on a prefix of the configurations and seeds: `sensitivity_oracle_size`, else as the
active experiment sizes it) on
each object of the preset with

- 3 or 5 initial random touches before the policy chooses, and
- touch noise sigma at 1 % or 2 % of the object's extent,

a 2 x 2 grid of regimes, so a reader sees how the regime moves the gains. The extent of an
object is the median over its train configurations of the largest side of the axis-aligned
bounding box. The estimator, GP and learned policy are the run's (trained at sigma = 0.02
with the object's own initial touches); only the rollouts change. Every policy of one regime
uses the same keys (paired with random), and the keys differ between regimes. Budgets below
the number of initial touches are not reported.

Output `sensitivity.json` (+ `.csv`): per object and regime, the % error reduction vs
random of every policy at the object's budgets (mean and std over seeds) and random's error.
`table(doc)` renders it for the report.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxtouch.active import rollout
from jaxtouch.core.errors import JaxtouchError
from jaxtouch.experiments.active import (
    _models_stamp,
    chunk_provenance,
    make_policy,
    only_rollouts,
    paired_reduction,
    resumed_rollouts,
    rollout_machine,
    save_raw,
)
from jaxtouch.experiments.assets import TimeLimitReached
from jaxtouch.experiments.configs import candidate_batch, stable_id
from jaxtouch.experiments.results import stat

POLICIES = ("random", "gpis", "gp", "learned", "oracle")
"""Policies of the table (those of the preset among them); random is the reference."""
SEED_MEANING = ("evaluation seed: picks a rollout's initial random touches, the touch noise and the random policy's "
                "choices in one regime; the same for every policy of the regime (paired). Models are trained once.")


@dataclasses.dataclass(frozen=True)
class Regime:
    """Initial random touches and touch noise (as a fraction of the object's extent)."""

    initial: int
    sigma_fraction: float

    @property
    def name(self) -> str:
        return f"{self.initial} initial, sigma {100 * self.sigma_fraction:g}%"


REGIMES = (Regime(3, 0.01), Regime(3, 0.02), Regime(5, 0.01), Regime(5, 0.02))


def extent(train_positions: np.ndarray) -> float:
    """Median over configurations of the largest side of the axis-aligned bounding box (metres)."""
    x = np.asarray(train_positions, np.float64)
    if x.ndim != 3 or x.shape[0] == 0:
        raise JaxtouchError("the extent needs at least one (N, 3) configuration")
    return float(np.median((x.max(axis=1) - x.min(axis=1)).max(axis=-1)))


def _rollouts(params, policy, vertices, keys, sigma, *, ensemble, spec, budget, initial):
    """One chunk of rollouts (vmapped); sigma is traced, so every noise level shares the program."""
    belief_fn = functools.partial(ensemble.belief, params)

    def one(v, k):
        result = rollout.rollout(policy, belief_fn, spec, v, k, budget, initial, sigma=sigma)
        return result.errors

    return jax.vmap(one)(vertices, keys)


def _run(name, policy, est, vertices, keys, budget, initial, sigma, chunk, cache_dir, deadline, fns):
    from tqdm.auto import tqdm

    spec = est.spec
    seeds, b = keys.shape[:2]
    total = seeds * b
    flat_keys = keys.reshape((total,) + keys.shape[2:])
    index = np.tile(np.arange(b), seeds)
    chunk = max(1, min(chunk, total))
    key_fn = (name, initial, chunk)
    if key_fn not in fns:
        fns[key_fn] = jax.jit(functools.partial(_rollouts, ensemble=est.ensemble, spec=spec, budget=budget,
                                                initial=initial))
    fn = fns[key_fn]
    out = []
    with tqdm(total=total, initial=resumed_rollouts(cache_dir, total, chunk), desc=f"{spec.name} {name}",
              unit="rollout", dynamic_ncols=True) as bar:
        for start in range(0, total, chunk):
            keep = min(chunk, total - start)
            cached = Path(cache_dir) / f"chunk{start:06d}.npz"
            if cached.is_file():
                with np.load(cached) as z:
                    out.append(z["errors"])
                continue
            if deadline is not None and time.time() > deadline:
                raise TimeLimitReached(f"sensitivity {spec.name} {name}: stopped after {start}/{total} rollouts")
            idx = np.arange(start, start + chunk) % total
            t0 = time.perf_counter()
            e = np.asarray(fn(est.params, policy, vertices[index[idx]], flat_keys[idx], jnp.float32(sigma)))[:keep]
            save_raw(cached, {"errors": e, "machine": np.asarray(rollout_machine()),
                              "seconds": np.asarray(time.perf_counter() - t0)})
            out.append(e)
            bar.update(keep)
    return np.concatenate(out).reshape(seeds, b, budget)


def run_sensitivity(assets, objects=None, regimes=REGIMES, rollouts_only: tuple[str, ...] | None = None):
    """The sensitivity grid on `objects` (default: the preset's sensitivity objects, else its
    active objects) with the preset's sensitivity policies (else its policies); (payload, csv rows).

    `rollouts_only` (as in `jaxtouch.experiments.active.run_active`): roll out only these
    policies into the run's chunk caches and return None, so a run split across machines (the
    oracle on a GPU, the cheap policies on a CPU) assembles the table with a plain call.
    """
    cfg = assets.config
    objects = tuple(objects or cfg.sensitivity_objects or cfg.active_objects)
    chosen = cfg.policies if cfg.sensitivity_policies is None else cfg.sensitivity_policies
    names = only_rollouts(["random"] + [p for p in POLICIES if p in chosen and p != "random"], rollouts_only,
                          "sensitivity", "in the table's")
    payload = {"policy_names": names, "regimes": [dataclasses.asdict(r) | {"name": r.name} for r in regimes],
               "seed_meaning": SEED_MEANING, "objects": {}}
    rows = []
    fns: dict = {}
    for obj in objects:
        dataset = assets.dataset(obj)
        spec = dataset.spec
        est = assets.estimator(obj, "xattn")
        size = extent(dataset.train.positions)
        budget = spec.max_budget
        ids = assets.test_subset(obj, cfg.active_configs)
        vertices = jnp.asarray(dataset.test.positions[ids])
        candidates = candidate_batch(spec.n_vertices, cfg.oracle_candidates)
        policies = {n: make_policy(n, spec, assets, candidates) for n in names}
        entry = {"extent_m": size, "budgets": list(spec.budgets), "config_ids": ids.tolist(), "regimes": []}
        for regime in regimes:
            if regime.initial >= budget:
                raise JaxtouchError(f"sensitivity/{obj}: {regime.initial} initial touches leave no choice "
                                    f"within the largest budget {budget}")
            sigma = regime.sigma_fraction * size
            key = jax.random.fold_in(jax.random.key(cfg.seed), stable_id(f"sensitivity/{obj}/{regime.name}"))
            all_keys = rollout.rollout_keys(key, cfg.active_seeds, len(ids))
            budgets = [k for k in spec.budgets if k > regime.initial]
            errors_by = {}
            sizes = {}
            for name in names:
                n_configs, seeds = cfg.policy_size(name, sensitivity=True)
                n_configs = len(ids) if n_configs is None else min(n_configs, len(ids))
                chunk = cfg.oracle_batch_size if name == "oracle" else cfg.batch_size
                stamp = _models_stamp(name, obj, est, assets)
                if name == "oracle":
                    stamp += f"-{policies[name].variant}{policies[name].draws}"
                cache = (Path(assets.out_dir) / ".partial" /
                         f"{cfg.name}-sensitivity_{obj}-i{regime.initial}-s{regime.sigma_fraction:g}-{name}-"
                         f"{n_configs}x{seeds}-c{chunk}-{stamp}")
                t0 = time.perf_counter()
                errors_by[name] = _run(name, policies[name], est, vertices[:n_configs], all_keys[:seeds, :n_configs],
                                       budget, regime.initial, sigma, chunk, cache, getattr(assets, "deadline", None),
                                       fns)
                sizes[name] = {"n_configs": int(n_configs), "seeds": int(seeds),
                               "seconds": round(time.perf_counter() - t0, 2), "rollouts": chunk_provenance(cache)}
                assets.log(f"sensitivity/{obj} [{regime.name}] {name}: {n_configs} configs x {seeds} seeds, "
                           f"{time.perf_counter() - t0:.1f}s")
            if rollouts_only is not None:
                continue
            random = errors_by["random"]
            reduction = {}
            for name, errors in errors_by.items():
                red = paired_reduction(errors, random)
                reduction[name] = [stat(red[:, k - 1]) if k in budgets else None for k in spec.budgets]
                for seed in range(errors.shape[0]):
                    for k in budgets:
                        rows.append({"object": obj, "regime": regime.name, "initial": regime.initial,
                                     "sigma_fraction": regime.sigma_fraction, "sigma_m": sigma, "policy": name,
                                     "seed": seed, "budget": k, "n_configs": errors.shape[1],
                                     "error": float(errors[seed, :, k - 1].mean()),
                                     "reduction_vs_random": float(red[seed, k - 1])})
            entry["regimes"].append({
                "name": regime.name, "initial": regime.initial, "sigma_fraction": regime.sigma_fraction,
                "sigma_m": sigma, "policies": sizes, "reduction_vs_random": reduction,
                "random_error": [stat(random.mean(axis=1)[:, k - 1]) if k in budgets else None for k in spec.budgets],
            })
        payload["objects"][obj] = entry
    if rollouts_only is not None:
        return None
    return payload, rows


def table(doc: dict | None) -> str:
    """Markdown: per object, one row per (regime, K) with random's error and every policy's % reduction."""
    from jaxtouch.experiments import tables

    if not doc:
        return ("Not run in this reproduction: `sensitivity.json` is written by `jaxtouch reproduce --only "
                "sensitivity`; rerun `--only report` afterwards and this section fills in.")
    policies = [p for p in doc["policy_names"] if p != "random"]
    out = []
    for obj, entry in doc["objects"].items():
        header = ["regime", "sigma (mm)", "K", "random error (mm)"] + [tables.OUR_POLICY_NAMES.get(p, p) for p in policies]
        rows = []
        for reg in entry["regimes"]:
            for j, k in enumerate(entry["budgets"]):
                if reg["random_error"][j] is None:
                    continue
                err = reg["random_error"][j]
                rows.append([reg["name"], f"{reg['sigma_m'] * 1000:.1f}", str(k),
                             tables.fmt_stat({**err, "mean": err["mean"] * 1000, "std": (err.get("std") or 0) * 1000},
                                             signed=False)]
                            + [tables.fmt_stat(reg["reduction_vs_random"][p][j]) for p in policies])
        sizes = "; ".join(f"{p}: {s['n_configs']} configs x {s['seeds']} seeds"
                          for p, s in entry["regimes"][0]["policies"].items())
        out += [f"### {obj} (extent {entry['extent_m'] * 1000:.0f} mm)", "",
                "% error reduction vs random (mean ± std over seeds) per regime and budget:", "",
                tables.markdown_table(header, rows), "", f"Sizes: {sizes}.", ""]
    return "\n".join(out)
