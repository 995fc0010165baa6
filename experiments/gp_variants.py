"""Table I's margin over the GP baseline under other GP hyperparameters (a side study, not in the paper).

    python experiments/gp_variants.py --run results/paper --out results/gp_variants

Our estimator beats the GP over the grid (`gp_grid`; Table I's "GPIS" column before the
implicit-surface GPIS) by far less than the paper's +67 to +78 % over its GPIS. This measures how
much of that margin is the baseline's fit: on the run's own models, test split and
Table I touch sets (the same key, so the `fitted` row reproduces the run's table1 exactly), it
scores the estimator, IDW and the GP at its fitted hyperparameters, at the fit's starting point
(amplitudes at the train spread, lengthscale 0.3), with every lengthscale 3x longer (smoother)
and 3x shorter, and with one amplitude and lengthscale shared by x, y and z. Writes
<out>/gp_variants.json and .csv: every method's error and the estimator's % reduction vs each.
"""

import argparse
import dataclasses
import functools
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxtouch.core.errors import JaxtouchError


def variants(fitted, initial, name: str = "gp_grid") -> dict:
    """GP hyperparameter variants, by name (`name` and `name`_initial, _smooth3, _rough3, _shared)."""
    shared = dataclasses.replace(
        fitted, amplitude=jnp.full((3,), jnp.sqrt(jnp.mean(jnp.square(fitted.amplitude)))),
        lengthscale=jnp.full((3,), jnp.exp(jnp.mean(jnp.log(fitted.lengthscale)))))
    return {
        name: fitted,
        f"{name}_initial": initial,
        f"{name}_smooth3": dataclasses.replace(fitted, lengthscale=fitted.lengthscale * 3.0),
        f"{name}_rough3": dataclasses.replace(fitted, lengthscale=fitted.lengthscale / 3.0),
        f"{name}_shared": shared,
    }


def grid_gp_name(run) -> str:
    """The name the run's table1 gives the GP over the grid: `gp_grid` since Table I also has the
    implicit-surface GPIS; `gpis` in a run made before it (where that column was this GP)."""
    import json

    path = Path(run) / "table1.json"
    if not path.is_file():
        return "gp_grid"
    objects = json.loads(path.read_text()).get("objects") or {}
    return "gp_grid" if any("gp_grid" in (o.get("error") or {}) for o in objects.values()) else "gpis"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", default="results/paper", help="a reproduction's output (its models and table1)")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--out", required=True)
    parser.add_argument("--objects", default="cloth,rope")
    args = parser.parse_args(argv)

    from jaxtouch.baselines.gp import initial_params
    from jaxtouch.experiments import estimation
    from jaxtouch.experiments.assets import Assets
    from jaxtouch.experiments.configs import stable_id
    from jaxtouch.experiments.presets import get_preset
    from jaxtouch.experiments.results import machine, write_result

    try:
        config = get_preset(args.preset)
        assets = Assets(config, args.run, log=lambda line: print(line, flush=True))
        grid = grid_gp_name(args.run)
        payload = {"run": args.run, "machine": machine(), "grid_gp": grid, "objects": {}}
        rows = []
        for obj in args.objects.split(","):
            t0 = time.perf_counter()
            dataset = assets.dataset(obj)
            spec = dataset.spec
            idw_power, fitted = assets.baselines(obj)
            gps = variants(fitted, initial_params(dataset.train, fitted.kernel), grid)
            pairs = [estimation.estimator_method("estimator", assets.estimator(obj, "xattn")),
                     (estimation.Method("idw", functools.partial(estimation._idw, spec)), jnp.asarray(idw_power))]
            pairs += [(estimation.Method(name, functools.partial(estimation._gp_mean, spec)), p) for name, p in gps.items()]
            methods = tuple(m for m, _ in pairs)
            params = {m.name: p for m, p in pairs}
            ids = assets.test_subset(obj, config.estimation_configs)
            key = jax.random.fold_in(jax.random.key(config.seed), stable_id(f"table1/{obj}"))
            # One GP per compiled call, as in table1 (several GPs' LAPACK calls inside one lax.map
            # deadlocked XLA:CPU here); the same key gives every call the same touch sets.
            vertices = dataset.test.positions[ids]
            groups = [methods[:3]] + [(m,) for m in methods[3:]]
            errors = np.concatenate([
                estimation.estimation_errors(g, {m.name: params[m.name] for m in g}, vertices, key, spec.budgets,
                                             config.estimation_seeds, batch_size=config.batch_size)
                for g in groups], axis=-1)
            names = tuple(m.name for m in methods)
            comparisons = tuple(("estimator", n) for n in names if n != "estimator")
            summary = estimation.summarize(errors, names, spec.budgets, comparisons)
            summary["hyperparameters"] = {n: {"lengthscale": np.asarray(p.lengthscale).tolist(),
                                              "amplitude": np.asarray(p.amplitude).tolist(), "kernel": p.kernel}
                                          for n, p in gps.items()}
            summary.update({"n_configs": int(len(ids)), "seconds": round(time.perf_counter() - t0, 2)})
            payload["objects"][obj] = summary
            rows += estimation.long_rows(errors, obj, names, spec.budgets, ids)
            print(f"{obj}: {len(ids)} configs x {config.estimation_seeds} seeds in {summary['seconds']:.0f}s", flush=True)
            for n in names[1:]:
                red = summary["reduction"][f"estimator_vs_{n}"]
                err = summary["error"][n]
                print(f"  {n:14s} E " + " / ".join(f"{1000 * e['mean']:.1f}" for e in err) + " mm; estimator "
                      + " / ".join(f"{r['mean']:+.1f}" for r in red) + " %", flush=True)
        Path(args.out).mkdir(parents=True, exist_ok=True)
        print(write_result(args.out, "gp_variants", payload, rows, preset=args.preset))
    except JaxtouchError as e:
        print(f"gp_variants: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
