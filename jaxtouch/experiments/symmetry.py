"""Does an estimator depend on how the grid is labelled? Errors under every grid symmetry.

Each test configuration x is relabelled by each symmetry g of the object's grid
(`jaxtouch.core.symmetry`: the same surface, its vertex v renamed g(v)), and reconstructed from
the same physical touches: the touch of vertex v at position o becomes the touch of vertex g(v)
at the same o (same noise). A method that only uses the surface is unchanged by this: IDW's
grid distances are invariant, so its error is the same under every g (a check of the setup),
while an estimator that learned which way up the material lies is not.

For each (evaluation seed s, configuration b) one random touch set of the budget is drawn from
the key fold_in(fold_in(key, s), b), as in `jaxtouch.experiments.estimation`.

Example (the shipped rope, 8 configurations):
    >>> import jax, jaxtouch
    >>> from jaxtouch import baselines
    >>> from jaxtouch.core import data
    >>> est = jaxtouch.load("rope")
    >>> x = data.load("rope").test.positions[:8]
    >>> out = symmetry_report(est, baselines.load_baselines("rope").idw_power, x, jax.random.key(0), budget=4)
    >>> [row["symmetry"] for row in out["symmetries"]]
    ['(i)', '(39-i)']
    >>> abs(out["symmetries"][1]["idw_error"] - out["symmetries"][0]["idw_error"]) < 1e-6
    True
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxtouch.core import symmetry
from jaxtouch.core.metrics import mean_vertex_error
from jaxtouch.core.touch import random_touches
from jaxtouch.experiments.estimation import Method, _idw, estimator_method


def _errors(params, vertices, key, *, methods, table, images, budget: int, seeds: int, batch_size: int):
    def one_config(args):
        x, index = args

        def one_seed(s):
            touches = random_touches(jax.random.fold_in(jax.random.fold_in(key, s), index), x, budget, budget)

            def under(gather, image):
                relabelled = symmetry.relabel(x, gather)
                moved = touches.replace(vertex_ids=jnp.where(touches.mask, image[touches.vertex_ids], 0))
                return jnp.stack([mean_vertex_error(m.reconstruct(params[m.name], moved), relabelled)
                                  for m in methods])

            return jax.vmap(under)(table, images)                     # (G, M)

        return jax.vmap(one_seed)(jnp.arange(seeds))                  # (S, G, M)

    per_config = jax.lax.map(one_config, (vertices, jnp.arange(vertices.shape[0])), batch_size=batch_size)
    return jnp.moveaxis(per_config, 0, 1)                             # (S, B, G, M)


def symmetry_errors(methods: tuple[Method, ...], params: dict, spec, vertices: np.ndarray, key, *,
                    budget: int, seeds: int = 1, batch_size: int = 4) -> np.ndarray:
    """(seeds, B, G, M) mean vertex errors of each method on each relabelled configuration.

    Args:
      methods: the methods (static), e.g. `estimator_method` and IDW.
      params: each method's parameters by name.
      spec: the object (gives the grid).
      vertices: (B, N, 3) configurations.
      key: PRNG key of the touch sets.
      budget: touches per set.
      seeds: evaluation seeds.
      batch_size: configurations at once (bounds memory: each holds G reconstructions).
    """
    table = symmetry.symmetry_table(spec.grid_shape)
    images = np.argsort(table, axis=1).astype(np.int32)               # image[v] = g(v)
    n = vertices.shape[0]
    batch_size = max(1, min(int(batch_size), n))
    padded = np.arange(-(-n // batch_size) * batch_size) % n
    run = jax.jit(functools.partial(_errors, methods=methods, budget=int(budget), seeds=int(seeds),
                                    batch_size=batch_size))
    out = run(dict(params), jnp.asarray(vertices, jnp.float32)[padded], key,
              table=jnp.asarray(table), images=jnp.asarray(images))
    return np.asarray(out)[:, :n]


def symmetry_report(estimator, idw_power: float, vertices: np.ndarray, key, *, budget: int, seeds: int = 1,
                    batch_size: int = 4) -> dict[str, Any]:
    """Estimator and IDW error under every grid symmetry, against the unrelabelled error.

    Returns:
      {'budget', 'n_configs', 'seeds', 'symmetries': [one row per symmetry, identity first:
      {'symmetry': its name, e.g. '(i, 19-j)', 'proper': rotation (True) or mirror (False),
      'estimator_error', 'idw_error' (metres, mean over seeds and configurations),
      'estimator_ratio': estimator error / unrelabelled estimator error,
      'reduction_vs_idw': 100 (E_idw - E_est) / E_idw}], 'worst_ratio'}.
    """
    spec = estimator.spec
    est_method, est_params = estimator_method("estimator", estimator)
    methods = (est_method, Method("idw", functools.partial(_idw, spec)))
    params = {"estimator": est_params, "idw": jnp.asarray(idw_power, jnp.float32)}
    errors = symmetry_errors(methods, params, spec, vertices, key, budget=budget, seeds=seeds,
                             batch_size=batch_size)
    mean = errors.mean(axis=(0, 1))                                    # (G, M)
    rows = []
    for g, (sym, (e_est, e_idw)) in enumerate(zip(symmetry.grid_symmetries(spec.grid_shape), mean)):
        rows.append({"symmetry": sym.name, "proper": sym.proper, "estimator_error": float(e_est),
                     "idw_error": float(e_idw), "estimator_ratio": float(e_est / mean[0, 0]),
                     "reduction_vs_idw": float(100.0 * (e_idw - e_est) / e_idw)})
    return {"object": spec.name, "budget": int(budget), "n_configs": int(vertices.shape[0]), "seeds": int(seeds),
            "symmetries": rows, "worst_ratio": float(max(r["estimator_ratio"] for r in rows))}


def format_report(report: dict[str, Any]) -> str:
    """A plain-text table of `symmetry_report`'s rows (errors in mm)."""
    lines = [f"{report['object']}: K = {report['budget']}, {report['n_configs']} configurations x "
             f"{report['seeds']} seeds",
             f"{'symmetry':>16} {'kind':>8} {'estimator mm':>13} {'IDW mm':>8} {'vs unrelabelled':>16} {'vs IDW %':>9}"]
    for r in report["symmetries"]:
        lines.append(f"{r['symmetry']:>16} {'rotation' if r['proper'] else 'mirror':>8} "
                     f"{1000 * r['estimator_error']:13.1f} {1000 * r['idw_error']:8.1f} "
                     f"{r['estimator_ratio']:16.3f} {r['reduction_vs_idw']:+9.1f}")
    return "\n".join(lines)
