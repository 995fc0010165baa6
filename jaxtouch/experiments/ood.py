"""Out-of-distribution evaluation: the estimator against IDW in distribution and on a held-out
scene family, side by side at the object's budgets.

In distribution is the test split of the dataset the estimator was trained on (its train split);
out of distribution is a dataset of a scene family no training configuration came from
(`jaxtouch simulate --family edge`; every configuration of it is used, whatever its split label).
Both are evaluated exactly as Table I is (`jaxtouch.experiments.estimation`: nested random touch
sets, one per evaluation seed and configuration, the same touches for both methods).

Example (tiny: an untrained rope ensemble, synthetic data standing in for both sets):
    >>> import jax
    >>> from jaxtouch.core import data
    >>> from jaxtouch.estimator.ensemble import Ensemble
    >>> from jaxtouch.estimator.load import Estimator
    >>> from jaxtouch.estimator.model import ModelConfig
    >>> from jaxtouch.estimator.train import TrainConfig
    >>> ens = Ensemble(ModelConfig(grid_shape=(40, 1), width=16))
    >>> est = Estimator(spec=data.synthetic("rope", 1).spec, ensemble=ens, params=ens.init(jax.random.key(0), 2),
    ...                 model_config=ens.config, train_config=TrainConfig(members=2))
    >>> out = ood_comparison(est, 2.0, data.synthetic("rope", 10, seed=1), data.synthetic("rope", 4, seed=2),
    ...                      jax.random.key(0), check_families=False)
    >>> out["budgets"], sorted(out["sets"])
    ([4, 6, 8, 12], ['held_out', 'in_distribution'])
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxtouch.core.data import Dataset
from jaxtouch.core.errors import DatasetError
from jaxtouch.experiments.estimation import (
    Method,
    _idw,
    estimation_errors,
    estimator_method,
    summarize,
)

SETS = ("in_distribution", "held_out")


def check_held_out(train_dataset: Dataset, held_out: Dataset) -> None:
    """Raise DatasetError unless `held_out` is of scene families absent from `train_dataset`.

    Both must record families (`Dataset.family`); the held-out set's families must not occur in
    the training data, and the objects must match.
    """
    if held_out.object != train_dataset.object:
        raise DatasetError(f"held-out set is {held_out.object}, the training data {train_dataset.object}")
    if held_out.family is None or train_dataset.family is None:
        raise DatasetError("both datasets must record scene families (made before scene families existed?); "
                           "pass check_families=False to compare them anyway")
    shared = sorted(set(np.unique(held_out.family)) & set(np.unique(train_dataset.train.family)))
    if shared:
        raise DatasetError(f"the held-out set's families {shared} occur in the training split")


def ood_comparison(estimator, idw_power: float, dataset: Dataset, held_out: Dataset, key, *,
                   n_configs: int | None = None, seeds: int = 1, budgets=None, batch_size: int = 8,
                   check_families: bool = True, test_ids=None) -> dict[str, Any]:
    """Estimator and IDW errors on the in-distribution test split and on the held-out family.

    Args:
      estimator: a trained `Estimator` of the object.
      idw_power: the IDW power (fitted on the train split).
      dataset: the training dataset; its test split is the in-distribution set.
      held_out: a dataset of held-out scene families; all its configurations are used.
      key: PRNG key of the touch sets (folded with the set's index).
      n_configs: at most this many configurations of each set (the first ones).
      seeds: evaluation seeds.
      budgets: touch budgets (default: the object's).
      batch_size: configurations evaluated at once.
      check_families: refuse a held-out set whose families occur in the training split.
      test_ids: indices into the test split to use as the in-distribution set (default: its first
        `n_configs`), e.g. the evaluation order the other experiments of a run score.

    Returns:
      {'object', 'budgets', 'seeds', 'sets': {'in_distribution' | 'held_out': {'n_configs',
      'families', 'error': {'estimator', 'idw'}, 'reduction': {'estimator_vs_idw'}}}} with
      per-budget {'mean', 'std', 'per_seed'} entries (errors in metres, reductions in %).
    """
    spec = estimator.spec
    if dataset.object != spec.name:
        raise DatasetError(f"dataset is {dataset.object}, the estimator {spec.name}")
    if check_families:
        check_held_out(dataset, held_out)
    budgets = tuple(int(b) for b in (budgets or spec.budgets))
    est_method, est_params = estimator_method("estimator", estimator)
    import functools

    methods = (est_method, Method("idw", functools.partial(_idw, spec)))
    params = {"estimator": est_params, "idw": jnp.asarray(idw_power, jnp.float32)}
    names = tuple(m.name for m in methods)
    out: dict[str, Any] = {"object": spec.name, "budgets": list(budgets), "seeds": int(seeds), "sets": {}}
    for i, (name, part) in enumerate(zip(SETS, (dataset.test, held_out))):
        if len(part) == 0:
            raise DatasetError(f"the {name.replace('_', '-')} set has no configurations")
        if name == "in_distribution" and test_ids is not None:
            part = part.select(np.asarray(test_ids))
        else:
            part = part.select(np.arange(min(len(part), n_configs or len(part))))
        errors = estimation_errors(methods, params, part.positions, jax.random.fold_in(key, i), budgets, seeds,
                                   batch_size=batch_size)
        summary = summarize(errors, names, budgets, (("estimator", "idw"),))
        fam = {} if part.family is None else {str(k): int(v) for k, v in zip(*np.unique(part.family, return_counts=True))}
        out["sets"][name] = {"n_configs": int(len(part)), "families": fam,
                             "error": summary["error"], "reduction": summary["reduction"]}
    return out


def ood_rows(result: dict[str, Any]) -> list[tuple[int, tuple[float, ...]]]:
    """(K, (in-dist estimator mm, IDW mm, vs IDW %, held-out estimator mm, IDW mm, vs IDW %)) per budget."""
    rows = []
    for k, budget in enumerate(result["budgets"]):
        cells: tuple[float, ...] = ()
        for name in SETS:
            s = result["sets"][name]
            cells += (1000 * s["error"]["estimator"][k]["mean"], 1000 * s["error"]["idw"][k]["mean"],
                      s["reduction"]["estimator_vs_idw"][k]["mean"])
        rows.append((budget, cells))
    return rows


def format_ood(result: dict[str, Any]) -> str:
    """A plain-text side-by-side table of `ood_comparison` (errors in mm, reductions in %)."""
    sets = result["sets"]
    head = (f"{result['object']}: in distribution {sets['in_distribution']['n_configs']} test configurations, "
            f"held out {sets['held_out']['n_configs']} ({', '.join(sets['held_out']['families']) or 'families unknown'}), "
            f"{result['seeds']} seeds")
    lines = [head, f"{'K':>4} | {'in-dist est':>11} {'IDW':>7} {'vs IDW':>7} | {'held-out est':>12} {'IDW':>7} {'vs IDW':>7}"]
    for b, (a, b_, c, d, e, f) in ood_rows(result):
        lines.append(f"{b:>4} | {a:11.1f} {b_:7.1f} {c:+6.1f}% | {d:12.1f} {e:7.1f} {f:+6.1f}%")
    return "\n".join(lines)
