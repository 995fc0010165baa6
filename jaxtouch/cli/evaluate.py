"""`jaxtouch evaluate`: active-sensing rollouts of several policies on the test split.

    jaxtouch evaluate --object cloth --policies random,gp,variance,learned,oracle \
        --budget 15 --n-configs 200 --seeds 10 --json results/active_cloth_k15.json

Every policy is rolled out on the same test configurations with the same seeds: the same
initial random touches and the same touch noise, so the comparison is paired. The JSON
holds, per policy under `policies`, `error` (K numbers: the mean error after touch 1..K
over configurations and seeds), `std` (K numbers: std over seeds of the per-seed mean),
`reduction_vs_random` (percent, when random is evaluated), and the raw per-seed,
per-configuration errors and chosen vertices.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from jaxtouch.cli import _args
from jaxtouch.core.errors import JaxtouchError


def register(subparsers) -> None:
    p = subparsers.add_parser("evaluate", help="compare touch-selection policies by rollouts on the test split",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _args.add_object_arg(p, what="object to evaluate")
    p.add_argument("--policies", default="random,gp,variance,learned,oracle",
                   help="comma-separated policies among random, gpis, gp, variance, learned, oracle "
                        "(default: all but gpis)")
    p.add_argument("--budget", type=int, required=True, help="touches per rollout K")
    p.add_argument("--n-configs", type=int, default=0,
                   help="test configurations to evaluate, the first N of the split (default 0: all)")
    p.add_argument("--seeds", type=int, default=3, help="seeds per configuration (default 3)")
    p.add_argument("--json", required=True, type=Path, help="result JSON file to write")
    p.add_argument("--estimator", default=None,
                   help="estimator checkpoint directory or shipped name (default: the shipped <object> ensemble)")
    p.add_argument("--policy-checkpoint", type=Path, default=None,
                   help="acquisition checkpoint for 'learned' (default: checkpoints/<object>/acquisition)")
    p.add_argument("--baselines", type=Path, default=None,
                   help="fitted baselines JSON for 'gp' (default: checkpoints/<object>/baselines.json)")
    _args.add_data_arg(p)
    p.add_argument("--split", default="test", choices=["test", "train"], help="which split to roll out on (default test)")
    p.add_argument("--initial", type=int, default=None, help="random touches before a policy chooses (default: the object's)")
    p.add_argument("--seed", type=int, default=0, help="base seed of noise, initial touches and random choices")
    p.add_argument("--rollout-batch-size", type=int, default=64,
                   help="rollouts run at once for the deployable policies (default 64)")
    p.add_argument("--oracle-rollout-batch-size", type=int, default=8,
                   help="rollouts run at once for the oracle, which reconstructs N candidates per step (default 8)")
    p.add_argument("--oracle-batch-size", type=int, default=None,
                   help="candidates the oracle reconstructs at once (default: all N)")
    p.add_argument("--oracle-draws", type=int, default=None,
                   help="noise draws D the expected oracle averages over (default: oracle.DEFAULT_DRAWS)")
    p.add_argument("--oracle-impl", default="xla", choices=("xla", "fused"),
                   help="how the oracle reconstructs its candidates: xla, or fused (one Pallas kernel over "
                        "every candidate; the same errors; on a GPU about as fast as xla, 1.12x faster on an "
                        "H100 and 1.15x slower on an H200; interpreted, far slower, elsewhere; cross-attention "
                        "estimators only)")
    p.add_argument("--oracle-variant", default="expected", choices=("expected", "noise_free", "clairvoyant"),
                   help="oracle variant: expected (the EER oracle), noise_free, or clairvoyant (knows the "
                        "rollout's noise; for comparison only)")
    _args.declare_outputs(p, json=_args.FILE)
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    import time

    import jax
    import numpy as np

    from jaxtouch import baselines
    from jaxtouch.active import policies
    from jaxtouch.active.rollout import check_budget, evaluate_policies, summarize
    from jaxtouch.cli._args import require_positive
    from jaxtouch.core import data
    from jaxtouch.core.fileio import atomic_path
    from jaxtouch.core.metrics import percent_reduction
    from jaxtouch.core.objects import get_object
    from jaxtouch.estimator import load as estimator

    spec = get_object(args.object)
    names = policies.parse_names(args.policies)
    initial = spec.initial_touches if args.initial is None else args.initial
    check_budget(spec, args.budget, initial)
    require_positive(args, "seeds", "rollout_batch_size", "oracle_rollout_batch_size", "oracle_batch_size",
                     "oracle_draws")
    if args.n_configs < 0:
        raise JaxtouchError(f"--n-configs must be >= 0 (0: all), got {args.n_configs}")

    source = args.data if args.data is not None else data.dataset_path(args.object)
    dataset = data.load_dataset(source)
    if dataset.object != args.object:
        raise JaxtouchError(f"{source} holds {dataset.object!r} configurations, not {args.object!r}")
    split = dataset.subset(args.split)
    available = len(split)
    if available == 0:
        raise JaxtouchError(f"{source} has no {args.split} configurations")
    n_configs = available if args.n_configs == 0 else args.n_configs
    if n_configs > available:
        raise JaxtouchError(f"--n-configs {n_configs} exceeds the {available} {args.split} configurations")
    vertices = split.positions[:n_configs]

    est = estimator.load(args.estimator or args.object)
    if est.spec.name != spec.name:
        raise JaxtouchError(f"the estimator is for {est.spec.name!r}, not {spec.name!r}")
    fitted = baselines.load_baselines(args.baselines or spec.name) if {"gp", "gpis"} & set(names) else None
    gp_params = fitted.gp_params if fitted is not None else None
    gpis_params = fitted.gpis_params if fitted is not None else None
    if "gpis" in names and gpis_params is None:
        raise JaxtouchError(f"{args.baselines or baselines.baselines_path(spec.name)} has no GPIS section; run "
                            f"`jaxtouch fit-baselines --object {spec.name} --gpis-only`")
    if args.oracle_impl == "fused" and "oracle" in names:
        from jaxtouch.estimator import fused

        fused.check_supported(est.ensemble.config)
        note = fused_oracle_note(jax.default_backend())
        if note:
            print(f"jaxtouch: note: {note}", file=sys.stderr)
    built = {
        name: policies.make(name, spec, gp_params=gp_params, gpis_params=gpis_params,
                            acquisition_path=args.policy_checkpoint,
                            oracle_batch_size=args.oracle_batch_size, oracle_variant=args.oracle_variant,
                            oracle_impl=args.oracle_impl,
                            **({} if args.oracle_draws is None else {"oracle_draws": args.oracle_draws}))
        for name in names
    }
    device = jax.devices()[0].device_kind
    print(f"evaluating {', '.join(names)} on {n_configs} {args.split} {spec.name} configurations x "
          f"{args.seeds} seeds, budget {args.budget} ({initial} random first), device {device}", flush=True)
    t0 = time.perf_counter()
    results = {}
    for name, policy in built.items():
        # The oracle holds N candidate reconstructions per rollout step: fewer rollouts at once.
        batch = args.oracle_rollout_batch_size if policy.needs_truth else args.rollout_batch_size
        results.update(evaluate_policies(
            {name: policy}, est.ensemble.belief, est.params, spec, vertices, jax.random.key(args.seed), args.budget,
            seeds=args.seeds, initial=initial, batch_size=min(batch, n_configs * args.seeds),
            log=lambda line: print(line, flush=True),
        ))
    out = {}
    for name, result in results.items():
        entry = summarize(result.errors)
        entry["final_error"] = entry["error"][-1]
        entry["errors_raw"] = np.asarray(result.errors).tolist()          # (seeds, configs, budget)
        entry["vertex_ids"] = np.asarray(result.vertex_ids).tolist()      # (seeds, configs, budget)
        out[name] = entry
    if "random" in out:
        reference = np.asarray(out["random"]["error"])
        for entry in out.values():
            entry["reduction_vs_random"] = percent_reduction(np.asarray(entry["error"]), reference).tolist()
    document = {
        "object": spec.name,
        "budget": args.budget,
        "initial": initial,
        "n_configs": n_configs,
        "seeds": args.seeds,
        "seed": args.seed,
        "split": args.split,
        "config_indices": np.flatnonzero(dataset.split == args.split)[:n_configs].tolist(),
        "dataset": str(source),
        "estimator": str(est.path) if est.path is not None else str(args.estimator or args.object),
        "policy_checkpoint": str(args.policy_checkpoint) if args.policy_checkpoint else None,
        "device": device,
        "wall_time_s": time.perf_counter() - t0,
        "policies": out,
    }
    with atomic_path(args.json) as tmp:
        tmp.write_text(json.dumps(document) + "\n")
    summary = ", ".join(f"{n} {e['final_error']:.5f}" for n, e in out.items())
    print(f"wrote {args.json}: error after {args.budget} touches: {summary}")
    return 0


def fused_oracle_note(backend: str) -> str | None:
    """What `--oracle-impl fused` should tell a user on `backend` (None on a GPU, where it compiles)."""
    if backend == "gpu":
        return None
    return (f"--oracle-impl fused runs its Pallas kernel in the interpreter on {backend}: the same errors "
            "as --oracle-impl xla, far slower")
