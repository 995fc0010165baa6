"""Vision-available experiment: writes <out>/vision.json and vision.csv.

    python experiments/vision.py --preset quick --out results
    python experiments/vision.py --preset paper --out results      # GPU machine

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
    args = parser.parse_args(argv)

    from jaxtouch.experiments import assets, presets, results
    from jaxtouch.experiments import vision as vision_exp

    config = presets.get_preset(args.preset)
    store = assets.Assets(config, args.out)
    exp = vision_exp.VisionExperimentConfig(oracle_objective=args.oracle_objective,
                                            policies=tuple(p.strip() for p in args.policies.split(",") if p.strip()))
    t0 = time.perf_counter()
    payload, rows = vision_exp.run_vision(store, "cloth", exp)
    payload = {**payload, "seconds": round(time.perf_counter() - t0, 2), "experiment_config": {
        **dataclasses.asdict(exp), "camera": exp.camera.to_dict()}}
    path = results.write_result(args.out, "vision", payload, rows, preset=config.name)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
