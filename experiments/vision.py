"""Vision-available experiment: writes <out>/vision.json and vision.csv.

    python experiments/vision.py --preset quick --out results
    python experiments/vision.py --preset paper --out results      # GPU machine
    python experiments/vision.py --preset quick --configs 60 --seeds 3 --oracle-configs 12 --out results/vision_cpu
    python experiments/vision.py --preset paper --train-policy checkpoints/cloth/vision_acquisition   # GPU machine

Sizes (configurations, seeds, batch sizes) come from the reproduction preset; the
experiment itself is `jaxtouch.experiments.vision.run_vision`.
"""

from __future__ import annotations

import argparse
import dataclasses
import time


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="quick", help="reproduction preset: tiny, quick or paper")
    parser.add_argument("--out", default="results", help="results directory")
    parser.add_argument("--oracle-objective", default="occluded", choices=["occluded", "total"],
                        help="what the oracle minimises (default: the occluded vertices' error)")
    parser.add_argument("--policies", default="random,learned,oracle", help="comma-separated policies")
    parser.add_argument("--configs", type=int, default=None,
                        help="test configurations of random/learned (default: the preset's)")
    parser.add_argument("--seeds", type=int, default=None, help="evaluation seeds of random/learned (default: the preset's)")
    parser.add_argument("--oracle-configs", type=int, default=None, help="oracle configurations (default: the preset's)")
    parser.add_argument("--oracle-seeds", type=int, default=None, help="oracle seeds (default: the preset's)")
    parser.add_argument("--oracle-sampled", type=int, default=None,
                        help="oracle candidates scored per step, drawn at random (default: the preset's; "
                             "0: every vertex, the exact oracle)")
    parser.add_argument("--train-policy", default=None, metavar="DIR",
                        help="instead of the experiment: train its learned policy on vision+touch rollouts against "
                             "its own expected oracle (the preset's models and acquisition schedule) into DIR")
    parser.add_argument("--policy-preset", default=None,
                        help="acquisition schedule of --train-policy (default: the preset's, e.g. default or tiny)")
    parser.add_argument("--oracle-batch-size", type=int, default=None,
                        help="--train-policy: oracle candidates reconstructed at once (default: the preset's "
                             "oracle_candidates; lower it when the GPU runs out of memory)")
    parser.add_argument("--rollout-batch-size", type=int, default=None,
                        help="--train-policy: training rollouts run at once (default: the preset's oracle_batch_size)")
    parser.add_argument("--snapshot", default=None, metavar="DIR",
                        help="--train-policy: also write the policy of the rounds completed so far into DIR "
                             "after each round (a time-limited job keeps them)")
    parser.add_argument("--state", default=None, metavar="DIR",
                        help="--train-policy: keep the whole training state in DIR after each round and resume "
                             "from it when it exists (a schedule longer than one job is finished by rerunning)")
    args = parser.parse_args(argv)

    from jaxtouch.experiments import assets, presets, results
    from jaxtouch.experiments import vision as vision_exp

    config = presets.get_preset(args.preset)
    overrides = {k: v for k, v in {"active_configs": args.configs, "active_seeds": args.seeds,
                                    "oracle_configs": args.oracle_configs, "oracle_seeds": args.oracle_seeds}.items()
                 if v is not None}
    for name, value in {**overrides, "oracle_batch_size": args.oracle_batch_size,
                        "rollout_batch_size": args.rollout_batch_size}.items():
        if value is not None and value < 1:
            parser.error(f"--{name.replace('active_', '').replace('_', '-')} must be at least 1, got {value}")
    if args.oracle_sampled is not None:
        if args.oracle_sampled < 0:
            parser.error(f"--oracle-sampled must be 0 or more, got {args.oracle_sampled}")
        overrides["oracle_sampled_candidates"] = args.oracle_sampled or None
    if overrides:
        config = dataclasses.replace(config, **overrides)
    store = assets.Assets(config, args.out)
    exp = vision_exp.VisionExperimentConfig(oracle_objective=args.oracle_objective,
                                            policies=tuple(p.strip() for p in args.policies.split(",") if p.strip()))
    t0 = time.perf_counter()
    if args.train_policy:
        from jaxtouch.active.acquisition import train_preset

        vd = vision_exp.vision_data(store, "cloth", exp.camera, exp.render_workers)
        vest = vision_exp.vision_estimator(store, "cloth", vd, exp)
        schedule = train_preset(args.policy_preset or config.acquisition_preset)
        schedule = dataclasses.replace(
            schedule, oracle_batch_size=args.oracle_batch_size or schedule.oracle_batch_size,
            rollout_batch_size=args.rollout_batch_size or schedule.rollout_batch_size)
        path = vision_exp.train_vision_policy(store, "cloth", vd, vest, exp, args.train_policy, schedule,
                                              snapshot=args.snapshot, state=args.state)
        print(f"wrote {path} in {time.perf_counter() - t0:.0f} s")
        return 0
    payload, rows = vision_exp.run_vision(store, "cloth", exp)
    payload = {**payload, "seconds": round(time.perf_counter() - t0, 2), "experiment_config": {
        **dataclasses.asdict(exp), "camera": exp.camera.to_dict()}}
    path = results.write_result(args.out, "vision", payload, rows, preset=config.name)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
