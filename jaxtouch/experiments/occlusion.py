"""Occlusion: the active-sensing gains on each severity third of the test set.

The test split is cut into thirds by the dataset's severity (fraction of vertices
self-occluded from above; `configs.severity_thirds`, by rank). The gain of a policy on a
third is its % error reduction vs random on that third's configurations, per evaluation
seed, from the same paired rollouts as the active-sensing experiment (`active_<obj>.npz`),
so it costs no new rollouts. The paper gives one number per third without a budget; we
average the per-budget gains over the object's budgets and keep the per-budget gains too.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from jaxtouch.experiments.configs import THIRD_NAMES, severity_thirds
from jaxtouch.experiments.results import ResultError, stat

POLICIES = ("learned", "oracle")


def third_gains(raw: dict[str, np.ndarray], policy: str) -> tuple[np.ndarray, np.ndarray]:
    """Per-seed gains of `policy` vs random on each third.

    Args:
      raw: the arrays of `active_<obj>.npz` (errors_<policy> (S, B, K), thirds (B,), budgets).
      policy: a policy present in `raw`.

    Returns:
      (gains, counts): gains (3, S, len(budgets)) in %, NaN for a third with no
      configuration; counts (3,) configurations per third.
    """
    errors, reference = raw[f"errors_{policy}"], raw["errors_random"]
    s, b = errors.shape[:2]
    thirds = raw["thirds"][:b]
    columns = np.asarray(raw["budgets"]) - 1
    gains = np.full((3, s, len(columns)), np.nan)
    counts = np.zeros(3, np.int64)
    for t in range(3):
        members = thirds == t
        counts[t] = int(members.sum())
        if counts[t]:
            e = errors[:, members][..., columns].mean(axis=1)
            r = reference[:s, :b][:, members][..., columns].mean(axis=1)
            gains[t] = 100.0 * (r - e) / r
    return gains, counts


def run_occlusion(assets, objects: tuple[str, ...]) -> tuple[dict, list[dict]]:
    """Gains per severity third for each object, from its active-sensing raw rollouts."""
    out_dir = Path(assets.out_dir)
    payload: dict[str, Any] = {"thirds": list(THIRD_NAMES), "objects": {},
                               "seed_meaning": "the active-sensing evaluation seeds (same rollouts)"}
    rows = []
    for obj in objects:
        path = out_dir / f"active_{obj}.npz"
        if not path.is_file():
            raise ResultError(f"{path} not found: run the active_{obj} experiment before occlusion")
        with np.load(path) as z:
            raw = {k: z[k] for k in z.files}
        severity = assets.dataset(obj).test.severity
        thirds_all = severity_thirds(severity)
        edges = [float(severity[thirds_all == t].max()) for t in range(2)]
        entry: dict[str, Any] = {"budgets": raw["budgets"].tolist(), "severity_edges": edges,
                                 "severity_range": [[float(severity[thirds_all == t].min()),
                                                     float(severity[thirds_all == t].max())] for t in range(3)],
                                 "gain": {}, "gain_by_budget": {}, "n_configs": {}, "seeds": {}}
        for policy in POLICIES:
            if f"errors_{policy}" not in raw:
                continue
            gains, counts = third_gains(raw, policy)
            entry["gain"][policy] = [stat(np.nanmean(gains[t], axis=-1)) if counts[t] else None for t in range(3)]
            entry["gain_by_budget"][policy] = [[stat(gains[t, :, k]) for k in range(gains.shape[-1])]
                                               if counts[t] else None for t in range(3)]
            entry["n_configs"][policy] = counts.tolist()
            entry["seeds"][policy] = int(gains.shape[1])
            for t in range(3):
                for seed in range(gains.shape[1]):
                    rows.append({"object": obj, "policy": policy, "third": THIRD_NAMES[t], "seed": seed,
                                 "n_configs": int(counts[t]), "gain_mean_over_budgets": float(np.mean(gains[t, seed]))})
        payload["objects"][obj] = entry
        assets.log(f"occlusion/{obj}: " + ", ".join(
            f"{p} " + "/".join("-" if g is None else f"{g['mean']:+.1f}" for g in entry["gain"][p])
            for p in entry["gain"]))
    return payload, rows
